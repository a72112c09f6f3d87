"""The ray caster's march as a compiled per-ray loop (numba, parallel over rays).

Same algorithm, same results as :func:`sim.camera.render.cast_torch` (safe runs from the
clearance maps, never less than to the exit of the current DSM cell, a hit when the ray is
below the cell's top at its exit, bisection, exact crossing of flat cell tops); a per-ray
loop stops each ray as soon as it hits, which a lock-step vectorised march cannot.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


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


@njit(parallel=True, cache=True, fastmath=True, error_model="numpy")
def cast_kernel(c, rays, dsm, gsd, north_max, east_min, clearance, level_tops, coarse_factor, h_max, h_min,
                facade_tol, n_bisect, t_hit, t_above, facade):
    """Fill ``t_hit``, ``t_above`` (inf: no hit) and ``facade`` for every ray."""
    n = rays.shape[0]
    h_px, w_px = dsm.shape
    hc = (h_px + coarse_factor - 1) // coarse_factor
    wc = (w_px + coarse_factor - 1) // coarse_factor
    n_levels = level_tops.shape[0]
    cell_c = coarse_factor * gsd
    c0, c1, c2 = c[0], c[1], c[2]
    for i in prange(n):
        rn = rays[i, 0]
        re = rays[i, 1]
        rd = rays[i, 2]
        t_hit[i] = np.inf
        t_above[i] = np.inf
        facade[i] = False
        if rd <= 1e-6:
            continue
        t = max(0.0, (-h_max - 0.01 - c2) / rd)
        t_bot = (-h_min + 0.01 - c2) / rd
        hz = max(math.sqrt(rn * rn + re * re), 1e-9)
        run_per_drop = hz / rd
        ta = t
        tb = t_bot
        for _ in range(200000):
            pn = c0 + t * rn
            pe = c1 + t * re
            h = -(c2 + t * rd)
            col = min(max(int(math.floor((pe - east_min) / cell_c)), 0), wc - 1)
            row = min(max(int(math.floor((north_max - pn) / cell_c)), 0), hc - 1)
            cell = row * wc + col
            run = 1e30
            for lv in range(n_levels):
                above = max(h - level_tops[lv], 0.0) * run_per_drop
                v = max(clearance[cell, lv], above)
                if v < run:
                    run = v
            run_dt = run / hz
            exit_dt = _cell_exit_dt(pn, pe, rn, re, north_max, east_min, gsd)
            cell_step = exit_dt >= run_dt
            tn = min(t + (exit_dt if cell_step else run_dt), t_bot)
            hn = -(c2 + tn * rd)
            below = hn <= _height(dsm, c0 + tn * rn, c1 + tn * re, north_max, east_min, gsd)
            if cell_step and hn <= _height(dsm, pn, pe, north_max, east_min, gsd):
                below = True
            if below or tn >= t_bot:
                ta = t
                tb = tn
                break
            t = tn
        for _ in range(n_bisect):
            tm = 0.5 * (ta + tb)
            if -(c2 + tm * rd) <= _height(dsm, c0 + tm * rn, c1 + tm * re, north_max, east_min, gsd):
                tb = tm
            else:
                ta = tm
        h_cell = _height(dsm, c0 + tb * rn, c1 + tb * re, north_max, east_min, gsd)
        gap = h_cell + (c2 + tb * rd)
        if gap > facade_tol:
            facade[i] = True
            t_hit[i] = ta
        else:
            t_cross = (-h_cell - c2) / rd
            if t_cross >= ta - 1e-4 and t_cross <= tb + 1e-4:
                tb = t_cross
            t_hit[i] = tb
        t_above[i] = ta
