# The paper's simulation study (Tabasso & Cichella, Section IV, Table I): `companion paper`,
# or `companion study paper`. Two scenarios, each flown with and without the FIM term of the
# cost; the rows of a scenario fly the same targets, sigmas and noise seeds (a paired comparison).
# Everything else (Delta T, r_t, t_max, v_max, a_max, 2 Hz) comes from the configuration.
study: paper
description: "Table I of Tabasso & Cichella: scenarios A and B, with and without the FIM term"
config: ../../../configs/paper.yaml   # relative to this file: the repository's configs/paper.yaml
runs: 50                              # per scenario and row (the paper flew 25)
seed: 1
overrides:
  # A solve slower than this counts as failed, which on a loaded machine would make a run's
  # outcome depend on the load rather than on the seed; no solve of the paper's batch comes near
  # 1 s (the config's value; max 0.15 s measured), so this changes no result, only makes sure of it.
  planner.solver.max_wall_time_s: 60.0
rows:                                 # the paper's order in Table I
  nofim: {planner.fim: false}
  fim: {planner.fim: true}
scenarios:
  - name: A                           # target uniform in the search area ([-35, 35]^2 m), sigma = 0.1 m
    target: area
    sigma_m: 0.1
  - name: B                           # target fixed, sigma ~ U(0, 1) m per run, floored (the model needs > 0)
    target: [-25.0, 15.0]
    sigma_m: {uniform: [0.0, 1.0], floor: 0.01}
  - name: F                           # the figures' pair (Figs. 1-3): B's target with A's noise, not in the table
    target: [-25.0, 15.0]
    sigma_m: 0.1
    runs: 1
    figures: true
