"""navfuse — GNSS-denied UAV navigation: CVGL fixes fused with IMU, baro and odometry.

Kept light on purpose: importing ``navfuse`` (or running ``navfuse --help``) must not
pull in torch, gtsam or jsbsim. Heavy imports happen where they are used.
"""

__version__ = "0.1.0"
