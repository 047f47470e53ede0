# An example of a user's study: the weight of the FIM term against the search altitude.
#
#   companion study configs/sweep_example.yaml --dry-run             # 180 missions
#   companion study configs/sweep_example.yaml --scheduler local:2   # or --workers W, or tcp://HOST:8786
#
# Any config key can be swept (dotted, as in the config files); each value is checked by the
# configuration before anything runs. See docs/studies.md for every key of a spec.
study: sweep_example
description: FIM weight x search altitude, targets uniform in the search area
config: paper.yaml                 # relative to this file
runs: 20                           # per scenario and row
seed: 1
overrides:                         # every row
  termination.max_time_s: 120.0
  planner.solver.max_wall_time_s: 60.0   # a late solve is a failure: keep the outcome off the machine's load
grid:                              # 3 x 3 = 9 rows, the first key slowest
  planner.weights.fim: [0.5, 1.0, 2.0]
  vehicle.search_altitude_m: [6.0, 10.0, 14.0]
scenarios:
  - name: A
    target: area                   # uniform in the config's search area
    sigma_m: 0.1
