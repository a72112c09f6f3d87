"""The ray caster's march and shading as compiled loops (numba, parallel over rays).

Same algorithm, same results as :func:`sim.camera.render.cast_torch` (safe runs from the
clearance maps, never less than to the exit of the current DSM cell, a hit when the ray is
below the cell's top at its exit, bisection, exact crossing of flat cell tops); each ray
stops as soon as it hits, which the torch lock-step march over all rays cannot.
:func:`_cast_ray` is the plain one-ray loop; :func:`cast_kernel` takes the same steps for
blocks of rays at once (see there) and is what :func:`sim.camera.render.render` runs.
"""

from __future__ import annotations

import math
import os

import numba
import numpy as np
from numba import njit, prange

# Threading layer: numba's own work queue unless the user chose one (NUMBA_THREADING_LAYER).
# The OpenMP layer's workers spin after every parallel loop; on a busy 2-core machine that
# spinning cost ~10 ms of CPU per 256² frame (measured: 0.032 → 0.021 CPU s per nadir
# frame) and competes with the thread that does the next step and with other processes.
# Measured trade-off (benchmarks/render.py, 2 shared cores): at load ≈ 2 the work queue
# gave 45° frames at a steady ~25/s where OpenMP gave 12–21/s; at load ≈ 1 OpenMP's
# spinning workers were up to ~1.5× faster in wall time. Set NUMBA_THREADING_LAYER=omp on
# a machine of your own. The work queue must not run parallel kernels from several Python
# threads at once (render from one thread per process). Only takes effect before the
# first parallel launch (numba.set_num_threads launches it).
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"

_BLOCK = 64  # rays per scheduling block of the parallel loops

#: LLVM fast-math flags of the kernels: every flag but ``nnan``/``ninf``. Rays that meet no
#: surface carry ``t = inf``; with the full ``fastmath=FASTMATH`` the compiler may assume no
#: infinities and drop ``isfinite`` tests — sky pixels then came out NaN (cast to garbage
#: uint8) instead of the sky colour (found with a frame tilted 80° from nadir).
FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}


@njit(cache=True, inline="always")
def _height(dsm, north, east, north_max, east_min, gsd):
    h, w = dsm.shape
    col = int(math.floor((east - east_min) / gsd))
    row = int(math.floor((north_max - north) / gsd))
    col = min(max(col, 0), w - 1)
    row = min(max(row, 0), h - 1)
    return dsm[row, col]


@njit(cache=True, inline="always")
def _cell_exit_dt(north, east, rn, re, north_max, east_min, gsd):
    x = (east - east_min) / gsd
    y = (north_max - north) / gsd
    rx = re / gsd
    ry = -rn / gsd
    fx = x - math.floor(x)
    fy = y - math.floor(y)
    tx = 1e9
    ty = 1e9
    if rx > 1e-12:
        tx = (1.0 - fx) / rx
    elif rx < -1e-12:
        tx = fx / -rx
    if ry > 1e-12:
        ty = (1.0 - fy) / ry
    elif ry < -1e-12:
        ty = fy / -ry
    return min(tx, ty) + 1e-3 / max(math.sqrt(rx * rx + ry * ry), 1e-9)


@njit(cache=True, inline="always")
def _cell_at(north, east, north_max, east_min, inv_gsd, h_px, w_px):
    """Flat index of the (clamped) cell holding (north, east)."""
    col = min(max(int(math.floor((east - east_min) * inv_gsd)), 0), w_px - 1)
    row = min(max(int(math.floor((north_max - north) * inv_gsd)), 0), h_px - 1)
    return row * w_px + col


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _cast_ray(c0, c1, c2, rn, re, rd, dsm_flat, h_px, w_px, inv_gsd, north_max, east_min, clearance, level_tops,
              inv_cell_c, hc, wc, h_max, h_min, facade_tol, n_bisect):
    """(t_hit, t_above, facade) of one ray: the march, bisection and flat-top crossing."""
    if rd <= 1e-6:
        return np.inf, np.inf, False
    n_levels = level_tops.shape[0]
    t = max(0.0, (-h_max - 0.01 - c2) / rd)
    t_bot = (-h_min + 0.01 - c2) / rd
    hz = max(math.sqrt(rn * rn + re * re), 1e-9)
    inv_hz = 1.0 / hz
    run_per_drop = hz / rd
    # cell-exit terms of the ray, constant along it (cells per unit t; rows run south)
    rx = re * inv_gsd
    ry = -rn * inv_gsd
    exit_eps = 1e-3 / max(math.sqrt(rx * rx + ry * ry), 1e-9)
    ta = t
    tb = t_bot
    pn = c0 + t * rn
    pe = c1 + t * re
    h_here = dsm_flat[_cell_at(pn, pe, north_max, east_min, inv_gsd, h_px, w_px)]
    for _ in range(200000):
        h = -(c2 + t * rd)
        col = min(max(int(math.floor((pe - east_min) * inv_cell_c)), 0), wc - 1)
        row = min(max(int(math.floor((north_max - pn) * inv_cell_c)), 0), hc - 1)
        cell = row * wc + col
        # smallest over the bands of max(clearance, run until the ray drops below the band's
        # top); from the band holding the ray upwards only that band's clearance counts, and
        # the clearances grow with the band (fewer cells reach a higher band): stop there
        run = 1e30
        for lv in range(n_levels):
            top = level_tops[lv]
            clear = clearance[cell, lv]
            if top >= h:
                run = min(run, clear)
                break
            run = min(run, max(clear, (h - top) * run_per_drop))
        run_dt = run * inv_hz
        # step to just past the exit of the current DSM cell
        x = (pe - east_min) * inv_gsd
        y = (north_max - pn) * inv_gsd
        fx = x - math.floor(x)
        fy = y - math.floor(y)
        tx = 1e9
        ty = 1e9
        if rx > 1e-12:
            tx = (1.0 - fx) / rx
        elif rx < -1e-12:
            tx = fx / -rx
        if ry > 1e-12:
            ty = (1.0 - fy) / ry
        elif ry < -1e-12:
            ty = fy / -ry
        exit_dt = min(tx, ty) + exit_eps
        cell_step = exit_dt >= run_dt
        tn = min(t + (exit_dt if cell_step else run_dt), t_bot)
        hn = -(c2 + tn * rd)
        pn_next = c0 + tn * rn
        pe_next = c1 + tn * re
        h_next = dsm_flat[_cell_at(pn_next, pe_next, north_max, east_min, inv_gsd, h_px, w_px)]
        # below the next point's cell, or (a cell step) below the current cell's top at its exit
        if hn <= h_next or (cell_step and hn <= h_here) or tn >= t_bot:
            ta = t
            tb = tn
            break
        t = tn
        pn = pn_next
        pe = pe_next
        h_here = h_next
    for _ in range(n_bisect):
        tm = 0.5 * (ta + tb)
        if -(c2 + tm * rd) <= dsm_flat[_cell_at(c0 + tm * rn, c1 + tm * re, north_max, east_min, inv_gsd, h_px, w_px)]:
            tb = tm
        else:
            ta = tm
    h_cell = dsm_flat[_cell_at(c0 + tb * rn, c1 + tb * re, north_max, east_min, inv_gsd, h_px, w_px)]
    gap = h_cell + (c2 + tb * rd)
    if gap > facade_tol:
        return ta, ta, True
    t_cross = (-h_cell - c2) / rd
    if t_cross >= ta - 1e-4 and t_cross <= tb + 1e-4:
        tb = t_cross
    return tb, ta, False


@njit(cache=True, inline="always")
def _safe_run(clearance, cell, level_tops, h, run_per_drop):
    """Smallest over the bands of max(clearance, run until the ray drops below the band's
    top) (m); from the band holding the ray upwards only that band's clearance counts, and
    the clearances grow with the band (fewer cells reach a higher band): stop there."""
    run = 1e30
    for lv in range(level_tops.shape[0]):
        top = level_tops[lv]
        clear = clearance[cell, lv]
        if top >= h:
            run = min(run, clear)
            break
        run = min(run, max(clear, (h - top) * run_per_drop))
    return run


@njit(cache=True, inline="always")
def _exit_dt(pn, pe, rx, ry, exit_eps, north_max, east_min, inv_gsd):
    """Ray parameter from (pn, pe) to just past the exit of its DSM cell."""
    x = (pe - east_min) * inv_gsd
    y = (north_max - pn) * inv_gsd
    fx = x - math.floor(x)
    fy = y - math.floor(y)
    tx = 1e9
    ty = 1e9
    if rx > 1e-12:
        tx = (1.0 - fx) / rx
    elif rx < -1e-12:
        tx = fx / -rx
    if ry > 1e-12:
        ty = (1.0 - fy) / ry
    elif ry < -1e-12:
        ty = fy / -ry
    return min(tx, ty) + exit_eps


@njit(parallel=True, cache=True, fastmath=FASTMATH, error_model="numpy")
def cast_kernel(c, rays, dsm, gsd, north_max, east_min, clearance, level_tops, coarse_factor, h_max, h_min,
                facade_tol, n_bisect, t_hit, t_above, facade, n_lanes=1, lane_begin=0, lane_end=-1):
    """Fill ``t_hit``, ``t_above`` (inf: no hit) and ``facade`` for every ray.

    Rays are dealt to ``n_lanes`` (= the numba thread count) in interleaved blocks of
    ``_BLOCK`` (lane k takes blocks k, k + n_lanes, …) so that the costly far rays of an
    oblique view (the top of the image) are shared between the threads; a plain ``prange``
    over the rays gives each thread one contiguous half (static schedule).

    Within a block the rays march together, one step of every live ray per pass (and the
    bisection likewise): the steps of different rays are independent, so the CPU overlaps
    them, where one ray's steps form a single chain of dependent floor/divide/load latencies.
    Every ray takes exactly the steps of :func:`_cast_ray`.

    ``lane_begin``/``lane_end`` (-1: ``n_lanes``): the lanes this call casts, so that
    :data:`cast_kernel_serial` (no GIL) can cast one lane per thread of :mod:`sim.lanes`.
    """
    n = rays.shape[0]
    h_px, w_px = dsm.shape
    dsm_flat = dsm.reshape(-1)
    hc = (h_px + coarse_factor - 1) // coarse_factor
    wc = (w_px + coarse_factor - 1) // coarse_factor
    inv_gsd = 1.0 / gsd
    inv_cell_c = 1.0 / (coarse_factor * gsd)
    c0, c1, c2 = c[0], c[1], c[2]
    n_blocks = (n + _BLOCK - 1) // _BLOCK
    if lane_end < 0:
        lane_end = n_lanes
    for lane in prange(lane_begin, lane_end):
        # per-ray state of one block (reused across the lane's blocks)
        s_t = np.empty(_BLOCK)
        s_pn = np.empty(_BLOCK)
        s_pe = np.empty(_BLOCK)
        s_h = np.empty(_BLOCK)
        s_bot = np.empty(_BLOCK)
        s_ta = np.empty(_BLOCK)
        s_tb = np.empty(_BLOCK)
        s_hz = np.empty(_BLOCK)
        s_rx = np.empty(_BLOCK)
        s_ry = np.empty(_BLOCK)
        s_eps = np.empty(_BLOCK)
        live = np.empty(_BLOCK, np.int64)
        for b in range(lane, n_blocks, n_lanes):
            i0 = b * _BLOCK
            m = min(n, i0 + _BLOCK) - i0
            n_live = 0
            for j in range(m):
                i = i0 + j
                rd = rays[i, 2]
                t_hit[i] = np.inf
                t_above[i] = np.inf
                facade[i] = False
                if rd <= 1e-6:
                    continue
                t = max(0.0, (-h_max - 0.01 - c2) / rd)
                s_t[j] = t
                s_bot[j] = (-h_min + 0.01 - c2) / rd
                s_ta[j] = t
                s_tb[j] = s_bot[j]
                rn = rays[i, 0]
                re = rays[i, 1]
                s_hz[j] = max(math.sqrt(rn * rn + re * re), 1e-9)
                rx = re * inv_gsd
                ry = -rn * inv_gsd
                s_rx[j] = rx
                s_ry[j] = ry
                s_eps[j] = 1e-3 / max(math.sqrt(rx * rx + ry * ry), 1e-9)
                pn = c0 + t * rn
                pe = c1 + t * re
                s_pn[j] = pn
                s_pe[j] = pe
                s_h[j] = dsm_flat[_cell_at(pn, pe, north_max, east_min, inv_gsd, h_px, w_px)]
                live[n_live] = j
                n_live += 1
            n_hit = n_live
            hit_list = live.copy()
            while n_live > 0:
                k = 0
                for a in range(n_live):
                    j = live[a]
                    i = i0 + j
                    rn = rays[i, 0]
                    re = rays[i, 1]
                    rd = rays[i, 2]
                    t = s_t[j]
                    pn = s_pn[j]
                    pe = s_pe[j]
                    t_bot = s_bot[j]
                    hz = s_hz[j]
                    h = -(c2 + t * rd)
                    col = min(max(int(math.floor((pe - east_min) * inv_cell_c)), 0), wc - 1)
                    row = min(max(int(math.floor((north_max - pn) * inv_cell_c)), 0), hc - 1)
                    run_dt = _safe_run(clearance, row * wc + col, level_tops, h, hz / rd) * (1.0 / hz)
                    exit_dt = _exit_dt(pn, pe, s_rx[j], s_ry[j], s_eps[j], north_max, east_min, inv_gsd)
                    cell_step = exit_dt >= run_dt
                    tn = min(t + (exit_dt if cell_step else run_dt), t_bot)
                    hn = -(c2 + tn * rd)
                    pn_next = c0 + tn * rn
                    pe_next = c1 + tn * re
                    h_next = dsm_flat[_cell_at(pn_next, pe_next, north_max, east_min, inv_gsd, h_px, w_px)]
                    # below the next point's cell, or (a cell step) below the current cell's top at its exit
                    if hn <= h_next or (cell_step and hn <= s_h[j]) or tn >= t_bot:
                        s_ta[j] = t
                        s_tb[j] = tn
                    else:
                        s_t[j] = tn
                        s_pn[j] = pn_next
                        s_pe[j] = pe_next
                        s_h[j] = h_next
                        live[k] = j
                        k += 1
                n_live = k
            for _ in range(n_bisect):
                for a in range(n_hit):
                    j = hit_list[a]
                    i = i0 + j
                    ta = s_ta[j]
                    tb = s_tb[j]
                    tm = 0.5 * (ta + tb)
                    h_cell = dsm_flat[_cell_at(c0 + tm * rays[i, 0], c1 + tm * rays[i, 1], north_max, east_min, inv_gsd,
                                               h_px, w_px)]
                    if -(c2 + tm * rays[i, 2]) <= h_cell:
                        s_tb[j] = tm
                    else:
                        s_ta[j] = tm
            for a in range(n_hit):
                j = hit_list[a]
                i = i0 + j
                rd = rays[i, 2]
                ta = s_ta[j]
                tb = s_tb[j]
                h_cell = dsm_flat[_cell_at(c0 + tb * rays[i, 0], c1 + tb * rays[i, 1], north_max, east_min, inv_gsd,
                                           h_px, w_px)]
                t_above[i] = ta
                if h_cell + (c2 + tb * rd) > facade_tol:
                    facade[i] = True
                    t_hit[i] = ta
                else:
                    t_cross = (-h_cell - c2) / rd
                    if t_cross >= ta - 1e-4 and t_cross <= tb + 1e-4:
                        tb = t_cross
                    t_hit[i] = tb


@njit(cache=True, inline="always")
def _frac(x):
    return x - math.floor(x)


@njit(parallel=True, cache=True, fastmath=FASTMATH, error_model="numpy")
def shade_kernel(c, rays, t_hit, facade, dsm, rgb, facade_rgb, has_facade, normals, gsd, north_max, east_min, sun_ned,
                 sky, floor_h, bay_w, out_rgb, out_normal, unit, i_begin=0, i_end=-1):
    """Colour and normal of every ray's hit — the same rules as ``render._shade`` (torch).

    ``rgb``/``facade_rgb`` are the uint8 rasters and ``unit`` the float32 table of
    ``DN / 255`` (the values of the float rasters, at a quarter of their memory traffic).
    ``i_begin``/``i_end`` (-1: all): the rays this call shades."""
    n = rays.shape[0] if i_end < 0 else i_end
    h_px, w_px = dsm.shape
    for i in prange(i_begin, n):
        t = t_hit[i]
        out_normal[i, 0] = 0.0
        out_normal[i, 1] = 0.0
        out_normal[i, 2] = 0.0
        if not math.isfinite(t):
            for k in range(3):
                out_rgb[i, k] = sky[k]
            continue
        rn, re, rd = rays[i, 0], rays[i, 1], rays[i, 2]
        pn = c[0] + t * rn
        pe = c[1] + t * re
        pd = c[2] + t * rd
        if not facade[i]:
            x = (pe - east_min) / gsd - 0.5
            y = (north_max - pn) / gsd - 0.5
            x0 = int(math.floor(x))
            y0 = int(math.floor(y))
            fx = x - x0
            fy = y - y0
            xa = min(max(x0, 0), w_px - 1)
            xb = min(max(x0 + 1, 0), w_px - 1)
            ya = min(max(y0, 0), h_px - 1)
            yb = min(max(y0 + 1, 0), h_px - 1)
            for k in range(3):
                top = unit[rgb[ya, xa, k]] * (1 - fx) + unit[rgb[ya, xb, k]] * fx
                bottom = unit[rgb[yb, xa, k]] * (1 - fx) + unit[rgb[yb, xb, k]] * fx
                out_rgb[i, k] = top * (1 - fy) + bottom * fy
            col = min(max(int(math.floor((pe - east_min) / gsd)), 0), w_px - 1)
            row = min(max(int(math.floor((north_max - pn) / gsd)), 0), h_px - 1)
            for k in range(3):
                out_normal[i, k] = normals[row, col, k]
            continue
        hz = max(math.sqrt(rn * rn + re * re), 1e-6)
        step = 0.25 * gsd / hz
        col_b = min(max(int(math.floor((pe + step * re - east_min) / gsd)), 0), w_px - 1)
        row_b = min(max(int(math.floor((north_max - pn - step * rn) / gsd)), 0), h_px - 1)
        col_a = min(max(int(math.floor((pe - step * re - east_min) / gsd)), 0), w_px - 1)
        row_a = min(max(int(math.floor((north_max - pn + step * rn) / gsd)), 0), h_px - 1)
        col_changed = col_a != col_b
        nn = 0.0
        ne = 0.0
        if col_changed:
            ne = -1.0 if re > 0 else (1.0 if re < 0 else 0.0)
        else:
            nn = -1.0 if rn > 0 else (1.0 if rn < 0 else 0.0)
        norm = max(math.sqrt(nn * nn + ne * ne), 1e-6)
        nn /= norm
        ne /= norm
        out_normal[i, 0] = nn
        out_normal[i, 1] = ne
        walled = has_facade[row_b, col_b]
        z = -pd - dsm[row_a, col_a]
        along = pn if col_changed else pe
        ff = _frac(z / floor_h)
        bf = _frac(along / bay_w)
        window = walled and ff > 0.3 and ff < 0.78 and bf > 0.2 and bf < 0.8 and z > 1.0
        lambert = max(0.0, -(nn * sun_ned[0] + ne * sun_ned[1]))
        gain = 0.55 + 0.6 * lambert
        glass = (0.22, 0.27, 0.33)
        for k in range(3):
            base = unit[facade_rgb[row_b, col_b, k]] if walled else unit[rgb[row_b, col_b, k]]
            colour = 0.75 * glass[k] + 0.25 * base if window else base
            out_rgb[i, k] = colour * gain


@njit(cache=True, nogil=True)
def dsm_normals_kernel(dsm, gsd):
    """:func:`sim.camera.render._dsm_normals` pixel by pixel (float32, same operations in
    the same order, so the same bits): per axis the one-sided difference of smaller
    magnitude (the backward one on a tie, zero beyond the edge), normal (−dh/dn, −dh/de, −1)
    normalised."""
    h, w = dsm.shape
    out = np.empty((h, w, 3), np.float32)
    g = np.float32(gsd)
    zero = np.float32(0.0)
    one = np.float32(1.0)
    for r in range(h):
        for c in range(w):
            d = dsm[r, c]
            fwd = (dsm[r + 1, c] - d) / g if r + 1 < h else zero
            bwd = (d - dsm[r - 1, c]) / g if r > 0 else zero
            ds = fwd if abs(fwd) < abs(bwd) else bwd
            fwd = (dsm[r, c + 1] - d) / g if c + 1 < w else zero
            bwd = (d - dsm[r, c - 1]) / g if c > 0 else zero
            de = -(fwd if abs(fwd) < abs(bwd) else bwd)
            dz = -one
            norm = np.float32(math.sqrt(np.float32(np.float32(ds * ds + de * de) + dz * dz)))
            out[r, c, 0] = ds / norm
            out[r, c, 1] = de / norm
            out[r, c, 2] = dz / norm
    return out


@njit(cache=True, nogil=True)
def any_channel_kernel(rgb):
    """``rgb.max(axis=2) > 0`` of a uint8 ``[H, W, 3]`` raster."""
    h, w, k = rgb.shape
    out = np.zeros((h, w), np.bool_)
    for r in range(h):
        for c in range(w):
            for j in range(k):
                if rgb[r, c, j] > 0:
                    out[r, c] = True
                    break
    return out


#: The two parallel kernels compiled without ``parallel``: the same loops on the calling thread.
#: With one numba thread the parallel launch hands the loop to the work queue's thread and
#: waits for it; in a fix worker process that hand-off cost ≈ 10 ms of wall time per frame.
cast_kernel_serial = njit(cache=True, nogil=True, fastmath=FASTMATH, error_model="numpy")(cast_kernel.py_func)
shade_kernel_serial = njit(cache=True, nogil=True, fastmath=FASTMATH, error_model="numpy")(shade_kernel.py_func)
