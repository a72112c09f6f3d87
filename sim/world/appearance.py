"""Appearance: turn geometry layers into an orthophoto, for one capture ("variant").

The same geometry is rendered as two captures that differ the way two real acquisitions
do: the ``"satellite"`` capture (summer, high sun from the south-south-east) and the
``"drone"`` capture (autumn, low afternoon sun from the south-west, other cars in the
parking lots, another camera's colour response, other texture grain). Shadows are cast
from the DSM with each capture's sun. The DSM itself never changes between variants.

Facade colours come from the building's id and roof material; the renderer adds the
floor/window pattern on top (see :mod:`sim.camera.render`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from sim.world.base import GeometryLayers, Material
from sim.world.georef import GroundWindow
from sim.world.noise import fractal_noise, hash_u64, hash_unit


@dataclass(frozen=True)
class CaptureStyle:
    """One acquisition: sun (deg), season palette, camera response, and a salt for cars/grain."""

    name: str
    sun_azimuth_deg: float  # direction *towards* the sun, clockwise from north
    sun_elevation_deg: float
    season: str  # "summer" | "autumn"
    colour_gain: tuple[float, float, float]
    gamma: float
    salt: int
    shadow_factor: float
    ambient: float


CAPTURES = {
    "satellite": CaptureStyle("satellite", 165.0, 48.0, "summer", (1.0, 1.0, 1.0), 1.0, 11, 0.55, 0.45),
    "drone": CaptureStyle("drone", 245.0, 27.0, "autumn", (1.07, 0.99, 0.88), 0.9, 23, 0.45, 0.35),
}

_BASE_RGB = {
    Material.GROUND: (122, 112, 96),
    Material.ROAD: (80, 80, 84),
    Material.SIDEWALK: (152, 148, 140),
    Material.PARKING: (98, 98, 100),
    Material.WATER: (38, 66, 86),
    Material.PLAZA: (172, 166, 154),
}
_GRASS = {"summer": (86, 128, 60), "autumn": (132, 128, 72)}
_TREE = {"summer": [(44, 84, 38), (56, 96, 44), (38, 74, 40)], "autumn": [(150, 96, 38), (118, 108, 44), (66, 86, 42), (168, 70, 36)]}
_FIELD = {
    "summer": [(196, 178, 96), (110, 140, 64), (140, 120, 80), (160, 168, 84)],
    "autumn": [(150, 120, 84), (176, 150, 88), (112, 96, 72), (128, 134, 76)],
}
_ROOF_FLAT = [(118, 118, 116), (70, 70, 74), (160, 158, 150), (132, 124, 112), (92, 96, 100)]
_ROOF_PITCHED = [(150, 66, 48), (86, 84, 86), (120, 84, 60), (88, 120, 104), (176, 96, 70)]
_FACADE = [(214, 200, 170), (170, 96, 72), (150, 150, 148), (200, 186, 150), (120, 130, 142), (230, 224, 210)]
_FACADE_TALL = [(120, 138, 156), (150, 154, 158), (96, 112, 130), (180, 182, 184)]
_CAR = [(200, 200, 204), (30, 30, 34), (150, 20, 24), (40, 60, 120), (120, 122, 126), (230, 230, 228)]


def _palette_pick(palette, ids: np.ndarray, salt: int) -> np.ndarray:
    """Per-id colour from ``palette`` (stable hash of id and salt) → float32 ``[..., 3]``."""
    pal = np.asarray(palette, dtype=np.float32)
    idx = (hash_u64(ids, salt) % np.uint64(len(pal))).astype(np.int64)
    return pal[idx]


def _flat_lut(season: str) -> np.ndarray:
    """Material id → un-textured colour of the single-colour materials (float32 ``[256, 3]``)."""
    lut = np.empty((256, 3), np.float32)
    lut[:] = _BASE_RGB[Material.GROUND]
    for m, col in _BASE_RGB.items():
        lut[int(m)] = col
    lut[int(Material.GRASS)] = _GRASS[season]
    return lut


def base_colours(layers: GeometryLayers, north: np.ndarray, east: np.ndarray, style: CaptureStyle, seed: int,
                 texture: np.ndarray | None = None) -> np.ndarray:
    """Un-shaded surface colour per cell, float32 ``[H, W, 3]`` in 0–255.

    ``texture``: the grain factor, where the caller computed it already (the compiled
    :func:`sim.world._kernels.texture_kernel` gives the same values); else it is computed here."""
    mat = layers.material
    rgb = _flat_lut(style.season)[mat]  # the same values as painting material by material
    for m, palette, salt in (
        (Material.TREE, _TREE[style.season], 3),
        (Material.FIELD, _FIELD[style.season], 5),
        (Material.ROOF_FLAT, _ROOF_FLAT, 7),
        (Material.ROOF_PITCHED, _ROOF_PITCHED, 7),
    ):
        sel = mat == m
        if sel.any():
            ids = layers.building_id[sel] if m in (Material.ROOF_FLAT, Material.ROOF_PITCHED) else layers.object_id[sel]
            rgb[sel] = _palette_pick(palette, ids, salt)
            if m in (Material.ROOF_FLAT, Material.ROOF_PITCHED):
                # weathering differs between captures: a per-building, per-capture tint
                jitter = (hash_unit(ids, style.salt)[:, None] - 0.5) * 30.0
                rgb[sel] += jitter.astype(np.float32)
    _paint_field_rows(rgb, mat, north, east, layers.object_id)
    _paint_cars(rgb, mat, north, east, style, seed)
    if texture is None:
        texture = grain_texture(north, east, mat, style, seed)
    rgb *= texture[..., None]
    return rgb


#: feature size (m) and octaves of the texture grain
GRAIN_CELL_M, GRAIN_OCTAVES = 6.0, 3


def grain_texture(north: np.ndarray, east: np.ndarray, mat: np.ndarray, style: CaptureStyle, seed: int) -> np.ndarray:
    """Texture factor (float32 ``[H, W]``): large-scale patches plus per-capture fine grain
    (NumPy reference of :func:`sim.world._kernels.texture_kernel`)."""
    grain = fractal_noise(north, east, GRAIN_CELL_M, seed * 7 + style.salt, octaves=GRAIN_OCTAVES)
    fine = hash_unit(np.floor(north * 2).astype(np.int64), np.floor(east * 2).astype(np.int64), seed, style.salt).astype(np.float32)
    texture = 0.82 + 0.30 * grain + 0.10 * (fine - 0.5)
    water = mat == Material.WATER
    texture[water] = 0.92 + 0.1 * grain[water]
    return texture


def _paint_field_rows(rgb, mat, north, east, object_id) -> None:
    """Crop rows: darker stripes every 3 m along a per-field direction."""
    sel = mat == Material.FIELD
    if not sel.any():
        return
    angle = hash_unit(object_id[sel], 13) * np.pi
    u = north[sel] * np.cos(angle) + east[sel] * np.sin(angle)
    stripe = (np.floor(u / 1.5) % 2).astype(np.float32)
    rgb[sel] *= (0.9 + 0.1 * stripe)[:, None]


def _paint_cars(rgb, mat, north, east, style: CaptureStyle, seed: int) -> None:
    """Cars on a 2.7 m × 5.5 m slot grid in parking lots, occupancy drawn per capture."""
    sel = mat == Material.PARKING
    if not sel.any():
        return
    n = north[sel]
    e = east[sel]
    slot_e = np.floor(e / 2.7).astype(np.int64)
    slot_n = np.floor(n / 5.5).astype(np.int64)
    occupied = hash_unit(slot_e, slot_n, seed, style.salt) < 0.55
    fe = e / 2.7 - slot_e
    fn = n / 5.5 - slot_n
    inside = (fe > 0.17) & (fe < 0.83) & (fn > 0.1) & (fn < 0.9)
    car = occupied & inside
    colours = _palette_pick(_CAR, hash_u64(slot_e, slot_n, style.salt).astype(np.int64), 17)
    stripe = ~inside & ((fe < 0.06) | (fe > 0.94))
    out = rgb[sel]
    out[stripe] = (210, 210, 200)
    out[car] = colours[car]
    rgb[sel] = out


def facade_colours(layers: GeometryLayers, style: CaptureStyle) -> np.ndarray:
    """Colour of the wall of the building on each cell, uint8 ``[H, W, 3]`` (0 where none)."""
    out = np.zeros(layers.material.shape + (3,), dtype=np.float32)
    bld = layers.building_id > 0
    if bld.any():
        ids = layers.building_id[bld]
        tall = layers.height_m[bld] > 30.0
        cols = np.where(tall[:, None], _palette_pick(_FACADE_TALL, ids, 19), _palette_pick(_FACADE, ids, 19))
        cols = cols + ((hash_unit(ids, style.salt) - 0.5) * 24.0)[:, None]
        # the camera response maps 0 to 0: apply it to the building cells only
        out[bld] = _camera_response(cols.astype(np.float32), style)
    return np.clip(out, 0, 255).astype(np.uint8)


def hillshade(dsm_m: np.ndarray, gsd_m: float, style: CaptureStyle) -> np.ndarray:
    """Lambert shading of the DSM surface, normalised so that flat ground → 1."""
    d_north = -np.gradient(dsm_m, gsd_m, axis=0)  # rows run south
    d_east = np.gradient(dsm_m, gsd_m, axis=1)
    # clip slopes so that facade steps (vertical in the DSM) do not black out roof edges
    d_north = np.clip(d_north, -1.5, 1.5)
    d_east = np.clip(d_east, -1.5, 1.5)
    az = np.radians(style.sun_azimuth_deg)
    el = np.radians(style.sun_elevation_deg)
    sun = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])  # north, east, up
    normal_up = 1.0 / np.sqrt(1.0 + d_north**2 + d_east**2)
    lambert = (-d_north * sun[0] - d_east * sun[1] + sun[2]) * normal_up
    return np.clip(lambert / sun[2], 0.0, 1.6).astype(np.float32)


def cast_shadows(dsm_m: np.ndarray, gsd_m: float, style: CaptureStyle, max_length_m: float = 90.0) -> np.ndarray:
    """Boolean mask of cells in cast shadow of the DSM for the capture's sun."""
    az = np.radians(style.sun_azimuth_deg)
    rise_per_m = np.tan(np.radians(style.sun_elevation_deg))
    d_row = -np.cos(az)  # towards the sun: rows run south
    d_col = np.sin(az)
    h, w = dsm_m.shape
    shadow = np.zeros((h, w), dtype=bool)
    step_px = 1.0
    n_steps = int(max_length_m / (gsd_m * step_px))
    relief = float(dsm_m.max() - dsm_m.min())
    n_steps = min(n_steps, int(np.ceil(relief / (rise_per_m * gsd_m))) + 1)
    for k in range(1, n_steps + 1):
        dr = int(round(k * step_px * d_row))
        dc = int(round(k * step_px * d_col))
        if abs(dr) >= h or abs(dc) >= w:
            break
        rise = k * step_px * gsd_m * rise_per_m
        src = dsm_m[max(dr, 0) : h + min(dr, 0), max(dc, 0) : w + min(dc, 0)]
        dst = (slice(max(-dr, 0), h + min(-dr, 0)), slice(max(-dc, 0), w + min(-dc, 0)))
        shadow[dst] |= src - rise > dsm_m[dst] + 0.3
    return shadow


def _camera_response(rgb: np.ndarray, style: CaptureStyle) -> np.ndarray:
    rgb = rgb * np.asarray(style.colour_gain, dtype=np.float32)
    if style.gamma != 1.0:
        rgb = 255.0 * np.power(np.clip(rgb, 0, 255) / 255.0, style.gamma)
    return rgb


#: how :func:`colourise` computes: ``"fast"`` (compiled grain and shadows, only the
#: requested crop) or ``"reference"`` (the NumPy version over the whole window, then cropped).
#: Both give the same pixels; the reference stays selectable for tests and benchmarks.
COLOURISE_METHODS = ("fast", "reference")


def colourise(layers: GeometryLayers, window: GroundWindow, variant: str, seed: int,
              crop: tuple[int, int, int, int] | None = None, method: str = "fast",
              box: tuple[int, int, int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Orthophoto (uint8 ``[h, w, 3]``) and facade colours of ``layers`` on ``window``.

    ``crop`` = (row0, col0, h, w): only that part of the window is coloured (default: all
    of it); the rest of the window still casts shadows into it and is the neighbourhood
    of its DSM gradient, so the crop equals the same crop of the whole window's colours.
    ``box`` (fast method only; see :func:`colour_box`): the part of ``layers`` that is
    filled — all the crop's colours depend on (the rest is never read)."""
    if method not in COLOURISE_METHODS:
        raise ValueError(f"colourise method {method!r} is not one of {COLOURISE_METHODS}")
    style = CAPTURES[variant]
    if crop is None:
        crop = (0, 0, window.height, window.width)
    r0, c0, h, w = crop
    if r0 < 0 or c0 < 0 or h < 1 or w < 1 or r0 + h > window.height or c0 + w > window.width:
        raise ValueError(f"colourise crop {crop} does not lie inside the {window.height}×{window.width} window")
    if method == "reference":
        if box is not None:
            raise ValueError("colourise: the reference method colours the whole window (box must be None)")
        rgb, facade = _colourise_reference(layers, window, style, seed)
        return np.ascontiguousarray(rgb[r0 : r0 + h, c0 : c0 + w]), np.ascontiguousarray(facade[r0 : r0 + h, c0 : c0 + w])
    return _colourise_fast(layers, window, style, seed, crop, box or (0, 0, window.height, window.width))


def colour_box(variant: str, window: GroundWindow, crop: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """(row0, col0, h, w) of the cells of ``window`` that the colours of ``crop`` depend on:
    the crop, one cell around it (the DSM gradient) and, towards the sun, as far as the
    longest shadow reaches (every cell that can shade the crop); clipped to the window."""
    style = CAPTURES[variant]
    d_rows, d_cols, _ = shadow_steps(style, window.gsd_m, (window.height, window.width), np.inf)
    r0, c0, h, w = crop
    lo_r = r0 - 1 + min(0, int(d_rows.min(initial=0)))
    hi_r = r0 + h + 1 + max(0, int(d_rows.max(initial=0)))
    lo_c = c0 - 1 + min(0, int(d_cols.min(initial=0)))
    hi_c = c0 + w + 1 + max(0, int(d_cols.max(initial=0)))
    lo_r, lo_c = max(lo_r, 0), max(lo_c, 0)
    hi_r, hi_c = min(hi_r, window.height), min(hi_c, window.width)
    return lo_r, lo_c, hi_r - lo_r, hi_c - lo_c


def _colourise_reference(layers: GeometryLayers, window: GroundWindow, style: CaptureStyle, seed: int):
    north, east = window.pixel_grid_ne()
    rgb = base_colours(layers, north, east, style, seed)
    shade = hillshade(layers.height_m, window.gsd_m, style)
    shade = style.ambient + (1.0 - style.ambient) * shade
    shadow = cast_shadows(layers.height_m, window.gsd_m, style)
    shade = np.where(shadow, shade * style.shadow_factor, shade)
    rgb *= shade[..., None]
    rgb = _camera_response(rgb, style)
    return np.clip(rgb, 0, 255).astype(np.uint8), facade_colours(layers, style)


def shadow_steps(style: CaptureStyle, gsd_m: float, shape: tuple[int, int], relief_m: float, max_length_m: float = 90.0):
    """(row offsets, column offsets, float32 rises) of the shadow march of :func:`cast_shadows`
    on a window of ``shape`` whose DSM spans ``relief_m``: the same steps, the same cut-offs."""
    rise_per_m = np.tan(np.radians(style.sun_elevation_deg))
    n_steps = int(max_length_m / gsd_m)
    if np.isfinite(relief_m):
        n_steps = min(n_steps, int(np.ceil(relief_m / (rise_per_m * gsd_m))) + 1)
    rows, cols, rises = _all_shadow_steps(style, float(gsd_m), tuple(shape), float(max_length_m))
    return rows[:n_steps], cols[:n_steps], rises[:n_steps]


@functools.lru_cache(maxsize=64)
def _all_shadow_steps(style: CaptureStyle, gsd_m: float, shape: tuple[int, int], max_length_m: float):
    az = np.radians(style.sun_azimuth_deg)
    rise_per_m = np.tan(np.radians(style.sun_elevation_deg))
    d_row, d_col = -np.cos(az), np.sin(az)
    h, w = shape
    step_px = 1.0
    n_steps = int(max_length_m / (gsd_m * step_px))
    rows, cols, rises = [], [], []
    for k in range(1, n_steps + 1):
        dr = int(round(k * step_px * d_row))
        dc = int(round(k * step_px * d_col))
        if abs(dr) >= h or abs(dc) >= w:
            break
        rows.append(dr)
        cols.append(dc)
        rises.append(k * step_px * gsd_m * rise_per_m)
    out = (np.array(rows, np.int64), np.array(cols, np.int64), np.array(rises, np.float64).astype(np.float32))
    for a in out:
        a.flags.writeable = False  # shared by every call
    return out


def _colourise_fast(layers: GeometryLayers, window: GroundWindow, style: CaptureStyle, seed: int, crop, box):
    from sim.world._kernels import cast_shadows_crop, texture_kernel

    r0, c0, h, w = crop
    br, bc, bh, bw = box
    if r0 < br or c0 < bc or r0 + h > br + bh or c0 + w > bc + bw:
        raise ValueError(f"colourise: crop {crop} is not inside the filled box {box}")
    sl = (slice(r0, r0 + h), slice(c0, c0 + w))
    sub = GeometryLayers(layers.material[sl], layers.height_m[sl], layers.building_id[sl], layers.object_id[sl])
    rows = np.arange(r0, r0 + h)[:, None]
    cols = np.arange(c0, c0 + w)[None, :]
    north, east = window.pixel_to_ne(cols, rows)  # broadcast [h, 1] / [1, w], as pixel_grid_ne's values
    north, east = np.broadcast_arrays(north, east)
    texture = texture_kernel(float(window.north_max_m), float(window.east_min_m), float(window.gsd_m), r0, c0, h, w,
                             np.ascontiguousarray(sub.material), int(Material.WATER), GRAIN_CELL_M,
                             seed * 7 + style.salt, seed, style.salt, GRAIN_OCTAVES)
    rgb = base_colours(sub, north, east, style, seed, texture=texture)
    # the DSM gradient needs one cell around the crop (one-sided where the window ends, as in the whole window)
    g0, g1 = max(r0 - 1, 0), min(r0 + h + 1, window.height)
    e0, e1 = max(c0 - 1, 0), min(c0 + w + 1, window.width)
    shade = hillshade(layers.height_m[g0:g1, e0:e1], window.gsd_m, style)[r0 - g0 : r0 - g0 + h, c0 - e0 : c0 - e0 + w]
    shade = style.ambient + (1.0 - style.ambient) * shade
    # every cell that can shade the crop lies in the box (colour_box); the steps are those of
    # the whole window, cut where no pair of the box's cells differs by the sun ray's rise
    dsm = np.ascontiguousarray(layers.height_m[br : br + bh, bc : bc + bw], dtype=np.float32)
    d_rows, d_cols, rises = shadow_steps(style, window.gsd_m, (window.height, window.width), float(dsm.max() - dsm.min()))
    shadow = cast_shadows_crop(dsm, r0 - br, c0 - bc, h, w, d_rows, d_cols, rises)
    shade = np.where(shadow, shade * style.shadow_factor, shade)
    rgb *= shade[..., None]
    rgb = _camera_response(rgb, style)
    return np.clip(rgb, 0, 255).astype(np.uint8), facade_colours(sub, style)
