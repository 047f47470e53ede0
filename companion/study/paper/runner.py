"""The paper's batch: its study flown by the batch engine, and the outcome in the table's terms.

The runs go through :mod:`companion.study.engine` like any study's: in this process, on a
local pool or on a Dask cluster, each kept in ``out_dir/runs.jsonl`` as it lands when an
``out_dir`` is given (a batch started again there flies only what is missing).
"""

from __future__ import annotations

import os
from pathlib import Path

from companion.config import Config
from companion.study.engine import Batch, StudyOutcome
from companion.study.paper.design import (
    FIGURE_SCENARIO,
    longest_first,
    paper_deviations,
    paper_study,
    sigma_floor_m,
)
from companion.study.paper.records import PaperOutcome
from companion.study.pool import parse_where
from companion.study.summary import summarize_all


def paper_outcome(outcome: StudyOutcome, base: Config, *, faithful: bool) -> PaperOutcome:
    """A study outcome of the paper's study as the table's outcome."""
    study = outcome.study
    a = base.area
    area = (a.north_min_m, a.north_max_m, a.east_min_m, a.east_max_m)
    return PaperOutcome(study.runs, study.seed, faithful, outcome.workers, outcome.records, outcome.timings,
                        dict(outcome.figure_runs.get(FIGURE_SCENARIO, {})), outcome.figure_records,
                        summarize_all(outcome.records), outcome.wall_s, area, tuple(paper_deviations(base)),
                        outcome.where.describe(), outcome.reused, outcome.failures, sigma_floor_m(study))


def paper_batch(base: Config, *, runs: int, seed: int, faithful: bool = False, out_dir: Path | None = None,
                config_path: Path | None = None, fresh: bool = False, commit: str | None = None) -> Batch:
    """The batch of the paper's study (in ``out_dir`` if given), not yet flown."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    study = paper_study(base, runs=runs, seed=seed, faithful=faithful, config_path=config_path)
    return Batch(study, out_dir, fresh=fresh, commit=commit, start_order=longest_first)


def run_paper(base: Config, *, runs: int, seed: int, workers: int | None = None, faithful: bool = False,
              progress: bool = True, mp_context: str = "spawn", scheduler: str | None = None,
              out_dir: Path | None = None) -> PaperOutcome:
    """Run both scenarios, with and without FIM, ``runs`` runs per row, and the figure pair."""
    where = parse_where(workers, scheduler, os.cpu_count() or 1)
    batch = paper_batch(base, runs=runs, seed=seed, faithful=faithful, out_dir=out_dir)
    try:
        outcome = batch.run(where, progress=progress, mp_context=mp_context, desc="paper runs")
    finally:
        batch.close()
    return paper_outcome(outcome, base, faithful=faithful)
