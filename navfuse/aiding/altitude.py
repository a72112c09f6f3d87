"""Geodetic height of a point of the origin's local tangent NED frame.

Barometers and GNSS report height above the ellipsoid (the baro after its bias), but the
filters' ``p_d`` is measured along the origin's vertical, in a plane tangent to the Earth
at the origin. The plane rises above the ellipsoid away from the origin, so

    h(p) ≈ h0 − p_d + (p_n² + p_e²) / (2 R),   ∂h/∂p = [p_n / R, p_e / R, −1],

with ``R = √(M·N)`` the Gaussian radius of curvature at the origin's latitude (WGS-84).
The curvature term is 0.31 m at 2 km, 0.71 m at 3 km, 7.8 m at 10 km. Modelling the height
as ``h0 − p_d`` (the first version did) left that error in the vertical channel: the
default Helsinki loop reaches 3 km from its origin and both backends' vertical NEES sat
at 1.4–2.0 instead of 1. Neglected: the ellipsoid's anisotropy (≈ 0.3 % of the
correction) and the next term of the expansion (≈ d⁴/R³, millimetres at 10 km); the test
compares with pymap3d.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

WGS84_A_M = 6_378_137.0
WGS84_E2 = 6.694_379_990_14e-3


def gaussian_radius_m(lat_deg: float) -> float:
    """√(M·N): the Gaussian radius of curvature of the WGS-84 ellipsoid at ``lat_deg``, m."""
    s2 = math.sin(math.radians(lat_deg)) ** 2
    w = 1.0 - WGS84_E2 * s2
    n = WGS84_A_M / math.sqrt(w)
    m = WGS84_A_M * (1.0 - WGS84_E2) / w**1.5
    return math.sqrt(m * n)


@dataclass(frozen=True)
class LocalVertical:
    """The geodetic height model of one origin: ``h0_m`` (m) and ``radius_m`` (m)."""

    h0_m: float
    radius_m: float

    @classmethod
    def of(cls, origin) -> "LocalVertical":
        """For a :class:`~navfuse.records.GeoOrigin`."""
        return cls(float(origin.h_m), gaussian_radius_m(origin.lat_deg))

    def height(self, p_ned) -> float:
        """Geodetic height (m) of the NED point ``p_ned`` (3 numbers; arithmetic in doubles)."""
        pn, pe, pd = map(float, p_ned)
        return self.h0_m - pd + (pn * pn + pe * pe) / (2.0 * self.radius_m)

    def gradient(self, p_ned) -> np.ndarray:
        """∂height/∂p_ned (1/1)."""
        pn, pe, _ = map(float, p_ned)
        return np.array([pn / self.radius_m, pe / self.radius_m, -1.0])

    def shifted(self, dh_m: float) -> "LocalVertical":
        """The same model with ``h0`` raised by ``dh_m`` (a sensor's additive bias)."""
        return LocalVertical(self.h0_m + float(dh_m), self.radius_m)
