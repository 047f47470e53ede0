"""The Trajectory value: derivatives against finite differences, clamping outside the
interval, exact de Casteljau subdivision, immutability and input rejection."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.interpolate import BPoly

from companion.maths.trajectory import Trajectory, TrajectorySample, hover

coords = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False, allow_infinity=False)


@st.composite
def trajectories(draw: st.DrawFn, max_order: int = 9) -> Trajectory:
    m = draw(st.integers(min_value=2, max_value=max_order))
    flat = draw(st.lists(coords, min_size=2 * (m + 1), max_size=2 * (m + 1)))
    t0 = draw(st.floats(min_value=-100.0, max_value=1000.0))
    duration = draw(st.floats(min_value=0.5, max_value=60.0))
    down = draw(st.floats(min_value=-100.0, max_value=0.0))
    return Trajectory(np.array(flat).reshape(m + 1, 2), t0, t0 + duration, down)


def oracle(traj: Trajectory) -> BPoly:
    return BPoly(traj.control_points[:, None, :], [traj.t0_s, traj.tf_s])


def cp_scale(traj: Trajectory) -> float:
    return 1.0 + float(np.max(np.abs(traj.control_points)))


@given(trajectories(), st.floats(0.05, 0.95))
def test_velocity_and_acceleration_match_finite_differences(traj: Trajectory, frac: float) -> None:
    t = traj.t0_s + frac * traj.duration_s
    h = 1e-4 * traj.duration_s
    s, sp, sm = traj.sample(t), traj.sample(t + h), traj.sample(t - h)
    fd_v = (sp.position_ne_m - sm.position_ne_m) / (2 * h)
    fd_a = (sp.position_ne_m - 2 * s.position_ne_m + sm.position_ne_m) / h**2
    m = traj.order
    v_scale = cp_scale(traj) * m / traj.duration_s
    a_scale = v_scale * m / traj.duration_s
    np.testing.assert_allclose(s.velocity_ne_m_s, fd_v, rtol=0, atol=1e-5 * v_scale * m**2)
    # the second difference loses ~eps |p| / h^2 to rounding; compare with a matching tolerance
    atol_a = 1e-5 * a_scale * m**2 + 1e-15 * cp_scale(traj) / h**2 * 10
    np.testing.assert_allclose(s.accel_ne_m_s2, fd_a, rtol=0, atol=atol_a)


@given(trajectories(), st.lists(st.floats(0.0, 1.0), min_size=1, max_size=10))
def test_sample_and_vectorised_forms_match_bpoly(traj: Trajectory, fracs: list[float]) -> None:
    t = traj.t0_s + np.array(fracs) * traj.duration_s
    t = t[t < traj.tf_s]  # sample() holds the end (zero velocity) from tf on
    if t.size == 0:
        return
    ref = oracle(traj)
    tol = 1e-9 * cp_scale(traj) * traj.order**2 / min(1.0, traj.duration_s) ** 2
    np.testing.assert_allclose(traj.positions(t), ref(t), rtol=0, atol=tol)
    np.testing.assert_allclose(traj.velocities(t), ref.derivative()(t), rtol=0, atol=tol)
    np.testing.assert_allclose(traj.accelerations(t), ref.derivative(2)(t), rtol=0, atol=tol)
    for k, tk in enumerate(t):
        s = traj.sample(float(tk))
        assert isinstance(s, TrajectorySample)
        assert s.time_s == tk and s.down_m == traj.down_m
        np.testing.assert_allclose(s.position_ne_m, traj.positions(t)[k], rtol=0, atol=tol)
        np.testing.assert_allclose(s.velocity_ne_m_s, traj.velocities(t)[k], rtol=0, atol=tol)
        np.testing.assert_allclose(s.accel_ne_m_s2, traj.accelerations(t)[k], rtol=0, atol=tol)


@given(trajectories(), st.floats(1e-3, 1e4))
def test_clamping_outside_the_interval(traj: Trajectory, dt: float) -> None:
    before = traj.sample(traj.t0_s - dt)
    np.testing.assert_array_equal(before.position_ne_m, traj.start)
    np.testing.assert_array_equal(before.velocity_ne_m_s, [0.0, 0.0])
    np.testing.assert_array_equal(before.accel_ne_m_s2, [0.0, 0.0])
    for t_after in (traj.tf_s, traj.tf_s + dt):
        after = traj.sample(t_after)
        np.testing.assert_array_equal(after.position_ne_m, traj.end)
        np.testing.assert_array_equal(after.velocity_ne_m_s, [0.0, 0.0])
        np.testing.assert_array_equal(after.accel_ne_m_s2, [0.0, 0.0])
        assert after.down_m == traj.down_m
    # the vectorised forms agree with sample() outside the interval
    outside = np.array([traj.t0_s - dt, traj.tf_s + dt])
    np.testing.assert_allclose(traj.positions(outside), [traj.start, traj.end], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(traj.velocities(outside), np.zeros((2, 2)))
    np.testing.assert_array_equal(traj.accelerations(outside), np.zeros((2, 2)))


def test_samples_returned_are_independent_of_the_trajectory() -> None:
    traj = Trajectory(np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 1.0]]), 0.0, 2.0)
    end = traj.sample(5.0)
    end.position_ne_m[0] = 99.0
    end.velocity_ne_m_s[0] = 99.0
    assert traj.end[0] == 3.0
    np.testing.assert_array_equal(traj.sample(6.0).accel_ne_m_s2, [0.0, 0.0])


def test_hand_example_quadratic() -> None:
    # control points (0,0), (1,2), (3,1) on [0, 2]: p(1) = 0.25*0 + 0.5*(1,2) + 0.25*(3,1)
    traj = Trajectory(np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 1.0]]), 0.0, 2.0, -10.0)
    s = traj.sample(1.0)
    np.testing.assert_allclose(s.position_ne_m, [1.25, 1.25])
    # p'(t) = (m / T) * [(1-tau)(c1-c0) + tau (c2-c1)] with m/T = 1 -> tau=0.5: (1.5, 0.5)
    np.testing.assert_allclose(s.velocity_ne_m_s, [1.5, 0.5])
    # p'' = m (m-1) / T^2 (c2 - 2 c1 + c0) = 0.5 * (1, -3)
    np.testing.assert_allclose(s.accel_ne_m_s2, [0.5, -1.5])
    assert s.down_m == -10.0 and traj.order == 2 and traj.duration_s == 2.0


@given(trajectories(), st.floats(0.0, 0.999), st.lists(st.floats(0.0, 1.0), min_size=1,
                                                       max_size=8))
def test_split_at_is_exact(traj: Trajectory, split_frac: float, fracs: list[float]) -> None:
    t_s = traj.t0_s + split_frac * traj.duration_s
    if not t_s < traj.tf_s:
        return
    right = traj.split_at(t_s)
    assert right.order == traj.order
    assert right.t0_s == t_s and right.tf_s == traj.tf_s and right.down_m == traj.down_m
    t = t_s + np.array(fracs) * (traj.tf_s - t_s)
    t = t[t < traj.tf_s]
    scale = cp_scale(traj) * traj.order**2 / min(1.0, traj.duration_s) ** 2
    np.testing.assert_allclose(right.positions(t), traj.positions(t), rtol=0, atol=1e-9 * scale)
    # velocity and acceleration scale with the horizon: still the same curve in time
    np.testing.assert_allclose(right.velocities(t), traj.velocities(t), rtol=0,
                               atol=1e-8 * scale / min(1.0, traj.tf_s - t_s))
    np.testing.assert_allclose(right.accelerations(t), traj.accelerations(t), rtol=0,
                               atol=1e-7 * scale / min(1.0, traj.tf_s - t_s) ** 2)
    np.testing.assert_allclose(right.start, traj.sample(t_s).position_ne_m, rtol=0,
                               atol=1e-9 * scale)
    np.testing.assert_array_equal(right.end, traj.end)


def test_split_at_start_is_identity_and_rejects_outside() -> None:
    traj = Trajectory(np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 1.0], [4.0, 4.0]]), 1.0, 3.0)
    np.testing.assert_allclose(traj.split_at(1.0).control_points, traj.control_points)
    for bad in (0.999, 3.0, 3.5, float("nan")):
        with pytest.raises(ValueError):
            traj.split_at(bad)


def test_control_points_are_immutable_and_copied() -> None:
    src = np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 1.0]])
    traj = Trajectory(src, 0.0, 2.0)
    src[1, 0] = 100.0  # the caller's array is not shared
    assert traj.control_points[1, 0] == 1.0
    assert not traj.control_points.flags.writeable
    with pytest.raises(ValueError):
        traj.control_points[0, 0] = 1.0
    with pytest.raises(ValueError):
        traj.start[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        traj.tf_s = 10.0  # type: ignore[misc]


def test_hover_stays_put() -> None:
    traj = hover(np.array([3.0, -4.0]), 10.0, 5.0, -12.0, order=4)
    assert traj.order == 4 and traj.t0_s == 10.0 and traj.tf_s == 15.0
    for t in (9.0, 10.0, 12.3, 15.0, 20.0):
        s = traj.sample(t)
        np.testing.assert_allclose(s.position_ne_m, [3.0, -4.0])
        np.testing.assert_allclose(s.velocity_ne_m_s, [0.0, 0.0], atol=1e-12)
        assert s.down_m == -12.0


NAN = float("nan")
INF = float("inf")
GOOD = np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 1.0]])


@pytest.mark.parametrize(
    ("cp", "t0", "tf", "down"),
    [
        pytest.param(GOOD[:, 0], 0.0, 1.0, 0.0, id="1-d"),
        pytest.param(np.zeros((3, 3)), 0.0, 1.0, 0.0, id="3 columns"),
        pytest.param(np.zeros((2, 2)), 0.0, 1.0, 0.0, id="order 1"),
        pytest.param(np.zeros((0, 2)), 0.0, 1.0, 0.0, id="empty"),
        pytest.param(np.zeros((3, 2, 1)), 0.0, 1.0, 0.0, id="3-d"),
        pytest.param(np.where(GOOD == 1.0, NAN, GOOD), 0.0, 1.0, 0.0, id="nan point"),
        pytest.param(np.where(GOOD == 1.0, INF, GOOD), 0.0, 1.0, 0.0, id="inf point"),
        pytest.param(GOOD, 1.0, 1.0, 0.0, id="tf == t0"),
        pytest.param(GOOD, 2.0, 1.0, 0.0, id="tf < t0"),
        pytest.param(GOOD, NAN, 1.0, 0.0, id="nan t0"),
        pytest.param(GOOD, 0.0, NAN, 0.0, id="nan tf"),
        pytest.param(GOOD, 0.0, INF, 0.0, id="inf tf"),
        pytest.param(GOOD, 0.0, 1.0, NAN, id="nan down"),
    ],
)
def test_rejects_invalid(cp: np.ndarray, t0: float, tf: float, down: float) -> None:
    with pytest.raises(ValueError):
        Trajectory(cp, t0, tf, down)


@pytest.mark.parametrize("t", [NAN, INF, -INF])
def test_sample_rejects_non_finite_time(t: float) -> None:
    # a NaN time used to fall through both clamps and return the start with a non-zero velocity
    traj = Trajectory(GOOD, 0.0, 2.0)
    with pytest.raises(ValueError):
        traj.sample(t)
