"""SET_POSITION_TARGET_GLOBAL_INT: lat/lon/alt flown as the same local NED setpoint."""

from __future__ import annotations

import math
import time

import pytest
from sitl_support import POS_ONLY, Harness, M, mavutil_over_tcp
from timescale import mock_speedup, wall_s

from sitl_mock import Flavour, MockConfig
from sitl_mock.geo import ned_to_geodetic

pytestmark = pytest.mark.timeout(90)
HOME = MockConfig().home
VEL_ONLY = 0b110111000111


def _latlon(n: float, e: float) -> tuple[int, int]:
    g = ned_to_geodetic(HOME, n, e, 0.0)
    return round(g.lat_deg * 1e7), round(g.lon_deg * 1e7)


def test_ardupilot_guided_flies_to_a_relative_alt_global_target_over_tcp() -> None:
    config = MockConfig(flavour=Flavour.ARDUPILOT, speedup=mock_speedup(10.0), ekf_delay_s=0.5, beacon=None)
    with mavutil_over_tcp(config, source_system=1, source_component=191) as (sitl, conn):
        def command(cmd: int, *p: float) -> int:
            conn.mav.command_long_send(1, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p))))
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=wall_s(5),
                                  condition=f"COMMAND_ACK.command=={cmd}")
            assert ack is not None
            return int(ack.result)

        assert command(M.MAV_CMD_DO_SET_MODE, 1, 4) == 0  # GUIDED
        assert command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == 0
        ap = sitl.sitl.autopilot
        deadline = time.monotonic() + wall_s(20)
        while ap.state.pos_ned_m[2] > -9.7 and time.monotonic() < deadline:
            time.sleep(0.05)
        lat, lon = _latlon(20.0, 10.0)
        deadline = time.monotonic() + wall_s(30)
        while time.monotonic() < deadline:
            conn.mav.set_position_target_global_int_send(
                0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_ONLY, lat, lon, 12.0,
                0, 0, 0, 0, 0, 0, 0, 0)
            p = ap.state.pos_ned_m
            if math.hypot(p[0] - 20.0, p[1] - 10.0) < 0.2 and abs(p[2] + 12.0) < 0.2:
                break
            time.sleep(0.05)
        p = ap.state.pos_ned_m
        assert math.hypot(p[0] - 20.0, p[1] - 10.0) < 0.2 and p[2] == pytest.approx(-12.0,
                                                                                  abs=0.2)
        st = sitl.stats()
        assert st.setpoints_received > 5 and st.setpoints_unsupported_frame == 0
        assert st.commanded_position_bbox is not None
        assert st.commanded_position_bbox.max_ned_m == pytest.approx((20.0, 10.0, -12.0),
                                                                     abs=0.02)


def _px4_offboard(h: Harness, each: object) -> None:
    h.until_ready()
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert h.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, HOME.alt_m + 5.0) == 0
    h.run(6.0)
    h.run(1.5, 0.05, each)
    assert h.set_mode_px4(6) == 0


def test_px4_offboard_global_int_amsl_position() -> None:
    h = Harness(MockConfig(flavour=Flavour.PX4, beacon=None))
    lat, lon = _latlon(-10.0, 5.0)

    def send() -> None:
        h.send(h.tx.set_position_target_global_int_encode(
            0, 1, 1, M.MAV_FRAME_GLOBAL_INT, POS_ONLY, lat, lon, HOME.alt_m + 8.0,
            0, 0, 0, 0, 0, 0, 0, 0))

    _px4_offboard(h, send)
    h.run(20.0, 0.05, send)
    assert h.horizontal_distance(-10.0, 5.0) < 0.1
    assert h.position()[2] == pytest.approx(-8.0, abs=0.1)
    assert h.ap.mode.name == "OFFBOARD"


def test_px4_offboard_global_int_velocity_only_and_wrong_frame_counted() -> None:
    h = Harness(MockConfig(flavour=Flavour.PX4, beacon=None))

    def send() -> None:
        h.send(h.tx.set_position_target_global_int_encode(
            0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, VEL_ONLY, 0, 0, 0,
            1.0, -1.0, 0.0, 0, 0, 0, 0, 0))

    _px4_offboard(h, send)
    start = h.position()
    h.run(3.0, 0.05, send)
    p = h.position()
    assert p[0] - start[0] > 2.0 and start[1] - p[1] > 2.0  # flying north-west
    h.send(h.tx.set_position_target_global_int_encode(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0))
    assert h.ap.stats().setpoints_unsupported_frame == 1
