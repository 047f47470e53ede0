"""The files of a batch of the paper's study: ``results.json``, ``runs.csv``, ``run_info.json``, figures.

``results.json`` and ``runs.csv`` are written by the engine's writers
(:mod:`companion.study.outputs`): they hold only what the seed determines, so two batches with
the same seed and configuration write them byte for byte the same; wall-clock figures, the
commit and the checks go to ``run_info.json``.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

from companion.study.figures import write_figures
from companion.study.outputs import git_commit, json_clean, timing_summary, write_results_json, write_runs_csv
from companion.study.paper.design import SCENARIOS, VARIANTS
from companion.study.paper.records import PaperOutcome
from companion.study.paper.summary import check_claims


def write_outputs(outcome: PaperOutcome, out_dir: Path, *, config_path: str | None = None,
                  figures: bool = True) -> list[Path]:
    """``results.json`` and ``runs.csv`` (deterministic), ``run_info.json`` (timing) and figures."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [write_results_json(outcome.results, out_dir / "results.json"),
               write_runs_csv(outcome.records, out_dir / "runs.csv")]
    info: dict[str, Any] = {
        "runs_per_row": outcome.runs, "seed": outcome.seed, "faithful": outcome.faithful,
        "workers": outcome.workers, "where": outcome.where, "runs_reused": outcome.reused,
        "wall_time_s": outcome.wall_s, "config": config_path,
        "commit": git_commit(), "sigma_floor_m": outcome.sigma_floor_m,
        "figure_pair": [asdict(r) for r in outcome.figure_records],
        "config_deviations_from_paper": list(outcome.config_warnings),
        "timing": timing_summary(outcome.timings),
        "failures": [{"run": [e.record.scenario, e.record.variant, e.record.index], "error": e.record.error,
                      "command": e.command} for e in outcome.failures],
        "checks": [{"claim": c, "holds": ok} for c, ok in check_claims(outcome.results)]
        if not outcome.faithful and set(outcome.results) == set(SCENARIOS) else [],
    }
    info_path = out_dir / "run_info.json"
    info_path.write_text(json.dumps(json_clean(info), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    written.append(info_path)
    if figures and len(outcome.figure_runs) == len(VARIANTS):
        written.extend(write_figures(outcome.figure_runs, out_dir, outcome.area_ne_m))
    return written


__all__ = ["git_commit", "write_outputs"]
