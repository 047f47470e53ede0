# Default configuration: the bundled mock autopilot on loopback (see README).
vehicle:
  max_speed_m_s: 1.0        # v_max = 1 m/s
  max_accel_m_s2: 1.0       # a_max = 1 m/s^2
  search_altitude_m: 10.0   # not in the paper (2-D); the slant range uses it
  start_north_m: 0.0        # not in the paper: start at the centre of the area, at rest
  start_east_m: 0.0
area:                       # search area +-35 m (targets drawn in it)
  north_min_m: -35.0
  north_max_m: 35.0
  east_min_m: -35.0
  east_max_m: 35.0
  safe_distance_m: 1.0
  obstacles: []
measurement:
  kind: range
  sigma_m: 0.3               # the mock beacon's default noise
  max_range_m: 300.0
  rate_hz: 2.0              # estimates at 2 Hz
estimator:
  kind: nls                 # the paper: least squares (fminunc) over all ranges
density:
  max_order: 48             # order = ceil(n^(3/4) + 2) (paper), capped here
  margin_m: 10.0
  window: 600               # the last 5 min of estimates at 2 Hz (0 = all, as the paper)
planner:
  replan_period_s: 5.0      # Delta T = 5 s
  order: 7
  elevated_order: 20
  min_horizon_s: 5.0
  max_horizon_s: 120.0
  fim_samples: 12
  fim: true
  faithful: false
  weights: {time: 1.0, accel: 1.0, density: 1.0, fim: 1.0}
  solver:
    max_iter: 200
    max_wall_time_s: 1.0
    ipopt: {mu_strategy: monotone, mu_init: 0.001}  # fewer iterations from a warm start
termination:
  radius_m: 1.0             # r_t = 1 m
  # 1-sigma radius (major axis) of the estimate at most r_t / 3.7: then the target lies within
  # r_t of the estimate with >= 99.9 % probability (2-D Gaussian, worst case isotropic:
  # exp(-3.7^2 / 2) = 0.1 %). 0.5 (configs/paper.yaml) lets about 1 run in 100 end > r_t away.
  max_sigma_m: 0.27
  max_time_s: 400.0         # t_max = 400 s (Table I)
  min_measurements: 10
link:                       # the bundled mock: `sitl-mock --connect udpout:127.0.0.1:14540`
  url: udpin:127.0.0.1:14540
  flavour: auto             # from HEARTBEAT.autopilot
beacon:
  source: named_value_float
  range_name: BCN_RNG
  silence_timeout_s: 10.0
mission:
  auto_takeoff: true        # the mock has no pilot: arm and take off ourselves
  on_localized: hover
  on_timeout: rtl
  setpoint_rate_hz: 20.0
  log_dir: logs
web:                        # the operator's page (README "The operator's page"): read-only, no internet needed
  enabled: false            # `companion demo` turns it on (and prints its URL); `run` serves it only if true
  bind: 127.0.0.1           # this machine only; 0.0.0.0 serves every interface
  port: 8080                # 0: any free port; the demo takes a free one if 8080 is in use
  rate_hz: 2.0              # snapshots pushed per second (each costs every open page a redraw)
  max_clients: 8            # pages open at once; more are refused
