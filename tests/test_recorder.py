"""The recorder's files are written by a thread of their own: the caller never waits on the disk."""

from __future__ import annotations

import threading
from pathlib import Path

from companion.app.recorder import JsonlLog, TlogWriter, tlog_frames


class _StuckDisk:
    """A raw file whose writes wait until released (a disk throttled by write-back)."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.data = bytearray()
        self.closed = False
        self.done = 0

    def write(self, view: memoryview) -> int:
        assert self.release.wait(10.0), "the test never released the disk"
        self.data += bytes(view)
        self.done += 1
        return len(view)

    def fileno(self) -> int:  # pragma: no cover - no fsync interval in these tests
        raise OSError("no descriptor")

    def close(self) -> None:
        self.closed = True


def _frame(seq: int) -> bytes:
    """A MAVLink v1 HEARTBEAT-sized frame (9-byte payload): STX, len, seq, sys, comp, id, ..., crc."""
    return bytes([0xFE, 9, seq & 0xFF, 1, 1, 0]) + bytes(9) + b"\x00\x00"


def test_write_returns_while_the_disk_is_stuck_and_nothing_is_lost(tmp_path: Path) -> None:
    tlog = TlogWriter(tmp_path / "a.tlog")
    disk = _StuckDisk()
    real = tlog._out._file
    tlog._out._file = disk  # type: ignore[assignment]
    real.close()
    for i in range(50):
        tlog.write(_frame(i), 1_700_000_000.0 + i)  # would wait for release if synchronous
    assert disk.done == 0  # every write returned before the disk took a byte
    disk.release.set()
    tlog.flush()
    assert disk.done == 50
    tlog.close()
    assert disk.closed
    out = tmp_path / "b.tlog"
    out.write_bytes(bytes(disk.data))
    frames = list(tlog_frames(out))
    assert [f[1][2] for f in frames] == list(range(50))  # in order, none lost
    assert [f[0] for f in frames] == [1_700_000_000.0 + i for i in range(50)]


def test_close_writes_out_the_queue_and_later_writes_are_ignored(tmp_path: Path) -> None:
    path = tmp_path / "m.jsonl"
    jl = JsonlLog(path)
    for i in range(200):
        jl.write("event", i=i)
    jl.close()
    lines = path.read_text(encoding="utf-8").splitlines()
    assert len(lines) == 200 and lines[-1].endswith('"i":199}')
    jl.write("late", i=1)
    jl.close()  # idempotent
    assert len(path.read_text(encoding="utf-8").splitlines()) == 200


class _FullDisk(_StuckDisk):
    def write(self, view: memoryview) -> int:
        raise OSError(28, "No space left on device")


def test_a_failing_disk_is_counted_not_raised_into_the_caller(tmp_path: Path) -> None:
    tlog = TlogWriter(tmp_path / "c.tlog")
    real = tlog._out._file
    tlog._out._file = _FullDisk()  # type: ignore[assignment]
    real.close()
    for i in range(5):
        tlog.write(_frame(i), 1.0 + i)
    tlog.flush()
    assert tlog._out.failed_writes == 5
    tlog.close()
