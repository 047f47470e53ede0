"""PX4 flavour: ESTIMATOR_STATUS on request, its flags following the position validity.

The companion asks PX4 for ESTIMATOR_STATUS (MAV_CMD_SET_MESSAGE_INTERVAL) and trusts the
position on ESTIMATOR_POS_HORIZ_ABS; flags 0 means uninitialised.
"""

from __future__ import annotations

import pytest
from sitl_support import Harness, M

from sitl_mock import FaultConfig, Flavour, MockConfig, Window

ABS = M.ESTIMATOR_POS_HORIZ_ABS | M.ESTIMATOR_PRED_POS_HORIZ_ABS


def _px4(**kw: object) -> Harness:
    return Harness(MockConfig(flavour=Flavour.PX4, ekf_delay_s=2.0, beacon=None,
                              faults=FaultConfig(gps_loss=(Window(10.0, 15.0),)), **kw))


def _flags_between(h: Harness, t0: float, t1: float) -> list[int]:
    h.run(t1 - h.t)
    msgs = h.take("ESTIMATOR_STATUS")
    return [m.flags for m in msgs if t0 * 1e6 <= m.time_usec <= t1 * 1e6]


def test_px4_streams_estimator_status_with_position_flags() -> None:
    h = _px4()
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
                     500_000) == M.MAV_RESULT_ACCEPTED
    h.run(0.9)
    early = h.take("ESTIMATOR_STATUS")
    assert early and all(m.flags == 0 for m in early)  # uninitialised
    aligning = _flags_between(h, 1.0, 1.9)
    assert aligning and all(f & M.ESTIMATOR_CONST_POS_MODE and not f & ABS for f in aligning)
    h.run(3.0 - h.t)
    h.take()
    h.run(5.0)  # t 3..8: position valid
    good = h.take("ESTIMATOR_STATUS")
    assert len(good) == pytest.approx(10, abs=1)  # 2 Hz
    for m in good:
        assert m.flags & ABS == ABS and not m.flags & M.ESTIMATOR_CONST_POS_MODE
        assert m.flags & M.ESTIMATOR_ATTITUDE and m.flags & M.ESTIMATOR_VELOCITY_HORIZ
        assert (m.pos_horiz_accuracy, m.pos_vert_accuracy) == pytest.approx((0.9, 1.8))
        assert 0.0 < m.pos_horiz_ratio < 1.0 and 0.0 < m.vel_ratio < 1.0
    lost = _flags_between(h, 10.1, 14.9)
    assert lost and all(not f & ABS and f & M.ESTIMATOR_GPS_GLITCH for f in lost)
    back = _flags_between(h, 15.1, 17.0)
    assert back and all(f & ABS == ABS and not f & M.ESTIMATOR_GPS_GLITCH for f in back)


def test_px4_estimator_status_accuracy_without_position_is_large() -> None:
    h = _px4()
    h.run(11.0)
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE,
                     M.MAVLINK_MSG_ID_ESTIMATOR_STATUS) == M.MAV_RESULT_ACCEPTED
    (m,) = h.of("ESTIMATOR_STATUS")
    assert not m.flags & ABS and m.pos_horiz_accuracy >= 50.0


def test_px4_answers_request_message_estimator_status() -> None:
    h = _px4(pos_noise_m=2.5)
    h.run(3.0)
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE,
                     M.MAVLINK_MSG_ID_ESTIMATOR_STATUS) == M.MAV_RESULT_ACCEPTED
    (m,) = h.of("ESTIMATOR_STATUS")
    assert m.flags & ABS == ABS
    assert (m.pos_horiz_accuracy, m.pos_vert_accuracy) == pytest.approx((2.5, 2.5))
