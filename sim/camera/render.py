"""Height-field ray caster in torch (pip-only, CPU): RGB, metric depth, normals.

Every pixel's ray ``p(t) = c + t·r`` (``r`` with unit optical-axis component, so ``t``
*is* the depth along the optical axis) is marched over the DSM:

1. **Safe runs** (coarse): for a few height bands, a distance transform over a
   max-pooled DSM (``coarse_factor`` cells) gives, per coarse cell, how far away the
   nearest surface of that band is. A descending ray at height h cannot meet band l
   before max(clearance_l, run until it drops below the band's top): it jumps the
   smallest of these over all bands.
2. **Cell steps** (fine): where no safe run is longer, the ray steps exactly to the exit
   of its DSM cell (nearest cell: buildings are steps), so no cell is skipped; a cell is
   hit when the ray is below its top at the cell's exit, its lowest point in the cell.
3. **Bisection** between the last point above and the first below, then the exact
   crossing of a flat cell top where it lies inside the bracket.

Two backends give the same hits: a compiled per-ray loop (numba; the fast CPU path)
and a vectorised lock-step march in torch (any torch device).

A hit whose height lies below the DSM of its cell by more than ``facade_tolerance_m``
came in through the side of a height step: a **facade**. Its normal is horizontal, across
the cell boundary the ray crossed, and its colour is the building's facade colour with a
floor/window pattern (3.2 m floors, 2.6 m bays). Roof and ground hits take the
orthophoto colour and the DSM-gradient normal (one-sided differences so that a step next
to a roof cell does not tilt the roof's normal).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from navfuse.records import CameraIntrinsics, CameraPose
from sim.world.base import OrthoRaster

FLOOR_HEIGHT_M = 3.2
_DN_TO_UNIT = np.arange(256, dtype=np.float32) / 255.0  # DN → [0, 1], as uint8.astype(float32) / 255
BAY_WIDTH_M = 2.6
#: Colour (0–1 RGB) of pixels whose ray meets no surface.
SKY_RGB = (0.62, 0.72, 0.85)


@dataclass
class RenderResult:
    """One rendered frame. ``depth_m``: along the optical axis, ``inf`` where no surface;
    ``normal_ned``: unit surface normals in NED (zeros where no surface); ``facade``: bool;
    ``valid``: bool, True where the ray met real map ground (False for sky, for ground
    off the map and for holes: the terrain's ``valid`` cells, see :mod:`sim.world.base`).
    ``isfinite(depth_m) & ~valid`` is what the frame shows of no-data."""

    rgb: np.ndarray  # uint8 [H, W, 3]
    depth_m: np.ndarray  # float32 [H, W]
    normal_ned: np.ndarray  # float32 [H, W, 3]
    facade: np.ndarray  # bool [H, W]
    valid: np.ndarray | None = None  # bool [H, W]

    @property
    def nodata_fraction(self) -> float:
        """Share of pixels that met a surface which is not map ground (sky excluded)."""
        if self.valid is None:
            return 0.0
        return float((np.isfinite(self.depth_m) & ~self.valid).mean())


class Terrain:
    """An :class:`OrthoRaster` prepared for ray casting (torch tensors, max-mip)."""

    def __init__(self, raster: OrthoRaster, coarse_factor: int = 4, sun_ned=(-0.4, -0.6, -0.7)) -> None:
        import torch

        win = raster.window
        self.raster = raster
        self.window = win
        self.gsd = float(win.gsd_m)
        self.north_max = float(win.north_max_m)
        self.east_min = float(win.east_min_m)
        self.height_px, self.width_px = win.height, win.width
        dsm = np.ascontiguousarray(raster.dsm_m, dtype=np.float32)
        self.dsm_np = dsm
        self.dsm = torch.from_numpy(dsm)
        self.dsm_flat = self.dsm.reshape(-1)
        self.h_max = float(dsm.max())
        self.h_min = float(dsm.min())
        # a cell is valid ground when it and its 8 neighbours are (the bilinear shade mixes them)
        self.valid_np = None if raster.valid is None else _erode(raster.valid)
        self.rgb_u8 = np.ascontiguousarray(raster.rgb, dtype=np.uint8)  # the compiled shader reads DN
        facade = raster.facade_rgb if raster.facade_rgb is not None else np.zeros_like(raster.rgb)
        self.facade_u8 = np.ascontiguousarray(facade, dtype=np.uint8)
        self.coarse_factor = int(coarse_factor)
        if _numba_available():
            from sim.camera._cast_numba import any_channel_kernel, dsm_normals_kernel
            from sim.lanes import submit

            # the two nogil kernels on another lane (sim.lanes) while this one builds the clearance maps
            facade_job = submit(any_channel_kernel, self.facade_u8)
            normals_job = submit(dsm_normals_kernel, dsm, self.gsd)
            self._build_clearance(dsm)
            self.has_facade_np = facade_job.result()
            self.normal_np = normals_job.result()
        else:
            self.has_facade_np = facade.max(axis=2) > 0
            self.normal_np = _dsm_normals(dsm, self.gsd)
            self._build_clearance(dsm)
        sun = np.asarray(sun_ned, dtype=np.float32)
        self.sun_ned = torch.from_numpy(sun / np.linalg.norm(sun))

    # float views of the rasters for the torch backend (built on first use: the compiled
    # path reads the uint8 rasters)
    @functools.cached_property
    def rgb_np(self) -> np.ndarray:
        return self.rgb_u8.astype(np.float32) / 255.0

    @functools.cached_property
    def rgb_flat(self):
        import torch

        return torch.from_numpy(self.rgb_np.reshape(-1, 3))

    @functools.cached_property
    def facade_np(self) -> np.ndarray:
        return self.facade_u8.astype(np.float32) / 255.0

    @functools.cached_property
    def facade_flat(self):
        import torch

        return torch.from_numpy(self.facade_np.reshape(-1, 3))

    @functools.cached_property
    def has_facade(self):
        import torch

        return torch.from_numpy(self.has_facade_np.reshape(-1))

    @functools.cached_property
    def normal_flat(self):
        import torch

        return torch.from_numpy(self.normal_np.reshape(-1, 3))

    # cell index of NED points (clamped to the window)
    def cell_rc(self, north, east):
        import torch

        col = torch.floor((east - self.east_min) / self.gsd).long().clamp_(0, self.width_px - 1)
        row = torch.floor((self.north_max - north) / self.gsd).long().clamp_(0, self.height_px - 1)
        return row, col

    def height_at(self, north, east):
        row, col = self.cell_rc(north, east)
        return self.dsm_flat[row * self.width_px + col]

    def _build_clearance(self, dsm: np.ndarray) -> None:
        """Per height level, the horizontal distance (m) from each coarse cell to the
        nearest point of any coarse cell whose maximum height reaches that level."""
        import cv2
        import torch

        f = self.coarse_factor
        hc, wc = -(-dsm.shape[0] // f), -(-dsm.shape[1] // f)
        padded = np.full((hc * f, wc * f), dsm.min(), dtype=np.float32)
        padded[: dsm.shape[0], : dsm.shape[1]] = dsm
        # the max of each f×f block (= padded.reshape(hc, f, wc, f).max(axis=(1, 3)), 20× slower: numpy
        # reduces the short inner axes one output at a time), as elementwise maxima of strided rows, then columns
        rows_max = functools.reduce(np.maximum, (padded[i::f] for i in range(f)))
        coarse_max = functools.reduce(np.maximum, (rows_max[:, j::f] for j in range(f)))
        base = float(dsm.min())
        rel = [0.0, 0.5, 2.0, 5.0, 9.0, 14.0, 21.0, 32.0, 48.0, 72.0, 110.0, 170.0]
        levels = [base + x for x in rel if base + x <= self.h_max + 1.0] or [base]
        cell_m = f * self.gsd
        maps = []
        for lv in levels:
            free = (coarse_max < lv).astype(np.uint8)
            if free.all():
                dist = np.full(free.shape, 1e6, dtype=np.float32)
            else:
                dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            maps.append(np.clip((dist - np.sqrt(2.0)) * cell_m, 0.0, None).astype(np.float32))
        self.levels = torch.tensor(levels, dtype=torch.float32)
        # band l spans [levels[l], levels[l+1]); the top band is unbounded
        self.level_tops = torch.tensor(levels[1:] + [float("inf")], dtype=torch.float32)
        self.clearance_np = np.ascontiguousarray(np.stack(maps, axis=-1).reshape(-1, len(levels)))
        self.clearance = torch.from_numpy(self.clearance_np)
        self.level_tops_np = np.asarray(levels[1:] + [np.inf], dtype=np.float64)
        self.coarse_shape = (hc, wc)

    def cell_exit_dt(self, north, east, rays):
        """Ray parameter step from (north, east) to just past the DSM cell's boundary."""
        import torch

        g = self.gsd
        x = (east - self.east_min) / g
        y = (self.north_max - north) / g
        rx = rays[:, 1] / g  # cells per unit t, columns (east)
        ry = -rays[:, 0] / g  # rows run south
        big = torch.full_like(x, 1e9)
        fx = x - torch.floor(x)
        fy = y - torch.floor(y)
        tx = torch.where(rx > 1e-12, (1.0 - fx) / rx.clamp(min=1e-12), torch.where(rx < -1e-12, fx / (-rx).clamp(min=1e-12), big))
        ty = torch.where(ry > 1e-12, (1.0 - fy) / ry.clamp(min=1e-12), torch.where(ry < -1e-12, fy / (-ry).clamp(min=1e-12), big))
        step = torch.minimum(tx, ty)
        return step + 1e-3 / torch.sqrt(rx * rx + ry * ry).clamp(min=1e-9)

    def safe_run(self, h, north, east, run_per_drop):
        """Horizontal run (m) a descending ray at height ``h`` (m, up) over (north, east)
        can make without meeting the surface; ``run_per_drop``: horizontal m per m of descent.

        Obstacles whose height lies in band l = [F_l, F_{l+1}) are at least ``C_l`` away,
        and the ray is above F_{l+1} until it has run ``(h − F_{l+1})·run_per_drop``: it
        cannot meet band l before the larger of the two. The run is the smallest over the
        bands at or below the ray (the band holding the ray counts its clearance only).
        """
        import torch

        hc, wc = self.coarse_shape
        f = self.coarse_factor * self.gsd
        col = torch.floor((east - self.east_min) / f).long().clamp_(0, wc - 1)
        row = torch.floor((self.north_max - north) / f).long().clamp_(0, hc - 1)
        clearance = self.clearance[row * wc + col]  # [n, L]
        above_next = ((h[:, None] - self.level_tops[None, :]).clamp(min=0.0)) * run_per_drop[:, None]
        run = torch.maximum(clearance, above_next)
        return run.min(dim=1).values


def _erode(valid: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.erode(valid.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)


def _dsm_normals(dsm: np.ndarray, gsd: float) -> np.ndarray:
    """Upward unit normals (NED) from the DSM with the smaller one-sided difference."""

    def grad(axis):
        fwd = np.diff(dsm, axis=axis, append=np.take(dsm, [-1], axis=axis)) / gsd
        bwd = np.diff(dsm, axis=axis, prepend=np.take(dsm, [0], axis=axis)) / gsd
        return np.where(np.abs(fwd) < np.abs(bwd), fwd, bwd)

    dh_dsouth = grad(0)  # rows run south
    dh_deast = grad(1)
    n = np.stack([dh_dsouth, -dh_deast, -np.ones_like(dsm)], axis=-1)  # (-dh/dn, -dh/de, -1)
    return (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)


def render(terrain: Terrain, pose: CameraPose, facade_tolerance_m: float = 0.3, bisection_steps: int = 7,
           sky_rgb=SKY_RGB, backend: str = "auto") -> RenderResult:
    """Render ``pose`` over ``terrain`` (see module doc). Pure computation, no I/O.

    ``backend`` picks the march (see :func:`cast`). Beyond the terrain window the march
    sees the window's border cells extended, so the window must cover what the frame sees
    (:func:`render_view` sizes it with :func:`view_window` and turns hits beyond its range
    into sky)."""
    import torch

    k = pose.intrinsics
    rays_c = _camera_rays(k.width, k.height, k.fx, k.fy, k.cx, k.cy)  # the pixel grid is per camera, not per frame
    rays_np = np.ascontiguousarray((rays_c @ pose.R_nc.T).reshape(-1, 3))  # = pixel_rays_ned(pose)
    c_np = np.asarray(pose.p_ned, dtype=np.float64)
    if backend == "auto":
        backend = "numba" if _numba_available() else "torch"
    if backend == "numba":
        t_hit, facade, _ = _cast_numba_np(terrain, c_np, rays_np, bisection_steps, facade_tolerance_m)
        frame = _shade_numba(terrain, c_np, rays_np, t_hit, facade, k, sky_rgb)
    else:
        rays = torch.from_numpy(rays_np.astype(np.float32))
        c = torch.from_numpy(c_np.astype(np.float32))
        t_hit, facade, ta = cast(terrain, c, rays, bisection_steps, facade_tolerance_m, backend)
        frame = _shade(terrain, c, rays, t_hit, facade, ta, k, sky_rgb)
    frame.valid = _hit_valid(terrain, c_np, rays_np, frame.depth_m.reshape(-1)).reshape(k.height, k.width)
    return frame


def _hit_valid(terrain: Terrain, c: np.ndarray, rays: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """True where a ray met the surface on a valid terrain cell inside the window."""
    hit = np.isfinite(depth)
    t = np.where(hit, depth, 0.0)
    north = c[0] + t * rays[:, 0]
    east = c[1] + t * rays[:, 1]
    col = np.floor((east - terrain.east_min) / terrain.gsd).astype(np.int64)
    row = np.floor((terrain.north_max - north) / terrain.gsd).astype(np.int64)
    inside = hit & (col >= 0) & (col < terrain.width_px) & (row >= 0) & (row < terrain.height_px)
    if terrain.valid_np is None:
        return inside
    ok = inside.copy()
    ok[inside] = terrain.valid_np[row[inside], col[inside]]
    return ok


@functools.lru_cache(maxsize=8)
def _camera_rays(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Camera-frame rays (unit z) of every pixel centre, ``[H, W, 3]`` (read-only, cached):
    the grid :func:`sim.camera.model.pixel_rays_ned` rotates to NED."""
    from sim.camera.model import pixel_rays_ned

    rays_c = pixel_rays_ned(CameraPose(0.0, np.zeros(3), np.eye(3), CameraIntrinsics(width, height, fx, fy, cx, cy)))
    rays_c.flags.writeable = False
    return rays_c


def _shade_numba(terrain: Terrain, c, rays, t_hit, facade, k, sky_rgb) -> RenderResult:
    from numba import get_num_threads

    from sim.camera._cast_numba import shade_kernel, shade_kernel_serial
    from sim.lanes import lanes, map_ordered

    n = rays.shape[0]
    out_rgb = np.empty((n, 3), np.float32)
    out_normal = np.empty((n, 3), np.float32)
    t_np = np.asarray(t_hit, dtype=np.float64)
    facade = np.asarray(facade)
    args = (c, rays, t_np, facade, terrain.dsm_np,
            terrain.rgb_u8, terrain.facade_u8, terrain.has_facade_np, terrain.normal_np, terrain.gsd, terrain.north_max,
            terrain.east_min, terrain.sun_ned.numpy().astype(np.float64), np.asarray(sky_rgb, np.float64), FLOOR_HEIGHT_M,
            BAY_WIDTH_M, out_rgb, out_normal, _DN_TO_UNIT)
    if get_num_threads() > 1:
        shade_kernel(*args)
    else:  # serial, or one contiguous share of the rays per lane (sim.lanes): each ray is shaded alone
        cuts = np.linspace(0, n, lanes() + 1).astype(int)
        map_ordered(lambda k: shade_kernel_serial(*args, int(cuts[k]), int(cuts[k + 1])), range(len(cuts) - 1))
    h, w = k.height, k.width
    return RenderResult(
        rgb=(np.clip(out_rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8).reshape(h, w, 3),
        depth_m=np.where(np.isfinite(t_np), t_np, np.inf).astype(np.float32).reshape(h, w),
        normal_ned=out_normal.reshape(h, w, 3),
        facade=facade.reshape(h, w),
    )


def cast(terrain: Terrain, c, rays, bisection_steps: int = 7, facade_tolerance_m: float = 0.3, backend: str = "auto"):
    """March ``rays`` (``[N, 3]`` NED torch, unit optical-axis component) from ``c`` (NED).

    ``backend``: ``"numba"`` (compiled per-ray loop, the fast CPU path), ``"torch"``
    (vectorised lock-step march; runs on any torch device) or ``"auto"`` (numba where it
    is installed and the tensors are on the CPU). Both give the same hits.
    Returns (t_hit ``[N]`` with ``inf`` for no hit, facade ``[N]`` bool, t_above ``[N]``:
    the last parameter known above the surface).
    """
    if backend == "auto":
        backend = "numba" if _numba_available() and rays.device.type == "cpu" else "torch"
    if backend == "numba":
        return cast_numba(terrain, c, rays, bisection_steps, facade_tolerance_m)
    if backend != "torch":
        raise ValueError(f"ray-caster backend {backend!r} is not one of 'auto', 'numba', 'torch'")
    return cast_torch(terrain, c, rays, bisection_steps, facade_tolerance_m)


def _numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def cast_numba(terrain: Terrain, c, rays, bisection_steps: int = 7, facade_tolerance_m: float = 0.3):
    """:func:`cast` through the compiled kernel of :mod:`sim.camera._cast_numba`."""
    import torch

    t_hit, facade, t_above = _cast_numba_np(
        terrain, c.detach().cpu().numpy().astype(np.float64), rays.detach().cpu().numpy().astype(np.float64),
        bisection_steps, facade_tolerance_m,
    )
    return torch.from_numpy(t_hit.astype(np.float32)), torch.from_numpy(facade), torch.from_numpy(t_above.astype(np.float32))


def _cast_numba_np(terrain: Terrain, c: np.ndarray, rays: np.ndarray, bisection_steps: int, facade_tolerance_m: float):
    from numba import get_num_threads

    from sim.camera._cast_numba import cast_kernel, cast_kernel_serial
    from sim.lanes import lanes, map_ordered

    n = rays.shape[0]
    t_hit = np.empty(n, np.float64)
    t_above = np.empty(n, np.float64)
    facade = np.empty(n, np.bool_)
    args = (c, np.ascontiguousarray(rays, dtype=np.float64), terrain.dsm_np, terrain.gsd, terrain.north_max,
            terrain.east_min, terrain.clearance_np, terrain.level_tops_np, terrain.coarse_factor, terrain.h_max,
            terrain.h_min, float(facade_tolerance_m), int(bisection_steps), t_hit, t_above, facade)
    if get_num_threads() > 1:
        cast_kernel(*args, get_num_threads())
    else:  # serial, or one lane of interleaved blocks per thread of sim.lanes (every ray marched alone: the same hits)
        n_lanes = lanes()
        map_ordered(lambda k: cast_kernel_serial(*args, n_lanes, k, k + 1), range(n_lanes))
    return t_hit, facade, t_above


def cast_torch(terrain: Terrain, c, rays, bisection_steps: int = 7, facade_tolerance_m: float = 0.3, max_iterations: int = 4000):
    """:func:`cast` as a vectorised lock-step march in torch.

    Returns (t_hit ``[N]`` with ``inf`` for no hit, facade ``[N]`` bool, t_above ``[N]``:
    the last parameter known above the surface).
    """
    import torch

    n_rays = rays.shape[0]
    dn, de, dd = rays[:, 0], rays[:, 1], rays[:, 2]
    down = dd > 1e-6
    safe_dd = torch.where(down, dd, torch.ones_like(dd))
    t_top = ((-terrain.h_max - 0.01 - c[2]) / safe_dd).clamp_(min=0.0)
    t_bot = (-terrain.h_min + 0.01 - c[2]) / safe_dd
    horiz = torch.sqrt(dn * dn + de * de).clamp_(min=1e-9)

    t_hit = torch.full((n_rays,), float("inf"))
    t_above = torch.full((n_rays,), float("inf"))
    idx = torch.nonzero(down).squeeze(1)
    t = t_top[idx]
    # Safe-run marching, never less than to the exit of the current DSM cell, so that
    # every cell along the ray is visited. A cell is hit when the ray is below its top at
    # the cell's exit (the ray's lowest point in the cell); a safe run is hit-free.
    for _ in range(max_iterations):
        if idx.numel() == 0:
            break
        r = rays[idx]
        hz = horiz[idx]
        h = -(c[2] + t * r[:, 2])
        pn = c[0] + t * r[:, 0]
        pe = c[1] + t * r[:, 1]
        run_dt = terrain.safe_run(h, pn, pe, hz / r[:, 2]) / hz
        exit_dt = terrain.cell_exit_dt(pn, pe, r)
        cell_step = exit_dt >= run_dt
        t_new = torch.minimum(t + torch.where(cell_step, exit_dt, run_dt), t_bot[idx])
        h_new = -(c[2] + t_new * r[:, 2])
        below = h_new <= terrain.height_at(c[0] + t_new * r[:, 0], c[1] + t_new * r[:, 1])
        below |= cell_step & (h_new <= terrain.height_at(pn, pe))
        done = below | (t_new >= t_bot[idx])
        t_hit[idx[done]] = t_new[done]
        t_above[idx[done]] = t[done]
        keep = ~done
        idx = idx[keep]
        t = t_new[keep]
    hit = torch.isfinite(t_hit)
    idx = torch.nonzero(hit).squeeze(1)
    ta, tb, r = t_above[idx], t_hit[idx], rays[idx]
    for _ in range(bisection_steps):
        tm = 0.5 * (ta + tb)
        below = -(c[2] + tm * r[:, 2]) <= terrain.height_at(c[0] + tm * r[:, 0], c[1] + tm * r[:, 1])
        tb = torch.where(below, tm, tb)
        ta = torch.where(below, ta, tm)
    # a roof/ground hit: the ray meets the surface height; a facade hit: it is well below it
    h_cell = terrain.height_at(c[0] + tb * r[:, 0], c[1] + tb * r[:, 1])
    gap = h_cell + (c[2] + tb * r[:, 2])
    is_facade = gap > facade_tolerance_m
    # exact hit on the (flat) cell top where the ray crosses its height inside the bracket
    t_cross = (-h_cell - c[2]) / r[:, 2]
    in_bracket = (t_cross >= ta - 1e-4) & (t_cross <= tb + 1e-4) & ~is_facade
    tb = torch.where(in_bracket, t_cross, tb)
    # a facade hit sits on the cell boundary: report the point where the ray enters the wall
    t_hit[idx] = torch.where(is_facade, ta, tb)
    t_above[idx] = ta
    facade = torch.zeros(n_rays, dtype=torch.bool)
    facade[idx] = is_facade
    return t_hit, facade, t_above


def _shade(terrain: Terrain, c, rays, t_hit, facade, t_above, k, sky_rgb) -> RenderResult:
    import torch

    n_rays = rays.shape[0]
    rgb = torch.empty((n_rays, 3))
    rgb[:] = torch.tensor(sky_rgb)
    normal = torch.zeros((n_rays, 3))
    hit = torch.isfinite(t_hit)

    top = hit & ~facade
    idx = torch.nonzero(top).squeeze(1)
    if idx.numel():
        p = c + t_hit[idx, None] * rays[idx]
        rgb[idx] = _bilinear_rgb(terrain, p[:, 0], p[:, 1])
        row, col = terrain.cell_rc(p[:, 0], p[:, 1])
        normal[idx] = terrain.normal_flat[row * terrain.width_px + col]

    idx = torch.nonzero(facade).squeeze(1)
    if idx.numel():
        r = rays[idx]
        p = c + t_hit[idx, None] * r
        # the wall's cell lies a little beyond the entry point along the ray
        p_in = p + r * (0.25 * terrain.gsd / torch.sqrt(r[:, 0] ** 2 + r[:, 1] ** 2).clamp(min=1e-6))[:, None]
        p_out = p - r * (0.25 * terrain.gsd / torch.sqrt(r[:, 0] ** 2 + r[:, 1] ** 2).clamp(min=1e-6))[:, None]
        row_b, col_b = terrain.cell_rc(p_in[:, 0], p_in[:, 1])
        row_a, col_a = terrain.cell_rc(p_out[:, 0], p_out[:, 1])
        cell_b = row_b * terrain.width_px + col_b
        col_changed = col_a != col_b
        n_face = torch.zeros((idx.numel(), 3))
        n_face[:, 1] = torch.where(col_changed, -torch.sign(r[:, 1]), torch.zeros_like(r[:, 1]))
        n_face[:, 0] = torch.where(col_changed, torch.zeros_like(r[:, 0]), -torch.sign(r[:, 0]))
        n_face = n_face / n_face.norm(dim=1, keepdim=True).clamp(min=1e-6)
        normal[idx] = n_face
        base = torch.where(terrain.has_facade[cell_b][:, None], terrain.facade_flat[cell_b], terrain.rgb_flat[cell_b])
        # floors and windows, counted from the ground in front of the wall
        ground = terrain.dsm_flat[row_a * terrain.width_px + col_a]
        z = -p[:, 2] - ground
        along = torch.where(col_changed, p[:, 0], p[:, 1])
        floor_frac = torch.remainder(z / FLOOR_HEIGHT_M, 1.0)
        bay_frac = torch.remainder(along / BAY_WIDTH_M, 1.0)
        window = (floor_frac > 0.3) & (floor_frac < 0.78) & (bay_frac > 0.2) & (bay_frac < 0.8) & (z > 1.0)
        window &= terrain.has_facade[cell_b]
        glass = torch.tensor([0.22, 0.27, 0.33])
        colour = torch.where(window[:, None], 0.75 * glass + 0.25 * base, base)
        lambert = (n_face @ (-terrain.sun_ned)).clamp(min=0.0)
        rgb[idx] = colour * (0.55 + 0.6 * lambert)[:, None]

    depth = torch.where(hit, t_hit, torch.full_like(t_hit, float("inf")))
    h, w = k.height, k.width
    return RenderResult(
        rgb=(rgb.clamp(0, 1) * 255.0 + 0.5).to(torch.uint8).reshape(h, w, 3).numpy(),
        depth_m=depth.reshape(h, w).numpy().astype(np.float32),
        normal_ned=normal.reshape(h, w, 3).numpy(),
        facade=facade.reshape(h, w).numpy(),
    )


def _bilinear_rgb(terrain: Terrain, north, east):
    import torch

    x = (east - terrain.east_min) / terrain.gsd - 0.5
    y = (terrain.north_max - north) / terrain.gsd - 0.5
    x0 = torch.floor(x)
    y0 = torch.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    x0 = x0.long()
    y0 = y0.long()
    w = terrain.width_px

    def at(yy, xx):
        return terrain.rgb_flat[yy.clamp(0, terrain.height_px - 1) * w + xx.clamp(0, w - 1)]

    top = at(y0, x0) * (1 - fx) + at(y0, x0 + 1) * fx
    bottom = at(y0 + 1, x0) * (1 - fx) + at(y0 + 1, x0 + 1) * fx
    return top * (1 - fy) + bottom * fy


#: Margin (m) of :func:`view_window` around what a frame sees.
VIEW_MARGIN_M = 10.0


def view_window(pose: CameraPose, origin, gsd_m: float, ground_h_m: float = 0.0, top_h_m: float = 120.0,
                max_range_m: float = 1500.0, margin_m: float = VIEW_MARGIN_M):
    """The north-up :class:`GroundWindow` a frame from ``pose`` can see (m).

    The image border rays are cut with the planes at heights ``ground_h_m`` and
    ``top_h_m`` (up; the camera's own height where it flies lower); rays that do not reach the ground within ``max_range_m``
    (horizontal) are cut there.
    """
    from sim.camera.model import pixel_rays_ned
    from sim.world.georef import GroundWindow

    k = pose.intrinsics
    border_u = np.concatenate([np.linspace(0, k.width - 1, 9), np.full(9, k.width - 1), np.linspace(0, k.width - 1, 9), np.zeros(9)])
    border_v = np.concatenate([np.zeros(9), np.linspace(0, k.height - 1, 9), np.full(9, k.height - 1), np.linspace(0, k.height - 1, 9)])
    rays = pixel_rays_ned(pose, border_u + 0.5 * np.sign(border_u - k.cx), border_v + 0.5 * np.sign(border_v - k.cy))
    c = pose.p_ned
    pts = [c[:2]]
    # a camera below top_h_m sees the tops from where it is (t = 0), not from behind it
    for h in (ground_h_m, min(top_h_m, -float(c[2]) - 0.01)):
        t = (-h - c[2]) / np.where(rays[:, 2] > 1e-9, rays[:, 2], np.nan)
        horiz = np.hypot(rays[:, 0], rays[:, 1])
        t_max = max_range_m / np.maximum(horiz, 1e-9)
        t = np.where(np.isfinite(t) & (t > 0), np.minimum(t, t_max), t_max)
        pts.append(c[:2] + t[:, None] * rays[:, :2])
    pts = np.vstack(pts)
    n0, e0 = pts.min(axis=0) - margin_m
    n1, e1 = pts.max(axis=0) + margin_m
    return GroundWindow.covering(origin, float(n0), float(n1), float(e0), float(e1), gsd_m)


def render_view(source, pose: CameraPose, variant: str = "drone", gsd_m: float = 0.5, max_range_m: float = 1500.0) -> RenderResult:
    """Read the terrain a frame sees from ``source`` and render it (convenience).

    Pixels whose ray meets the ground farther than ``max_range_m`` (horizontal) are sky:
    the terrain read ends there, and beyond its edge the caster would march over the
    clamped border cells and report hits kilometres away (near-horizon rays of a frame
    tilted 80° from nadir "hit" at 19 km)."""
    from sim.camera.model import pixel_rays_ned
    from sim.world.appearance import CAPTURES

    window = _clip_to_map(view_window(pose, source.origin, gsd_m, max_range_m=max_range_m), source)
    terrain = Terrain(source.read(window, variant), sun_ned=sun_vector_ned(CAPTURES[variant]))
    frame = render(terrain, pose)
    off_map = np.isfinite(frame.depth_m) & ~frame.valid
    if off_map.any():  # no-data is grey, whatever the caster met beyond the map's edge
        from sim.world.base import NODATA_RGB

        frame.rgb[off_map] = NODATA_RGB
    k = pose.intrinsics
    rays = _camera_rays(k.width, k.height, k.fx, k.fy, k.cx, k.cy) @ pose.R_nc.T  # = pixel_rays_ned(pose), as render() has it
    with np.errstate(invalid="ignore"):
        reach = np.hypot(rays[..., 0], rays[..., 1]) * frame.depth_m
    beyond = np.isfinite(frame.depth_m) & (reach > max_range_m + VIEW_MARGIN_M)
    if beyond.any():
        frame.depth_m[beyond] = np.inf
        frame.rgb[beyond] = (np.asarray(SKY_RGB) * 255.0 + 0.5).astype(np.uint8)
        frame.normal_ned[beyond] = 0.0
        frame.facade[beyond] = False
        frame.valid[beyond] = False
    return frame


def _clip_to_map(window, source, margin_m: float = VIEW_MARGIN_M):
    """``window`` cut to a bounded map's extent (+ margin): beyond it nothing is valid, and
    a 900 m view of a 600 m map need not read 2 km of no-data."""
    from sim.world.georef import GroundWindow

    if source.bounds_lonlat() is None:
        return window
    n0, n1, e0, e1 = source.extent_ne()
    g = window.gsd_m
    north_max = min(window.north_max_m, n1 + margin_m)
    north_min = max(window.north_min_m, n0 - margin_m)
    east_min = max(window.east_min_m, e0 - margin_m)
    east_max = min(window.east_max_m, e1 + margin_m)
    if north_max - north_min < 2 * g or east_max - east_min < 2 * g:  # wholly off the map: a token window
        north_max, east_min = min(max(window.north_max_m, n0), n1), min(max(window.east_min_m, e0), e1)
        return GroundWindow(window.origin, north_max, east_min, g, 2, 2)
    # keep the window's pixel grid (whole pixels off its corner)
    rows0 = int(np.floor((window.north_max_m - north_max) / g))
    cols0 = int(np.floor((east_min - window.east_min_m) / g))
    height = int(np.ceil((window.north_max_m - north_min) / g)) - rows0
    width = int(np.ceil((east_max - window.east_min_m) / g)) - cols0
    return GroundWindow(window.origin, window.north_max_m - rows0 * g, window.east_min_m + cols0 * g, g, max(2, width), max(2, height))


def sun_vector_ned(style) -> np.ndarray:
    """Unit vector from the sun towards the ground (NED) of a capture style."""
    az = np.radians(style.sun_azimuth_deg)
    el = np.radians(style.sun_elevation_deg)
    towards_sun = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
    return -towards_sun
