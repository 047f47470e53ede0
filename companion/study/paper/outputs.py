"""The files of a batch: ``results.json``, ``runs.csv``, ``run_info.json`` and the figures.

``results.json`` and ``runs.csv`` hold only what the seed determines, so two batches with the
same seed and configuration write them byte for byte the same; wall-clock figures, the commit
and the checks go to ``run_info.json``.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
from collections.abc import Sequence
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np

from companion.study.figures import write_figures
from companion.study.paper.design import PAPER_CONFIG, SCENARIOS, SIGMA_FLOOR_M, VARIANTS
from companion.study.paper.records import PaperOutcome, RunRecord
from companion.study.paper.summary import check_claims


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
        written.extend(write_figures(outcome.figure_runs, out_dir, outcome.area_ne_m))
    return written
