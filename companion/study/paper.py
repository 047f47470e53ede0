"""``companion paper``: the paper's simulation study (Section IV, Table I), run and tabulated.

Two scenarios, each flown with and without the FIM term of the cost:

- A: target drawn uniformly in the search area (the paper: [-35, 35]^2 m), sigma = 0.1 m;
- B: target fixed at (-25, 15) m, sigma ~ U(0, 1) m per run, floored at :data:`SIGMA_FLOOR_M`
  (the range model needs sigma > 0; a draw below the floor is raised to it).

Everything else (Delta T, r_t, t_max, v_max, a_max, 2 Hz) comes from the configuration,
``configs/paper.yaml`` by default. Every number in the table comes from the runs; the paper's
values are printed beside them, labelled as the paper's.

Randomness. Run ``i`` of scenario ``S`` draws its target, its sigma and its simulation seed
from ``SeedSequence(seed, spawn_key=(S, i))`` only: not from the FIM/no-FIM row, so the two
rows of a scenario fly the same targets, sigmas and noise seeds (a paired comparison), and not
from the worker, so the results are identical whatever the number of workers (and run ``i``
is the same whatever ``--runs``).

Workers. Runs are spread over a process pool (``spawn`` start method: CasADi does not promise
to survive ``fork``). Each worker builds its planners once, one per (row, sigma): in scenario
A all runs share sigma, so a worker builds two; in scenario B the planner is rebuilt for each
run because the range noise sigma is built into the planner's FIM (an NLP constant, not a
parameter) and the planner should know the sigma of the run it flies (~0.1 s per build).

Figures. Drawn from one extra with/without pair flown to scenario B's target with scenario A's
sigma (:data:`FIGURE_TARGET_NE_M`), like the paper's Figs. 1-3; its outcome is recorded in
``run_info.json``, not in the table.

Statistics per row (:func:`summarize`): ``mean_tf_s`` averages t_f over *all* runs, a run
that is not localized counting as t_max (so it is a lower bound on the true mean if some runs
fail; ``localized`` says how many did not). ``eloc20`` is the estimate's error at t = 20 s,
or its final error if the mission ended before 20 s. ``mean_bound_s`` is the mean of
:func:`lower_bound_s`, an omniscient straight-line bound on t_f.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import json
import logging
import math
import multiprocessing
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import Config, replace_path
from companion.config.loader import load_config
from companion.study.figures import FigureRun

log = logging.getLogger(__name__)

PAPER_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "paper.yaml"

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
(seeded from (seed, "figure")) so that the figures do not depend on one U(0, 1) draw of sigma."""

OUTLIER_M = 5.0
"""An e_loc(20 s) above this counts as a 20-second outlier (typically the mirror branch)."""

_SCENARIO_CODE = {"A": 0, "B": 1}
_FIGURE_CODE = 2
FIGURE_SCENARIO = "F"


@dataclass(frozen=True, slots=True)
class PaperRow:
    """One row of the paper's Table I, as printed there."""

    sigma: str
    tf_s: float
    eloc_tf: str
    eloc20_m: float


PAPER_TABLE: dict[tuple[str, str], PaperRow] = {
    ("A", "nofim"): PaperRow("0.1", 237.0, "<1", 21.7),
    ("A", "fim"): PaperRow("0.1", 197.0, "<1", 2.7),
    ("B", "nofim"): PaperRow("U(0,1)", 286.8, "<1", 57.8),
    ("B", "fim"): PaperRow("U(0,1)", 212.7, "<1", 4.9),
}
"""Tabasso & Cichella, Table I (25 runs per row). Printed beside ours, never used as ours."""

RESULT_KEYS: tuple[str, ...] = (
    "runs", "localized", "mean_tf_s", "median_tf_s", "mean_eloc_tf_m", "mean_eloc20_m",
    "median_eloc20_m", "eloc20_over_5m", "mean_bound_s",
)
"""The keys every row of ``results.json`` has (more follow them, see :func:`summarize`)."""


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
class Task:
    spec: RunSpec
    variant: str
    keep_figure: bool


class RunExecutor:
    """Runs tasks with one planner per row, built once per worker process.

    The measurement noise is an NLP parameter carried by every plan request, so the planner of
    a row serves every sigma of scenario B.
    """

    def __init__(self, variant_cfgs: dict[str, Config]) -> None:
        self.variant_cfgs = variant_cfgs
        self._planners: dict[str, Any] = {}

    def planner(self, variant: str, cfg: Config) -> Any:
        from companion.planning import Planner

        p = self._planners.get(variant)
        if p is None:
            p = Planner(cfg)
            self._planners[variant] = p
        return p

    def run(self, task: Task) -> tuple[RunRecord, RunTiming, FigureRun | None]:
        from companion.study.sim import simulate

        spec = task.spec
        cfg = run_config(self.variant_cfgs[task.variant], spec)
        bound = bound_for(cfg, spec.target_ne_m)
        t0 = time.perf_counter()
        try:
            res = simulate(cfg, spec.target_ne_m, spec.sim_seed, planner=self.planner(task.variant, cfg))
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


_WORKER: RunExecutor | None = None
"""The executor of this worker process, set by :func:`_init_worker` (the pool's initializer)."""


def _init_worker(variant_cfgs: dict[str, Config]) -> None:
    global _WORKER  # noqa: PLW0603 - per-process state of a pool worker, set once by the initializer
    _WORKER = RunExecutor(variant_cfgs)
    for variant, cfg in variant_cfgs.items():  # the rows' planners, built up front
        _WORKER.planner(variant, cfg)


def _run_in_worker(task: Task) -> tuple[RunRecord, RunTiming, FigureRun | None]:
    if _WORKER is None:  # pragma: no cover - the initializer always runs first
        raise RuntimeError("worker not initialised")
    return _WORKER.run(task)


# ------------------------------------------------------------------------------ the batch


@dataclass(frozen=True, slots=True)
class PaperOutcome:
    runs: int
    seed: int
    faithful: bool
    workers: int
    records: tuple[RunRecord, ...]  # sorted by scenario, row, run index
    timings: tuple[RunTiming, ...]
    figure_runs: dict[str, FigureRun]  # by variant: the figure pair (figure_spec)
    figure_records: tuple[RunRecord, ...]
    results: dict[str, dict[str, dict[str, Any]]]  # results.json
    wall_s: float
    area_ne_m: tuple[float, float, float, float]  # north min, max, east min, max
    config_warnings: tuple[str, ...] = field(default=())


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


def run_paper(base: Config, *, runs: int, seed: int, workers: int, faithful: bool = False,
              progress: bool = True, mp_context: str = "spawn") -> PaperOutcome:
    """Run both scenarios, with and without FIM, ``runs`` runs per row."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    variant_cfgs = {v: variant_config(base, v, faithful=faithful) for v in VARIANTS}
    specs = {s: run_specs(base, s, runs, seed) for s in SCENARIOS}
    tasks = [Task(spec, v, False) for s in SCENARIOS for spec in specs[s] for v in VARIANTS]
    tasks += [Task(figure_spec(seed), v, True) for v in VARIANTS]
    t0 = time.perf_counter()
    outputs = _execute(tasks, variant_cfgs, workers, progress, mp_context)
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


Output = tuple[RunRecord, RunTiming, FigureRun | None]


def _execute(tasks: Sequence[Task], variant_cfgs: dict[str, Config], workers: int, progress: bool,
             mp_context: str) -> list[Output]:
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), desc="paper runs", unit="run", file=sys.stderr, disable=not progress,
               dynamic_ncols=True)
    out: list[Output] = []
    n_loc = 0

    def done(o: Output) -> None:
        nonlocal n_loc
        out.append(o)
        n_loc += o[0].localized
        bar.set_postfix_str(f"localized {n_loc}/{len(out)}", refresh=False)
        bar.update(1)

    try:
        if workers == 1:
            ex = RunExecutor(variant_cfgs)
            for t in tasks:
                done(ex.run(t))
            return out
        # Longest first (scenario B's no-FIM runs fly longest), so no worker idles at the end.
        ordered = sorted(tasks, key=lambda t: (t.spec.scenario != "B", t.variant != "nofim", t.spec.index))
        ctx = multiprocessing.get_context(mp_context)
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                    initargs=(variant_cfgs,)) as pool:
            futures = [pool.submit(_run_in_worker, t) for t in ordered]
            try:
                for fut in cf.as_completed(futures):
                    done(fut.result())
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
        return out
    finally:
        bar.close()


# ------------------------------------------------------------------------------ statistics


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def summarize(records: Iterable[RunRecord]) -> dict[str, Any]:
    """The statistics of one row (see the module docstring for what each averages)."""
    recs = list(records)
    if not recs:
        raise ValueError("no runs to summarize")
    tf = np.array([r.t_f_s for r in recs])
    loc = np.array([r.localized for r in recs])
    etf = np.array([r.eloc_tf_m for r in recs])
    e20 = np.array([r.eloc20_m for r in recs])
    bound = np.array([r.bound_s for r in recs])
    mean_tf = float(np.mean(tf))
    mean_bound = float(np.mean(bound))
    row: dict[str, Any] = {
        "runs": len(recs),
        "localized": int(np.sum(loc)),
        "mean_tf_s": mean_tf,
        "median_tf_s": float(np.median(tf)),
        "mean_eloc_tf_m": _finite_or_none(float(np.mean(etf))),
        "mean_eloc20_m": _finite_or_none(float(np.mean(e20))),
        "median_eloc20_m": _finite_or_none(float(np.median(e20))),
        "eloc20_over_5m": int(np.sum(e20 > OUTLIER_M)),
        "mean_bound_s": mean_bound,
        "ratio_mean_tf_over_bound": _finite_or_none(mean_tf / mean_bound) if mean_bound > 0 else None,
        "mean_tf_localized_s": _finite_or_none(float(np.mean(tf[loc]))) if loc.any() else None,
        "max_tf_s": float(np.max(tf)),
        "median_eloc_tf_m": _finite_or_none(float(np.median(etf))),
        "max_eloc_tf_m": _finite_or_none(float(np.max(etf))),
        "max_eloc20_m": _finite_or_none(float(np.max(e20))),
        "replans": int(sum(r.replans for r in recs)),
        "planner_failures": int(sum(r.planner_failures for r in recs)),
        "errors": int(sum(bool(r.error) for r in recs)),
        "not_localized_runs": [r.index for r in recs if not r.localized],
        "eloc20_over_5m_runs": [r.index for r in recs if r.eloc20_m > OUTLIER_M],
    }
    return row


def summarize_all(records: Iterable[RunRecord]) -> dict[str, dict[str, dict[str, Any]]]:
    """``{"A": {"fim": row, "nofim": row}, "B": {...}}`` for the scenarios and rows present."""
    recs = list(records)
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for s in SCENARIOS:
        for v in ("fim", "nofim"):
            rows = [r for r in recs if r.scenario == s and r.variant == v]
            if rows:
                out.setdefault(s, {})[v] = summarize(rows)
    return out


def check_claims(results: dict[str, dict[str, dict[str, Any]]]) -> list[tuple[str, bool]]:
    """The issue's "must show" items about the numbers (default mode), each with its verdict."""
    a, b = results["A"], results["B"]

    def le(x: Any, limit: float) -> bool:
        return x is not None and float(x) <= limit

    return [
        (f"A with FIM: every run localized ({a['fim']['localized']}/{a['fim']['runs']})",
         a["fim"]["localized"] == a["fim"]["runs"]),
        (f"A with FIM: mean t_f <= 40 s ({a['fim']['mean_tf_s']:.1f} s)", le(a["fim"]["mean_tf_s"], 40.0)),
        (f"A with FIM: median e_loc(20 s) <= 0.3 m ({_fmt(a['fim']['median_eloc20_m'], 3)} m)",
         le(a["fim"]["median_eloc20_m"], 0.3)),
        (f"A with FIM: at most 2 in 50 runs with e_loc(20 s) > 5 m ({a['fim']['eloc20_over_5m']} in "
         f"{a['fim']['runs']})", a["fim"]["eloc20_over_5m"] <= 2 * a["fim"]["runs"] / 50),
        (f"B with FIM: every run localized ({b['fim']['localized']}/{b['fim']['runs']})",
         b["fim"]["localized"] == b["fim"]["runs"]),
        (f"B with FIM: mean t_f <= 50 s ({b['fim']['mean_tf_s']:.1f} s)", le(b["fim"]["mean_tf_s"], 50.0)),
        (f"B with FIM: mean e_loc(20 s) <= 2 m ({_fmt(b['fim']['mean_eloc20_m'], 2)} m)",
         le(b["fim"]["mean_eloc20_m"], 2.0)),
        *[(f"{s}: with FIM beats without on mean t_f ({results[s]['fim']['mean_tf_s']:.1f} s vs "
           f"{results[s]['nofim']['mean_tf_s']:.1f} s)",
           results[s]["fim"]["mean_tf_s"] < results[s]["nofim"]["mean_tf_s"]) for s in SCENARIOS],
        *[(f"{s}: with FIM beats without on e_loc(20 s) > 5 m outliers "
           f"({results[s]['fim']['eloc20_over_5m']} vs {results[s]['nofim']['eloc20_over_5m']})",
           results[s]["fim"]["eloc20_over_5m"] < results[s]["nofim"]["eloc20_over_5m"]) for s in SCENARIOS],
    ]


# ------------------------------------------------------------------------------ output


def _fmt(x: Any, digits: int = 1) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{digits}f}"


def format_table(outcome: PaperOutcome) -> str:
    """Table I with ours beside the paper's (paper values in brackets)."""
    mode = "the paper's cost as written (--faithful)" if outcome.faithful else "default planner"
    head = (f"Table I, measured: {outcome.runs} runs per row, seed {outcome.seed}, {mode}. "
            f"[paper, 25 runs per row]")
    cols = ("sim", "sigma [m]", "localized", "mean t_f [s]", "median t_f", "e_loc(t_f) [m]",
            "mean e_loc(20) [m]", "median e_loc(20)", "e_loc(20)>5m", "bound [s]", "t_f/bound")
    lines: list[list[str]] = [list(cols)]
    for s in SCENARIOS:
        for v in VARIANTS:
            row = outcome.results.get(s, {}).get(v)
            if row is None:
                continue
            p = PAPER_TABLE[(s, v)]
            ratio = row["ratio_mean_tf_over_bound"]
            lines.append([
                f"{s} {'with FIM' if v == 'fim' else 'w/o FIM'}", p.sigma,
                f"{row['localized']}/{row['runs']}",
                f"{row['mean_tf_s']:.1f} [{p.tf_s:g}]", f"{row['median_tf_s']:.1f}",
                f"{_fmt(row['mean_eloc_tf_m'], 2)} [{p.eloc_tf}]",
                f"{_fmt(row['mean_eloc20_m'], 2)} [{p.eloc20_m:g}]", _fmt(row["median_eloc20_m"], 2),
                f"{row['eloc20_over_5m']}", f"{row['mean_bound_s']:.1f}", _fmt(ratio, 2),
            ])
    widths = [max(len(r[i]) for r in lines) for i in range(len(cols))]
    text = [head]
    for k, r in enumerate(lines):
        text.append("  ".join(c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths,
                                                                                                  strict=True))))
        if k == 0:
            text.append("  ".join("-" * w for w in widths))
    text.append("t_f of a run that is not localized counts as t_max; e_loc(20) is the error at t = 20 s "
                "(or at t_f if earlier);")
    text.append("bound = mean omniscient lower bound (straight line to the true target from rest at "
                "v_max, a_max, minus r_t).")
    return "\n".join(text)


def reproduce_command(rec: RunRecord, config_path: str, *, faithful: bool) -> str:
    """The ``companion sim`` command that flies one run of the table again, exactly."""
    flags = (" --no-fim" if rec.variant == "nofim" else "") + (" --faithful" if faithful else "")
    return (f"companion sim --config {config_path} --target={rec.target_north_m!r},{rec.target_east_m!r} "
            f"--sigma {rec.sigma_m!r} --seed {rec.sim_seed}{flags}")


def git_commit(repo: Path = PAPER_CONFIG.parent.parent) -> str | None:
    """The commit the code was run from (with ``-dirty`` if the tree has changes), if known."""
    try:
        rev = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return rev + ("-dirty" if dirty else "")


def _json_clean(x: Any) -> Any:
    """NaN and infinities as null (JSON has neither)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _json_clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_clean(v) for v in x]
    return x


def _percentiles(x: Sequence[float], scale: float = 1.0) -> dict[str, float | None]:
    if not x:
        return {"median": None, "p95": None, "max": None}
    a = np.asarray(x) * scale
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(np.max(a))}


def write_outputs(outcome: PaperOutcome, out_dir: Path, *, config_path: str | None = None,
                  figures: bool = True) -> list[Path]:
    """``results.json`` and ``runs.csv`` (deterministic), ``run_info.json`` (timing) and figures."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    res_path = out_dir / "results.json"
    res_path.write_text(json.dumps(outcome.results, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    written.append(res_path)
    csv_path = out_dir / "runs.csv"
    names = [f.name for f in fields(RunRecord)]
    with csv_path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=names, lineterminator="\n")
        w.writeheader()
        for r in outcome.records:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in asdict(r).items()})
    written.append(csv_path)
    timing: dict[str, Any] = {}
    for s in SCENARIOS:
        for v in ("fim", "nofim"):
            ts = [t for t in outcome.timings if t.scenario == s and t.variant == v]
            if ts:
                timing.setdefault(s, {})[v] = {
                    "solve_time_ms": _percentiles([x for t in ts for x in t.solve_times_s], 1e3),
                    "run_wall_s": _percentiles([t.wall_s for t in ts]),
                }
    info = {
        "runs_per_row": outcome.runs, "seed": outcome.seed, "faithful": outcome.faithful,
        "workers": outcome.workers, "wall_time_s": outcome.wall_s, "config": config_path,
        "commit": git_commit(), "sigma_floor_m": SIGMA_FLOOR_M,
        "figure_pair": [asdict(r) for r in outcome.figure_records],
        "config_deviations_from_paper": list(outcome.config_warnings), "timing": timing,
        "checks": [{"claim": c, "holds": ok} for c, ok in check_claims(outcome.results)]
        if not outcome.faithful and set(outcome.results) == set(SCENARIOS) else [],
    }
    info_path = out_dir / "run_info.json"
    info_path.write_text(json.dumps(_json_clean(info), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    written.append(info_path)
    if figures and len(outcome.figure_runs) == len(VARIANTS):
        from companion.study.figures import write_figures

        written.extend(write_figures(outcome.figure_runs, out_dir, outcome.area_ne_m))
    return written


# ------------------------------------------------------------------------------ command


def _display_path(p: Path) -> str:
    """``p`` relative to the working directory when it lies below it."""
    try:
        return str(p.relative_to(Path.cwd()))
    except ValueError:
        return str(p)


def run_command(*, config: str | None, runs: int, seed: int, workers: int | None, faithful: bool,
                out: str | None, progress: bool = True,
                echo: Callable[[str], None] = print) -> int:
    """``companion paper``: run, print the table (and the checks), write the files."""
    for name, value, least in (("--runs", runs, 1), ("--seed", seed, 0), ("--workers", workers, 1)):
        if value is not None and value < least:
            print(f"companion paper: {name} must be >= {least}, got {value}", file=sys.stderr)
            return 2
    cfg_path = config if config is not None else str(PAPER_CONFIG)
    base = load_config(cfg_path)
    for w in paper_deviations(base):
        log.warning("config differs from the paper's setup: %s", w)
    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    out_dir = Path(out if out is not None else ("out/paper_faithful" if faithful else "out/paper"))
    outcome = run_paper(base, runs=runs, seed=seed, workers=n_workers, faithful=faithful, progress=progress)
    echo(format_table(outcome))
    errors = sum(bool(r.error) for r in outcome.records)
    if errors:
        echo(f"WARNING: {errors} run(s) raised; see the 'error' column of runs.csv")
    if not faithful:
        echo("")
        echo("Must-show checks (issue #3):")
        for claim, ok in check_claims(outcome.results):
            echo(f"  [{'ok' if ok else 'FAIL'}] {claim}")
    shown_cfg = cfg_path if config is not None else _display_path(PAPER_CONFIG)
    failed = [r for r in outcome.records if not r.localized]
    if failed:
        echo("")
        echo(f"Not localized by t_max: {len(failed)} run(s); the first of each row, to fly again:")
        seen: set[tuple[str, str]] = set()
        for r in failed:
            if (r.scenario, r.variant) not in seen:
                seen.add((r.scenario, r.variant))
                cmd = reproduce_command(r, shown_cfg, faithful=faithful)
                echo(f"  {r.scenario}/{r.variant}/{r.index}: {cmd}")
    paths = write_outputs(outcome, out_dir, config_path=cfg_path)
    echo("")
    echo(f"{len(outcome.records)} runs in {outcome.wall_s:.1f} s on {n_workers} worker(s); wrote "
         + ", ".join(str(p) for p in paths))
    return 0
