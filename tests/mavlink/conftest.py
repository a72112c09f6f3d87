"""Shared test helpers: estimates built from known numbers and a loopback receiver."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from navfuse.mavlink.accuracy import quaternion_from_euler
from navfuse.records import GeoOrigin, NavEstimate

ORIGIN = GeoOrigin(60.1699, 24.9384, 25.0)


def make_estimate(
    t: float = 12.5,
    p_ned=(120.0, -45.0, -80.0),
    v_ned=(18.0, 3.0, -0.5),
    euler=(0.05, -0.02, 0.6),
    cov: np.ndarray | None = None,
    reset_counter: int = 0,
    omega_b=(0.01, -0.02, 0.03),
) -> NavEstimate:
    if cov is None:
        cov = np.diag([4.0, 2.25, 9.0, 0.04, 0.09, 0.16, 1e-4, 4e-4, 9e-4] + [1e-6] * 6)
    return NavEstimate(
        t=t,
        origin=ORIGIN,
        p_ned=np.asarray(p_ned, float),
        v_ned=np.asarray(v_ned, float),
        q_nb=quaternion_from_euler(*euler),
        b_a=np.zeros(3),
        b_g=np.zeros(3),
        cov=np.asarray(cov, float),
        reset_counter=reset_counter,
        omega_b=np.asarray(omega_b, float),
    )


def circling_estimates(duration_s: float, rate_hz: float, t0: float = 0.0):
    """A vehicle circling at 20 m/s (radius 200 m) at 100 m, sampled at ``rate_hz``."""
    n = int(round(duration_s * rate_hz))
    for k in range(n):
        t = t0 + k / rate_hz
        w = 20.0 / 200.0
        p = (200.0 * np.sin(w * t), 200.0 * (1 - np.cos(w * t)), -100.0)
        v = (20.0 * np.cos(w * t), 20.0 * np.sin(w * t), 0.0)
        yield make_estimate(t=t, p_ned=p, v_ned=v, euler=(0.2, 0.0, w * t))


def parse(packet: bytes, key: bytes | None = None):
    """Decode one packed packet with a fresh pymavlink parser."""
    mav = mavlink.MAVLink(None)
    if key is not None:
        mav.signing.secret_key = key
    msgs = mav.parse_buffer(packet) or []
    assert len(msgs) == 1
    return msgs[0]


class Receiver:
    """A UDP receiver on 127.0.0.1 that parses MAVLink with pymavlink."""

    def __init__(self, port: int = 0, key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
        self.messages: list = []

    def poll(self, wait_s: float = 0.0) -> list:
        deadline = time.monotonic() + wait_s
        while True:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    break
                time.sleep(0.001)
                continue
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA":
                    self.messages.append(msg)
        return self.messages

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def receiver():
    r = Receiver()
    yield r
    r.close()
