"""What a worker does with a run: fly it with its row's planner and turn the outcome into a record.

:func:`fly` is the function every executor calls (this process, a local pool, a Dask worker):
``fly(runner, run)``. The :class:`StudyRunner` travels with each task (it is small before its
first run: the rows' configurations), and each worker process keeps the first runner it sees
for a study (:data:`_RUNNERS`, keyed by :attr:`StudyRunner.cache_key`), so that it builds each
row's NLP once and reuses it for every run of that row it flies (a run whose scenario sets
planner-relevant keys, such as the path-loss exponent a ``known`` RSS row is told, gets a
planner built for its own configuration; keys under ``sim.`` never need one). A planner gives
the same result for a run whatever it solved before (the measurement sigma is a parameter of
each request), so the results do not depend on how runs are spread over workers.

A run whose simulation raises is returned as a record with its error (the batch goes on).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from collections import OrderedDict
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.config import Config, as_dict, replace_path
from companion.config.schema import SimConfig
from companion.study.bound import bound_for, tour_bound_for
from companion.study.figures import FigureRun
from companion.study.records import RunRecord, RunTiming
from companion.study.spec import Run, apply_run

if TYPE_CHECKING:
    from companion.planning import Planner

log = logging.getLogger(__name__)

RunOutput = tuple[RunRecord, RunTiming, FigureRun | None]

_MAX_RUNNERS = 4
_RUNNERS: OrderedDict[str, StudyRunner] = OrderedDict()
"""The runners of this process, most recent last: per-process state of a worker, so that it
builds its planners once per study rather than once per run (bounded: a long-lived cluster
worker serves one study after another)."""


_MAX_RUN_PLANNERS = 2
"""Planners built for one run's own configuration, kept per runner (the next run may share it)."""


def run_config(row_cfg: Config, run: Run) -> Config:
    """A row's configuration with what the run sets (its scenario's overrides and draws) and its sigma."""
    return apply_run(row_cfg, run)


def outside_area_m(cfg: Config, estimates_ne_m: np.ndarray) -> float:
    """How far beyond the search area plus ``estimator.area_margin_m`` the farthest estimate was (0: none)."""
    e = np.asarray(estimates_ne_m, dtype=float).reshape(-1, 2)
    e = e[np.all(np.isfinite(e), axis=1)]
    if not len(e):
        return 0.0
    a, m = cfg.area, cfg.estimator.area_margin_m
    dn = np.maximum.reduce([a.north_min_m - m - e[:, 0], e[:, 0] - a.north_max_m - m, np.zeros(len(e))])
    de = np.maximum.reduce([a.east_min_m - m - e[:, 1], e[:, 1] - a.east_max_m - m, np.zeros(len(e))])
    return float(np.max(np.hypot(dn, de)))


def error_record(run: Run, cfg: Config, error: str) -> RunRecord:
    """The record of a run that did not finish: not localized, at t_max, with its error."""
    return RunRecord(run.scenario, run.row, run.index, *run.target_ne_m, cfg.measurement.sigma_m,
                     run.sim_seed, False, cfg.termination.max_time_s, math.nan, math.nan,
                     bound_for(cfg, run.target_ne_m), math.nan, math.nan, math.nan, 0, 0, 0, error=error,
                     draws=run.draws)


class StudyRunner:
    """Flies runs (``runner(run)``) with one planner per row, built on first use.

    Pickled with the rows' configurations only (never its planners), so that it can be sent
    to any worker with each task.
    """

    def __init__(self, cache_key: str, row_configs: dict[str, Config]) -> None:
        self.cache_key = cache_key
        self.row_configs = row_configs
        self._planners: dict[str, Planner] = {}
        self._run_planners: OrderedDict[str, Planner] = OrderedDict()

    def __getstate__(self) -> dict[str, Any]:
        return {"cache_key": self.cache_key, "row_configs": self.row_configs}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.cache_key = state["cache_key"]
        self.row_configs = state["row_configs"]
        self._planners = {}
        self._run_planners = OrderedDict()

    def _planner(self, row: str, cfg: Config) -> Planner:
        """The row's planner, or one for ``cfg`` when it differs from the row's beyond ``sim.``."""
        from companion.planning import Planner

        row_cfg = self.row_configs[row]
        if dataclasses.replace(cfg, sim=row_cfg.sim, measurement=row_cfg.measurement) == row_cfg and (
                dataclasses.replace(cfg.measurement, sigma_m=row_cfg.measurement.sigma_m)
                == row_cfg.measurement):
            p = self._planners.get(row)  # the sigma of a run is a parameter of each solve
            if p is None:
                p = self._planners[row] = Planner(cfg)
            return p
        key = json.dumps(as_dict(dataclasses.replace(cfg, sim=SimConfig())), sort_keys=True, default=str)
        p = self._run_planners.get(key)
        if p is None:
            p = self._run_planners[key] = Planner(cfg)
            while len(self._run_planners) > _MAX_RUN_PLANNERS:
                self._run_planners.popitem(last=False)
        else:
            self._run_planners.move_to_end(key)
        return p

    def __call__(self, run: Run) -> RunOutput:
        from companion.study.sim import simulate

        if run.more_targets_ne_m:
            return self._multi(run)
        cfg = run_config(self.row_configs[run.row], run)
        bound = bound_for(cfg, run.target_ne_m)
        t0 = time.perf_counter()
        try:
            res = simulate(cfg, run.target_ne_m, run.sim_seed, planner=self._planner(run.row, cfg))
        except Exception as exc:  # one broken run must not lose the batch; it is recorded and reported
            log.exception("run %s/%s/%d failed", run.scenario, run.row, run.index)
            rec = error_record(run, cfg, f"{type(exc).__name__}: {exc}")
            return rec, RunTiming(run.scenario, run.row, run.index, time.perf_counter() - t0, ()), None
        wall = time.perf_counter() - t0
        est = res.estimate_ne_m if res.estimate_ne_m is not None else (math.nan, math.nan)
        rec = RunRecord(
            run.scenario, run.row, run.index, *run.target_ne_m, cfg.measurement.sigma_m, run.sim_seed,
            bool(res.localized), float(res.time_s), float(res.eloc_final_m), float(res.eloc_20_m), bound,
            float(est[0]), float(est[1]), float(res.estimate_sigma_m), len(res.replans),
            sum(not r.ok for r in res.replans), sum(max(r.iterations, 0) for r in res.replans),
            outside_area_m=outside_area_m(cfg, res.estimates_ne_m), draws=run.draws)
        timing = RunTiming(run.scenario, run.row, run.index, wall, tuple(r.solve_time_s for r in res.replans))
        fig = None
        if run.figures:
            fig = FigureRun(run.row, run.target_ne_m, cfg.measurement.sigma_m, bool(res.localized),
                            float(res.time_s), res.times_s, res.path_ne_m, res.estimates_ne_m, res.errors_m,
                            res.last_density, res.replans[-1].time_s if res.replans else math.nan)
        return rec, timing, fig

    def _multi(self, run: Run) -> RunOutput:
        """A multi-beacon run (see :class:`RunRecord` for what its fields then mean)."""
        from companion.study.multi_sim import simulate_multi

        targets = [run.target_ne_m, *run.more_targets_ne_m]
        cfg = replace_path(run_config(self.row_configs[run.row], run), "beacon.ids",
                           list(range(len(targets))))
        bound = tour_bound_for(cfg, targets)
        t0 = time.perf_counter()
        try:
            res = simulate_multi(cfg, targets, run.sim_seed, planner=self._planner(run.row, cfg))
        except Exception as exc:  # one broken run must not lose the batch; it is recorded and reported
            log.exception("run %s/%s/%d failed", run.scenario, run.row, run.index)
            rec = dataclasses.replace(error_record(run, cfg, f"{type(exc).__name__}: {exc}"),
                                      beacons=len(targets))
            return rec, RunTiming(run.scenario, run.row, run.index, time.perf_counter() - t0, ()), None
        wall = time.perf_counter() - t0
        b0 = res.beacons[0]
        est = b0.estimate_ne_m if b0.estimate_ne_m is not None else (math.nan, math.nan)
        first = res.first_s
        rec = RunRecord(
            run.scenario, run.row, run.index, *run.target_ne_m, cfg.measurement.sigma_m, run.sim_seed,
            res.all_localized, float(res.time_s), float(res.max_error_m), math.nan, bound,
            float(est[0]), float(est[1]), float(b0.sigma_m), len(res.replans),
            sum(not r.ok for r in res.replans), sum(max(r.iterations, 0) for r in res.replans),
            beacons=len(targets), first_s=None if first is None else float(first))
        timing = RunTiming(run.scenario, run.row, run.index, wall, tuple(r.solve_time_s for r in res.replans))
        return rec, timing, None


def fly(runner: StudyRunner, run: Run) -> RunOutput:
    """Fly one run with this process's runner of the study (``runner`` itself the first time)."""
    mine = _RUNNERS.get(runner.cache_key)
    if mine is None:
        mine = _RUNNERS[runner.cache_key] = runner
        while len(_RUNNERS) > _MAX_RUNNERS:
            _RUNNERS.popitem(last=False)
    else:
        _RUNNERS.move_to_end(runner.cache_key)
    return mine(run)
