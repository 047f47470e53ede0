"""Fly the study's runs: one task per (run, row), spread over workers by :mod:`companion.study.pool`.

Each worker process keeps one planner per row, built on its first run of that row, and flies
every run of the row with it: the measurement noise sigma is an NLP parameter carried by each
plan request, so one planner serves every sigma of scenario B.
"""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from companion.config import Config
from companion.study.figures import FigureRun
from companion.study.paper.design import (
    FIGURE_SCENARIO,
    SCENARIOS,
    VARIANTS,
    RunSpec,
    bound_for,
    figure_spec,
    paper_deviations,
    run_config,
    run_specs,
    variant_config,
)
from companion.study.paper.records import PaperOutcome, RunRecord, RunTiming
from companion.study.paper.summary import summarize_all
from companion.study.pool import run_tasks

if TYPE_CHECKING:
    from companion.planning import Planner

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Task:
    """One run flown by one row; ``keep_figure`` keeps its time series (the figure pair only)."""

    spec: RunSpec
    variant: str
    keep_figure: bool


Output = tuple[RunRecord, RunTiming, FigureRun | None]


class RunExecutor:
    """Runs tasks (``executor(task)``) with one planner per row, built on first use.

    Picklable before its first run (the configurations only), so that it can be sent to each
    worker of a pool, where it then keeps its planners for the worker's lifetime.
    """

    def __init__(self, variant_cfgs: dict[str, Config]) -> None:
        self.variant_cfgs = variant_cfgs
        self._planners: dict[str, Planner] = {}

    def _planner(self, variant: str, cfg: Config) -> Planner:
        from companion.planning import Planner

        p = self._planners.get(variant)
        if p is None:
            p = Planner(cfg)
            self._planners[variant] = p
        return p

    def __call__(self, task: Task) -> Output:
        from companion.study.sim import simulate

        spec = task.spec
        cfg = run_config(self.variant_cfgs[task.variant], spec)
        bound = bound_for(cfg, spec.target_ne_m)
        t0 = time.perf_counter()
        try:
            res = simulate(cfg, spec.target_ne_m, spec.sim_seed, planner=self._planner(task.variant, cfg))
        except Exception as exc:  # one broken run must not lose the batch; it is recorded and reported
            log.exception("run %s/%s/%d failed", spec.scenario, task.variant, spec.index)
            rec = RunRecord(spec.scenario, task.variant, spec.index, *spec.target_ne_m, spec.sigma_m,
                            spec.sim_seed, False, cfg.termination.max_time_s, math.nan, math.nan, bound,
                            math.nan, math.nan, math.nan, 0, 0, 0, error=f"{type(exc).__name__}: {exc}")
            return rec, RunTiming(spec.scenario, task.variant, spec.index, time.perf_counter() - t0, ()), None
        wall = time.perf_counter() - t0
        est = res.estimate_ne_m if res.estimate_ne_m is not None else (math.nan, math.nan)
        rec = RunRecord(
            spec.scenario, task.variant, spec.index, *spec.target_ne_m, spec.sigma_m, spec.sim_seed,
            bool(res.localized), float(res.time_s), float(res.eloc_final_m), float(res.eloc_20_m), bound,
            float(est[0]), float(est[1]), float(res.estimate_sigma_m), len(res.replans),
            sum(not r.ok for r in res.replans), sum(max(r.iterations, 0) for r in res.replans))
        timing = RunTiming(spec.scenario, task.variant, spec.index, wall,
                           tuple(r.solve_time_s for r in res.replans))
        fig = None
        if task.keep_figure:
            fig = FigureRun(task.variant, spec.target_ne_m, spec.sigma_m, bool(res.localized),
                            float(res.time_s), res.times_s, res.path_ne_m, res.estimates_ne_m, res.errors_m,
                            res.last_density, res.replans[-1].time_s if res.replans else math.nan)
        return rec, timing, fig


def _longest_first(task: Task) -> tuple[bool, bool, int]:
    """Start order on a pool: scenario B's no-FIM runs fly longest, so they go first."""
    return task.spec.scenario != "B", task.variant != "nofim", task.spec.index


def _run_all(tasks: Sequence[Task], executor: RunExecutor, workers: int, progress: bool,
             mp_context: str) -> list[Output]:
    """The outputs of ``tasks``, in task order, with a progress bar on stderr."""
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), desc="paper runs", unit="run", file=sys.stderr, disable=not progress,
               dynamic_ncols=True)
    n_done = 0
    n_loc = 0

    def done(o: Output) -> None:
        nonlocal n_done, n_loc
        n_done += 1
        n_loc += o[0].localized
        bar.set_postfix_str(f"localized {n_loc}/{n_done}", refresh=False)
        bar.update(1)

    try:
        return run_tasks(tasks, executor, workers=workers, mp_context=mp_context, start_order=_longest_first,
                         on_result=done)
    finally:
        bar.close()


def run_paper(base: Config, *, runs: int, seed: int, workers: int, faithful: bool = False,
              progress: bool = True, mp_context: str = "spawn") -> PaperOutcome:
    """Run both scenarios, with and without FIM, ``runs`` runs per row, and the figure pair."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    variant_cfgs = {v: variant_config(base, v, faithful=faithful) for v in VARIANTS}
    specs = {s: run_specs(base, s, runs, seed) for s in SCENARIOS}
    tasks = [Task(spec, v, False) for s in SCENARIOS for spec in specs[s] for v in VARIANTS]
    tasks += [Task(figure_spec(seed), v, True) for v in VARIANTS]
    t0 = time.perf_counter()
    outputs = _run_all(tasks, RunExecutor(variant_cfgs), workers, progress, mp_context)
    wall = time.perf_counter() - t0
    keys = [(s, v) for s in (*SCENARIOS, FIGURE_SCENARIO) for v in VARIANTS]
    outputs.sort(key=lambda o: (keys.index((o[0].scenario, o[0].variant)), o[0].index))
    table = [o for o in outputs if o[0].scenario != FIGURE_SCENARIO]
    records = tuple(o[0] for o in table)
    timings = tuple(o[1] for o in table)
    figs = {o[2].variant: o[2] for o in outputs if o[2] is not None}
    fig_records = tuple(o[0] for o in outputs if o[0].scenario == FIGURE_SCENARIO)
    a = base.area
    area = (a.north_min_m, a.north_max_m, a.east_min_m, a.east_max_m)
    return PaperOutcome(runs, seed, faithful, workers, records, timings, figs, fig_records,
                        summarize_all(records), wall, area, tuple(paper_deviations(base)))
