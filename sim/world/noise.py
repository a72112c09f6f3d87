"""Deterministic integer hashing and value noise over world coordinates.

Appearance is computed from *world* coordinates (metres in the local frame), never from
a tile's pixel index, so textures continue seamlessly across tile borders and the same
place looks the same whatever window it is read through.
"""

from __future__ import annotations

import numpy as np

_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xBF58476D1CE4E5B9)
_M3 = np.uint64(0x94D049BB133111EB)


def hash_u64(*keys) -> np.ndarray:
    """SplitMix64-style hash of integer arrays (broadcast) → uint64."""
    with np.errstate(over="ignore"):
        h = np.uint64(0x2545F4914F6CDD1D)
        for k in keys:
            k = np.asarray(k).astype(np.int64).astype(np.uint64)
            h = (h ^ k) * _M1
            h = (h ^ (h >> np.uint64(30))) * _M2
            h = (h ^ (h >> np.uint64(27))) * _M3
            h = h ^ (h >> np.uint64(31))
        return h


def hash_unit(*keys) -> np.ndarray:
    """Hash → float in [0, 1)."""
    return (hash_u64(*keys) >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def value_noise(north: np.ndarray, east: np.ndarray, cell_m: float, seed: int) -> np.ndarray:
    """Smooth value noise in [0, 1) with feature size ``cell_m`` metres (bilinear, smoothstep)."""
    x = np.asarray(east, dtype=np.float64) / cell_m
    y = np.asarray(north, dtype=np.float64) / cell_m
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = x - x0
    fy = y - y0
    fx = fx * fx * (3 - 2 * fx)
    fy = fy * fy * (3 - 2 * fy)
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    v00 = hash_unit(seed, x0, y0)
    v10 = hash_unit(seed, x0 + 1, y0)
    v01 = hash_unit(seed, x0, y0 + 1)
    v11 = hash_unit(seed, x0 + 1, y0 + 1)
    top = v00 + (v10 - v00) * fx
    bottom = v01 + (v11 - v01) * fx
    return (top + (bottom - top) * fy).astype(np.float32)


def fractal_noise(north: np.ndarray, east: np.ndarray, cell_m: float, seed: int, octaves: int = 3) -> np.ndarray:
    """Sum of ``octaves`` value-noise layers (halving size, halving weight), in [0, 1)."""
    total = np.zeros(np.broadcast_shapes(np.shape(north), np.shape(east)), dtype=np.float32)
    weight_sum = 0.0
    weight = 1.0
    for octave in range(octaves):
        total += weight * value_noise(north, east, cell_m / (2**octave), seed * 31 + octave)
        weight_sum += weight
        weight *= 0.5
    return total / weight_sum
