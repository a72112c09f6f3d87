"""MAVLink I/O: output profiles (GPS_INPUT, ODOMETRY, VISION_POSITION_ESTIMATE,
GLOBAL_POSITION_SENSOR, ground-station telemetry), the link (transports, signing,
retry with back-off), pacing, and the input reader (live vehicle or ``.tlog``).

Conversions to MAVLink units (degE7, mm, cm/s, centidegrees) happen only in
:mod:`navfuse.mavlink.profiles`; everything else is SI.
"""
