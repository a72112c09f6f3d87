"""A vehicle at rest, as MAVLink messages: what its IMU, AHRS and barometer report.

Level, heading north, at the origin: the accelerometer reads the specific force
−g (FRD z up is negative), the gyro the Earth rate, the barometer the ISA pressure of
a fixed altitude.
"""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink

OMEGA_EARTH = 7.2921150e-5  # rad/s


def normal_gravity(lat_rad: float, h_m: float) -> float:
    """WGS-84 normal gravity (Somigliana) with the free-air gradient, m/s²."""
    s2 = math.sin(lat_rad) ** 2
    return 9.7803253359 * (1 + 0.00193185265241 * s2) / math.sqrt(1 - 0.00669437999013 * s2) - 3.086e-6 * h_m


def stationary_messages(duration_s: float, lat_deg: float, h_m: float, imu_hz: float = 100.0, boot_s: float = 42.0):
    """(t_boot_s, message) pairs: HIGHRES_IMU at ``imu_hz``, ATTITUDE and SCALED_PRESSURE at 10 Hz."""
    g = normal_gravity(math.radians(lat_deg), h_m)
    lat = math.radians(lat_deg)
    omega = (OMEGA_EARTH * math.cos(lat), 0.0, -OMEGA_EARTH * math.sin(lat))
    press_hpa = 1013.25 * (1.0 - 120.0 / 44330.77) ** (1.0 / 0.190263)  # 120 m pressure altitude
    out = []
    n = int(round(duration_s * imu_hz))
    for k in range(n):
        t = boot_s + k / imu_hz
        out.append((t, mavlink.MAVLink_highres_imu_message(int(t * 1e6), 0.0, 0.0, -g, *omega, 0, 0, 0, 1013.0, 0, 0, 25.0, 0x1FFF, 0)))
        if k % int(imu_hz / 10) == 0:
            ms = int(round(t * 1000))
            out.append((t, mavlink.MAVLink_attitude_message(ms, 0.0, 0.0, 0.0, *omega)))
            out.append((t, mavlink.MAVLink_scaled_pressure_message(ms, press_hpa, 0.0, 2500, 0)))
    return out


def pack(msg, system_id: int = 1, component_id: int = 1) -> bytes:
    return msg.pack(mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id))


def tlog_bytes(messages, unix_start_s: float = 1.7e9, system_id: int = 1) -> list[bytes]:
    """One ``.tlog`` record per message: 8-byte big-endian UNIX µs, then the packet."""
    return [struct.pack(">Q", int((unix_start_s + t) * 1e6)) + pack(m, system_id) for t, m in messages]
