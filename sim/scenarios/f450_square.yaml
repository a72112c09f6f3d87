# F450 quadrotor flying a 400 m square over central Helsinki at 100 m AGL, 12 m/s.
# Units: SI unless the key says otherwise.
name: helsinki-f450-square
seed: 1
duration_s: 180.0
origin:
  lat_deg: 60.1699
  lon_deg: 24.9384
  ground_elevation_m: 0.0
airframe: F450
route:
  waypoints_ne_m:
    - [400.0, 0.0]
    - [400.0, 400.0]
    - [0.0, 400.0]
    - [0.0, 0.0]
  start_ne_m: [0.0, 0.0]
  altitude_agl_m: 100.0
  speed_mps: 12.0
  loop: true
wind:
  north_mps: 1.0
  east_mps: 2.0
  turbulence:
    severity: 1
    windspeed_at_20ft_mps: 7.7
sensors:
  imu: {grade: consumer, rate_hz: 200.0}
