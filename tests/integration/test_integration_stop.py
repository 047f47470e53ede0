"""Stopping the companion mid-search (systemd's SIGTERM, a Ctrl-C): the vehicle is left hovering
in the autopilot's own hold mode, the report is written, and the mock child is stopped.

``companion demo`` runs as a real child process; the signal goes to it once the mission log
shows the search under way. Checked independently of the companion's own accounting: in its
tlog (decoded with pymavlink), a DO_SET_MODE to the flavour's hold mode after the signal, which
the autopilot accepted, and no offboard-loss failsafe at the mock; the mock's stats file (it
writes it only when stopped properly); the exit status.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from integration_support import AUTOPILOT_COMPONENT, COMPANION_COMPONENT
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from timescale import wall_s

from companion.app.recorder import tlog_frames

# The hold modes as the autopilots encode them: PX4 AUTO.LOITER (main 4, sub 3); ArduCopter
# BRAKE (17) or LOITER (5).
HOLD = {"px4": lambda p2, p3: (int(p2), int(p3)) == (4, 3), "ardupilot": lambda p2, p3: int(p2) in (17, 5)}
SEARCH_FOR_S = 4.0  # into the search before the signal


def _state_records(out: Path) -> list[dict]:
    logs = sorted((out / "logs").glob("*/mission.jsonl"))
    if not logs:
        return []
    lines = logs[-1].read_text(encoding="utf-8").splitlines()
    records = []
    for line in lines:
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:  # the last line may be half written
            continue
    return [r for r in records if r.get("kind") == "state"]


def _wait_search(proc: subprocess.Popen[bytes], out: Path, timeout_s: float) -> float:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"the demo ended early ({proc.returncode})"
        for r in _state_records(out):
            if r["new"] == "SEARCH":
                return float(r["t"])
        time.sleep(0.2)
    raise AssertionError("the search did not start")


@pytest.mark.slow
@pytest.mark.parametrize(("flavor", "sig"), [("px4", signal.SIGTERM), ("ardupilot", signal.SIGINT)])
def test_a_stop_signal_leaves_the_vehicle_holding_and_writes_the_report(
        tmp_path: Path, flavor: str, sig: signal.Signals) -> None:
    out = tmp_path / "demo"
    cmd = [sys.executable, "-m", "companion.cli.main", "demo", "--flavor", flavor, "--target=-25,15",
           "--seed", "2", "--out", str(out)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with open(tmp_path / "stdout.log", "wb") as so, open(tmp_path / "stderr.log", "wb") as se:
        # a session of its own, as a terminal job: Ctrl-C goes to the whole process group
        proc = subprocess.Popen(cmd, stdout=so, stderr=se, env=env, start_new_session=True)
        try:
            _wait_search(proc, out, timeout_s=wall_s(60.0))
            time.sleep(SEARCH_FOR_S)
            t_signal = time.time()
            if sig is signal.SIGINT:
                os.killpg(proc.pid, sig)  # what the terminal does
            else:
                proc.send_signal(sig)  # what systemd's stop does (the mock is in its own session)
            code = proc.wait(timeout=wall_s(30.0))
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    stderr = (tmp_path / "stderr.log").read_text(errors="replace")
    assert code == 128 + int(sig), stderr[-2000:]

    report = json.loads((out / "report.json").read_text())
    assert report["stopped_by"] == sig.name and not report["localized"]
    assert report["final_state"] == "DONE" and report["reason"] == f"stopped ({sig.name})"
    assert (out / "mission.png").exists()
    assert (out / "mock_stats.json").exists(), "the mock was not stopped properly"

    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    frames = []
    for t, raw in tlog_frames(Path(report["log_dir"]) / "flight.tlog"):
        frames.extend((t, m) for m in parser.parse_buffer(raw) or [] if m.get_type() != "BAD_DATA")
    modes = [(t, m) for t, m in frames if m.get_type() == "COMMAND_LONG"
             and m.get_srcComponent() == COMPANION_COMPONENT and m.command == mavlink.MAV_CMD_DO_SET_MODE
             and t >= t_signal]
    assert modes and all(HOLD[flavor](m.param2, m.param3) for _, m in modes), modes
    acks = [m for t, m in frames if m.get_type() == "COMMAND_ACK" and t >= t_signal
            and m.get_srcComponent() == AUTOPILOT_COMPONENT and m.command == mavlink.MAV_CMD_DO_SET_MODE]
    assert any(a.result == mavlink.MAV_RESULT_ACCEPTED for a in acks), acks
    texts = [m.text for _, m in frames
             if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == AUTOPILOT_COMPONENT]
    assert not any("failsafe" in text.lower() for text in texts), texts
    # setpoints went on until the autopilot took the hold (PX4 leaves OFFBOARD on a gap)
    sps = [t for t, m in frames if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert sps and max(sps) >= t_signal - 0.2


def _running(pid: str) -> bool:
    """Alive and not a zombie waiting for an init that does not reap (containers)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.slow
def test_the_mock_does_not_outlive_a_killed_companion(tmp_path: Path) -> None:
    """SIGKILL leaves no chance to clean up; the mock (in a session of its own) must still go."""
    out = tmp_path / "demo"
    cmd = [sys.executable, "-m", "companion.cli.main", "demo", "--target=-25,15", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        _wait_search(proc, out, timeout_s=wall_s(60.0))
        children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True,
                                  check=False).stdout.split()
        assert children, "no mock child found"
        proc.kill()
        proc.wait(timeout=wall_s(10))
        deadline = time.monotonic() + wall_s(10.0)
        while time.monotonic() < deadline and any(_running(pid) for pid in children):
            time.sleep(0.1)
        alive = [pid for pid in children if _running(pid)]
    finally:
        if proc.poll() is None:
            proc.kill()
    for pid in alive:  # do not leave it running if the test fails
        with contextlib.suppress(ProcessLookupError):
            os.kill(int(pid), signal.SIGKILL)
    assert alive == [], "the mock outlived the companion"
    assert (out / "mock_stats.json").exists()  # it stopped as on Ctrl-C (SIGTERM), stats written
