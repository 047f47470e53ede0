"""The outcome of a batch of the paper's study (the run records are the engine's)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from companion.study.records import RunRecord, RunTiming

if TYPE_CHECKING:
    from companion.study.engine import Entry
    from companion.study.figures import FigureRun


@dataclass(frozen=True, slots=True)
class PaperOutcome:
    """Everything a batch produced, in the order of the table."""

    runs: int
    seed: int
    faithful: bool
    workers: int
    records: tuple[RunRecord, ...]  # sorted by scenario, row, run index
    timings: tuple[RunTiming, ...]
    figure_runs: dict[str, FigureRun]  # by variant: the figure pair (scenario F of the spec)
    figure_records: tuple[RunRecord, ...]
    results: dict[str, dict[str, dict[str, Any]]]  # results.json
    wall_s: float
    area_ne_m: tuple[float, float, float, float]  # north min, max, east min, max
    config_warnings: tuple[str, ...] = field(default=())
    where: str = ""  # what flew the runs
    reused: int = 0  # runs read from the results file of an earlier batch
    failures: tuple[Entry, ...] = ()  # runs that raised, with their command lines
    sigma_floor_m: float | None = None


__all__ = ["PaperOutcome", "RunRecord", "RunTiming"]
