"""Aiding sources: one module per measurement type (fix, baro, heading, odometry).

Each module holds the *pure* parts of its measurement — input checks, the observation
and its variance, the predicted observation and its Jacobian with respect to the 15-state
error ``[δp_ned, δv_ned, δθ_ned, δb_a, δb_g]`` — so any backend can reuse them; the
χ² gate and the :class:`~navfuse.records.AidStatus` it fills live in :mod:`.gate`.
"""

from navfuse.aiding.gate import Measurement, gate_measurement, nominal_status

__all__ = ["Measurement", "gate_measurement", "nominal_status"]
