"""The design of the study: its scenarios and rows, what each run flies, how it is seeded.

Run ``i`` of scenario ``S`` draws its target, its sigma and its simulation seed from
``SeedSequence(seed, spawn_key=(S, i, ...))`` only: not from the FIM/no-FIM row, so the two
rows of a scenario fly the same targets, sigmas and noise seeds (a paired comparison), and not
from the worker, so the results are identical whatever the number of workers (and run ``i``
is the same whatever ``--runs``).

Also here: :func:`lower_bound_s`, the omniscient bound on t_f that each run is compared with,
and :func:`paper_deviations`, where a configuration departs from the paper's setup.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.config import Config, replace_path

PAPER_CONFIG = Path(__file__).resolve().parents[3] / "configs" / "paper.yaml"

SCENARIOS: tuple[str, ...] = ("A", "B")
VARIANTS: tuple[str, ...] = ("nofim", "fim")
"""Row keys: without / with the FIM term (the paper's order in Table I)."""

SCENARIO_A_SIGMA_M = 0.1
SCENARIO_B_TARGET_NE_M = (-25.0, 15.0)
SIGMA_FLOOR_M = 0.01
"""Scenario B draws sigma ~ U(0, 1) m; a draw below this is raised to it (the model needs > 0)."""

FIGURE_TARGET_NE_M = (-25.0, 15.0)
FIGURE_SIGMA_M = 0.1
"""The with/without pair drawn in the figures, like the paper's Figs. 1-3: one mission to the
target of scenario B with the noise of scenario A. It is flown apart from the table's runs
(seeded from its own spawn key) so that the figures do not depend on one U(0, 1) draw of sigma."""

FIGURE_SCENARIO = "F"
"""The scenario label of the figure pair's runs (never a row of the table)."""

_SCENARIO_CODE = {"A": 0, "B": 1}
_FIGURE_CODE = 2


# ------------------------------------------------------------------------------ runs


@dataclass(frozen=True, slots=True)
class RunSpec:
    """What run ``index`` of a scenario flies: shared by its FIM and no-FIM rows."""

    scenario: str
    index: int
    target_ne_m: tuple[float, float]
    sigma_m: float
    sim_seed: int


def _sim_seed(seed: int, code: int, index: int) -> int:
    """The simulation's noise seed of a run: a 64-bit draw from (seed, scenario, index)."""
    return int(np.random.SeedSequence(seed, spawn_key=(code, index, 1)).generate_state(1, np.uint64)[0])


def run_specs(cfg: Config, scenario: str, runs: int, seed: int) -> list[RunSpec]:
    """The runs of a scenario, each drawn from (seed, scenario, run index) only."""
    if scenario not in _SCENARIO_CODE:
        raise ValueError(f"unknown scenario {scenario!r}; expected one of {', '.join(SCENARIOS)}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    code = _SCENARIO_CODE[scenario]
    out = []
    a = cfg.area
    for i in range(runs):
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(code, i, 0)))
        if scenario == "A":
            target = (float(rng.uniform(a.north_min_m, a.north_max_m)),
                      float(rng.uniform(a.east_min_m, a.east_max_m)))
            sigma = SCENARIO_A_SIGMA_M
        else:
            target = SCENARIO_B_TARGET_NE_M
            sigma = max(float(rng.uniform(0.0, 1.0)), SIGMA_FLOOR_M)
        out.append(RunSpec(scenario, i, target, sigma, _sim_seed(seed, code, i)))
    return out


def figure_spec(seed: int) -> RunSpec:
    """The run of the figures (both rows fly it): see :data:`FIGURE_TARGET_NE_M`."""
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return RunSpec(FIGURE_SCENARIO, 0, FIGURE_TARGET_NE_M, FIGURE_SIGMA_M, _sim_seed(seed, _FIGURE_CODE, 0))


def variant_config(base: Config, variant: str, *, faithful: bool) -> Config:
    """The configuration of a row: FIM on or off, the paper's cost as written or ours."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")
    cfg = replace_path(base, "planner.fim", variant == "fim")
    return replace_path(cfg, "planner.faithful", faithful)


def run_config(variant_cfg: Config, spec: RunSpec) -> Config:
    """A row's configuration with the run's noise sigma."""
    return replace_path(variant_cfg, "measurement.sigma_m", spec.sigma_m)


def paper_deviations(cfg: Config) -> list[str]:
    """Where the configuration differs from the paper's setup (Section IV), in words."""
    expected = {
        "planner.replan_period_s": (cfg.planner.replan_period_s, 5.0),
        "termination.radius_m": (cfg.termination.radius_m, 1.0),
        "termination.max_time_s": (cfg.termination.max_time_s, 400.0),
        "vehicle.max_speed_m_s": (cfg.vehicle.max_speed_m_s, 1.0),
        "vehicle.max_accel_m_s2": (cfg.vehicle.max_accel_m_s2, 1.0),
        "measurement.rate_hz": (cfg.measurement.rate_hz, 2.0),
    }
    out = [f"{k} = {v:g} (paper: {p:g})" for k, (v, p) in expected.items() if v != p]
    if cfg.measurement.kind != "range":
        out.append(f"measurement.kind = {cfg.measurement.kind} (paper: range)")
    return out


# ------------------------------------------------------------------------------ the bound


def lower_bound_s(distance_m: float, radius_m: float, v_max_m_s: float, a_max_m_s2: float) -> float:
    """Minimum time to cover ``distance_m - radius_m`` from rest, speed <= v_max, accel <= a_max.

    No terminal-velocity constraint (the vehicle may arrive at full speed), so with
    d' = d - r_t: t = sqrt(2 d' / a) if d' <= v^2 / (2 a) (never reaches v_max), else
    d' / v + v / (2 a) (accelerate for v / a, then cruise); 0 if d' <= 0. An omniscient
    bound: a vehicle that knew the target would still need this long to come within r_t.
    """
    if v_max_m_s <= 0 or a_max_m_s2 <= 0:
        raise ValueError(f"limits must be positive, got v_max={v_max_m_s}, a_max={a_max_m_s2}")
    d = distance_m - radius_m
    if d <= 0:
        return 0.0
    if d <= v_max_m_s**2 / (2.0 * a_max_m_s2):
        return math.sqrt(2.0 * d / a_max_m_s2)
    return d / v_max_m_s + v_max_m_s / (2.0 * a_max_m_s2)


def bound_for(cfg: Config, target_ne_m: tuple[float, float]) -> float:
    """:func:`lower_bound_s` from the configured start point to a target."""
    v = cfg.vehicle
    d = math.hypot(target_ne_m[0] - v.start_north_m, target_ne_m[1] - v.start_east_m)
    return lower_bound_s(d, cfg.termination.radius_m, v.max_speed_m_s, v.max_accel_m_s2)
