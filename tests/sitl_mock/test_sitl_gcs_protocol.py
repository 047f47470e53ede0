"""Mission protocol, PX4 SET_MODE and TIMESYNC over TCP with mavutil, as a ground station sees them."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink import mavutil
from sitl_support import mavutil_over_tcp
from timescale import mock_speedup, wall_s

from sitl_mock import Flavour, MockConfig

pytestmark = pytest.mark.timeout(60)
M = mavutil.mavlink
FENCE, RALLY = M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY


def _link(flavor: Flavour) -> Iterator[Any]:
    config = MockConfig(flavour=flavor, speedup=mock_speedup(5.0), ekf_delay_s=0.5)
    with mavutil_over_tcp(config) as (_, conn):
        yield conn


@pytest.fixture
def ap() -> Iterator[Any]:
    yield from _link(Flavour.ARDUPILOT)


@pytest.fixture
def px4() -> Iterator[Any]:
    yield from _link(Flavour.PX4)


def _reply(conn: Any, mtype: str) -> Any:
    m = conn.recv_match(type=mtype, blocking=True, timeout=wall_s(3))
    assert m is not None, f"no {mtype}"
    assert (m.target_system, m.target_component) == (255, 190)
    return m


def test_ardupilot_download_is_home_as_item_0(ap: Any) -> None:
    ap.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    assert _reply(ap, "MISSION_COUNT").count == 1
    ap.mav.mission_request_int_send(1, 1, 0, M.MAV_MISSION_TYPE_MISSION)
    item = _reply(ap, "MISSION_ITEM_INT")
    assert (item.seq, item.frame, item.command) == (0, M.MAV_FRAME_GLOBAL,
                                                    M.MAV_CMD_NAV_WAYPOINT)
    assert (item.x, item.y) == (round(46.55e7), round(7.98e7))
    assert item.z == pytest.approx(2000.0)
    ap.mav.mission_request_send(1, 1, 0, M.MAV_MISSION_TYPE_MISSION)  # deprecated float form
    assert _reply(ap, "MISSION_ITEM").x == pytest.approx(46.55)
    ap.mav.mission_request_int_send(1, 1, 1, M.MAV_MISSION_TYPE_MISSION)
    assert _reply(ap, "MISSION_ACK").type == M.MAV_MISSION_INVALID_SEQUENCE
    ap.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)


@pytest.mark.parametrize("mission_type", [FENCE, RALLY])
def test_ardupilot_fence_and_rally_are_empty(ap: Any, mission_type: int) -> None:
    ap.mav.mission_request_list_send(1, 1, mission_type)
    count = _reply(ap, "MISSION_COUNT")
    assert (count.count, count.mission_type) == (0, mission_type)


@pytest.mark.parametrize("mission_type", [M.MAV_MISSION_TYPE_MISSION, FENCE])
def test_px4_download_is_empty(px4: Any, mission_type: int) -> None:
    px4.mav.mission_request_list_send(1, 1, mission_type)
    count = _reply(px4, "MISSION_COUNT")
    assert (count.count, count.mission_type) == (0, mission_type)


@pytest.mark.parametrize("flavour_fixture", ["ap", "px4"])
def test_clear_accepted_and_upload_refused(flavour_fixture: str,
                                           request: pytest.FixtureRequest) -> None:
    conn = request.getfixturevalue(flavour_fixture)
    conn.mav.mission_clear_all_send(1, 1, FENCE)
    ack = _reply(conn, "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (M.MAV_MISSION_ACCEPTED, FENCE)
    conn.mav.mission_count_send(1, 1, 2, M.MAV_MISSION_TYPE_MISSION)
    assert _reply(conn, "MISSION_ACK").type == M.MAV_MISSION_UNSUPPORTED
    conn.mav.mission_count_send(1, 1, 0, M.MAV_MISSION_TYPE_MISSION)  # an empty upload clears
    assert _reply(conn, "MISSION_ACK").type == M.MAV_MISSION_ACCEPTED


@pytest.mark.parametrize(("custom", "result"), [
    ((3 << 24) | (4 << 16), M.MAV_RESULT_ACCEPTED),  # AUTO.LOITER
    (6 << 16, M.MAV_RESULT_TEMPORARILY_REJECTED),  # OFFBOARD without a setpoint stream
])
def test_px4_set_mode_is_acked_as_do_set_mode(px4: Any, custom: int, result: int) -> None:
    """PX4 answers SET_MODE with COMMAND_ACK command 176 (it got no answer at all)."""
    px4.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom)
    ack = _reply(px4, "COMMAND_ACK")
    assert (ack.command, ack.result) == (M.MAV_CMD_DO_SET_MODE, result)


@pytest.mark.parametrize("flavour_fixture", ["ap", "px4"])
def test_timesync_request_is_answered_with_sim_time(flavour_fixture: str,
                                                    request: pytest.FixtureRequest) -> None:
    conn = request.getfixturevalue(flavour_fixture)
    conn.mav.timesync_send(0, 123456789)
    reply = conn.recv_match(type="TIMESYNC", blocking=True, timeout=wall_s(3))
    assert reply is not None, "no TIMESYNC reply"
    assert reply.ts1 == 123456789
    assert 1.0e9 <= reply.tc1 <= 30e9  # sim ns since boot: >= 1 s (the fixture waited), sane
    conn.mav.timesync_send(5, 6)  # a reply from the client: no answer
    assert conn.recv_match(type="TIMESYNC", blocking=True, timeout=wall_s(0.5)) is None
