"""The design of the paper's study: its spec file, the names the table relies on, where a
configuration departs from the paper's setup, and the order in which a pool starts the runs.

What each run flies and how it is seeded is the spec's (``companion/study/specs/paper.yaml``,
read by :mod:`companion.study.spec`): run ``i`` of scenario ``S`` draws its target, its sigma
and its simulation seed from ``SeedSequence(seed, spawn_key=(S, i, ...))`` only, so the two
rows of a scenario fly the same targets, sigmas and noise seeds (a paired comparison), and the
results are identical whatever the number of workers (and run ``i`` is the same whatever
``--runs``).
"""

from __future__ import annotations

from pathlib import Path

from companion.config import Config
from companion.study.bound import bound_for, lower_bound_s
from companion.study.spec import SPECS_DIR, Run, Study, Uniform, load_study

PAPER_CONFIG = Path(__file__).resolve().parents[3] / "configs" / "paper.yaml"
PAPER_SPEC = SPECS_DIR / "paper.yaml"

SCENARIOS: tuple[str, ...] = ("A", "B")
VARIANTS: tuple[str, ...] = ("nofim", "fim")
"""Row keys: without / with the FIM term (the paper's order in Table I)."""

FIGURE_SCENARIO = "F"
"""The scenario of the figure pair's runs (never a row of the table)."""


def paper_study(base: Config, *, runs: int, seed: int, faithful: bool,
                config_path: Path | None = None) -> Study:
    """The paper's study on ``base``: its spec, ``runs`` per row, ``planner.faithful`` for every row."""
    study = load_study(PAPER_SPEC, base=base, config=config_path, runs=runs, seed=seed,
                       extra_overrides=[("planner.faithful", faithful)])
    names = tuple(s.name for s in study.table_scenarios), tuple(r.name for r in study.rows)
    if names != (SCENARIOS, VARIANTS):
        raise ValueError(f"{PAPER_SPEC} must have the scenarios {SCENARIOS} and the rows {VARIANTS}")
    return study


def sigma_floor_m(study: Study) -> float | None:
    """Scenario B's floor on its U(0, 1) sigma draws."""
    sc = next(s for s in study.scenarios if s.name == "B")
    return sc.sigma_m.floor if isinstance(sc.sigma_m, Uniform) else None


def longest_first(run: Run) -> tuple[bool, bool, int]:
    """Start order on a pool: scenario B's no-FIM runs fly longest, so they go first."""
    return run.scenario != "B", run.row != "nofim", run.index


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


__all__ = ["FIGURE_SCENARIO", "PAPER_CONFIG", "PAPER_SPEC", "SCENARIOS", "VARIANTS", "bound_for",
           "longest_first", "lower_bound_s", "paper_deviations", "paper_study", "sigma_floor_m"]
