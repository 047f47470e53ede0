"""The batch engine: one study, its missing runs flown wherever asked, every run kept as it lands.

:func:`open_batch` expands a :class:`~companion.study.spec.Study` into its runs and reads what
an earlier batch in the same directory already finished (:mod:`companion.study.journal`);
:meth:`Batch.run` flies the rest on an executor (:mod:`companion.study.pool`: this process, a
local pool or a Dask cluster, the same loop for each), appends each run to the results file
as it returns, and gives a :class:`StudyOutcome` in table order, whatever order the runs
finished in and whoever flew them.

A run whose simulation raises is recorded with its error and the ``companion sim`` command
that flies it again, and the batch goes on. A worker lost on Dask is Dask's to reschedule; a
task that Dask gives up on (it killed its workers) is recorded like a run that raised. A pool
that breaks or a scheduler that goes away stops the batch (:class:`BatchAborted`): what
finished is in the results file, and the same command finishes the rest.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from companion.config import Config, as_dict, replace_path
from companion.errors import CompanionError
from companion.study.figures import FigureRun
from companion.study.journal import Journal
from companion.study.pool import Where, completed, open_executor
from companion.study.records import (
    RunRecord,
    RunTiming,
    figure_from_json,
    figure_to_json,
    record_from_json,
    record_to_json,
    timing_from_json,
    timing_to_json,
)
from companion.study.spec import Run, Study, spec_hash
from companion.study.worker import RunOutput, StudyRunner, error_record, fly, run_config

log = logging.getLogger(__name__)

Key = tuple[str, str, int]


class BatchAborted(CompanionError):
    """The batch stopped before its end (a pool broke, the scheduler went away); what finished is kept."""


@dataclass(frozen=True, slots=True)
class Entry:
    """One finished run: its record, its timing, its time series (figure runs), how to fly it again."""

    record: RunRecord
    timing: RunTiming
    figure: FigureRun | None
    command: str

    def to_json(self) -> dict[str, Any]:
        r = self.record
        return {"run": [r.scenario, r.variant, r.index], "record": record_to_json(r),
                "timing": timing_to_json(self.timing),
                "figure": None if self.figure is None else figure_to_json(self.figure),
                "command": self.command}

    @staticmethod
    def from_json(d: dict[str, Any]) -> Entry:
        rec = record_from_json(d["record"])
        fig = d.get("figure")
        return Entry(rec, timing_from_json(rec, d["timing"]), None if fig is None else figure_from_json(fig),
                     str(d.get("command", "")))


@dataclass(frozen=True, slots=True)
class StudyOutcome:
    """What a batch produced: every run of the study, in table order."""

    study: Study
    spec_hash: str
    records: tuple[RunRecord, ...]  # the table's runs: scenario, row, index
    timings: tuple[RunTiming, ...]
    figure_records: tuple[RunRecord, ...]  # the runs of figure scenarios
    figure_runs: dict[str, dict[str, FigureRun]]  # scenario -> row -> time series
    failures: tuple[Entry, ...]  # runs that raised, with their command lines
    reused: int  # runs read from the results file
    flown: int  # runs flown by this batch
    wall_s: float
    where: Where
    workers: int  # how many ran at once
    out_dir: Path | None
    commands: dict[Key, str] = field(default_factory=dict)


# ------------------------------------------------------------------------------ command lines


def _display(p: Path) -> str:
    """``p`` relative to the working directory when it lies below it."""
    try:
        return str(p.resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(p)


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=+-]+", "_", name).strip("_") or "row"


def row_commands(study: Study, out_dir: Path | None) -> dict[str, tuple[str, str]]:
    """Per row, ``(--config PATH, flags)`` of the ``companion sim`` command that flies its runs.

    ``companion sim`` takes a config file and ``--no-fim``/``--faithful``: where those flags on
    the study's config file give the row's configuration, they are used; otherwise the row's
    configuration is written to ``out_dir/configs/<row>.yaml`` and the command points at it.
    """
    out: dict[str, tuple[str, str]] = {}
    src = study.source_config
    for row in study.rows:
        cfg = row.config
        flags = ""
        cand = src
        if not cfg.planner.fim and src.planner.fim:
            flags += " --no-fim"
            cand = replace_path(cand, "planner.fim", False)
        if cfg.planner.faithful and not src.planner.faithful:
            flags += " --faithful"
            cand = replace_path(cand, "planner.faithful", True)
        # sigma is given on the command line for every run; compare the rest
        same = replace_path(cand, "measurement.sigma_m", cfg.measurement.sigma_m) == cfg
        if same and study.config_path is not None:
            out[row.name] = (_display(study.config_path), flags)
        elif out_dir is not None:
            path = out_dir / "configs" / f"{_slug(row.name)}.yaml"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(yaml.safe_dump(as_dict(cfg), sort_keys=False), encoding="utf-8")
            out[row.name] = (_display(path), "")
        else:
            out[row.name] = ("", "")
    return out


def sim_command(run: Run, cfg: Config, config_and_flags: tuple[str, str]) -> str:
    """The ``companion sim`` command that flies ``run`` again, exactly (empty if no config file for it)."""
    path, flags = config_and_flags
    if not path:
        return ""
    targets = "".join(f" --target={n!r},{e!r}" for n, e in (run.target_ne_m, *run.more_targets_ne_m))
    sets = "".join(f" --set {k}={_yaml_value(v)}" for k, v in run.sets)
    return (f"companion sim --config {path}{targets} --sigma {cfg.measurement.sigma_m!r} "
            f"--seed {run.sim_seed}{flags}{sets}")


def _yaml_value(v: Any) -> str:
    """A value as ``--set`` reads it (YAML): floats exactly, None as null."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


# ------------------------------------------------------------------------------ the batch


class Batch:
    """A study's runs, those already finished (read from ``out_dir``), and the means to fly the rest."""

    def __init__(self, study: Study, out_dir: Path | None, *, fresh: bool = False, commit: str | None = None,
                 start_order: Callable[[Run], Any] | None = None) -> None:
        self.study = study
        self.out_dir = out_dir
        self.spec_hash = spec_hash(study)
        self.runs = study.run_list()
        self.start_order = start_order
        self.journal: Journal | None = None
        self.done: dict[Key, Entry] = {}
        wanted = {r.key for r in self.runs}
        if out_dir is not None:
            header = {"study": study.name, "spec_hash": self.spec_hash, "seed": study.seed, "commit": commit}
            self.journal = Journal.open(out_dir, header, fresh=fresh)
            for e in self.journal.entries:
                key = (str(e["run"][0]), str(e["run"][1]), int(e["run"][2]))
                if key in wanted and key not in self.done:  # a run of a larger --runs is kept, not used
                    self.done[key] = Entry.from_json(e)
        self._commands = row_commands(study, out_dir)

    @property
    def todo(self) -> list[Run]:
        return [r for r in self.runs if r.key not in self.done]

    def command(self, run: Run) -> str:
        return sim_command(run, self.study.run_config(run), self._commands[run.row])

    def close(self) -> None:
        if self.journal is not None:
            self.journal.close()

    def _entry(self, run: Run, fut: cf.Future[RunOutput]) -> Entry:
        if fut.cancelled():  # not by us: the executor dropped it (a Dask client that lost its scheduler)
            raise BatchAborted(f"the batch stopped: run {run.scenario}/{run.row}/{run.index} was cancelled "
                               "by the executor (the scheduler gone?)")
        exc = fut.exception()
        if exc is None:
            rec, timing, fig = fut.result()
            return Entry(rec, timing, fig, self.command(run))
        if type(exc).__name__ == "KilledWorker":  # Dask gave up on the task: it killed its workers
            log.error("run %s/%s/%d: %s", run.scenario, run.row, run.index, exc)
            cfg = self.study.run_config(run)
            rec = error_record(run, cfg, f"{type(exc).__name__}: {exc}")
            return Entry(rec, RunTiming(run.scenario, run.row, run.index, 0.0, ()), None, self.command(run))
        raise BatchAborted(f"the batch stopped: {type(exc).__name__}: {exc}") from exc

    def run(self, where: Where, *, progress: bool = True, mp_context: str = "spawn",
            on_result: Callable[[Entry], None] | None = None, desc: str | None = None) -> StudyOutcome:
        """Fly the missing runs on ``where``; every run of the study in the outcome.

        ``on_result`` is called with each run as it is recorded (after it is in the results
        file). A KeyboardInterrupt stops the batch; what finished is kept.
        """
        from tqdm import tqdm

        todo = self.todo
        if self.start_order is not None:
            todo.sort(key=self.start_order)
        reused = len(self.done)
        row_cfgs = {r.name: r.config for r in self.study.rows}
        runner = StudyRunner(self.spec_hash, row_cfgs)
        n_failed = sum(bool(e.record.error) for e in self.done.values())
        bar = tqdm(total=len(self.runs), initial=reused, desc=desc or self.study.name, unit="run",
                   file=sys.stderr, disable=not progress or not todo, dynamic_ncols=True)
        bar.set_postfix_str(f"failed {n_failed}", refresh=False)
        t0 = time.perf_counter()
        slots = where.workers
        try:
            if todo:
                with open_executor(where, mp_context=mp_context) as opened:
                    slots = opened.slots
                    for run, fut in completed(opened.executor, fly, todo, lambda r: (runner, r),
                                              window=opened.window):
                        entry = self._entry(run, fut)
                        self.done[run.key] = entry
                        if self.journal is not None:
                            self.journal.append(entry.to_json())
                        if entry.record.error:
                            n_failed += 1
                            log.warning("run %s/%s/%d raised (%s); to fly it again: %s", run.scenario,
                                        run.row, run.index, entry.record.error, entry.command)
                        bar.set_postfix_str(f"failed {n_failed}", refresh=False)
                        bar.update(1)
                        if on_result is not None:
                            on_result(entry)
        finally:
            bar.close()
        wall = time.perf_counter() - t0
        return self._outcome(where, slots, reused, len(todo), wall)

    def _outcome(self, where: Where, slots: int, reused: int, flown: int, wall: float) -> StudyOutcome:
        entries = [self.done[r.key] for r in self.runs]
        table = [e for e, r in zip(entries, self.runs, strict=True) if not r.figures]
        figs = [e for e, r in zip(entries, self.runs, strict=True) if r.figures]
        fig_runs: dict[str, dict[str, FigureRun]] = {}
        for e in figs:
            if e.figure is not None:
                fig_runs.setdefault(e.record.scenario, {})[e.record.variant] = e.figure
        return StudyOutcome(
            self.study, self.spec_hash, tuple(e.record for e in table), tuple(e.timing for e in table),
            tuple(e.record for e in figs), fig_runs, tuple(e for e in entries if e.record.error), reused,
            flown, wall, where, slots, self.out_dir,
            {r.key: e.command for r, e in zip(self.runs, entries, strict=True)})


def run_study(study: Study, where: Where, *, out_dir: Path | None = None, progress: bool = False,
              fresh: bool = False, commit: str | None = None, start_order: Callable[[Run], Any] | None = None,
              on_result: Callable[[Entry], None] | None = None, mp_context: str = "spawn") -> StudyOutcome:
    """Open a batch of ``study`` (in ``out_dir`` if given) and fly what is missing."""
    batch = Batch(study, out_dir, fresh=fresh, commit=commit, start_order=start_order)
    try:
        return batch.run(where, progress=progress, on_result=on_result, mp_context=mp_context)
    finally:
        batch.close()


def already_done(study: Study, out_dir: Path) -> int:
    """How many of the study's runs the results file in ``out_dir`` holds (nothing is written)."""
    header = {"study": study.name, "spec_hash": spec_hash(study), "seed": study.seed}
    wanted = {r.key for r in study.run_list()}
    return len({(str(e["run"][0]), str(e["run"][1]), int(e["run"][2])) for e in Journal.peek(out_dir, header)}
               & wanted)


def table_order(study: Study) -> Sequence[tuple[str, str]]:
    """The (scenario, row) lines of the study's table, in the spec's order."""
    return [(s.name, r.name) for s in study.table_scenarios for r in study.rows]


__all__ = ["Batch", "BatchAborted", "Entry", "StudyOutcome", "already_done", "row_commands", "run_config",
           "run_study", "sim_command", "table_order"]
