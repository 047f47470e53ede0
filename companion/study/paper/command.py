"""``companion paper``: run the batch, print the table, the checks and how to fly a failure again."""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from pathlib import Path

from companion.config.loader import load_config
from companion.study.command import (
    EXIT_INTERRUPTED,
    announce,
    as_printed,
    batch_where,
    failures_text,
    fly_batch,
)
from companion.study.engine import already_done
from companion.study.journal import JournalMismatch
from companion.study.outputs import git_commit
from companion.study.paper.design import PAPER_CONFIG, paper_deviations, paper_study
from companion.study.paper.outputs import write_outputs
from companion.study.paper.records import RunRecord
from companion.study.paper.runner import paper_batch, paper_outcome
from companion.study.paper.summary import claim_verdicts, format_table

log = logging.getLogger(__name__)

__all__ = ["EXIT_INTERRUPTED", "reproduce_command", "run_command"]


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
                out: str | None, progress: bool = True, scheduler: str | None = None, dry_run: bool = False,
                fresh: bool = False, echo: Callable[[str], None] = print) -> int:
    """``companion paper``: run, print the table (and the checks), write the files."""
    prog = "companion paper"
    where = batch_where(prog, runs, seed, workers, scheduler)
    if where is None:
        return 2
    cfg_path = config if config is not None else str(PAPER_CONFIG)
    base = load_config(cfg_path)
    for w in paper_deviations(base):
        log.warning("config differs from the paper's setup: %s", w)
    out_dir = Path(out if out is not None else ("out/paper_faithful" if faithful else "out/paper"))
    shown_cfg = cfg_path if config is not None else _display_path(PAPER_CONFIG)
    try:
        if dry_run:
            study = paper_study(base, runs=runs, seed=seed, faithful=faithful)
            announce(study, 0 if fresh else already_done(study, out_dir), out_dir, where, echo)
            return 0
        batch = paper_batch(base, runs=runs, seed=seed, faithful=faithful, out_dir=out_dir,
                            config_path=Path(cfg_path), fresh=fresh, commit=git_commit())
    except JournalMismatch as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    announce(batch.study, len(batch.done), out_dir, where, echo)
    res = fly_batch(prog, batch, where, progress=progress, desc="paper runs")
    if isinstance(res, int):
        return res
    outcome = paper_outcome(res, base, faithful=faithful)
    echo(format_table(outcome))
    for line in failures_text(res):
        echo(line)
    if not faithful:
        echo("")
        echo("The default planner against the paper's claims (thresholds for this planner; "
             "--faithful is not held to them):")
        for claim, verdict in claim_verdicts(outcome.results):
            echo(f"  {verdict:<13}  {claim}")
    failed = [r for r in outcome.records if not r.localized]
    if failed:
        echo("")
        echo(f"Not localized by t_max: {len(failed)} run(s); the first of each row, to fly again:")
        seen: set[tuple[str, str]] = set()
        for r in failed:
            if (r.scenario, r.variant) not in seen:
                seen.add((r.scenario, r.variant))
                cmd = as_printed(res.commands.get((r.scenario, r.variant, r.index))
                                 or reproduce_command(r, shown_cfg, faithful=faithful))
                echo(f"  {r.scenario}/{r.variant}/{r.index}: {cmd}")
    paths = write_outputs(outcome, out_dir, config_path=cfg_path)
    echo("")
    # the runs as the progress bar counted them: the table's and the figure pair's
    echo(f"{res.study.missions} runs ({len(res.records)} for the table, {len(res.figure_records)} for the "
         f"figures; {res.flown} flown now, {res.reused} already done) in {outcome.wall_s:.1f} s on "
         f"{res.where.describe()}; wrote " + ", ".join(str(p) for p in paths))
    return 0
