"""``companion study SPEC``: check a spec, fly what is missing wherever asked, print the table.

Also the parts ``companion paper`` shares: how many missions a study means and how many are
already done (:func:`announce`), and flying a batch with the interruptions a person meets
turned into one line and an exit status (:func:`fly_batch`): 130 after Ctrl-C, 1 when the
batch stopped (a pool broke, the scheduler went away), 2 when the cluster cannot be had or the
output directory holds another study. Everything finished is in ``DIR/runs.jsonl`` then, and
the same command flies only the rest.
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

from companion.errors import ConfigError
from companion.study.engine import Batch, BatchAborted, StudyOutcome, already_done, table_order
from companion.study.journal import JOURNAL_NAME, JournalMismatch
from companion.study.outputs import REPO, git_commit, write_study_outputs
from companion.study.pool import ClusterUnavailable, Where, parse_where
from companion.study.records import RunRecord
from companion.study.spec import Study, load_study
from companion.study.summary import Results, format_rows, format_rss_rows, summarize_table

log = logging.getLogger(__name__)

DEFAULT_CONFIG = REPO / "configs" / "default.yaml"
EXIT_INTERRUPTED = 130
MAX_FAILURES_SHOWN = 10


def _err(prog: str, msg: str) -> None:
    print(f"{prog}: {msg}", file=sys.stderr)


def batch_where(prog: str, runs: int | None, seed: int | None, workers: int | None,
                scheduler: str | None) -> Where | None:
    """Where a batch runs, from its command-line options; None (the reason on stderr) when
    ``--runs``, ``--seed``, ``--workers`` or ``--scheduler`` is refused."""
    for name, value, least in (("--runs", runs, 1), ("--seed", seed, 0)):
        if value is not None and value < least:
            _err(prog, f"{name} must be >= {least}, got {value}")
            return None
    try:
        return parse_where(workers, scheduler, os.cpu_count() or 1)
    except ValueError as exc:
        _err(prog, str(exc))
        return None


def missions_text(study: Study) -> str:
    """``202 missions = 2 rows x (A 50 + B 50 + F 1 runs)``."""
    per = " + ".join(f"{s.name} {study.runs_of(s)}" for s in study.scenarios)
    return f"{study.missions} missions = {len(study.rows)} row(s) x ({per} runs)"


def announce(study: Study, done: int, out_dir: Path | None, where: Where,
             echo: Callable[[str], None]) -> None:
    """Say what the study means, how much of it is done and where the rest will run."""
    echo(f"{study.name}: {missions_text(study)}, seed {study.seed}")
    where_to = f" on {where.describe()}" if done < study.missions else ""
    echo(f"{done} runs already done, {study.missions - done} to run{where_to}"
         + (f" (results in {out_dir / JOURNAL_NAME})" if out_dir is not None else ""))


def fly_batch(prog: str, batch: Batch, where: Where, *, progress: bool, desc: str | None = None,
              mp_context: str = "spawn") -> StudyOutcome | int:
    """Fly the batch; its outcome, or the exit status after one line saying why it stopped."""
    try:
        return batch.run(where, progress=progress, desc=desc, mp_context=mp_context)
    except KeyboardInterrupt:
        rest = len(batch.runs) - len(batch.done)
        where_kept = f"in {batch.journal.path}" if batch.journal is not None else "nowhere (no --out)"
        _err(prog, f"interrupted: {len(batch.done)} of {len(batch.runs)} runs are kept {where_kept}; "
                   f"the same command flies the {rest} others")
        return EXIT_INTERRUPTED
    except BatchAborted as exc:
        _err(prog, f"{exc}; {len(batch.done)} of {len(batch.runs)} runs are kept; "
                   "the same command flies the rest")
        return 1
    except ClusterUnavailable as exc:
        _err(prog, str(exc))
        return 2
    finally:
        batch.close()


def companion_command() -> str:
    """How to start the ``companion`` command from here, as it will run when pasted: its name
    when it is on PATH, else this interpreter's console script (``.venv/bin/companion``), else
    ``python -m companion``."""
    found = shutil.which("companion")
    if found is not None and Path(found).resolve() == (Path(sys.executable).parent / "companion").resolve():
        return "companion"
    script = Path(sys.executable).parent / "companion"
    if script.exists():
        return _shown(script)
    return f"{_shown(Path(sys.executable))} -m companion"


def _shown(p: Path) -> str:
    try:
        return str(p.relative_to(Path.cwd()))
    except ValueError:
        return str(p)


def as_printed(command: str) -> str:
    """A ``companion ...`` command line with the command as :func:`companion_command` starts it."""
    head, sep, rest = command.partition(" ")
    return f"{companion_command()}{sep}{rest}" if head == "companion" else command


def failures_text(outcome: StudyOutcome) -> list[str]:
    if not outcome.failures:
        return []
    lines = [f"{len(outcome.failures)} run(s) raised (recorded with their error; the batch went on); "
             "to fly one again:"]
    for e in outcome.failures[:MAX_FAILURES_SHOWN]:
        r = e.record
        lines.append(f"  {r.scenario}/{r.variant}/{r.index}: {r.error}")
        if e.command:
            lines.append(f"    {as_printed(e.command)}")
    if len(outcome.failures) > MAX_FAILURES_SHOWN:
        lines.append(f"  ... and {len(outcome.failures) - MAX_FAILURES_SHOWN} more in run_info.json")
    return lines


def radius_of(study: Study) -> Callable[[RunRecord], float]:
    """Each run's r_t (``termination.radius_m``), by its record: its row's, unless its scenario sets it."""
    runs = {r.key: r for r in study.run_list()}

    def radius(rec: RunRecord) -> float:
        run = runs[(rec.scenario, rec.variant, rec.index)]
        if any(k.startswith("termination") for k, _ in run.sets):
            return study.run_config(run).termination.radius_m
        return study.row(run.row).config.termination.radius_m

    return radius


def study_results(outcome: StudyOutcome) -> Results:
    """``results.json`` of a batch: the statistics of the study's table."""
    return summarize_table(outcome.study.table, outcome.records, radius_of(outcome.study))


def format_results(study: Study, results: Results) -> str:
    """The table printed at the end of a batch."""
    fmt_rows = format_rss_rows if study.table == "rss" else format_rows
    return fmt_rows(table_order(study), results)


def study_out_dir(study: Study, out: str | None) -> Path:
    """``--out``, or out/study/<study>."""
    return Path(out) if out is not None else Path("out") / "study" / study.name


def announce_and_fly(prog: str, study: Study, out_dir: Path, where: Where, *, dry_run: bool, fresh: bool,
                     progress: bool, echo: Callable[[str], None]) -> StudyOutcome | int:
    """Say what the batch means and how much of it is done; with ``dry_run`` stop there (0),
    otherwise fly what is missing: its outcome, or the exit status after one line saying why not."""
    try:
        if dry_run:
            announce(study, 0 if fresh else already_done(study, out_dir), out_dir, where, echo)
            return 0
        batch = Batch(study, out_dir, fresh=fresh, commit=git_commit())
        announce(study, len(batch.done), out_dir, where, echo)
    except JournalMismatch as exc:
        _err(prog, str(exc))
        return 2
    return fly_batch(prog, batch, where, progress=progress)


def study_command(*, spec: str, runs: int | None, seed: int | None, out: str | None, workers: int | None,
                  scheduler: str | None, dry_run: bool, config: str | None = None, fresh: bool = False,
                  progress: bool = True, echo: Callable[[str], None] = print) -> int:
    """``companion study``: 0 when every run finished without raising, 1 when some raised."""
    prog = "companion study"
    where = batch_where(prog, runs, seed, workers, scheduler)
    if where is None:
        return 2
    try:
        study = load_study(spec, config=config, default_config=DEFAULT_CONFIG, runs=runs, seed=seed)
    except ConfigError as exc:
        _err(prog, f"{spec}: {exc}")
        return 2
    out_dir = study_out_dir(study, out)
    res = announce_and_fly(prog, study, out_dir, where, dry_run=dry_run, fresh=fresh, progress=progress,
                           echo=echo)
    if isinstance(res, int):
        return res
    results = study_results(res)
    echo(f"{study.name}: {study.runs} runs per scenario and row, seed {study.seed}"
         + (f" ({study.description})" if study.description else ""))
    echo(format_results(study, results))
    for line in failures_text(res):
        echo(line)
    paths = write_study_outputs(res, results, out_dir)
    echo(f"{study.missions} runs ({res.flown} flown now, {res.reused} already done) in {res.wall_s:.1f} s on "
         f"{res.where.describe()}; wrote " + ", ".join(str(p) for p in paths))
    return 1 if res.failures else 0
