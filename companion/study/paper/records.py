"""The values a batch of the study produces: one record per run, and the batch's outcome."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from companion.study.figures import FigureRun


@dataclass(frozen=True, slots=True)
class RunRecord:
    """The outcome of one run: a row of ``runs.csv``. Deterministic (no wall-clock values)."""

    scenario: str
    variant: str
    index: int
    target_north_m: float
    target_east_m: float
    sigma_m: float
    sim_seed: int
    localized: bool
    t_f_s: float
    eloc_tf_m: float
    eloc20_m: float
    bound_s: float
    estimate_north_m: float
    estimate_east_m: float
    estimate_sigma_m: float
    replans: int
    planner_failures: int
    ipopt_iterations: int
    error: str = ""


@dataclass(frozen=True, slots=True)
class RunTiming:
    """Wall-clock figures of one run (kept apart: they differ from one batch to the next)."""

    scenario: str
    variant: str
    index: int
    wall_s: float
    solve_times_s: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class PaperOutcome:
    """Everything a batch produced, in the order of the table."""

    runs: int
    seed: int
    faithful: bool
    workers: int
    records: tuple[RunRecord, ...]  # sorted by scenario, row, run index
    timings: tuple[RunTiming, ...]
    figure_runs: dict[str, FigureRun]  # by variant: the figure pair (design.figure_spec)
    figure_records: tuple[RunRecord, ...]
    results: dict[str, dict[str, dict[str, Any]]]  # results.json
    wall_s: float
    area_ne_m: tuple[float, float, float, float]  # north min, max, east min, max
    config_warnings: tuple[str, ...] = field(default=())
