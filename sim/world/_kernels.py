"""Compiled per-pixel loops of the appearance (numba): the same arithmetic as the NumPy
reference in :mod:`sim.world.noise` and :mod:`sim.world.appearance`, pixel for pixel.

The NumPy versions evaluate a whole window at once: every octave of the value noise
hashes every pixel's four lattice corners (3 octaves × 4 corners × 4 SplitMix rounds
over half a million cells), and the cast shadows shift the whole DSM once per step of
the longest possible shadow. Here each pixel is visited once, the shadow march of a
pixel stops at its first occluder, skips the chunks of steps that cannot reach above the
sun ray, and ends as soon as no cell of the window could. The loops release the GIL
(``nogil``).

Exactness: the float64 noise arithmetic is written in the reference's order (no
fast-math, so no reassociation or fused multiply-add), the float32 steps cast where
NumPy casts (a Python float meeting a float32 array is rounded to float32 first, NEP 50),
so the outputs equal the NumPy reference bit for bit; ``tests/sim_world/test_world_speed.py``
checks this against the reference functions.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xBF58476D1CE4E5B9)
_M3 = np.uint64(0x94D049BB133111EB)
_H0 = np.uint64(0x2545F4914F6CDD1D)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV53 = 1.0 / float(1 << 53)


@njit(cache=True, inline="always")
def _mix(h, k):
    h = (h ^ k) * _M1
    h = (h ^ (h >> _S30)) * _M2
    h = (h ^ (h >> _S27)) * _M3
    return h ^ (h >> _S31)


@njit(cache=True, inline="always")
def _unit3(a, b, c):
    """:func:`sim.world.noise.hash_unit` of three int64 keys."""
    h = _mix(_H0, np.uint64(a))
    h = _mix(h, np.uint64(b))
    h = _mix(h, np.uint64(c))
    return np.float64(h >> _S11) * _INV53


@njit(cache=True, nogil=True)
def texture_kernel(north_max, east_min, gsd, row0, col0, height, width, material, water_id,
                   grain_cell_m, grain_seed, fine_seed, salt, octaves):
    """The texture factor of :func:`sim.world.appearance.base_colours` on rows
    ``row0 … row0+height`` and columns ``col0 … col0+width`` of the window whose pixel
    (0, 0) centre is at (``north_max − gsd/2``, ``east_min + gsd/2``), float32 ``[height, width]``.

    ``material`` is the ``[height, width]`` crop (for the water rule). The lattice values
    of each octave are hashed once per lattice point and the smoothstep weights once per
    row and column (the numbers :func:`sim.world.noise.value_noise` computes per pixel,
    in its order)."""
    out = np.empty((height, width), np.float32)
    weight_sum = 0.0
    w = 1.0
    for _ in range(octaves):
        weight_sum += w
        w *= 0.5
    ws32 = np.float32(weight_sum)
    total = np.zeros((height, width), np.float32)
    weight = 1.0
    for octave in range(octaves):
        cell = grain_cell_m / (2**octave)
        seed_o = grain_seed * 31 + octave
        # north = north_max − (row + 0.5)·gsd: the same expression as per pixel
        ny = np.empty(height, np.int64)
        wy = np.empty(height, np.float64)
        for r in range(height):
            y = (north_max - (np.float64(row0 + r) + 0.5) * gsd) / cell
            y0 = math.floor(y)
            f = y - y0
            wy[r] = f * f * (3 - 2 * f)
            ny[r] = np.int64(y0)
        ex = np.empty(width, np.int64)
        wx = np.empty(width, np.float64)
        for c in range(width):
            x = (east_min + (np.float64(col0 + c) + 0.5) * gsd) / cell
            x0 = math.floor(x)
            f = x - x0
            wx[c] = f * f * (3 - 2 * f)
            ex[c] = np.int64(x0)
        iy0, iy1 = ny.min(), ny.max() + 1
        ix0, ix1 = ex.min(), ex.max() + 1
        table = np.empty((iy1 - iy0 + 1, ix1 - ix0 + 1), np.float64)
        for a in range(iy1 - iy0 + 1):
            for b in range(ix1 - ix0 + 1):
                table[a, b] = _unit3(seed_o, ix0 + b, iy0 + a)
        w32 = np.float32(weight)
        for r in range(height):
            a = ny[r] - iy0
            fy = wy[r]
            for c in range(width):
                b = ex[c] - ix0
                fx = wx[c]
                v00 = table[a, b]
                v10 = table[a, b + 1]
                v01 = table[a + 1, b]
                v11 = table[a + 1, b + 1]
                top = v00 + (v10 - v00) * fx
                bottom = v01 + (v11 - v01) * fx
                total[r, c] += w32 * np.float32(top + (bottom - top) * fy)
        weight *= 0.5
    c030 = np.float32(0.30)
    c082 = np.float32(0.82)
    c010 = np.float32(0.10)
    c05 = np.float32(0.5)
    c092 = np.float32(0.92)
    c01 = np.float32(0.1)
    fs = np.uint64(fine_seed)
    fsalt = np.uint64(salt)
    for r in range(height):
        north = north_max - (np.float64(row0 + r) + 0.5) * gsd
        h_row = _mix(_H0, np.uint64(np.int64(math.floor(north * 2))))
        for c in range(width):
            grain = total[r, c] / ws32
            if material[r, c] == water_id:
                out[r, c] = c092 + c01 * grain
            else:
                east = east_min + (np.float64(col0 + c) + 0.5) * gsd
                h = _mix(h_row, np.uint64(np.int64(math.floor(east * 2))))
                h = _mix(h, fs)
                h = _mix(h, fsalt)
                fine = np.float32(np.float64(h >> _S11) * _INV53)
                out[r, c] = c082 + c030 * grain + c010 * (fine - c05)
    return out


@njit(cache=True, nogil=True)
def trees_kernel(material, height_m, building_id, object_id, part_row, part_col, win_h, win_w, north_max, east_min, gsd,
                 north, east, radius, tree_h, tree_id, tree_material):
    """Paint tree discs in order, as :func:`sim.world.procedural._rasterize_tree` does one by
    one: a cell of the disc takes the tree where no building stands and the canopy
    (``h·(0.55 + 0.45·√(1 − d²))``, d the distance over the radius) is higher than what is
    there. The layers hold the window's part from pixel (``part_row``, ``part_col``)."""
    ph, pw = material.shape
    for t in range(north.shape[0]):
        col = (east[t] - east_min) / gsd - 0.5
        row = (north_max - north[t]) / gsd - 0.5
        rp = radius[t] / gsd
        c0 = int(math.floor(col - rp))
        c1 = int(math.ceil(col + rp)) + 1
        r0 = int(math.floor(row - rp))
        r1 = int(math.ceil(row + rp)) + 1
        c0c = max(c0, 0, part_col)
        c1c = min(c1, win_w, part_col + pw)
        r0c = max(r0, 0, part_row)
        r1c = min(r1, win_h, part_row + ph)
        rp2 = rp * rp
        for rr in range(r0c, r1c):
            dy = rr - row
            for cc in range(c0c, c1c):
                dx = cc - col
                d2 = (dx * dx + dy * dy) / rp2
                if not d2 < 1.0:
                    continue
                lr = rr - part_row
                lc = cc - part_col
                if building_id[lr, lc] != 0:
                    continue
                canopy = np.float32(tree_h[t] * (0.55 + 0.45 * math.sqrt(min(max(1.0 - d2, 0.0), 1.0))))
                if canopy > height_m[lr, lc]:
                    material[lr, lc] = tree_material
                    object_id[lr, lc] = tree_id[t]
                    height_m[lr, lc] = canopy


@njit(cache=True, nogil=True)
def shadow_chunked_kernel(dsm, row0, col0, height, width, d_rows, d_cols, rises, dsm_max, chunk, chunk_max):
    """Cast-shadow mask of :func:`sim.world.appearance.cast_shadows` for the cells
    ``[row0:row0+height, col0:col0+width]`` of ``dsm`` (float32), the occluders taken from
    all of ``dsm``. Step k looks at the cell ``(d_rows[k], d_cols[k])`` away and the sun
    ray's rise ``rises[k]`` (float32, increasing); a cell is in shadow when that cell stands
    more than 0.3 m above the ray. A cell's march ends at its first occluder, or at the
    first step where even the highest cell (``dsm_max``) could not reach above the ray.
    ``chunk_max[j, r, c]`` is the highest cell any step of chunk j (``chunk`` steps) looks
    at from crop cell (r, c): a chunk whose bound minus its first (smallest) rise does not
    clear the cell's threshold cannot shade it and is skipped whole (float32 subtraction is
    monotone, so the skip is exact)."""
    h, w = dsm.shape
    out = np.zeros((height, width), np.bool_)
    n = rises.shape[0]
    tol = np.float32(0.3)
    n_chunks = chunk_max.shape[0]
    for r in range(height):
        rr = row0 + r
        for c in range(width):
            cc = col0 + c
            thr = dsm[rr, cc] + tol
            found = False
            for j in range(n_chunks):
                k0 = j * chunk
                if dsm_max - rises[k0] <= thr:
                    break
                if chunk_max[j, r, c] - rises[k0] <= thr:
                    continue
                for k in range(k0, min(k0 + chunk, n)):
                    rise = rises[k]
                    if dsm_max - rise <= thr:
                        break
                    sr = rr + d_rows[k]
                    sc = cc + d_cols[k]
                    if sr < 0 or sr >= h or sc < 0 or sc >= w:
                        continue
                    if dsm[sr, sc] - rise > thr:
                        found = True
                        break
                if found:
                    break
            out[r, c] = found
    return out


def cast_shadows_crop(dsm: np.ndarray, row0: int, col0: int, height: int, width: int, d_rows: np.ndarray,
                      d_cols: np.ndarray, rises: np.ndarray, chunk: int = 12) -> np.ndarray:
    """Shadow mask of the crop (see :func:`shadow_chunked_kernel`), with per-chunk bounds from
    sliding-window maxima of the DSM (OpenCV dilation; cells beyond ``dsm`` count as
    −∞, as the reference never looks there)."""
    import cv2

    dsm = np.ascontiguousarray(dsm, dtype=np.float32)
    n = rises.shape[0]
    if n == 0:
        return np.zeros((height, width), bool)
    dsm_max = np.float32(dsm.max())
    pad = int(max(np.abs(d_rows).max(), np.abs(d_cols).max())) + 1
    low = np.float32(-3.0e38)
    padded = cv2.copyMakeBorder(dsm, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=float(low))
    n_chunks = -(-n // chunk)
    bounds = np.empty((n_chunks, height, width), np.float32)
    for j in range(n_chunks):
        dr, dc = d_rows[j * chunk : (j + 1) * chunk], d_cols[j * chunk : (j + 1) * chunk]
        rmin, rmax, cmin, cmax = int(dr.min()), int(dr.max()), int(dc.min()), int(dc.max())
        # dilate with anchor (0, 0): out[y, x] = max of padded[y : y + kh, x : x + kw]
        kernel = np.ones((rmax - rmin + 1, cmax - cmin + 1), np.uint8)
        y0, x0 = pad + row0 + rmin, pad + col0 + cmin
        region = padded[y0 : y0 + height + kernel.shape[0] - 1, x0 : x0 + width + kernel.shape[1] - 1]
        dil = cv2.dilate(region, kernel, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT, borderValue=float(low))
        bounds[j] = dil[:height, :width]
    return shadow_chunked_kernel(dsm, row0, col0, height, width, d_rows, d_cols, rises, dsm_max, chunk, bounds)
