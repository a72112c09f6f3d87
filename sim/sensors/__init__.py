"""Sensor models: IMU (grades ideal/consumer/tactical), barometer, magnetometer heading,
airspeed and optical-flow odometry. Each takes blocks of truth (``TRUTH_DTYPE``) and
returns its stream (dtypes in :mod:`navfuse.records`); each has its own seeded generators.
"""

from sim.sensors.airspeed import AirspeedModel
from sim.sensors.baro import BaroModel
from sim.sensors.imu import IMU_GRADES, ImuModel, ImuSpec, ImuTriadSpec
from sim.sensors.mag import HeadingModel
from sim.sensors.odometry import OdometryModel
from sim.sensors.suite import SensorSuite

__all__ = [
    "IMU_GRADES",
    "AirspeedModel",
    "BaroModel",
    "HeadingModel",
    "ImuModel",
    "ImuSpec",
    "ImuTriadSpec",
    "OdometryModel",
    "SensorSuite",
]
