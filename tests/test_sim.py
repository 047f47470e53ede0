"""Closed-loop simulation: the issue's command localizes, deterministically, without the truth."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion.cli.main import main
from companion.config import replace_path
from companion.config.loader import load_config
from companion.search.termination import is_localized
from companion.study.sim import simulate

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def paper_cfg():  # type: ignore[no-untyped-def]
    # no wall-clock limit on a solve here: a late solve is a failure under real time only
    return replace_path(load_config(REPO / "configs" / "paper.yaml"), "planner.solver.max_wall_time_s", 600.0)


def test_issue_command_localizes_and_reports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sim.json"
    rc = main(["sim", "--config", str(REPO / "configs" / "paper.yaml"), "--target", "-25,15",
               "--sigma", "0.1", "--seed", "1", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "LOCALIZED" in text and "e_loc(20 s)" in text and "t_f" in text
    data = json.loads(out.read_text())
    assert data["localized"] is True
    assert data["eloc_tf_m"] < 1.0
    assert data["t_f_s"] < 400
    assert len(data["solve_times_s"]) == data["replans"] > 0


def test_deterministic_for_a_seed(paper_cfg) -> None:  # type: ignore[no-untyped-def]
    a = simulate(paper_cfg, (12.0, -20.0), 3)
    b = simulate(paper_cfg, (12.0, -20.0), 3)
    assert a.time_s == b.time_s
    np.testing.assert_array_equal(a.path_ne_m, b.path_ne_m)
    np.testing.assert_array_equal(a.estimates_ne_m, b.estimates_ne_m)


def test_localizes_several_targets_with_small_final_error(paper_cfg) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(99)
    for i in range(4):
        tgt = tuple(rng.uniform(-35, 35, 2))
        r = simulate(paper_cfg, tgt, 100 + i)  # type: ignore[arg-type]
        assert r.localized, (tgt, r.time_s)
        assert r.eloc_final_m < paper_cfg.termination.radius_m
        assert all(rec.ok for rec in r.replans)


def test_termination_uses_the_own_estimate_only(paper_cfg) -> None:  # type: ignore[no-untyped-def]
    """The stop test sees the estimate and the vehicle, never the truth: near a confident
    estimate it stops, far from it or with a wide or ambiguous estimate it does not."""
    from companion.estimation import Estimate

    def est(sigma: float, ambiguous: bool = False) -> Estimate:
        return Estimate(north_m=5.0, east_m=5.0, cov=np.eye(2) * sigma**2, n_measurements=50, time_s=10.0,
                        converged=True, rejected=0, ambiguous=ambiguous)

    assert is_localized(paper_cfg, est(0.1), np.array([5.3, 5.0]))
    assert not is_localized(paper_cfg, est(0.1), np.array([6.5, 5.0]))  # farther than r_t
    assert not is_localized(paper_cfg, est(2.0), np.array([5.0, 5.0]))  # not certain enough
    assert not is_localized(paper_cfg, est(0.1, ambiguous=True), np.array([5.0, 5.0]))
    assert not is_localized(paper_cfg, None, np.array([5.0, 5.0]))
    # and a mission that ends early ends near its own estimate, whatever the truth
    r = simulate(replace_path(paper_cfg, "termination.max_time_s", 30.0), (30.0, 30.0), 5)
    if r.localized:
        assert r.estimate_ne_m is not None
        assert math.hypot(r.path_ne_m[-1][0] - r.estimate_ne_m[0],
                          r.path_ne_m[-1][1] - r.estimate_ne_m[1]) < paper_cfg.termination.radius_m


def test_without_fim_runs_and_differs(paper_cfg) -> None:  # type: ignore[no-untyped-def]
    a = simulate(paper_cfg, (-25.0, 15.0), 2)
    b = simulate(replace_path(paper_cfg, "planner.fim", False), (-25.0, 15.0), 2)
    assert a.localized
    # without FIM the vehicle may end up hovering over an accurate estimate whose 1-sigma radius
    # stays above the bound (a range from straight above carries no horizontal information):
    # the ablation's known weakness (docs/paper.md), not a divergence
    assert b.localized or b.time_s == pytest.approx(paper_cfg.termination.max_time_s)
    assert b.eloc_final_m < paper_cfg.termination.radius_m
    assert not np.array_equal(a.path_ne_m[: len(b.path_ne_m)], b.path_ne_m[: len(a.path_ne_m)])


def _first_fix_request(cfg, planner, target_ne):  # type: ignore[no-untyped-def]
    """The first plan of a mission: one range, taken at rest over the start."""
    from companion.estimation import Measurement
    from companion.search import history, models, request, termination

    model = models.measurement_model(cfg)
    estimator = models.make_estimator_from_config(cfg, model)
    alt = cfg.vehicle.search_altitude_m
    start = np.array([cfg.vehicle.start_north_m, cfg.vehicle.start_east_m])
    z = float(model.predict(np.array([start[0], start[1], -alt]), np.asarray(target_ne, float)))
    estimator.update(Measurement(time_s=0.0, sensor_north_m=float(start[0]), sensor_east_m=float(start[1]),
                                 sensor_down_m=-alt, value=z, kind=model.kind))
    est = estimator.estimate()
    assert est is not None and termination.is_first_fix(est)
    history = history.DensityHistory(cfg, planner.domain_n, planner.domain_e)
    return request.make_request(cfg, 0.0, start, np.zeros(2), est, history.density(), alt, None)


@pytest.mark.parametrize("sigma_m", [0.1, 0.5, 1.0])
def test_first_leg_tells_the_mirror_pair_apart_with_fim_and_flies_straight_without(
        paper_cfg, sigma_m: float) -> None:  # type: ignore[no-untyped-def]
    """The first leg: one period straight on at full pace; with the FIM term bent so that its
    measurements tell apart the mirror pair across the line straight on (the term's own measure),
    and give evidence against the target's mirror image across the leg as flown (what the
    estimator's multi-start faces at the first replan); without it, straight and blind to both."""
    from companion.planning import Planner

    target = (20.0, 25.0)
    period = paper_cfg.planner.replan_period_s
    t = np.arange(1, int(period * paper_cfg.measurement.rate_hz) + 1) / paper_cfg.measurement.rate_hz
    alt = paper_cfg.vehicle.search_altitude_m
    out = {}
    for fim in (True, False):
        cfg = replace_path(replace_path(paper_cfg, "planner.fim", fim), "measurement.sigma_m", sigma_m)
        planner = Planner(cfg)
        req = _first_fix_request(cfg, planner, target)
        assert req.explore and req.explore_pair_ne is not None
        pair = np.asarray(req.explore_pair_ne)
        # the pair: on the range circle, mirror images across the line straight on (north)
        radius = math.hypot(*target)
        assert np.allclose(np.hypot(pair[:, 0], pair[:, 1]), radius, rtol=0.02)
        assert pair[0, 0] == pytest.approx(pair[1, 0]) and pair[0, 1] == pytest.approx(-pair[1, 1])
        res = planner.plan(req)
        assert res.ok, res.status
        p = res.trajectory.positions(t)
        r_a = np.sqrt(np.sum((p - pair[0]) ** 2, axis=1) + alt**2)
        r_b = np.sqrt(np.sum((p - pair[1]) ** 2, axis=1) + alt**2)
        # the target against its mirror across the principal axis of the leg's sensor positions
        pts = np.vstack([[0.0, 0.0], p])
        centre = pts.mean(axis=0)
        axis = np.linalg.eigh(np.cov((pts - centre).T))[1][:, -1]
        d = np.asarray(target) - centre
        mirror = centre + 2.0 * float(d @ axis) * axis - d
        r_t = np.sqrt(np.sum((p - np.asarray(target)) ** 2, axis=1) + alt**2)
        r_m = np.sqrt(np.sum((p - mirror) ** 2, axis=1) + alt**2)
        out[fim] = (float(np.sum((r_a - r_b) ** 2) / sigma_m**2), float(np.max(np.abs(p[:, 1]))),
                    float(p[-1, 0]), float(np.sum((r_t - r_m) ** 2) / sigma_m**2))
    chi2_fim, lateral_fim, ahead_fim, mirror_fim = out[True]
    chi2_nofim, lateral_nofim, ahead_nofim, mirror_nofim = out[False]
    assert chi2_nofim < 1e-6 and lateral_nofim < 1e-6  # straight north: no way to tell them apart
    assert mirror_nofim < 1e-6
    assert chi2_fim > 8.0, out
    assert mirror_fim > 0.5, out
    assert lateral_fim < 1.5 * sigma_m + 0.1, out  # a bend, not a detour
    # one period at (nearly) full pace: from rest at a_max = 1 m/s^2 at most 4.5 m in 5 s
    assert ahead_nofim > 4.0 and ahead_fim > 3.5, out
