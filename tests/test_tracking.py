from __future__ import annotations

import math

import pytest

from companion.search.tracking import TrackPoint, VehicleTrack


def test_interpolates_between_reports() -> None:
    tr = VehicleTrack()
    tr.add(TrackPoint(0.0, 0.0, 0.0, -10.0))
    tr.add(TrackPoint(1.0, 2.0, -4.0, -10.0))
    p = tr.at(0.25)
    assert p is not None
    assert (p.north_m, p.east_m, p.down_m) == pytest.approx((0.5, -1.0, -10.0))


def test_extrapolates_briefly_with_velocity_then_gives_up() -> None:
    tr = VehicleTrack(max_extrapolation_s=0.5)
    tr.add(TrackPoint(0.0, 0.0, 0.0, -10.0, vn_m_s=1.0))
    p = tr.at(0.4)
    assert p is not None and p.north_m == pytest.approx(0.4)
    assert tr.at(0.6) is None
    assert tr.at(-0.1) is None


def test_rejects_reordered_and_non_finite_reports_and_stays_bounded() -> None:
    tr = VehicleTrack(maxlen=5)
    for k in range(10):
        assert tr.add(TrackPoint(float(k), float(k), 0.0, -10.0))
    assert len(tr) == 5
    assert not tr.add(TrackPoint(3.0, 0.0, 0.0, -10.0))
    assert tr.out_of_order == 1
    assert not tr.add(TrackPoint(11.0, math.nan, 0.0, -10.0))
    assert tr.at(4.0) is None  # dropped from the bounded history
    last = tr.last
    assert last is not None and last.time_s == 9.0
