"""--start: the vehicle boots (and sets home) away from the EKF origin (--home)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import pymap3d
import pytest
from pymavlink import mavutil
from timescale import mock_speedup, wall_s

from sitl_mock import Flavour, MockConfig, MockSitlThread
from sitl_mock.cli import build_parser, config_from_args

pytestmark = pytest.mark.timeout(60)
M = mavutil.mavlink
START = (80.0, 30.0)


@contextlib.contextmanager
def _link(flavor: Flavour) -> Iterator[tuple[MockSitlThread, Any]]:
    config = MockConfig(flavour=flavor, speedup=mock_speedup(5.0), ekf_delay_s=0.5, start_ned_m=START,
                        target_ned_m=(90.0, 30.0))
    with MockSitlThread(config, "tcpin:127.0.0.1:0") as sitl:
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{sitl.local_address[1]}",
                                          source_system=255, source_component=190,
                                          dialect="ardupilotmega")
        try:
            yield sitl, conn
        finally:
            conn.close()


def _wait(conn: Any, mtype: str, timeout_s: float = 5.0) -> Any:
    m = conn.recv_match(type=mtype, blocking=True, timeout=wall_s(timeout_s))
    assert m is not None, f"no {mtype}"
    return m


def _wait_or_ask(conn: Any, mtype: str, msg_id: int) -> Any:
    """``mtype``, sent once when the EKF is ready; asked for (REQUEST_MESSAGE) when that one was
    sent before this client connected (a loaded machine connects late)."""
    m = conn.recv_match(type=mtype, blocking=True, timeout=wall_s(2.0))
    if m is None:
        conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)
        m = _wait(conn, mtype)
    return m


def _ned_of(origin: Any, lat_e7: int, lon_e7: int) -> tuple[float, float]:
    n, e, _ = pymap3d.geodetic2ned(lat_e7 / 1e7, lon_e7 / 1e7, origin.altitude / 1e3,
                                   origin.latitude / 1e7, origin.longitude / 1e7,
                                   origin.altitude / 1e3)
    return float(n), float(e)


def test_ardupilot_home_position_is_start_from_origin_with_zero_local_xyz() -> None:
    with _link(Flavour.ARDUPILOT) as (sitl, conn):
        # both are sent once when the EKF is ready (0.5 s sim)
        origin = _wait_or_ask(conn, "GPS_GLOBAL_ORIGIN", M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        home = _wait_or_ask(conn, "HOME_POSITION", M.MAVLINK_MSG_ID_HOME_POSITION)
        assert (origin.latitude, origin.longitude) == (round(46.55e7), round(7.98e7))
        assert _ned_of(origin, home.latitude, home.longitude) == pytest.approx(START, abs=0.05)
        assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
        conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_POSITION, 5, 1)
        lpn = _wait(conn, "LOCAL_POSITION_NED")  # relative to the EKF origin
        assert (lpn.x, lpn.y) == pytest.approx(START, abs=0.01)
        gpi = _wait(conn, "GLOBAL_POSITION_INT")
        assert (gpi.lat, gpi.lon) == (home.latitude, home.longitude)
        assert sitl.sitl.sim.beacon is not None
        assert sitl.sitl.sim.beacon.slant_range_m(sitl.sitl.autopilot.state.pos_ned_m) == (
            pytest.approx(10.0))  # the target is relative to the origin too


def test_px4_home_position_local_xy_is_the_start() -> None:
    with _link(Flavour.PX4) as (_, conn):
        home = _wait(conn, "HOME_POSITION")
        assert (home.x, home.y, home.z) == pytest.approx((*START, 0.0), abs=0.01)
        conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                   M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0)
        origin = _wait(conn, "GPS_GLOBAL_ORIGIN")
        assert _ned_of(origin, home.latitude, home.longitude) == pytest.approx(START, abs=0.05)


def test_start_cli_option() -> None:
    args = build_parser().parse_args(["--connect", "udpin:127.0.0.1:0", "--start", "80,30"])
    assert config_from_args(args).start_ned_m == START
    assert config_from_args(build_parser().parse_args(
        ["--connect", "udpin:127.0.0.1:0"])).start_ned_m == (0.0, 0.0)
