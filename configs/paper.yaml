# The paper's simulation setup (Tabasso & Cichella, Section IV), with the choices the paper
# leaves open made explicit. Used by `companion sim --config configs/paper.yaml` and
# `companion paper`.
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
  sigma_m: 0.1
  max_range_m: 300.0
  rate_hz: 2.0              # estimates at 2 Hz
estimator:
  kind: nls                 # the paper: least squares (fminunc) over all ranges
density:
  max_order: 48             # order = ceil(n^(3/4) + 2) (paper), capped here
  margin_m: 10.0
  window: 0                 # all estimates, as the paper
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
  max_sigma_m: 0.5
  max_time_s: 400.0         # t_max = 400 s (Table I)
  min_measurements: 10
web:                        # the operator's page (README "The operator's page"); `companion paper` simulates
  enabled: false            # and serves none; `companion demo --config configs/paper.yaml` turns it on
  bind: 127.0.0.1
  port: 8080
