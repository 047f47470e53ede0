"""SET_POSITION_TARGET_LOCAL_NED in offset and body frames; unsupported frames warn once."""

from __future__ import annotations

import logging
import math

import pytest
from sitl_support import POS_ONLY, Harness, M

from sitl_mock import Flavour, MockConfig

PX4 = MockConfig(flavour=Flavour.PX4, ekf_delay_s=1.0, beacon=None)
POS_YAW = 0b100111111000  # position and yaw
VEL_ONLY = 0b110111000111


def _px4_offboard_facing_east() -> Harness:
    """Armed, OFFBOARD, hovering at (0, 0, -10) with yaw 90 deg (nose east)."""
    h = Harness(PX4)
    h.until_ready()
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert h.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, PX4.home.alt_m + 10) == 0
    h.run(10.0)

    def sp() -> None:
        h.setpoint(POS_YAW, (0.0, 0.0, -10.0), yaw=math.pi / 2)

    h.run(1.2, 0.05, sp)
    assert h.set_mode_px4(6) == 0
    h.run(6.0, 0.05, sp)
    assert h.ap.state.yaw_rad == pytest.approx(math.pi / 2, abs=0.02)
    return h


def test_offset_and_body_frames_become_local_ned_setpoints() -> None:
    h = _px4_offboard_facing_east()
    here = h.position()
    h.setpoint(POS_ONLY, (3.0, -1.0, 2.0), frame=M.MAV_FRAME_LOCAL_OFFSET_NED)
    assert h.ap.setpoint is not None
    assert h.ap.setpoint.pos_ned_m == pytest.approx((here[0] + 3, here[1] - 1, here[2] + 2))
    h.setpoint(POS_ONLY, (2.0, 0.0, 0.0), frame=M.MAV_FRAME_BODY_OFFSET_NED)  # 2 m ahead
    assert h.ap.setpoint.pos_ned_m == pytest.approx((here[0], here[1] + 2, here[2]), abs=0.05)
    h.setpoint(VEL_ONLY, vel=(1.0, 0.5, 0.0), frame=M.MAV_FRAME_BODY_NED)  # forward, right
    assert h.ap.setpoint.vel_ned_m_s == pytest.approx((-0.5, 1.0, 0.0), abs=0.03)
    assert h.ap.stats().setpoints_unsupported_frame == 0


def test_body_ned_velocity_flies_along_the_nose() -> None:
    h = _px4_offboard_facing_east()
    start = h.position()
    h.run(4.0, 0.05, lambda: h.setpoint(VEL_ONLY, vel=(1.5, 0.0, 0.0),
                                        frame=M.MAV_FRAME_BODY_OFFSET_NED))
    p = h.position()
    assert p[1] - start[1] > 3.0 and abs(p[0] - start[0]) < 0.3  # east, not north
    assert h.ap.mode.name == "OFFBOARD"


def test_unsupported_frame_warns_once_per_frame_and_counts_each(
        caplog: pytest.LogCaptureFixture) -> None:
    h = Harness(PX4)
    with caplog.at_level(logging.WARNING, logger="sitl_mock.autopilot"):
        for _ in range(20):
            h.setpoint(POS_ONLY, (1, 2, -3), frame=M.MAV_FRAME_BODY_FRD)
        h.setpoint(POS_ONLY, (1, 2, -3), frame=M.MAV_FRAME_GLOBAL)
    warned = [r for r in caplog.records if "unsupported frame" in r.getMessage()]
    assert len(warned) == 2
    assert h.ap.stats().setpoints_unsupported_frame == 21
