"""Closed-loop simulation: the issue's command localizes, deterministically, without the truth."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion.cli import main
from companion.config import load_config, replace_path
from companion.sim import is_localized, simulate

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def paper_cfg():  # type: ignore[no-untyped-def]
    return load_config(REPO / "configs" / "paper.yaml")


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
    from companion.estimator import Estimate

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
    assert b.localized
    assert not np.array_equal(a.path_ne_m[: len(b.path_ne_m)], b.path_ne_m[: len(a.path_ne_m)])
