"""Joint planning for several beacons (companion/planning/nlp.py ``joint_slots``,
companion/planning/planner.py, companion/search/multi.py ``joint``): the joint NLP solves, reduces
to the one-beacon problem when its own terms have zero weight, arrives heading on to the next
beacon; the multi-beacon request's next beacon, weights and transit legs; replans when an
estimate changes kind; one beacon untouched."""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import Config, replace_path
from companion.config.loader import load_config
from companion.estimation import Estimate
from companion.maths import density
from companion.planning import Planner, PlanRequest
from companion.planning.nlp import JOINT_PARAMETERS
from companion.planning.planner import JOINT_SLOTS, joint_capable
from companion.search.multi import CORNER_FRACTION, MultiSearch, corner_point, precision_deficit
from companion.search.tracking import TrackPoint

ROOT = Path(__file__).resolve().parents[1]
ALT_M = 10.0


@functools.cache
def multi_config() -> Config:
    cfg = load_config(ROOT / "configs" / "default.yaml")
    cfg = replace_path(cfg, "beacon.ids", [0, 1, 2])
    return replace_path(cfg, "planner.solver.max_wall_time_s", 60.0)


@functools.cache
def joint_planner() -> Planner:
    return Planner(multi_config())


def _request(cfg: Config, planner: Planner, *, pos: tuple[float, float] = (0.0, 0.0),
             vel: tuple[float, float] = (0.8, 0.0), est: tuple[float, float] = (12.0, 0.0),
             sigma: float = 0.2, **extra: object) -> PlanRequest:
    ests = np.array(est) + 0.3 * np.random.default_rng(3).standard_normal((40, 2))
    dens = density.estimate_density(ests, planner.domain_n, planner.domain_e, cfg.density.max_order)
    return PlanRequest(t_start_s=10.0, position_ne_m=np.array(pos), velocity_ne_m_s=np.array(vel),
                       estimate_ne_m=np.array(est), information=np.eye(2) / sigma**2, sigma_est_m=sigma,
                       density_params=dens.fixed_size_parameters(cfg.density.max_order),
                       altitude_m=ALT_M, **extra)  # type: ignore[arg-type]


def test_the_joint_nlp_is_built_for_several_beacons_only() -> None:
    one = Planner(load_config(ROOT / "configs" / "default.yaml"))
    assert one._joint_nlp is None  # one beacon: only the NLP of before
    p = joint_planner()
    assert p._joint_nlp is not None
    assert p._joint_nlp.names[-len(JOINT_PARAMETERS):] == JOINT_PARAMETERS
    assert p._joint_nlp.parameter_shapes["oth"] == (JOINT_SLOTS, 2)
    assert not joint_capable(replace_path(multi_config(), "planner.multi_beacon", "one_at_a_time"))


def test_a_request_without_next_or_weighted_others_is_the_one_beacon_problem() -> None:
    cfg, p = multi_config(), joint_planner()
    plain = _request(cfg, p)
    zero = dataclasses.replace(plain, others_ne_m=np.array([[5.0, 5.0]]),
                               others_information=np.eye(2)[None], others_weight=np.zeros(1))
    assert not zero.joint
    a, b = p.plan(plain), p.plan(zero)
    assert a.ok and b.ok
    np.testing.assert_array_equal(a.trajectory.control_points, b.trajectory.control_points)


def _solve_with(p: Planner, req: PlanRequest, nlp: object) -> np.ndarray:
    """Solve ``req`` on ``nlp`` (the one-beacon or the joint NLP) from the planner's own guess."""
    p0, v0 = p._clamp_start(req)
    x0, _ = p._guess(req, p0, v0)
    saved = p._nlp_for
    p._nlp_for = lambda _r: nlp  # type: ignore[method-assign]
    try:
        params = p._params(req, v0)
    finally:
        p._nlp_for = saved  # type: ignore[method-assign]
    n = nlp  # type: ignore[assignment]
    sol = n.solver(x0=np.clip(x0, n.lbx, n.ubx), p=params, lbx=n.lbx, ubx=n.ubx, lbg=n.lbg, ubg=n.ubg)
    assert n.solver.stats()["success"] or n.solver.stats()["return_status"] == "Solved_To_Acceptable_Level"
    return np.asarray(sol["x"]).ravel()


@settings(max_examples=6, deadline=None)
@given(st.floats(-20, 20), st.floats(-20, 20), st.floats(0.1, 3.0))
def test_the_joint_nlp_with_zero_weights_reduces_to_the_one_beacon_nlp(n: float, e: float,
                                                                        sigma: float) -> None:
    cfg, p = multi_config(), joint_planner()
    req = _request(cfg, p, est=(n, e), sigma=sigma)  # no next, no others: weight 0 everywhere
    x1 = _solve_with(p, req, p._nlp)
    xj = _solve_with(p, req, p._joint_nlp)
    np.testing.assert_allclose(xj, x1, rtol=1e-5, atol=1e-4)


def test_the_next_beacon_turns_the_arrival_towards_it() -> None:
    """A plan to a beacon 12 m ahead with the next one behind it to the side: with the ``next``
    term the end velocity points more towards the next beacon than without."""
    cfg, p = multi_config(), joint_planner()
    nxt = np.array([12.0, 20.0])
    base = _request(cfg, p)
    joint = dataclasses.replace(base, next_ne_m=nxt)
    assert joint.joint

    def heading(req: PlanRequest) -> float:
        res = p.plan(req)
        assert res.ok
        tr = res.trajectory
        v = tr.velocities(np.array([tr.tf_s - 1e-6]))[0]
        u = nxt - tr.end
        return float(v @ u / (np.linalg.norm(v) * np.linalg.norm(u) + 1e-9))

    res = p.plan(joint)
    assert "next" in res.terms and res.terms["next"] > 0.0
    assert heading(joint) > heading(base) + 0.05


def test_the_others_information_term_solves_and_is_free_once_they_are_precise() -> None:
    cfg, p = multi_config(), joint_planner()
    base = _request(cfg, p)
    others = dict(others_ne_m=np.array([[0.0, 15.0], [-10.0, -10.0]]),
                  others_weight=np.array([1.0, 1.0]))
    weak = p.plan(dataclasses.replace(base, others_information=np.stack([np.eye(2)] * 2), **others))
    sharp = p.plan(dataclasses.replace(base, others_information=np.stack([np.eye(2) / 0.05**2] * 2),
                                       **others))
    assert weak.ok and sharp.ok
    assert weak.terms["others"] > 0.1
    assert sharp.terms["others"] < 1e-3
    too_many = dataclasses.replace(base, others_ne_m=np.zeros((JOINT_SLOTS + 1, 2)),
                                   others_information=np.stack([np.eye(2)] * (JOINT_SLOTS + 1)),
                                   others_weight=np.ones(JOINT_SLOTS + 1))
    assert p.plan(too_many).fallback != ""  # a bad request falls back, never raises


def _est(n: float, e: float, sigma_m: float, *, ambiguous: bool = False, converged: bool = True,
         alt: tuple[float, float] | None = None, count: int = 50) -> Estimate:
    return Estimate(north_m=n, east_m=e, cov=np.eye(2) * sigma_m**2, n_measurements=count, time_s=0.0,
                    converged=converged, rejected=0, ambiguous=ambiguous, alternative_ne=alt)


@given(st.floats(0.01, 5.0), st.floats(0.01, 5.0))
def test_precision_deficit_is_zero_exactly_when_the_major_axis_meets_the_rule(s1: float, s2: float) -> None:
    cfg = multi_config()
    est = Estimate(north_m=0.0, east_m=0.0, cov=np.diag([s1**2, s2**2]), n_measurements=50, time_s=0.0,
                   converged=True, rejected=0)
    d = precision_deficit(cfg, est)
    assert 0.0 <= d <= 1.0
    major = max(s1, s2)
    if major <= 0.99 * cfg.termination.max_sigma_m:
        assert d == 0.0
    if major >= 1.01 * cfg.termination.max_sigma_m:
        assert d > 0.0


class _Fixed:
    """A stand-in estimator that returns a fixed estimate."""

    def __init__(self, est: Estimate) -> None:
        self.est = est

    def estimate(self) -> Estimate:
        return self.est


def _search(mode: str, ests: dict[int, Estimate], others_weight: float = 0.0) -> MultiSearch:
    cfg = replace_path(multi_config(), "planner.multi_beacon", mode)
    cfg = replace_path(cfg, "planner.others_information_weight", others_weight)
    s = MultiSearch(cfg)
    for i, e in ests.items():
        s.beacons[i].estimator = _Fixed(e)  # type: ignore[assignment]
        s.beacons[i].history.add(e)
        s.last_heard[i] = 0.0
    s.add_position(TrackPoint(0.0, 0.0, 0.0, -ALT_M))
    return s


def test_the_joint_request_carries_the_next_beacon_and_weights_by_the_precision_deficit() -> None:
    # the focus is not yet precise (an NLP plan), beacon 1 is 10 m on, beacon 2 far and precise
    s = _search("joint", {0: _est(5.0, 0.0, 1.0), 1: _est(15.0, 0.0, 0.5), 2: _est(30.0, 0.0, 0.1)})
    req = s.plan_request(0.0, np.zeros(2), np.zeros(2), ALT_M, None)
    assert s.focus_id == 0 and not req.explore
    np.testing.assert_allclose(req.next_ne_m, [15.0, 0.0])  # type: ignore[arg-type]
    np.testing.assert_allclose(req.others_ne_m, [[15.0, 0.0], [30.0, 0.0]])  # type: ignore[arg-type]
    assert req.others_weight is not None and np.all(req.others_weight == 0.0)  # the default: off
    weighted = _search("joint", {0: _est(5.0, 0.0, 1.0), 1: _est(15.0, 0.0, 0.5), 2: _est(30.0, 0.0, 0.1)},
                       others_weight=2.0).plan_request(0.0, np.zeros(2), np.zeros(2), ALT_M, None)
    cfg = multi_config()
    w = weighted.others_weight
    assert w is not None
    # beacon 1 (1-sigma 0.5 m) is short of max_sigma (0.27 m) by 1 - (0.27/0.5)^2; beacon 2 is not
    assert w[0] == pytest.approx(2.0 * cfg.planner.weights.fim * (1.0 - (0.27 / 0.5) ** 2), rel=1e-6)
    assert w[1] == 0.0
    base = _search("one_at_a_time",
                   {0: _est(5.0, 0.0, 1.0), 1: _est(15.0, 0.0, 0.5), 2: _est(30.0, 0.0, 0.1)})
    plain = base.plan_request(0.0, np.zeros(2), np.zeros(2), ALT_M, None)
    assert plain.next_ne_m is None and plain.others_ne_m is None and not plain.joint


def test_a_precise_focus_is_flown_to_in_transit_legs_and_then_through() -> None:
    cfg = multi_config()
    reach = cfg.vehicle.max_speed_m_s * (cfg.planner.replan_period_s + 1.0)
    # beacon 1 straight on beyond the focus: no corner to cut
    s = _search("joint", {0: _est(20.0, 0.0, 0.1), 1: _est(30.0, 0.0, 0.1)})
    far = s.plan_request(0.0, np.zeros(2), np.zeros(2), ALT_M, None)
    assert far.explore and far.joint
    np.testing.assert_allclose(far.estimate_ne_m, [reach, 0.0], atol=1e-12)  # a replan period's flight on
    np.testing.assert_allclose(far.next_ne_m, [20.0, 0.0], atol=1e-12)  # type: ignore[arg-type]
    near = s.plan_request(1.0, np.array([17.0, 0.0]), np.array([1.0, 0.0]), ALT_M, None)
    assert near.explore and near.next_ne_m is None
    np.testing.assert_allclose(near.estimate_ne_m, [17.0 + reach, 0.0], atol=1e-12)  # through the focus
    assert math.isclose(float(np.hypot(*(near.estimate_ne_m - [17.0, 0.0]))), reach)


def test_a_transit_leg_cuts_the_corner_inside_the_termination_disc() -> None:
    cfg = multi_config()
    r_t = cfg.termination.radius_m
    # beacon 1 is behind the vehicle's left: the leg aims inside the corner, within r_t of the focus
    s = _search("joint", {0: _est(20.0, 0.0, 0.1), 1: _est(10.0, 10.0, 0.1)})
    near = s.plan_request(1.0, np.array([17.0, 0.0]), np.array([1.0, 0.0]), ALT_M, None)
    aim = corner_point(np.array([17.0, 0.0]), np.array([20.0, 0.0]), np.array([10.0, 10.0]),
                       CORNER_FRACTION * r_t)
    assert 0.0 < float(np.hypot(*(aim - [20.0, 0.0]))) <= CORNER_FRACTION * r_t < r_t
    assert aim[0] < 20.0 and aim[1] > 0.0  # towards both the vehicle and the next beacon
    # the leg is the line from the vehicle through the inset point, as far on as before
    d = near.estimate_ne_m - np.array([17.0, 0.0])
    assert math.isclose(float(np.hypot(*d)), cfg.vehicle.max_speed_m_s * (cfg.planner.replan_period_s + 1.0))
    a = aim - np.array([17.0, 0.0])
    assert abs(float(d[0] * a[1] - d[1] * a[0])) < 1e-9  # collinear


@given(st.floats(-40, 40), st.floats(-40, 40), st.floats(-40, 40), st.floats(-40, 40), st.floats(0.0, 2.0))
def test_the_corner_point_is_within_the_inset_and_none_when_straight_on(
        pn: float, pe: float, qn: float, qe: float, inset: float) -> None:
    focus = np.array([1.0, 2.0])
    p0, nxt = np.array([pn, pe]), np.array([qn, qe])
    aim = corner_point(p0, focus, nxt, inset)
    assert float(np.hypot(*(aim - focus))) <= inset + 1e-12
    straight = corner_point(focus - np.array([5.0, 0.0]), focus, focus + np.array([7.0, 0.0]), inset)
    np.testing.assert_allclose(straight, focus, atol=1e-12)


def test_the_baseline_flies_first_to_the_beacon_nearest_by_range_while_all_are_circles() -> None:
    # at the start every estimate is a range circle centred on the vehicle: the nearest beacon is
    # the one of the smallest radius (not the first id, as the centres tie)
    circles = {0: _est(0.0, 0.0, 30.0, ambiguous=True, converged=False),
               1: _est(0.0, 0.0, 4.0, ambiguous=True, converged=False),
               2: _est(0.0, 0.0, 12.0, ambiguous=True, converged=False)}
    s = _search("one_at_a_time", circles)
    s.plan_request(0.0, np.zeros(2), np.zeros(2), ALT_M, None)
    assert s.focus_id == 1
    # once the focus is more than a circle it is kept until localized, even when another is nearer
    s.beacons[1].estimator = _Fixed(_est(0.0, 4.0, 0.5))  # type: ignore[assignment]
    s.beacons[2].estimator = _Fixed(_est(1.0, 0.0, 0.5))  # type: ignore[assignment]
    s.plan_request(1.0, np.zeros(2), np.zeros(2), ALT_M, None)
    assert s.focus_id == 1


def test_the_joint_density_is_the_mixture_of_the_unlocalized_beacons() -> None:
    ests = {0: _est(5.0, 0.0, 1.0), 1: _est(-20.0, 25.0, 0.5), 2: _est(30.0, 0.0, 0.1)}
    on = _search("joint", ests)
    req = on.plan_request(0.0, np.zeros(2), np.zeros(2), ALT_M, None)
    cfg = multi_config()
    mo = cfg.density.max_order
    own = on.beacons[0].history.density().fixed_size_parameters(mo)
    other = on.beacons[1].history.density().fixed_size_parameters(mo)
    w1 = cfg.planner.others_density_weight * precision_deficit(cfg, ests[1])
    assert w1 > 0.0  # beacon 2 is precise: weight 0
    np.testing.assert_allclose(req.density_params, (own + w1 * other) / (1.0 + w1))
    off = _search("joint", ests)
    off.cfg = replace_path(off.cfg, "planner.others_density_weight", 0.0)
    plain = off.plan_request(0.0, np.zeros(2), np.zeros(2), ALT_M, None)
    np.testing.assert_array_equal(plain.density_params, own)


@pytest.mark.parametrize("mode", ["joint", "one_at_a_time"])
def test_a_change_of_kind_of_an_estimate_asks_for_a_replan_in_joint_mode_only(mode: str) -> None:
    s = _search(mode, {0: _est(5.0, 0.0, 1.0, ambiguous=True, converged=False, alt=(5.0, 3.0)),
                       1: _est(15.0, 0.0, 0.5)})
    asked: list[int] = []
    s.on_replan_wanted = lambda: asked.append(1)
    s._check_kind(0)
    s._check_kind(1)
    assert asked == []  # the first look is not a change
    s.beacons[0].estimator = _Fixed(_est(5.0, 0.0, 1.0))  # type: ignore[assignment]  # the mirror ruled out
    s._check_kind(0)
    assert asked == ([1] if mode == "joint" else [])


def test_one_beacon_never_asks_for_a_replan_nor_carries_joint_fields() -> None:
    cfg = load_config(ROOT / "configs" / "default.yaml")
    s = MultiSearch(cfg)
    assert s.single
    asked: list[int] = []
    s.on_replan_wanted = lambda: asked.append(1)
    s.beacons[0].estimator = _Fixed(_est(5.0, 0.0, 0.1))  # type: ignore[assignment]
    s.beacons[0].history.add(_est(5.0, 0.0, 0.1))
    s._check_kind(0)
    s.add_position(TrackPoint(0.0, 0.0, 0.0, -ALT_M))
    req = s.plan_request(0.0, np.zeros(2), np.zeros(2), ALT_M, None)
    assert asked == [] and not req.joint and req.next_ne_m is None and req.others_ne_m is None
