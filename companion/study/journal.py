"""The results file of a batch (``runs.jsonl``): every finished run, one JSON line, as it completes.

The first line is a header naming the study, its :func:`~companion.study.spec.spec_hash` and
its seed; each further line is one run (``{"spec": hash, "run": [scenario, row, index],
"record": ..., "timing": ..., "figure": ..., "command": ...}``), written and flushed as soon as
the run is back. A batch started again in the same directory reads the file and runs only what
is missing; a file of another study (another hash) is refused, never mixed in. A line cut short
by a crash (the last one) is dropped and rewritten when its run is flown again.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import IO, Any

from companion.errors import CompanionError

log = logging.getLogger(__name__)

JOURNAL_NAME = "runs.jsonl"
FORMAT = "companion-study-results/1"


class JournalMismatch(CompanionError):
    """The directory holds the results of another study (or another seed), or an unreadable file."""


def _header_text(h: dict[str, Any]) -> str:
    return f"{h.get('study')!r} (seed {h.get('seed')}, spec {h.get('spec_hash')})"


class Journal:
    """An open results file: :meth:`entries` were there before, :meth:`append` adds one run."""

    def __init__(self, path: Path, header: dict[str, Any], entries: list[dict[str, Any]],
                 fh: IO[str]) -> None:
        self.path = path
        self.header = header
        self.entries = entries
        self._fh = fh

    @classmethod
    def open(cls, out_dir: Path, header: dict[str, Any], *, fresh: bool = False) -> Journal:
        """Open (or start) ``out_dir/runs.jsonl`` for the study of ``header``.

        ``header`` has at least ``study``, ``spec_hash`` and ``seed``; the file's must match
        on the hash, or :class:`JournalMismatch`. ``fresh`` starts over (the old file is
        renamed ``runs.jsonl.old``).
        """
        out_dir.mkdir(parents=True, exist_ok=True)
        path = out_dir / JOURNAL_NAME
        if fresh and path.exists():
            path.replace(path.with_name(JOURNAL_NAME + ".old"))
        entries: list[dict[str, Any]] = []
        if path.exists() and path.stat().st_size > 0:
            entries = cls._read(path, header)
            fh = path.open("a", encoding="utf-8")
        else:
            fh = path.open("w", encoding="utf-8")
            fh.write(json.dumps({"format": FORMAT, **header}, allow_nan=False) + "\n")
            fh.flush()
        return cls(path, header, entries, fh)

    @classmethod
    def peek(cls, out_dir: Path, header: dict[str, Any]) -> list[dict[str, Any]]:
        """The runs already in ``out_dir/runs.jsonl`` (none if there is no file), writing nothing."""
        path = out_dir / JOURNAL_NAME
        if not path.exists() or path.stat().st_size == 0:
            return []
        data = path.read_bytes()
        return cls._parse(path, data[:data.rfind(b"\n") + 1], header)

    @classmethod
    def _read(cls, path: Path, header: dict[str, Any]) -> list[dict[str, Any]]:
        data = path.read_bytes()
        if not data.endswith(b"\n"):  # the last line was cut short: drop it
            cut = data.rfind(b"\n") + 1
            log.warning("%s: dropping a partial last line (%d bytes); its run will be flown again",
                        path, len(data) - cut)
            with path.open("r+b") as fh:
                fh.truncate(cut)
            data = data[:cut]
        return cls._parse(path, data, header)

    @staticmethod
    def _parse(path: Path, data: bytes, header: dict[str, Any]) -> list[dict[str, Any]]:
        lines = data.decode("utf-8").splitlines()
        if not lines:
            raise JournalMismatch(f"{path} has no header line; remove it, or use another --out")
        try:
            head = json.loads(lines[0])
        except json.JSONDecodeError:
            head = None
        if not isinstance(head, dict) or head.get("format") != FORMAT:
            raise JournalMismatch(f"{path} is not the results file of a study; remove it, "
                                  "or use another --out")
        if head.get("spec_hash") != header["spec_hash"]:
            raise JournalMismatch(
                f"{path} holds the runs of study {_header_text(head)}, not of {_header_text(header)}: "
                "use another --out, or --fresh to start over")
        if header.get("commit") is not None and head.get("commit") != header["commit"]:
            log.warning("%s was started at commit %s, this is %s: its runs were flown by that code",
                        path, head.get("commit"), header.get("commit"))
        entries = []
        for n, line in enumerate(lines[1:], start=2):
            try:
                e = json.loads(line)
            except json.JSONDecodeError as exc:
                raise JournalMismatch(f"{path}, line {n}: not JSON ({exc.msg}); "
                                      "remove the line or the file") from None
            if not isinstance(e, dict) or e.get("spec") != header["spec_hash"] or "run" not in e:
                raise JournalMismatch(f"{path}, line {n}: not a run of spec {header['spec_hash']}")
            entries.append(e)
        return entries

    def append(self, entry: dict[str, Any]) -> None:
        """Write one run's line and flush it (it survives a kill of this process from now on)."""
        self._fh.write(json.dumps({"spec": self.header["spec_hash"], **entry}, allow_nan=False) + "\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()
