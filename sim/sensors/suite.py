"""All sensors of a scenario, each with its own generator derived from the scenario seed."""

from __future__ import annotations

import numpy as np

from navfuse.records import AIRSPEED_DTYPE, BARO_DTYPE, HEADING_DTYPE, IMU_DTYPE, ODOMETRY_DTYPE
from sim.sensors.airspeed import AirspeedModel
from sim.sensors.baro import BaroModel
from sim.sensors.imu import ImuModel
from sim.sensors.mag import HeadingModel
from sim.sensors.odometry import OdometryModel

#: Fixed spawn keys: adding a sensor never changes the noise of the others.
SEED_KEYS = {"jsbsim": 0, "imu": 1, "baro": 2, "heading": 3, "airspeed": 4, "odometry": 5}

STREAM_DTYPES = {
    "imu": IMU_DTYPE,
    "baro": BARO_DTYPE,
    "heading": HEADING_DTYPE,
    "airspeed": AIRSPEED_DTYPE,
    "odometry": ODOMETRY_DTYPE,
}


def seed_sequence(seed: int, stream: str) -> np.random.SeedSequence:
    """The seed sequence of one named stream (``SEED_KEYS``) of a scenario seed."""
    return np.random.SeedSequence(entropy=seed, spawn_key=(SEED_KEYS[stream],))


class SensorSuite:
    """Builds the enabled sensors of a ``Sensors`` config; ``measure`` maps a truth block to streams."""

    def __init__(self, sensors_config, seed: int) -> None:
        cfg = sensors_config
        self.models = {}
        if cfg.imu.enabled:
            self.models["imu"] = ImuModel.from_grade(cfg.imu.grade.value, cfg.imu.rate_hz, seed_sequence(seed, "imu"))
        if cfg.baro.enabled:
            self.models["baro"] = BaroModel(cfg.baro, seed_sequence(seed, "baro"))
        if cfg.heading.enabled:
            self.models["heading"] = HeadingModel(cfg.heading, seed_sequence(seed, "heading"))
        if cfg.airspeed.enabled:
            self.models["airspeed"] = AirspeedModel(cfg.airspeed, seed_sequence(seed, "airspeed"))
        if cfg.odometry.enabled:
            self.models["odometry"] = OdometryModel(cfg.odometry, seed_sequence(seed, "odometry"))

    def measure(self, truth: np.ndarray) -> dict[str, np.ndarray]:
        """Sensor rows for a truth block (``TRUTH_DTYPE``); disabled sensors give empty arrays."""
        out = {}
        for name, dtype in STREAM_DTYPES.items():
            model = self.models.get(name)
            if model is None:
                out[name] = np.zeros(0, dtype=dtype)
            elif name == "imu":
                out[name] = model.measure(truth["t"], truth["f_b"], truth["omega_ib_b"])
            else:
                out[name] = model.measure(truth)
        return out
