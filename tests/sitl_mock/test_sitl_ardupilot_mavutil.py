"""pymavlink's mavutil drives the ArduPilot-flavour mock over TCP, as it would ArduPilot SITL."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink import mavutil
from sitl_support import POS_VEL
from timescale import mock_speedup, wall_s

from sitl_mock import Flavour, MockConfig, MockSitlThread

pytestmark = pytest.mark.timeout(90)

SPEEDUP = mock_speedup(5.0)
M = mavutil.mavlink


@pytest.fixture
def ap_link() -> Iterator[tuple[MockSitlThread, Any]]:
    config = MockConfig(flavour=Flavour.ARDUPILOT, speedup=SPEEDUP, seed=2)  # --ekf-delay 3 s
    with MockSitlThread(config, "tcpin:127.0.0.1:0") as sitl:
        port = sitl.local_address[1]
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=1,
                                          source_component=191, dialect="ardupilotmega")
        try:
            yield sitl, conn
        finally:
            conn.close()


def command(conn: Any, cmd: int, *params: float) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    ack = conn.recv_match(type="COMMAND_ACK", condition=f"COMMAND_ACK.command=={cmd}",
                          blocking=True, timeout=wall_s(5))
    assert ack is not None, f"no COMMAND_ACK for {cmd}"
    return int(ack.result)


def wait_for(conn: Any, mtype: str, pred: Any, timeout_s: float) -> Any:
    deadline = time.monotonic() + wall_s(timeout_s)
    while time.monotonic() < deadline:
        m = conn.recv_match(type=mtype, blocking=True, timeout=0.5)
        if m is not None and pred(m):
            return m
    raise AssertionError(f"no {mtype} satisfying the condition within {timeout_s} s")


def test_guided_takeoff_move_north_then_hold_when_stream_stops(
        ap_link: tuple[MockSitlThread, Any]) -> None:
    sitl, conn = ap_link
    hb = conn.wait_heartbeat(timeout=wall_s(5))
    assert hb is not None and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    # Nothing but HEARTBEAT/STATUSTEXT until asked
    assert conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=wall_s(0.5)) is None
    conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
    good = M.EKF_POS_HORIZ_ABS | M.EKF_PRED_POS_HORIZ_ABS
    wait_for(conn, "EKF_STATUS_REPORT", lambda m: m.flags & good == good, 10.0)

    assert command(conn, M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
    wait_for(conn, "HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.custom_mode == 4, 5)
    assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert command(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_ACCEPTED
    wait_for(conn, "LOCAL_POSITION_NED", lambda m: m.z < -9.7, 20.0)
    hb = wait_for(conn, "HEARTBEAT", lambda m: m.get_srcComponent() == 1, 5)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == 4

    # Position + velocity stream: ramp north at 2 m/s; stop while still moving at 20 m.
    t0 = sitl.sitl.sim_time_s
    last = (0.0, 0.0, 0.0)
    while True:
        t = sitl.sitl.sim_time_s - t0
        north = min(2.0 * t, 20.0)
        conn.mav.set_position_target_local_ned_send(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_VEL, north, 0.0, -10.0, 2.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0)
        last = (north, 0.0, -10.0)
        if north >= 20.0:
            break
        time.sleep(0.1 / SPEEDUP)
    echo = wait_for(conn, "POSITION_TARGET_LOCAL_NED", lambda m: m.x == pytest.approx(20.0), 5)
    assert echo.type_mask == POS_VEL and echo.vx == pytest.approx(2.0)
    stop_t = sitl.sitl.sim_time_s

    # GUID_TIMEOUT (3 s) zeroes the velocity: it settles on the last position target and stays.
    lpn = wait_for(conn, "LOCAL_POSITION_NED",  # time_boot_ms is simulated time
                   lambda m: m.time_boot_ms >= (stop_t + 12.0) * 1000, 10)
    assert math.hypot(lpn.x - last[0], lpn.y - last[1]) < 0.5
    assert lpn.z == pytest.approx(-10.0, abs=0.3)
    assert math.hypot(lpn.vx, lpn.vy) < 0.1
    lpn2 = wait_for(conn, "LOCAL_POSITION_NED",
                    lambda m: m.time_boot_ms >= (stop_t + 18.0) * 1000, 10)
    assert math.hypot(lpn2.x - lpn.x, lpn2.y - lpn.y) < 0.1  # holding, not drifting
    hb = wait_for(conn, "HEARTBEAT", lambda m: m.get_srcComponent() == 1, 5)
    assert hb.custom_mode == 4  # still GUIDED

    stats = sitl.stats()
    assert stats.setpoints_received >= 50 and stats.setpoints_non_finite == 0
    assert stats.commanded_position_bbox is not None
    assert stats.commanded_position_bbox.max_ned_m[0] == pytest.approx(20.0)
    assert stats.max_commanded_horizontal_speed_m_s == pytest.approx(2.0)


def test_arming_refused_until_prearm_checks_and_ekf_ready(
        ap_link: tuple[MockSitlThread, Any]) -> None:
    """ArduPilot: MAV_RESULT_FAILED with the failing pre-arm check (AHRS until --ready-after,
    2 s, then the position until --ekf-delay, 3 s); SYS_STATUS's pre-arm bit follows."""
    sitl, conn = ap_link
    assert conn.wait_heartbeat(timeout=wall_s(5)) is not None

    def refused_with() -> str | None:
        """The pre-arm text of a refused ARM, or None when the window it was sent in had passed
        before its ACK came (a loaded machine): which check failed depends on when it arrived."""
        before = sitl.sitl.sim_time_s
        assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        after = sitl.sitl.sim_time_s
        text = str(conn.messages["STATUSTEXT"].text)  # sent before the ACK
        for lo, hi, expected in ((0.0, 2.0, "PreArm: AHRS: Not healthy"),
                                 (2.0, 3.0, "PreArm: Need Position Estimate")):
            if lo <= before and after < hi:
                assert text == expected, (before, after, text)
                return text
        return None

    if sitl.sitl.sim_time_s < 1.5:
        refused_with()
    sitl.wait_sim_time(2.2)
    if sitl.sitl.sim_time_s < 2.5:
        refused_with()
    sitl.wait_sim_time(3.5)
    conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTENDED_STATUS, 10, 1)
    status = conn.recv_match(type="SYS_STATUS", blocking=True, timeout=5)
    assert status is not None
    for field in ("present", "enabled", "health"):
        assert getattr(status, f"onboard_control_sensors_{field}") & M.MAV_SYS_STATUS_PREARM_CHECK
    assert command(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
