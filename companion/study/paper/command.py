"""``companion paper``: run the batch, print the table, the checks and how to fly a failure again."""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path

from companion.config.loader import load_config
from companion.study.paper.design import PAPER_CONFIG, paper_deviations
from companion.study.paper.outputs import write_outputs
from companion.study.paper.records import RunRecord
from companion.study.paper.runner import run_paper
from companion.study.paper.summary import check_claims, format_table

log = logging.getLogger(__name__)


def reproduce_command(rec: RunRecord, config_path: str, *, faithful: bool) -> str:
    """The ``companion sim`` command that flies one run of the table again, exactly."""
    flags = (" --no-fim" if rec.variant == "nofim" else "") + (" --faithful" if faithful else "")
    return (f"companion sim --config {config_path} --target={rec.target_north_m!r},{rec.target_east_m!r} "
            f"--sigma {rec.sigma_m!r} --seed {rec.sim_seed}{flags}")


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
