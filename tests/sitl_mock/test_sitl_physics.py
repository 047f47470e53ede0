"""Dynamics limits (property tests) and the geodetic conversion against pymap3d."""

from __future__ import annotations

import math

import pymap3d
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sitl_mock.dynamics import Gains, Limits, Reference, State, step
from sitl_mock.geo import GeoPoint, geodetic_to_ned, ned_to_geodetic

coord = st.floats(min_value=-500.0, max_value=500.0)
speed = st.floats(min_value=-30.0, max_value=30.0)


@given(st.tuples(coord, coord, st.floats(min_value=-100.0, max_value=-1.0)),
       st.tuples(speed, speed, speed), st.tuples(speed, speed, speed))
def test_tracker_never_exceeds_speed_and_accel_limits(pos: tuple[float, float, float],
                                                      vel: tuple[float, float, float],
                                                      acc: tuple[float, float, float]) -> None:
    lim, gains = Limits(), Gains()
    s = State(pos_ned_m=(0.0, 0.0, -20.0))
    ref = Reference(pos_ned_m=pos, vel_ned_m_s=vel, acc_ned_m_s2=acc)
    for _ in range(400):
        s = step(s, ref, 0.02, limits=lim, gains=gains)
        vh = math.hypot(s.vel_ned_m_s[0], s.vel_ned_m_s[1])
        ah = math.hypot(s.acc_ned_m_s2[0], s.acc_ned_m_s2[1])
        assert vh <= lim.max_speed_h_m_s + 1e-6
        assert ah <= lim.max_accel_h_m_s2 + gains.drag_1_s * lim.max_speed_h_m_s + 1e-6
        assert -lim.max_speed_up_m_s - 1e-6 <= s.vel_ned_m_s[2] <= lim.max_speed_down_m_s + 1e-6
        assert s.pos_ned_m[2] <= 0.0


def test_tracker_converges_on_a_position_with_feed_forward_zero() -> None:
    s = State(pos_ned_m=(0.0, 0.0, -10.0))
    ref = Reference.hold((25.0, -5.0, -15.0))
    for _ in range(50 * 20):
        s = step(s, ref, 0.02, limits=Limits(), gains=Gains())
    assert math.dist(s.pos_ned_m, (25.0, -5.0, -15.0)) < 0.05


def test_motors_off_falls_and_stops_on_the_ground() -> None:
    s = State(pos_ned_m=(3.0, 4.0, -5.0))
    for _ in range(200):
        s = step(s, None, 0.02, limits=Limits(), gains=Gains())
    assert s.pos_ned_m == (3.0, 4.0, 0.0) and s.vel_ned_m_s == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("home", [GeoPoint(46.55, 7.98, 2000.0), GeoPoint(-35.36, 149.16, 584.0),
                                  GeoPoint(69.0, -20.0, 10.0)])
@pytest.mark.parametrize("ned", [(100.0, 0.0, 0.0), (0.0, -250.0, -30.0), (700.0, 900.0, 5.0)])
def test_flat_earth_matches_pymap3d(home: GeoPoint, ned: tuple[float, float, float]) -> None:
    g = ned_to_geodetic(home, *ned)
    lat, lon, alt = pymap3d.ned2geodetic(*ned, home.lat_deg, home.lon_deg, home.alt_m)
    tol = 0.01 + 3e-7 * math.hypot(*ned[:2]) ** 2  # arc lengths vs tangent plane: ~ d^2
    n, e, d = pymap3d.geodetic2ned(g.lat_deg, g.lon_deg, g.alt_m, home.lat_deg, home.lon_deg,
                                   home.alt_m)
    assert math.dist((n, e), ned[:2]) < tol
    assert g.alt_m == pytest.approx(home.alt_m - ned[2])
    back = geodetic_to_ned(home, GeoPoint(lat, lon, alt))
    assert math.dist(back[:2], ned[:2]) < tol
    rt = geodetic_to_ned(home, g)
    assert math.dist(rt, ned) < 1e-6
