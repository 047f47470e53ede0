"""``companion study multi``: several beacons a flight, the planner's ``joint`` mode against the
``one_at_a_time`` baseline on the same draws, run by the batch engine from
``companion/study/specs/multi.yaml``.

Writes ``results.json`` ``{row: statistics}`` (:func:`multi_row`), ``runs.csv`` (one line per
run: beacon 0's target and estimate, all localized, t_f = when the last was, the largest final
error, the first localization), ``run_info.json`` and ``fig_multi_path.png``: run 0 of the first
row flown again (it is deterministic) with its path and every beacon's estimates.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from companion.errors import ConfigError
from companion.study.command import (
    DEFAULT_CONFIG,
    _err,
    announce_and_fly,
    batch_where,
    failures_text,
    study_out_dir,
)
from companion.study.outputs import git_commit, json_clean, timing_summary, write_results_json, write_runs_csv
from companion.study.records import RunRecord
from companion.study.spec import MAX_BEACONS, Study, load_study

log = logging.getLogger(__name__)

SPEC = "multi"


def with_beacons(study: Study, beacons: int) -> Study:
    """The study with every scenario drawing ``beacons`` targets."""
    if not 2 <= beacons <= MAX_BEACONS:
        raise ConfigError("--beacons", f"must be 2..{MAX_BEACONS}, got {beacons}")
    return dataclasses.replace(study, scenarios=tuple(dataclasses.replace(s, beacons=beacons)
                                                      for s in study.scenarios))


def multi_row(records: Iterable[RunRecord]) -> dict[str, Any]:
    """One row's statistics: ``mean_tf_s`` / ``median_tf_s`` until the last beacon is localized
    (t_max for a run where one was not), ``mean_first_s`` until the first (over the runs that
    localized one), ``max_eloc_tf_m`` the largest final error of any beacon of any run."""
    recs = list(records)
    if not recs:
        raise ValueError("no runs to summarize")
    tf = np.array([r.t_f_s for r in recs])
    first = np.array([math.nan if r.first_s is None else r.first_s for r in recs])
    etf = np.array([r.eloc_tf_m for r in recs])
    bound = np.array([r.bound_s for r in recs])
    ok = np.isfinite(first)

    def fin(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    return {
        "runs": len(recs),
        "beacons": int(recs[0].beacons),
        "all_localized": int(sum(r.localized for r in recs)),
        "mean_tf_s": float(np.mean(tf)),
        "median_tf_s": float(np.median(tf)),
        "mean_first_s": fin(float(np.mean(first[ok]))) if ok.any() else None,
        "max_eloc_tf_m": fin(float(np.max(etf))),
        "mean_eloc_tf_m": fin(float(np.mean(etf))),
        "mean_bound_s": float(np.mean(bound)),
        "ratio_mean_tf_over_bound": fin(float(np.mean(tf) / np.mean(bound))) if np.mean(bound) > 0 else None,
        "replans": int(sum(r.replans for r in recs)),
        "planner_failures": int(sum(r.planner_failures for r in recs)),
        "errors": int(sum(bool(r.error) for r in recs)),
        "not_all_localized_runs": [r.index for r in recs if not r.localized],
    }


def format_multi(results: dict[str, dict[str, Any]]) -> str:
    cols = ("row", "runs", "all localized", "mean t_f [s]", "median t_f", "mean first [s]",
            "max e_loc(t_f) [m]", "bound [s]", "t_f/bound")
    lines = [list(cols)]
    def n2(x: float | None, digits: int) -> str:
        return "n/a" if x is None else f"{x:.{digits}f}"

    for name, r in results.items():
        lines.append([name, str(r["runs"]), f"{r['all_localized']}/{r['runs']}", f"{r['mean_tf_s']:.1f}",
                      f"{r['median_tf_s']:.1f}", n2(r["mean_first_s"], 1), n2(r["max_eloc_tf_m"], 2),
                      f"{r['mean_bound_s']:.1f}", n2(r["ratio_mean_tf_over_bound"], 2)])
    widths = [max(len(x[i]) for x in lines) for i in range(len(cols))]
    out = []
    for k, x in enumerate(lines):
        out.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(x, widths,
                                                                                              strict=True))))
        if k == 0:
            out.append("  ".join("-" * w for w in widths))
    return "\n".join(out)


def plot_run(study: Study, out: Path) -> Path:
    """Run 0 of the first row flown again: its path, every beacon's estimates and truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from companion.config import replace_path
    from companion.study.multi_sim import simulate_multi

    run = next(r for r in study.run_list() if r.index == 0)
    targets = [run.target_ne_m, *run.more_targets_ne_m]
    cfg = study.run_config(run)
    res = simulate_multi(replace_path(cfg, "beacon.ids", list(range(len(targets)))), targets, run.sim_seed)
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    a = study.base.area
    ax.add_patch(plt.Rectangle((a.east_min_m, a.north_min_m), a.east_max_m - a.east_min_m,
                               a.north_max_m - a.north_min_m, fill=False, ls="--", color="0.6"))
    p = res.path_ne_m
    ax.plot(p[:, 1], p[:, 0], "-", color="tab:blue", lw=1.5, label="vehicle path")
    ax.plot(p[0, 1], p[0, 0], "o", color="tab:blue")
    colours = plt.get_cmap("tab10")
    for b in res.beacons:
        c = colours((b.beacon_id + 1) % 10)
        e = res.estimates_ne_m[:, b.beacon_id, :]
        ax.plot(e[:, 1], e[:, 0], ".", ms=2, color=c, alpha=0.4)
        ax.plot(b.target_ne_m[1], b.target_ne_m[0], "*", ms=13, color="red")
        if b.estimate_ne_m is not None:
            when = f"{b.time_to_localize_s:.0f} s" if b.time_to_localize_s is not None else "not localized"
            ax.plot(b.estimate_ne_m[1], b.estimate_ne_m[0], "P" if b.localized else "x", ms=10, color=c,
                    label=f"beacon {b.beacon_id}: {when}, error {b.error_m:.2f} m")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"{run.row}, run 0: {len(targets)} beacons, t_f {res.time_s:.1f} s", fontsize=10)
    fig.tight_layout()
    path = out / "fig_multi_path.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def multi_command(*, beacons: int | None, runs: int | None, seed: int | None, out: str | None,
                  workers: int | None, scheduler: str | None, dry_run: bool, config: str | None = None,
                  fresh: bool = False, progress: bool = True, echo: Callable[[str], None] = print) -> int:
    """``companion study multi``: 0 when every run finished without raising, 1 when some raised."""
    prog = "companion study multi"
    where = batch_where(prog, runs, seed, workers, scheduler)
    if where is None:
        return 2
    try:
        study = load_study(SPEC, config=config, default_config=DEFAULT_CONFIG, runs=runs, seed=seed)
        if beacons is not None:
            study = with_beacons(study, beacons)
    except ConfigError as exc:
        _err(prog, str(exc))
        return 2
    out_dir = study_out_dir(study, out)
    res = announce_and_fly(prog, study, out_dir, where, dry_run=dry_run, fresh=fresh, progress=progress,
                           echo=echo)
    if isinstance(res, int):
        return res
    table = [s.name for s in study.table_scenarios]
    results = {row.name: multi_row(r for r in res.records if r.variant == row.name and r.scenario in table)
               for row in study.rows}
    echo(f"{study.name}: {study.runs} runs a row, {study.scenarios[0].beacons} beacons, seed {study.seed}")
    echo(format_multi(results))
    names = list(results)
    if len(names) == 2 and results[names[1]]["mean_tf_s"] > 0:
        echo(f"mean t_f {names[0]} / {names[1]}: "
             f"{results[names[0]]['mean_tf_s'] / results[names[1]]['mean_tf_s']:.3f}")
    for line in failures_text(res):
        echo(line)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [write_results_json(results, out_dir / "results.json"),
             write_runs_csv(res.records, out_dir / "runs.csv")]
    info = {"study": study.name, "spec": None if study.source is None else str(study.source),
            "spec_hash": res.spec_hash, "seed": study.seed, "runs": study.runs,
            "beacons": study.scenarios[0].beacons, "missions": study.missions, "commit": git_commit(),
            "where": res.where.describe(), "workers": res.workers, "wall_time_s": res.wall_s,
            "runs_flown": res.flown, "runs_reused": res.reused, "timing": timing_summary(res.timings)}
    info_path = out_dir / "run_info.json"
    info_path.write_text(json.dumps(json_clean(info), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    paths.append(info_path)
    paths.append(plot_run(study, out_dir))
    echo(f"{study.missions} runs ({res.flown} flown now, {res.reused} already done) in {res.wall_s:.1f} s on "
         f"{res.where.describe()}; wrote " + ", ".join(str(p) for p in paths))
    return 1 if res.failures else 0
