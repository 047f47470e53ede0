"""Flight recording: a tlog of every MAVLink frame and a JSON-lines event log.

tlog format (MAVProxy/QGroundControl, read by ``pymavlink.mavutil.mavlink_connection`` and
mavlogdump): for each frame, an 8-byte big-endian timestamp in microseconds since the epoch, then
the raw frame bytes. Frames of both directions go in one file, in the order they were seen.

Durability: each frame (each JSON line) is handed to the OS with one unbuffered ``write``, so a
``kill -9`` of the companion loses nothing already written (the page cache survives the process);
``fsync_interval_s`` additionally forces data to the disk at most that often, against power loss.
The writes are made by a thread of each file, so the event loop never waits on the disk.
"""

from __future__ import annotations

import atexit
import dataclasses
import enum
import io
import json
import logging
import math
import os
import queue
import struct
import threading
import time
import weakref
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from companion.errors import InputError

log = logging.getLogger(__name__)

_STAMP = struct.Struct(">Q")
_STX_V1 = 0xFE
_STX_V2 = 0xFD
_SIGNATURE_LEN = 13


class _Durable:
    """An unbuffered binary file written by its own thread, with an optional fsync interval.

    :meth:`write` only queues the bytes, so the caller (the event loop) never waits on the
    disk: a write(2) into the page cache can block for 100 ms or more while the kernel
    throttles a writer under write-back pressure (measured: one 88-116 ms setpoint gap per
    mission while another process wrote to the same disk, none with the logs on tmpfs), and on
    an SD card for much longer. The thread hands each item to the OS with one unbuffered write,
    in order, normally within microseconds, so a ``kill -9`` loses at most what was still queued.
    """

    def __init__(self, path: Path, fsync_interval_s: float | None, clock: Callable[[], float]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file: io.RawIOBase = open(path, "ab", buffering=0)  # noqa: SIM115 - closed in close()
        self._fsync_interval_s = fsync_interval_s
        self._clock = clock
        self._last_sync = clock()
        self._queue: queue.Queue[bytes | None] = queue.Queue()
        self._closed = False
        self.failed_writes = 0
        self._thread = threading.Thread(target=self._run, name=f"recorder:{path.name}", daemon=True)
        self._thread.start()
        _OPEN.add(self)

    def write(self, data: bytes) -> None:
        """Queue ``data``; never blocks. Ignored (and logged) after :meth:`close`."""
        if self._closed:
            log.warning("%s: write after close ignored", self.path)
            return
        self._queue.put_nowait(bytes(data))

    def flush(self) -> None:
        """Wait until everything queued so far has been handed to the OS."""
        self._queue.join()

    def _run(self) -> None:
        while True:
            data = self._queue.get()
            try:
                if data is None:
                    return
                self._write_now(data)
            finally:
                self._queue.task_done()

    def _write_now(self, data: bytes) -> None:
        try:
            view = memoryview(data)
            while view:  # raw writes may be partial
                written = self._file.write(view)
                view = view[written or 0 :]
            interval = self._fsync_interval_s
            if interval is not None and self._clock() - self._last_sync >= interval:
                self.sync()
        except (OSError, ValueError) as exc:  # disk full, I/O error: keep flying, say so once
            self.failed_writes += 1
            if self.failed_writes == 1:
                log.error("%s: recording failed (%s); later failures are counted only", self.path, exc)

    def sync(self) -> None:
        os.fsync(self._file.fileno())
        self._last_sync = self._clock()

    def close(self) -> None:
        """Write out what is queued, then close the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._queue.put_nowait(None)
        self._thread.join()
        _OPEN.discard(self)
        if not self._file.closed:
            if self._fsync_interval_s is not None:
                try:
                    self.sync()
                except OSError as exc:
                    log.error("%s: final fsync failed (%s)", self.path, exc)
            self._file.close()
        if self.failed_writes:
            log.error("%s: %d writes failed", self.path, self.failed_writes)


_OPEN: weakref.WeakSet[_Durable] = weakref.WeakSet()
"""Recordings not closed yet: written out at interpreter exit (the writer threads are daemons)."""


@atexit.register
def _close_open_recordings() -> None:
    for out in list(_OPEN):
        out.close()


class TlogWriter:
    """Append MAVLink frames to a tlog. ``on_frame`` matches the endpoint's recording hook."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        fsync_interval_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._out = _Durable(Path(path), fsync_interval_s, clock)
        self.frames = 0

    @property
    def path(self) -> Path:
        return self._out.path

    def write(self, raw: bytes, time_s: float) -> None:
        """Record one frame seen at ``time_s`` (seconds since the epoch)."""
        if not math.isfinite(time_s) or time_s < 0:
            raise ValueError(f"tlog time must be finite and >= 0, got {time_s!r}")
        self._out.write(_STAMP.pack(int(round(time_s * 1e6))) + bytes(raw))
        self.frames += 1

    def on_frame(self, direction: str, raw: bytes, time_s: float) -> None:
        """Endpoint hook: both directions go into the one file (tlogs carry no direction)."""
        del direction
        self.write(raw, time_s)

    def flush(self) -> None:
        """Wait until every frame written so far is in the file."""
        self._out.flush()

    def close(self) -> None:
        self._out.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _frame_length(data: bytes, pos: int) -> int | None:
    """Length of the MAVLink frame starting at ``pos``, or None if the header is incomplete."""
    if pos + 3 > len(data):
        return None
    stx = data[pos]
    if stx == _STX_V2:
        return data[pos + 1] + 12 + (_SIGNATURE_LEN if data[pos + 2] & 0x01 else 0)
    if stx == _STX_V1:
        return data[pos + 1] + 8
    raise InputError(f"no MAVLink start-of-frame at byte {pos} (found 0x{stx:02x})")


def tlog_frames(path: str | os.PathLike[str]) -> Iterator[tuple[float, bytes]]:
    """Yield ``(timestamp_s, raw_frame)`` for each record of a tlog.

    A truncated last record (a recording cut short) ends the iteration with a warning; anything
    else that is not a tlog raises :class:`InputError` with the byte offset.
    """
    data = Path(path).read_bytes()
    pos = 0
    n = len(data)
    while pos < n:
        if pos + 8 > n:
            log.warning("%s: truncated timestamp at byte %d, stopping", path, pos)
            return
        (stamp_us,) = _STAMP.unpack_from(data, pos)
        length = _frame_length(data, pos + 8)
        if length is None or pos + 8 + length > n:
            log.warning("%s: truncated frame at byte %d, stopping", path, pos)
            return
        yield stamp_us / 1e6, data[pos + 8 : pos + 8 + length]
        pos += 8 + length


def _jsonable(value: Any) -> Any:
    """Make ``value`` strict-JSON: dataclasses as dicts, enums by name, non-finite floats as null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, enum.Enum):
        return value.name
    if isinstance(value, str | int | bool) or value is None:
        return value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist"):  # numpy arrays and scalars, without importing numpy
        return _jsonable(value.tolist())
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return str(value)


class JsonlLog:
    """One JSON object per line: ``{"t": <epoch s>, "kind": kind, **fields}``."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        fsync_interval_s: float | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self._out = _Durable(Path(path), fsync_interval_s, time.monotonic)
        self._clock = clock

    @property
    def path(self) -> Path:
        return self._out.path

    def write(self, kind: str, **fields: Any) -> None:
        """Append one record; ``t`` and ``kind`` are reserved keys."""
        if "t" in fields or "kind" in fields:
            raise ValueError("'t' and 'kind' are reserved JsonlLog keys")
        record = {"t": self._clock(), "kind": kind, **{k: _jsonable(v) for k, v in fields.items()}}
        line = json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n"
        self._out.write(line.encode("utf-8"))

    def flush(self) -> None:
        """Wait until every record written so far is in the file."""
        self._out.flush()

    def close(self) -> None:
        self._out.close()

    def __enter__(self) -> JsonlLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
