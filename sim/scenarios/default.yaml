# Default navfuse scenario: a Cessna 172 loop over central Helsinki, 200 m AGL,
# flown as slowly as the c172x flies safely: 64 kt (33 m/s TAS) commanded, which keeps
# the airspeed above 52 kt through the turns and climbs (stall ≈ 48 kt clean, 52 kt at 30° bank).
# Units: SI (m, m/s, rad, Hz) unless the key says otherwise (lat_deg, lon_deg).
name: helsinki-c172x-loop
seed: 1
duration_s: 600.0
origin:
  lat_deg: 60.1699
  lon_deg: 24.9384
  ground_elevation_m: 0.0
airframe: c172x
route:
  # north, east metres from the origin; a closed loop about 3 km across with five turns
  waypoints_ne_m:
    - [1500.0, 0.0]
    - [1500.0, 2000.0]
    - [0.0, 3000.0]
    - [-1200.0, 1800.0]
    - [-800.0, -600.0]
  start_ne_m: [0.0, 0.0]
  altitude_agl_m: 200.0
  speed_mps: 33.0
  loop: true
wind:
  north_mps: 1.5
  east_mps: 2.5
  down_mps: 0.0
  turbulence:
    severity: 1              # light (JSBSim Milspec probability-of-exceedance index)
    windspeed_at_20ft_mps: 7.7   # 15 kt, MIL-F-8785C "light"
sensors:
  imu:
    enabled: true
    grade: consumer
    rate_hz: 200.0
  baro:
    enabled: true
    rate_hz: 25.0
    noise_m: 0.5
    turn_on_bias_m: 2.0
    bias_random_walk_m_per_sqrt_s: 0.02
  heading:
    enabled: true
    rate_hz: 10.0
    noise_rad: 0.0175
    turn_on_bias_rad: 0.0175
  airspeed:
    enabled: true
    rate_hz: 10.0
    noise_mps: 0.5
    scale_factor_sigma: 0.01
  odometry:
    enabled: true
    rate_hz: 10.0
    flow_noise_rad_s: 0.005
    min_noise_mps: 0.05
