# Several beacons in one flight: `companion study multi [--beacons K]`. K beacons uniform in the
# search area, range sigma 0.3 m; the two rows fly the same draws and noise (a paired
# comparison): `joint` re-decides at each replan which beacon to fly to, `one_at_a_time` flies to
# the nearest unlocalized estimate until it is localized. Both listen to every beacon.
study: multi
description: "K beacons uniform in the search area, range sigma 0.3 m: joint vs one_at_a_time"
config: ../../../configs/default.yaml   # relative to this file
runs: 50
seed: 1
overrides:
  # a solve slower than the config's limit would count as failed and make a run's outcome depend
  # on the machine's load rather than on the seed (as in the paper's spec)
  planner.solver.max_wall_time_s: 60.0
rows:
  joint: {planner.multi_beacon: joint}
  one_at_a_time: {planner.multi_beacon: one_at_a_time}
scenarios:
  - name: M
    target: area
    sigma_m: 0.3
    beacons: 3
