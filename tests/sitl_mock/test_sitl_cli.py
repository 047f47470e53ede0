"""The `sitl-mock` command line: a subprocess served to pymavlink, stats JSON on SIGTERM."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil
from sitl_support import POS_VEL
from timescale import mock_speedup, wall_s

from sitl_mock import Flavour, MockConfig, Simulation
from sitl_mock.cli import build_parser, config_from_args
from sitl_mock.geo import GeoPoint

pytestmark = pytest.mark.timeout(60)
M = mavutil.mavlink
CMD = [sys.executable, "-m", "sitl_mock.cli"]


@pytest.fixture
def mock_proc(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], int, Path]]:
    stats = tmp_path / "stats.json"
    proc = subprocess.Popen(
        [*CMD, "--flavor", "ardupilot", "--connect", "tcpin:127.0.0.1:0", "--speedup", str(mock_speedup(5.0)),
         "--ekf-delay", "1", "--target", "12.5,-7", "--stats-json", str(stats)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert "local 127.0.0.1:" in line, line + (proc.stderr.read() if proc.stderr else "")
        port = int(line.split("local 127.0.0.1:")[1].split()[0])
        yield proc, port, stats
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(wall_s(10))
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()


def test_cli_serves_pymavlink_and_writes_stats_on_sigterm(
        mock_proc: tuple[subprocess.Popen[str], int, Path]) -> None:
    proc, port, stats_path = mock_proc
    conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=1,
                                      source_component=191)
    try:
        assert conn.wait_heartbeat(timeout=wall_s(5)) is not None
        for k in range(30):
            conn.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID,
                                    0, 0, M.MAV_STATE_ACTIVE)
            conn.mav.set_position_target_local_ned_send(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_VEL, 1.0 * k, -3.0, -10.0, 1.5, 0.0, 0.0,
                0.0, 0.0, 0.0, 0.0, 0.0)
            time.sleep(wall_s(0.02))
        conn.mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_VEL, float("nan"), 0.0, -10.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0)
        time.sleep(wall_s(0.3))
    finally:
        conn.close()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(wall_s(10)) == 0
    data = json.loads(stats_path.read_text())
    assert data["format_version"] == 1 and data["flavor"] == "ardupilot"
    assert data["target_ned_m"] == [12.5, -7.0, 0.0]
    assert data["setpoints_received"] == 31 and data["setpoints_non_finite"] == 1
    assert data["commanded_position_bbox"] == {"min_ned_m": [0.0, -3.0, -10.0],
                                               "max_ned_m": [29.0, -3.0, -10.0]}
    assert data["max_commanded_horizontal_speed_m_s"] == pytest.approx(1.5)
    assert data["companion_heartbeats"] == 30
    gap = data["companion_heartbeat_gap"]
    assert gap["count"] == 29 and 0.05 < gap["median_s"] < 0.5  # ~20 ms real x speedup 5, at any scale
    assert data["type_masks"] == {str(POS_VEL): 31}


def test_cli_duration_exits_by_itself(tmp_path: Path) -> None:
    stats = tmp_path / "s.json"
    out = subprocess.run([*CMD, "--connect", "udpin:127.0.0.1:0", "--speedup", str(mock_speedup(20.0)),
                          "--duration", "5", "--stats-json", str(stats), "--beacon", "rss"],
                         check=False, capture_output=True, text=True, timeout=wall_s(30))
    assert out.returncode == 0, out.stderr
    assert json.loads(stats.read_text())["sim_time_s"] >= 5.0


@pytest.mark.parametrize("args", [
    ["--connect", "serial:/dev/ttyS0:57600"],
    ["--connect", "udpin:127.0.0.1:0", "--target", "1,2,3"],
    ["--connect", "udpin:127.0.0.1:0", "--loss", "1.5"],
    ["--connect", "udpin:127.0.0.1:0", "--beacon-dropout", "5:2"],
    ["--connect", "udpin:127.0.0.1:0", "--beacon-silent-after", "1"],
    ["--connect", "udpin:127.0.0.1:0", "--beacon-silent-after", "12:5"],
    ["--connect", "udpin:127.0.0.1:0", "--pilot-mode-change", "3:NOSUCHMODE"],
    ["--connect", "udpin:127.0.0.1:0", "--param", "NOT_A_PARAM=1"],
])
def test_cli_rejects_bad_arguments(args: list[str]) -> None:
    out = subprocess.run([*CMD, *args, "--duration", "0.1"], check=False, capture_output=True,
                         text=True, timeout=wall_s(30))
    assert out.returncode == 2, (out.stdout, out.stderr)


@pytest.mark.parametrize(("flavour", "param", "reason"), [
    ("px4", "COM_OF_LOSS_T=nan", "not a finite number"),
    ("px4", "MPC_XY_VEL_MAX=inf", "not a finite number"),
    ("px4", "COM_OBL_RC_ACT=3e9", "out of the INT32 range"),
    ("ardupilot", "DISARM_DELAY=300", "out of the INT8 range"),
    ("ardupilot", "COM_OF_LOSS_T=1", "unknown ardupilot parameter"),
    ("px4", "COM_OBL_RC_ACT=abc", "'abc' is not a number"),
    ("px4", "COM_OF_LOSS_T=", "'' is not a number"),
    ("ardupilot", "FENCE_ENABLE=1,5", "'1,5' is not a number"),
])
def test_cli_rejects_a_param_value_it_cannot_hold(flavour: str, param: str, reason: str) -> None:
    """A NaN, out-of-range or non-numeric --param value exits 2 with the reason; it is never
    dropped in favour of the default."""
    out = subprocess.run([*CMD, "--flavor", flavour, "--connect", "udpin:127.0.0.1:0",  # the alias
                          "--param", param, "--duration", "0.1"],
                         check=False, capture_output=True, text=True, timeout=wall_s(30))
    assert out.returncode == 2, (out.stdout, out.stderr)
    name = param.split("=", maxsplit=1)[0]
    assert out.stderr.startswith(f"sitl-mock: --param {name}: "), out.stderr
    assert reason in out.stderr


@pytest.mark.parametrize("param", ["COM_OBL_RC_ACT", "=5", " =5"])
def test_cli_param_without_name_or_equals_is_a_usage_error(param: str) -> None:
    out = subprocess.run([*CMD, "--connect", "udpin:127.0.0.1:0", "--param", param,
                          "--duration", "0.1"], check=False, capture_output=True, text=True,
                         timeout=wall_s(30))
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert "--param must be NAME=VALUE" in out.stderr


def test_cli_param_value_reaches_the_config() -> None:
    parsed = build_parser().parse_args(["--connect", "udpin:127.0.0.1:0", "--param",
                                        "com_obl_rc_act=5", "--param", "COM_OF_LOSS_T=-1.5"])
    assert config_from_args(parsed).params == {"COM_OBL_RC_ACT": 5.0, "COM_OF_LOSS_T": -1.5}


@pytest.mark.parametrize("option", ["--flavour", "--flavor"])
def test_cli_flavor_is_an_alias_of_flavour(option: str) -> None:
    parsed = build_parser().parse_args(["--connect", "udpin:127.0.0.1:0", option, "ardupilot"])
    assert config_from_args(parsed).flavour is Flavour.ARDUPILOT


def test_config_params_out_of_range_raise() -> None:
    with pytest.raises(ValueError, match="DISARM_DELAY: value 300 is out of the INT8 range"):
        Simulation(MockConfig(flavour=Flavour.ARDUPILOT, params={"DISARM_DELAY": 300.0}))


@pytest.mark.parametrize(("args", "field", "expected"), [
    (["--target", "-25,15"], "target_ned_m", (-25.0, 15.0)),
    (["--target", "-.5,2"], "target_ned_m", (-0.5, 2.0)),
    (["--start", "-5,3"], "start_ned_m", (-5.0, 3.0)),
    (["--wind", "-2,0,0"], "wind_ned_m_s", (-2.0, 0.0, 0.0)),
    (["--home", "-33.86,151.2,50"], "home", GeoPoint(-33.86, 151.2, 50.0)),
])
def test_cli_takes_negative_values_space_separated(args: list[str], field: str,
                                                   expected: object) -> None:
    """A value such as "-25,15" after its option is the option's value (plain argparse takes
    it for an option: "argument --target: expected one argument")."""
    parsed = build_parser().parse_args(["--connect", "udpout:127.0.0.1:14540", *args])
    assert getattr(config_from_args(parsed), field) == expected


def test_cli_takes_a_southern_target_latlon() -> None:
    parsed = build_parser().parse_args(["--connect", "udpin:127.0.0.1:0", "--home",
                                        "-33.86,151.2,50", "--target-latlon", "-33.8599,151.2"])
    n, e = config_from_args(parsed).target_ned_m
    assert n == pytest.approx(11.1, abs=0.1) and e == pytest.approx(0.0, abs=1e-6)


def test_cli_negative_values_leave_other_arguments_alone() -> None:
    parsed = build_parser().parse_args(["--connect", "udpin:127.0.0.1:0", "--sigma", "-1",
                                        "--beacon-heartbeat", "--target=-3,4", "--wind",
                                        "1,-2,0"])
    assert (parsed.sigma, parsed.beacon_heartbeat, parsed.target, parsed.wind) == (
        -1.0, True, ["-3,4"], "1,-2,0")


def test_cli_runs_with_negative_values(tmp_path: Path) -> None:
    stats = tmp_path / "s.json"
    out = subprocess.run([*CMD, "--connect", "udpin:127.0.0.1:0", "--speedup", str(mock_speedup(20.0)),
                          "--duration", "1", "--stats-json", str(stats),
                          "--home", "-33.86,151.2,50", "--target", "-25,15", "--wind", "-2,0,0",
                          "--start", "-5,3"],
                         check=False, capture_output=True, text=True, timeout=wall_s(30))
    assert out.returncode == 0, out.stderr
    assert "target N=-25.00 E=15.00" in out.stdout
    assert json.loads(stats.read_text())["target_ned_m"] == [-25.0, 15.0, 0.0]
