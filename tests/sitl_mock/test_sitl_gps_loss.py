"""GPS loss on the PX4 flavour: no position at once, the failsafe (Descend) after COM_POS_FS_DELAY."""

from __future__ import annotations

import math

import pytest
from sitl_support import POS_VEL, Harness, M

from sitl_mock import FaultConfig, Flavour, MockConfig, Window


def _offboard_at_10m(delay_s: float | None) -> Harness:
    params = {} if delay_s is None else {"COM_POS_FS_DELAY": delay_s}
    h = Harness(MockConfig(flavour=Flavour.PX4, ekf_delay_s=1.0, beacon=None, params=params,
                           faults=FaultConfig(gps_loss=(Window(20.0, 30.0),))))
    h.until_ready()
    h.send(h.tx.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 10.0, M.MAV_PARAM_TYPE_REAL32))
    assert h.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert h.command(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == 0
    h.run(10.0)

    def stream() -> None:
        h.setpoint(POS_VEL, (0.0, 0.0, -10.0))
    h.run(1.5, every_s=0.05, each=stream)
    assert h.set_mode_px4(6) == 0
    h.run(20.0 - h.t, every_s=0.05, each=stream)
    h.take()
    return h


def _stream_until(h: Harness, until_s: float) -> None:
    h.run(until_s - h.t, every_s=0.05, each=lambda: h.setpoint(POS_VEL, (0.0, 0.0, -10.0)))


@pytest.mark.parametrize("delay_s", [None, 5.0])
def test_px4_position_failsafe_waits_com_pos_fs_delay(delay_s: float | None) -> None:
    h = _offboard_at_10m(delay_s)
    wait = 1.0 if delay_s is None else delay_s  # PX4's default COM_POS_FS_DELAY is 1 s
    _stream_until(h, 20.0 + wait - 0.2)
    got = h.take()
    assert not [m for m in got if m.get_type() == "LOCAL_POSITION_NED"]  # gone at once
    assert h.ap.mode.name == "OFFBOARD"  # not yet failed over
    _stream_until(h, 20.0 + wait + 0.3)
    assert h.ap.mode.behaviour.name == "DESCEND"
    assert any("no position" in m.text for m in h.of("STATUSTEXT"))
