# The RSS study (docs/rss.md): `companion study rss`. A beacon whose transmit power and path loss
# differ from run to run, as they do in the field: per run a target uniform in the search area,
# P0 ~ U(-50, -30) dBm and n ~ U(1.8, 3.2). Two scenarios fly the same draws run for run (a paired
# comparison): `known`, the companion told the run's P0 and n (prior spreads 0), and `unknown`,
# the companion with only the priors of configs/rss.yaml (P0 -40 +- 8 dB, n 2.5 +- 0.6). Each is
# flown at a fixed altitude (10 m) and with the altitude free between the study's own bounds
# (4 and 15 m, whatever the configuration says). results.json: {known: {fixed_alt, free_alt},
# unknown: {...}} with the statistics of the rss table (companion/study/summary.py).
study: rss
description: "RSS beacon, P0 ~ U(-50,-30) dBm, n ~ U(1.8,3.2), 3 dB, 2 Hz, r_t 2 m: known vs unknown path loss, fixed vs free altitude"
config: ../../../configs/rss.yaml   # relative to this file: the repository's configs/rss.yaml
table: rss
runs: 50
seed: 1
overrides:
  measurement.rate_hz: 2.0
  measurement.rss.sigma_db: 3.0
  sim.truth_sigma_db: 3.0
  termination.radius_m: 2.0
  termination.max_time_s: 400.0
  # a solve slower than this counts as failed, which on a loaded machine would make a run's
  # outcome follow the load rather than the seed (docs/studies.md)
  planner.solver.max_wall_time_s: 60.0
rows:
  fixed_alt: {vehicle.search_altitude_m: 10.0, vehicle.min_altitude_m: null, vehicle.max_altitude_m: null}
  free_alt: {vehicle.search_altitude_m: 10.0, vehicle.min_altitude_m: 4.0, vehicle.max_altitude_m: 15.0}
scenarios:
  - name: known
    target: area
    draws:
      sim.truth_p0_dbm: {uniform: [-50.0, -30.0]}
      sim.truth_path_loss_exponent: {uniform: [1.8, 3.2]}
    overrides:
      measurement.rss.p0_dbm: {same_as: sim.truth_p0_dbm}
      measurement.rss.p0_spread_db: 0.0
      measurement.rss.path_loss_exponent: {same_as: sim.truth_path_loss_exponent}
      measurement.rss.path_loss_exponent_spread: 0.0
  - name: unknown
    paired_with: known
    target: area
    draws:
      sim.truth_p0_dbm: {uniform: [-50.0, -30.0]}
      sim.truth_path_loss_exponent: {uniform: [1.8, 3.2]}
