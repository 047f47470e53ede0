"""The files of a batch: ``results.json``, ``runs.csv``, ``run_info.json`` and the figures.

``results.json`` and ``runs.csv`` hold only what the seed determines, so two batches of the
same study write them byte for byte the same, whatever flew them and in whatever order;
wall-clock figures, the commit, where it ran and the failures go to ``run_info.json``.
``results.json`` is ``{scenario: {row: statistics}}`` with names in sorted order; ``runs.csv``
has one line per run in table order (scenario, row, index as in the spec).
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
from collections.abc import Iterable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from companion.study.engine import StudyOutcome
from companion.study.figures import FIGURE_FILES, plot_tf_by_row, plot_tf_vs_bound, write_figures
from companion.study.records import RunRecord, RunTiming, csv_columns, csv_row
from companion.study.spec import SameAs

REPO = Path(__file__).resolve().parents[2]


def git_commit(repo: Path = REPO) -> str | None:
    """The commit the code was run from (with ``-dirty`` if the tree has changes), if known."""
    try:
        rev = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return rev + ("-dirty" if dirty else "")


def json_clean(x: Any) -> Any:
    """NaN and infinities as null (JSON has neither)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: json_clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_clean(v) for v in x]
    return x


def percentiles(x: Sequence[float], scale: float = 1.0) -> dict[str, float | None]:
    if not x:
        return {"median": None, "p95": None, "max": None}
    a = np.asarray(x) * scale
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(np.max(a))}


def write_results_json(results: dict[str, dict[str, dict[str, Any]]], path: Path) -> Path:
    path.write_text(json.dumps(results, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def write_runs_csv(records: Iterable[RunRecord], path: Path, table: str = "default") -> Path:
    """One line per record (:func:`~companion.study.records.csv_columns` of the table); floats as ``repr``."""
    recs = list(records)
    names = csv_columns(table, recs)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=names, lineterminator="\n")
        w.writeheader()
        for r in recs:
            w.writerow(csv_row(r, names))
    return path


def timing_summary(timings: Iterable[RunTiming]) -> dict[str, dict[str, dict[str, Any]]]:
    """Solve-time and per-run wall-time percentiles per scenario and row (sorted names)."""
    groups: dict[str, dict[str, list[RunTiming]]] = {}
    for t in timings:
        groups.setdefault(t.scenario, {}).setdefault(t.variant, []).append(t)
    return {s: {v: {"solve_time_ms": percentiles([x for t in ts for x in t.solve_times_s], 1e3),
                    "run_wall_s": percentiles([t.wall_s for t in ts])}
                for v, ts in sorted(groups[s].items())} for s in sorted(groups)}


def write_study_outputs(outcome: StudyOutcome, results: dict[str, dict[str, dict[str, Any]]], out_dir: Path,
                        *, figures: bool = True) -> list[Path]:
    """``results.json``, ``runs.csv``, ``run_info.json``, and the figures of the study."""
    study = outcome.study
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [write_results_json(results, out_dir / "results.json"),
               write_runs_csv(outcome.records, out_dir / "runs.csv", study.table)]
    info = {
        "study": study.name, "description": study.description,
        "spec": None if study.source is None else str(study.source), "spec_hash": outcome.spec_hash,
        "seed": study.seed, "runs": study.runs, "missions": study.missions,
        "config": None if study.config_path is None else str(study.config_path), "commit": git_commit(),
        "overrides": {k: v for k, v in study.overrides},
        "rows": {r.name: {k: v for k, v in r.overrides} for r in study.rows},
        "scenarios": {s.name: {"overrides": {k: {"same_as": v.key} if isinstance(v, SameAs) else v
                                             for k, v in s.overrides},
                               "draws": {k: v if isinstance(v, float) else {"uniform": [v.lo, v.hi]}
                                         for k, v in s.draws},
                               "paired_with": s.paired_with}
                      for s in study.scenarios if s.overrides or s.draws or s.paired_with},
        "where": outcome.where.describe(), "workers": outcome.workers, "wall_time_s": outcome.wall_s,
        "runs_flown": outcome.flown, "runs_reused": outcome.reused,
        "timing": timing_summary(outcome.timings),
        "failures": [{"run": [e.record.scenario, e.record.variant, e.record.index], "error": e.record.error,
                      "command": e.command} for e in outcome.failures],
        "figure_runs": [asdict(r) for r in outcome.figure_records],
    }
    info_path = out_dir / "run_info.json"
    info_path.write_text(json.dumps(json_clean(info), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    written.append(info_path)
    if figures:
        a = study.base.area
        area = (a.north_min_m, a.north_max_m, a.east_min_m, a.east_max_m)
        for k, (scenario, pair) in enumerate(sorted(outcome.figure_runs.items())):
            fig_dir = out_dir if k == 0 and len(outcome.figure_runs) == 1 else out_dir / f"figures_{scenario}"
            if len(pair) == len(study.rows):
                written.extend(write_figures(pair, fig_dir, area))
        rows, scenarios = [r.name for r in study.rows], [s.name for s in study.table_scenarios]
        written.append(plot_tf_by_row(outcome.records, rows, scenarios, out_dir / "fig_tf_by_row.png"))
        if study.table == "rss":
            written.append(plot_tf_vs_bound(outcome.records, rows, scenarios,
                                            out_dir / "fig_tf_vs_bound.png"))
    return written


__all__ = ["FIGURE_FILES", "git_commit", "json_clean", "percentiles", "timing_summary", "write_results_json",
           "write_runs_csv", "write_study_outputs"]
