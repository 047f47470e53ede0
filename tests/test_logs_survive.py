"""The mission's logs survive ``kill -9`` (issue #6 must-show 4, issue #7 item 7).

The companion runs as its own process (``python -m companion.cli.main run``) against a ``sitl-mock``
subprocess over loopback UDP. Once the mission is in SEARCH (read from its JSON-lines log) it is
killed with SIGKILL: no ``finally``, no close. What :mod:`companion.app.recorder` promises is that
each tlog record and each JSON line goes to the OS in one unbuffered ``write``, so the files hold
whole records up to the kill and nothing half-written; the page cache outlives the process.

Checked: the tlog parses to its last byte (our reader and pymavlink's), its last record is within
1 s of the kill, both directions (the autopilot's stream and our setpoints) reach the last second,
every line of the JSON-lines log is whole JSON, and the killed log still replays to an estimate.
Variant: the mock's link goes down (``--outage``) during the search and the companion is killed
while the link is lost: the log holds the autopilot's frames up to the outage and our own
heartbeats after it, up to the kill.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Generator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml
from pymavlink import mavutil
from timescale import wall_s

from companion.app.recorder import tlog_frames
from companion.cli.flight import free_udp_port
from companion.config.loader import load_config
from companion.study.replay import replay_tlog

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = ROOT / "configs" / "default.yaml"
TARGET = (-25.0, 15.0)  # far enough that the search lasts well past the kill
_AUTOPILOT = (1, 1)
_COMPANION = (1, 191)
_LPN = 32  # LOCAL_POSITION_NED
_SETPOINT = 84  # SET_POSITION_TARGET_LOCAL_NED
_HEARTBEAT = 0


def src(raw: bytes) -> tuple[int, int]:
    return (raw[5], raw[6]) if raw[0] == 0xFD else (raw[3], raw[4])


def msg_id(raw: bytes) -> int:
    return raw[7] | raw[8] << 8 | raw[9] << 16 if raw[0] == 0xFD else raw[5]


@dataclass
class Run:
    companion: subprocess.Popen[bytes]
    mock: subprocess.Popen[bytes]
    log_base: Path
    tmp: Path

    def jsonl(self) -> Path | None:
        found = sorted(self.log_base.glob("*/mission.jsonl"))
        return found[0] if found else None

    def tlog(self) -> Path:
        found = sorted(self.log_base.glob("*/flight.tlog"))
        assert len(found) == 1, found
        return found[0]

    def stderr(self) -> str:
        return "".join(
            f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}\n"
            for p in sorted(self.tmp.glob("*.stderr"))
        )


def _stop(proc: subprocess.Popen[bytes], sig: int) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=wall_s(10))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def start(tmp: Path, mock_extra: list[str]) -> Generator[Run, None, None]:
    port = free_udp_port()
    raw = yaml.safe_load(DEFAULT_CONFIG.read_text(encoding="utf-8"))
    raw["mission"]["auto_takeoff"] = True
    raw["link"]["connect_timeout_s"] = wall_s(30.0)
    raw["termination"]["max_time_s"] = 600.0
    cfg_path = tmp / "mission.yaml"
    cfg_path.write_text(yaml.safe_dump(raw), encoding="utf-8")
    load_config(cfg_path)  # fail here, not in the subprocess, if the config is bad
    log_base = tmp / "logs"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    url = f"127.0.0.1:{port}"
    companion_cmd = [sys.executable, "-m", "companion.cli.main", "run", "--config", str(cfg_path),
                     "--url", f"udpin:{url}", "--auto-takeoff", "--log-dir", str(log_base)]  # fmt: skip
    mock_cmd = [sys.executable, "-m", "sitl_mock.cli", "--flavor", "px4", "--connect", f"udpout:{url}",
                f"--target={TARGET[0]},{TARGET[1]}", "--seed", "4", "--sigma", "0.3",
                "--log-level", "warning", *mock_extra]  # fmt: skip
    with open(tmp / "companion.stderr", "wb") as c_err, open(tmp / "mock.stderr", "wb") as m_err:
        companion = subprocess.Popen(
            companion_cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=c_err
        )
        mock = subprocess.Popen(mock_cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=m_err)
        try:
            yield Run(companion, mock, log_base, tmp)
        finally:
            _stop(companion, signal.SIGKILL)
            _stop(mock, signal.SIGINT)


@pytest.fixture
def run_factory(tmp_path: Path) -> Iterator[Any]:
    gens: list[Generator[Run, None, None]] = []

    def make(mock_extra: list[str]) -> Run:
        gen = start(tmp_path, mock_extra)
        gens.append(gen)
        return next(gen)

    yield make
    for gen in gens:
        gen.close()  # runs start()'s finally: both subprocesses stopped


def read_jsonl(path: Path) -> tuple[list[dict[str, Any]], bytes]:
    data = path.read_bytes()
    lines = data.split(b"\n")
    tail = lines.pop()  # b"" when the file ends with a newline
    return [json.loads(line) for line in lines], tail


def wait_for_state(run: Run, state: str, timeout_s: float) -> dict[str, Any]:
    """Poll the mission's JSON-lines log for its transition into ``state``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert run.companion.poll() is None, f"companion exited ({run.companion.returncode})\n{run.stderr()}"
        assert run.mock.poll() is None, f"mock exited ({run.mock.returncode})\n{run.stderr()}"
        path = run.jsonl()
        if path is not None:
            records, _ = read_jsonl(path)  # also: every line whole while the mission runs
            for r in records:
                if r["kind"] == "state" and r["new"] == state:
                    return r
        time.sleep(0.1)
    raise AssertionError(f"no transition to {state} within {timeout_s} s\n{run.stderr()}")


def kill(run: Run) -> float:
    t_kill = time.time()
    run.companion.send_signal(signal.SIGKILL)
    assert run.companion.wait(timeout=wall_s(10)) == -signal.SIGKILL
    return t_kill


def check_tlog_whole(path: Path) -> list[tuple[float, bytes]]:
    """Our reader and pymavlink's both read the killed tlog to its last byte."""
    recs = list(tlog_frames(path))
    assert recs, "empty tlog"
    assert sum(8 + len(raw) for _, raw in recs) == path.stat().st_size  # no half-written record
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    n = 0
    while (msg := conn.recv_msg()) is not None:
        assert msg.get_type() != "BAD_DATA", msg
        n += 1
    assert n == len(recs)
    return recs


def check_jsonl_whole(path: Path, t_kill: float) -> list[dict[str, Any]]:
    records, tail = read_jsonl(path)
    assert tail == b"", f"half-written last line: {tail[:200]!r}"
    assert records and records[0]["kind"] == "config"
    assert all(isinstance(r["t"], float) and isinstance(r["kind"], str) for r in records)
    assert all(r["t"] <= t_kill for r in records)
    assert not any(r["kind"] == "result" for r in records)  # killed: the mission never finished
    return records


def test_sigkill_in_search_leaves_whole_logs(run_factory: Any) -> None:
    run = run_factory([])
    search = wait_for_state(run, "SEARCH", timeout_s=wall_s(60.0))
    time.sleep(3.0)  # some search: measurements, estimates, replans
    t_kill = kill(run)
    assert run.mock.poll() is None  # the autopilot side kept going; only the companion died

    recs = check_tlog_whole(run.tlog())
    last = recs[-1][0]
    assert t_kill - 1.0 < last <= t_kill, f"last record {t_kill - last:.3f} s before the kill"
    last_ap = max(t for t, raw in recs if src(raw) == _AUTOPILOT and msg_id(raw) == _LPN)
    last_sp = max(t for t, raw in recs if src(raw) == _COMPANION and msg_id(raw) == _SETPOINT)
    assert t_kill - last_ap < 1.0 and t_kill - last_sp < 1.0  # both directions to the last second

    records = check_jsonl_whole(run.jsonl() or Path("missing"), t_kill)
    assert records.index(search) < len(records) - 1
    estimates = [r for r in records if r["kind"] == "estimate"]
    assert estimates and t_kill - estimates[-1]["t"] < 1.5  # 2 Hz beacon: the last one or two lost at most

    res = replay_tlog(run.tlog(), load_config(DEFAULT_CONFIG))
    assert res.tlog_truncated_bytes == 0 and res.bad_frames == 0
    fe = res.final_estimate
    assert fe is not None and fe.n_measurements >= estimates[-1]["n"]


OUTAGE_START_S = 20.0  # mock time; SEARCH begins about 10 s after the mock starts


def test_sigkill_during_link_loss_keeps_frames_up_to_the_outage(run_factory: Any) -> None:
    run = run_factory(["--outage", f"{OUTAGE_START_S}:600"])
    search = wait_for_state(run, "SEARCH", timeout_s=wall_s(OUTAGE_START_S + 10.0))
    lost = wait_for_state(run, "LINK_LOST", timeout_s=wall_s(OUTAGE_START_S + 20.0))
    time.sleep(2.0)
    t_kill = kill(run)

    recs = check_tlog_whole(run.tlog())
    records = check_jsonl_whole(run.jsonl() or Path("missing"), t_kill)
    assert records.index(search) < records.index(lost)

    conn = mavutil.mavlink_connection(str(run.tlog()), dialect="common")
    boot_ms = []
    while (msg := conn.recv_match(type="LOCAL_POSITION_NED")) is not None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) == _AUTOPILOT:
            boot_ms.append((msg._timestamp, msg.time_boot_ms))
    assert boot_ms, "no autopilot positions"
    # the autopilot's positions run to the outage: the mock's clock (time_boot_ms) says where it cut
    assert OUTAGE_START_S - 1.0 < boot_ms[-1][1] / 1e3 <= OUTAGE_START_S
    last_ap = max(t for t, raw in recs if src(raw) == _AUTOPILOT)
    assert boot_ms[-1][0] <= last_ap < boot_ms[-1][0] + 0.5  # nothing from the autopilot after it
    assert last_ap < lost["t"]
    # ... and our own frames go on to the kill: 1 Hz heartbeats while the link is lost
    ours_after = [
        t for t, raw in recs if src(raw) == _COMPANION and msg_id(raw) == _HEARTBEAT and t > last_ap
    ]
    assert len(ours_after) >= 3
    assert t_kill - 1.5 < recs[-1][0] <= t_kill and t_kill - ours_after[-1] < 1.5
