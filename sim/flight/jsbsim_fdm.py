"""A thin, quiet JSBSim wrapper: load an airframe, start in the air, read truth rows.

JSBSim properties are in feet/degrees; conversion to SI happens here and only here.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import sys
from collections.abc import Iterator

import numpy as np

from navfuse.records import TRUTH_DTYPE, GeoOrigin
from sim.flight.frames import (
    quaternion_from_euler,
    quaternion_multiply,
    quaternion_ned_to_ecef,
    rotation_ned_to_ecef,
)

FT_M = 0.3048
G0_MPS2 = 9.80665  # JSBSim's StandardGravity (32.174049 ft/s²) in m/s²

#: Properties read every step, in the column order of a raw truth row.
RAW_PROPERTIES = (
    "simulation/sim-time-sec",
    "position/lat-geod-rad",
    "position/long-gc-rad",
    "position/geod-alt-ft",
    "velocities/v-north-fps",
    "velocities/v-east-fps",
    "velocities/v-down-fps",
    "attitude/phi-rad",
    "attitude/theta-rad",
    "attitude/psi-rad",
    "velocities/pi-rad_sec",
    "velocities/qi-rad_sec",
    "velocities/ri-rad_sec",
    "accelerations/Nx",
    "accelerations/Ny",
    "accelerations/Nz",
    "position/h-agl-ft",
    "velocities/vt-fps",
)
RAW_WIDTH = len(RAW_PROPERTIES)


@contextlib.contextmanager
def _quiet_stdio() -> Iterator[None]:
    """Silence JSBSim's C++ banner and load messages (they go to the process's fd 1/2)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def load_fdm(airframe: str, dt_s: float):
    """A ``jsbsim.FGFDMExec`` with ``airframe`` loaded from the bundled aircraft, output off."""
    import jsbsim

    with _quiet_stdio():
        fdm = jsbsim.FGFDMExec(jsbsim.get_default_root_dir())
        fdm.set_debug_level(0)
        if not fdm.load_model(airframe):
            raise ValueError(f"JSBSim could not load airframe {airframe!r}")
    fdm.disable_output()
    fdm.set_dt(dt_s)
    return fdm


def set_initial_conditions(
    fdm, origin: GeoOrigin, p_ne_m: tuple[float, float], h_agl_m: float, speed_mps: float, heading_rad: float
) -> None:
    """Place the vehicle at north/east ``p_ne_m`` from ``origin``, ``h_agl_m`` above flat terrain."""
    lat, lon, _ = origin.to_geodetic(np.array([p_ne_m[0], p_ne_m[1], 0.0]))
    fdm["ic/lat-geod-deg"] = float(lat)
    fdm["ic/long-gc-deg"] = float(lon)
    fdm["ic/terrain-elevation-ft"] = origin.h_m / FT_M
    fdm["ic/h-agl-ft"] = h_agl_m / FT_M
    fdm["ic/vt-fps"] = speed_mps / FT_M
    fdm["ic/psi-true-deg"] = math.degrees(heading_rad)


def set_atmosphere(fdm, wind, jsbsim_seed: int, turbulence_seed: int) -> None:
    """Steady wind (NED m/s) and Milspec/Dryden turbulence; seeds for JSBSim's own draws.

    Call before ``run_ic()`` and :func:`apply_steady_wind` after it. ``run_ic()`` sets the
    winds from the initial conditions, so a wind set only on ``atmosphere/wind-*`` before it
    is silently reset to zero — as it was here until a test of the flown wind caught it. The
    horizontal wind therefore also goes into the initial conditions (``ic/vw-mag-fps`` and
    ``ic/vw-dir-deg``, the direction the air moves *to* in JSBSim 1.3; the NED ``ic/vw-*``
    components are read-only), so the trim starts the aircraft at its airspeed relative to
    the moving air.
    """
    fdm["simulation/randomseed"] = jsbsim_seed
    fdm["atmosphere/randomseed"] = turbulence_seed
    fdm["ic/vw-mag-fps"] = math.hypot(wind.north_mps, wind.east_mps) / FT_M
    fdm["ic/vw-dir-deg"] = math.degrees(math.atan2(wind.east_mps, wind.north_mps)) % 360.0
    apply_steady_wind(fdm, wind)
    turb = wind.turbulence
    if turb.severity > 0 and turb.windspeed_at_20ft_mps > 0:
        fdm["atmosphere/turb-type"] = 3
        fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = turb.windspeed_at_20ft_mps / FT_M
        fdm["atmosphere/turbulence/milspec/severity"] = turb.severity
    else:
        fdm["atmosphere/turb-type"] = 0


def apply_steady_wind(fdm, wind) -> None:
    """The steady wind on the atmosphere (``atmosphere/wind-*-fps``, NED, where the air moves to);
    after ``run_ic()`` too, which resets it from the initial conditions (vertical included)."""
    fdm["atmosphere/wind-north-fps"] = wind.north_mps / FT_M
    fdm["atmosphere/wind-east-fps"] = wind.east_mps / FT_M
    fdm["atmosphere/wind-down-fps"] = wind.down_mps / FT_M


def property_getters(fdm) -> list:
    """Bound getters of :data:`RAW_PROPERTIES` (property nodes: ~10× cheaper than ``fdm[name]``)."""
    manager = fdm.get_property_manager()
    return [manager.get_node(name).get_double_value for name in RAW_PROPERTIES]


def read_raw_row(fdm) -> np.ndarray:
    """The current values of :data:`RAW_PROPERTIES` (one raw truth row)."""
    return np.array([fdm[name] for name in RAW_PROPERTIES])


def raw_to_truth(raw: np.ndarray, origin: GeoOrigin, *, t_offset_s: float = 0.0) -> np.ndarray:
    """Convert raw rows ``[n, RAW_WIDTH]`` (JSBSim units, local frame) to ``TRUTH_DTYPE`` (SI, origin NED)."""
    return _origin_frame(origin.lat_deg, origin.lon_deg, origin.h_m).truth_from_raw(raw, t_offset_s=t_offset_s)


@functools.lru_cache(maxsize=16)
def _origin_frame(lat_deg: float, lon_deg: float, h_m: float) -> "OriginFrame":
    return OriginFrame(GeoOrigin(lat_deg, lon_deg, h_m))


_WGS84_A_M = 6378137.0
_WGS84_E2 = 6.69437999014e-3


def _ecef(lat_rad: float, lon_rad: float, h_m: float) -> tuple[float, float, float]:
    sl, cl = math.sin(lat_rad), math.cos(lat_rad)
    n = _WGS84_A_M / math.sqrt(1.0 - _WGS84_E2 * sl * sl)
    return ((n + h_m) * cl * math.cos(lon_rad), (n + h_m) * cl * math.sin(lon_rad), (n * (1.0 - _WGS84_E2) + h_m) * sl)


class OriginFrame:
    """Fast scalar conversion of one raw row to origin-NED position and velocity (guidance's truth source).

    Same maths as :func:`raw_to_truth` (WGS-84 ECEF, then the origin's tangent plane), without
    array overheads: it runs at the navigation rate inside the stepping loop.
    """

    def __init__(self, origin: GeoOrigin) -> None:
        lat0, lon0 = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
        self._ecef0 = np.array(_ecef(lat0, lon0, origin.h_m))
        self._r_ne0 = rotation_ned_to_ecef(np.array(lat0), np.array(lon0)).T
        self._r_ne0_rows = self._r_ne0.tolist()
        self._q_n0e = quaternion_ned_to_ecef(np.array(lat0), np.array(lon0)) * np.array([1.0, -1.0, -1.0, -1.0])

    def truth_from_raw(self, raw: np.ndarray, *, t_offset_s: float = 0.0) -> np.ndarray:
        """Raw rows ``[n, RAW_WIDTH]`` (JSBSim units, local frame) → ``TRUTH_DTYPE`` (SI, origin NED).

        Position: WGS-84 ECEF minus the origin's, rotated into the origin's NED (the
        ``pymap3d.geodetic2ned`` maths). Velocity and attitude: rotated from the local NED
        at the vehicle into the origin's NED. Specific force is taken at the centre of
        gravity: ``f_b = g0 (Nx, Ny, −Nz)``. Written for small blocks too (closed loop).
        """
        n = len(raw)
        truth = np.empty(n, dtype=TRUTH_DTYPE)
        lat, lon, h = raw[:, 1], raw[:, 2], raw[:, 3] * FT_M
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        n_radius = _WGS84_A_M / np.sqrt(1.0 - _WGS84_E2 * sl * sl)
        d_ecef = np.empty((n, 3))
        d_ecef[:, 0] = (n_radius + h) * cl * co - self._ecef0[0]
        d_ecef[:, 1] = (n_radius + h) * cl * so - self._ecef0[1]
        d_ecef[:, 2] = (n_radius * (1.0 - _WGS84_E2) + h) * sl - self._ecef0[2]
        vn, ve, vd = raw[:, 4] * FT_M, raw[:, 5] * FT_M, raw[:, 6] * FT_M
        v_ecef = np.empty((n, 3))
        v_ecef[:, 0] = -sl * co * vn - so * ve - cl * co * vd
        v_ecef[:, 1] = -sl * so * vn + co * ve - cl * so * vd
        v_ecef[:, 2] = cl * vn - sl * vd
        truth["t"] = raw[:, 0] - t_offset_s
        truth["lat_deg"] = np.degrees(lat)
        truth["lon_deg"] = np.degrees(lon)
        truth["alt_m"] = h
        truth["p_ned"] = d_ecef @ self._r_ne0.T
        truth["v_ned"] = v_ecef @ self._r_ne0.T
        q_n0n = quaternion_multiply(self._q_n0e, quaternion_ned_to_ecef(lat, lon))
        q_nb = quaternion_multiply(q_n0n, quaternion_from_euler(raw[:, 7], raw[:, 8], raw[:, 9]))
        truth["q_nb"] = q_nb / np.linalg.norm(q_nb, axis=1, keepdims=True)
        truth["omega_ib_b"] = raw[:, 10:13]
        f_b = truth["f_b"]
        f_b[:, 0], f_b[:, 1], f_b[:, 2] = G0_MPS2 * raw[:, 13], G0_MPS2 * raw[:, 14], -G0_MPS2 * raw[:, 15]
        truth["h_agl_m"] = raw[:, 16] * FT_M
        truth["airspeed_mps"] = raw[:, 17] * FT_M
        return truth

    def position_velocity(self, raw_row) -> tuple[list[float], list[float]]:
        lat, lon, h = float(raw_row[1]), float(raw_row[2]), float(raw_row[3]) * FT_M
        x, y, z = _ecef(lat, lon, h)
        d = (x - self._ecef0[0], y - self._ecef0[1], z - self._ecef0[2])
        r = self._r_ne0_rows
        p_ned = [r[i][0] * d[0] + r[i][1] * d[1] + r[i][2] * d[2] for i in range(3)]
        # v in ECEF from the local NED velocity, then into the origin's NED
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        vn, ve, vd = (float(raw_row[4]) * FT_M, float(raw_row[5]) * FT_M, float(raw_row[6]) * FT_M)
        ve_ecef = (-sl * co * vn - so * ve - cl * co * vd, -sl * so * vn + co * ve - cl * so * vd, cl * vn - sl * vd)
        v_ned = [r[i][0] * ve_ecef[0] + r[i][1] * ve_ecef[1] + r[i][2] * ve_ecef[2] for i in range(3)]
        return p_ned, v_ned  # plain lists (m, m/s): this runs in the stepping loop


def make_quaternions_continuous(q: np.ndarray, previous: np.ndarray | None) -> np.ndarray:
    """Flip signs of ``q`` ``[n, 4]`` in place so consecutive quaternions have a positive dot product."""
    if len(q) == 0:
        return q
    dots = np.einsum("ni,ni->n", q[1:], q[:-1])
    first = 1.0 if previous is None or float(np.dot(q[0], previous)) >= 0 else -1.0
    signs = np.concatenate([[first], np.where(dots < 0, -1.0, 1.0)])
    q *= np.cumprod(signs)[:, None]
    return q
