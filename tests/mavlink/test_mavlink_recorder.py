"""tlog and JSON-lines recording: round trips, readable by pymavlink's mavutil, kill-safe."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from mavlink_support import log_frames, peer
from pymavlink import mavutil

from companion.app.recorder import JsonlLog, TlogWriter, tlog_frames
from companion.errors import InputError
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import Direction, LandedState, Setpoint


def test_tlog_round_trip_readable_by_mavutil(tmp_path: Path) -> None:
    path = tmp_path / "flight.tlog"
    with TlogWriter(path) as tlog:
        ep = Endpoint(on_frame=tlog.on_frame, clock=lambda: 1_700_000_000.25)
        ap = peer()
        inbound = bytes(ap.heartbeat_encode(2, 12, 129, 6 << 16, 4).pack(ap))
        ep.receive_data(inbound, 1_700_000_000.0)
        ep.heartbeat()
        ep.setpoint_local_ned(Setpoint(1.0, 2.0, -10.0))
    records = list(tlog_frames(path))
    assert [t for t, _ in records] == [1_700_000_000.0, 1_700_000_000.25, 1_700_000_000.25]
    assert records[0][1] == inbound
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    msgs = []
    try:
        while (msg := conn.recv_match()) is not None:
            msgs.append((msg.get_type(), msg.get_srcComponent(), getattr(msg, "_timestamp", None)))
    finally:
        conn.close()
    assert [(t, c) for t, c, _ in msgs] == [
        ("HEARTBEAT", 1), ("HEARTBEAT", 191), ("SET_POSITION_TARGET_LOCAL_NED", 191),
    ]
    assert msgs[0][2] == pytest.approx(1_700_000_000.0)


def test_tlog_rewrite_of_a_recorded_log_is_byte_identical(tmp_path: Path, px4_log: Path) -> None:
    records = log_frames(px4_log)[:2000]
    out = tmp_path / "copy.tlog"
    with TlogWriter(out) as tlog:
        for stamp, raw in records:
            tlog.write(raw, stamp)
    assert out.read_bytes() == px4_log.read_bytes()[: out.stat().st_size]
    assert tuple(tlog_frames(out)) == records


def test_tlog_survives_kill_9(tmp_path: Path) -> None:
    """A child writes frames and is SIGKILLed without closing: every frame is on disk.

    The files are written by a thread of their own (the event loop never waits on the disk), so
    what was queued in the very last moment may be lost; the promise is "at most the last
    second" (README), and the child is killed one second after its last write."""
    path = tmp_path / "killed.tlog"
    code = (
        "import os, signal, sys\n"
        "from companion.app.recorder import TlogWriter, JsonlLog\n"
        f"t = TlogWriter({str(path)!r}); j = JsonlLog({str(path.with_suffix('.jsonl'))!r})\n"
        "for i in range(100):\n"
        "    t.write(bytes([0xFD, 1, 0, 0, i, 1, 1, 0, 0, 0, 7, 0xAA, 0xBB]), 1.0 + i)\n"
        "    j.write('tick', i=i)\n"
        "import time; time.sleep(1.0)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[2], check=False)
    assert proc.returncode == -9
    assert len(list(tlog_frames(path))) == 100
    lines = path.with_suffix(".jsonl").read_text().splitlines()
    assert [json.loads(line)["i"] for line in lines] == list(range(100))


def test_tlog_reader_truncated_tail_and_garbage(tmp_path: Path, px4_log: Path) -> None:
    data = px4_log.read_bytes()[:5000]
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data)
    records = list(tlog_frames(cut))
    assert records and sum(8 + len(raw) for _, raw in records) <= 5000
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(b"\x00" * 8 + b"not mavlink at all")
    with pytest.raises(InputError, match="start-of-frame"):
        list(tlog_frames(junk))


def test_tlog_rejects_bad_time(tmp_path: Path) -> None:
    with TlogWriter(tmp_path / "t.tlog") as tlog, pytest.raises(ValueError):
        tlog.write(b"\xfd", math.nan)


def test_jsonl_log_one_object_per_line(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    with JsonlLog(path, clock=lambda: 12.5, fsync_interval_s=0.0) as jlog:
        jlog.write("setpoint", setpoint=Setpoint(1.0, 2.0, -3.0), direction=Direction.OUT)
        jlog.write("state", landed=LandedState.IN_AIR, residual=math.nan, path=tmp_path, xs=(1, 2.5))
        with pytest.raises(ValueError):
            jlog.write("bad", t=3)
    first, second = (json.loads(line) for line in path.read_text().splitlines())
    assert first["t"] == 12.5 and first["kind"] == "setpoint"
    assert first["setpoint"]["down_m"] == -3.0 and first["setpoint"]["yaw_rad"] is None
    assert first["direction"] == "OUT"
    assert second["landed"] == "IN_AIR" and second["residual"] is None and second["xs"] == [1, 2.5]
    assert second["path"] == str(tmp_path)
