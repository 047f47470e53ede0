# An RSS beacon as it comes in the field (docs/rss.md): the bundled mock autopilot on loopback, as
# configs/default.yaml, with a beacon that reports received power (NAMED_VALUE_FLOAT BCN_RSS, dBm)
# whose path loss is known only roughly: P0 and n are estimated with the position, from these
# priors. Run the mock's RSS beacon with it, e.g.
#   sitl-mock --connect udpout:127.0.0.1:14540 --beacon rss --rss-p0 -46 --rss-n 2.4 --sigma 3 \
#             --target 14,-23
# or `companion sim --config configs/rss.yaml` (add sim.truth_* for a beacon unlike the priors).
vehicle:
  max_speed_m_s: 1.0        # v_max = 1 m/s
  max_accel_m_s2: 1.0       # a_max = 1 m/s^2
  search_altitude_m: 10.0   # not in the paper (2-D); the slant range uses it
  start_north_m: 0.0        # not in the paper: start at the centre of the area, at rest
  start_east_m: 0.0
  min_altitude_m: 4.0       # the operator's clearance: the planner chooses the altitude in
  max_altitude_m: 15.0      #   [4, 15] m (RSS information about the position grows as 1/h^2)
area:                       # search area +-35 m (targets drawn in it)
  north_min_m: -35.0
  north_max_m: 35.0
  east_min_m: -35.0
  east_max_m: 35.0
  safe_distance_m: 1.0
  obstacles: []
measurement:
  kind: rss
  max_range_m: 300.0
  rate_hz: 2.0              # the beacon's report rate (up to 10 Hz: the estimator's cost is flat)
  rss:
    p0_dbm: -40.0           # prior: received power at d0 = 1 m, +- 8 dB (1 sigma): a datasheet's
    p0_spread_db: 8.0       #   transmit power, antenna gains and the body around the beacon
    path_loss_exponent: 2.5 # prior: n = 2.5 +- 0.6: free space 2, ground and clutter up to ~3.5
    path_loss_exponent_spread: 0.6
    d0_m: 1.0
    sigma_db: 3.0           # shadowing and fading at one position, 1 sigma
    shadowing_m: 5.0        # the covariance admits errors correlated over this much of the
    shadowing_db: 0.0       #   receiver's position, at least this strong (0: from the residuals)
estimator:
  kind: nls                 # least squares over (north, east, P0, n)
  area_prior: rss           # the beacon is in the area: no estimate beyond it + area_margin_m
  area_margin_m: 10.0
  inflate_covariance: rss   # widen the covariance by the residuals' scale and correlation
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
  radius_m: 2.0             # r_t = 2 m: an RSS fix from 10 m up is a few metres good
  # 1-sigma radius (major axis) at most r_t / 3.7: the target lies within r_t of the estimate
  # with >= 99.9 % probability (see configs/default.yaml)
  max_sigma_m: 0.54
  max_time_s: 400.0
  min_measurements: 10
link:                       # the bundled mock: `sitl-mock --connect udpout:127.0.0.1:14540`
  url: udpin:127.0.0.1:14540
  flavour: auto             # from HEARTBEAT.autopilot
beacon:
  source: named_value_float
  rss_name: BCN_RSS
  silence_timeout_s: 10.0
mission:
  auto_takeoff: true        # the mock has no pilot: arm and take off ourselves
  on_localized: hover
  on_timeout: rtl
  setpoint_rate_hz: 20.0
  log_dir: logs
