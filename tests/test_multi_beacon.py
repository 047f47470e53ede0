"""Several beacons in one search (companion/search/multi.py, companion/study/multi_sim.py): one
pipeline per beacon on a shared track, unknown ids, each found in turn, silent beacons, beacons
too close to tell apart, and one beacon exactly as the one-beacon pipeline."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest

from companion.config import Config, replace_path
from companion.config.loader import load_config
from companion.planning import Planner
from companion.search.multi import MultiSearch, _shortest_tour, _tour_length
from companion.search.pipeline import SearchPipeline
from companion.search.tracking import TrackPoint
from companion.study.multi_sim import simulate_multi

ROOT = Path(__file__).resolve().parents[1]
ALT_M = 10.0


@functools.cache
def default_config() -> Config:
    return load_config(ROOT / "configs" / "default.yaml")


@functools.cache
def planner() -> Planner:
    return Planner(default_config())


def _ring(t: float) -> tuple[float, float]:
    return 15.0 * math.cos(0.2 * t), 15.0 * math.sin(0.2 * t)


def _feed(search: SearchPipeline | MultiSearch, targets: list[tuple[float, float]], n: int = 60,
          beacon_ids: list[int] | None = None, seed: int = 4) -> None:
    """Positions on a circle and, every 0.5 s, one noisy range to each target."""
    rng = np.random.default_rng(seed)
    ids = beacon_ids if beacon_ids is not None else list(range(len(targets)))
    for k in range(n):
        t = 0.5 * k
        pn, pe = _ring(t)
        search.add_position(TrackPoint(t, pn, pe, -ALT_M))
        for i, (tn, te) in zip(ids, targets, strict=True):
            r = math.sqrt((pn - tn) ** 2 + (pe - te) ** 2 + ALT_M**2) + 0.1 * rng.standard_normal()
            if isinstance(search, MultiSearch):
                search.add_measurement(t + 0.01, r, "range", i)
            else:
                search.add_measurement(t + 0.01, r, "range")


def test_one_beacon_is_the_one_beacon_pipeline() -> None:
    cfg = default_config()
    single, multi = SearchPipeline(cfg), MultiSearch(cfg)
    assert multi.single
    _feed(single, [(12.0, 9.0)])
    _feed(multi, [(12.0, 9.0)])
    a, b = single.estimate, multi.estimate
    assert a is not None and b is not None
    assert (a.north_m, a.east_m, a.sigma_m) == (b.north_m, b.east_m, b.sigma_m)
    assert single.counts == multi.counts
    here = np.array([a.north_m + 0.3, a.east_m])
    assert single.is_localized(here) == multi.is_localized(here)
    ra = single.plan_request(30.0, np.zeros(2), np.zeros(2), ALT_M, None)
    rb = multi.plan_request(30.0, np.zeros(2), np.zeros(2), ALT_M, None)
    assert np.array_equal(ra.estimate_ne_m, rb.estimate_ne_m)
    assert np.array_equal(ra.density_params, rb.density_params)


def test_each_beacon_has_its_own_estimate_and_unknown_ids_are_counted() -> None:
    cfg = replace_path(default_config(), "beacon.ids", [0, 2])
    multi = MultiSearch(cfg)
    targets = [(12.0, 9.0), (-20.0, 5.0), (3.0, -25.0)]
    _feed(multi, targets, beacon_ids=[0, 1, 2])
    assert sorted(multi.beacons) == [0, 2]
    assert multi.unknown_id == 60  # beacon 1's readings
    for i, (tn, te) in ((0, targets[0]), (2, targets[2])):
        est = multi.beacons[i].estimate
        assert est is not None and math.hypot(est.north_m - tn, est.east_m - te) < 0.5
    assert multi.counts.received == 180 and multi.counts.accepted <= 120


def test_auto_takes_every_id_heard() -> None:
    multi = MultiSearch(replace_path(default_config(), "beacon.ids", "auto"))
    _feed(multi, [(12.0, 9.0), (-20.0, 5.0)], beacon_ids=[3, 7], n=10)
    assert sorted(multi.beacons) == [0, 3, 7] and multi.unknown_id == 0


def test_beacons_are_localized_one_by_one_and_the_search_goes_on() -> None:
    cfg = replace_path(default_config(), "beacon.ids", [0, 1])
    found: list[tuple[int, float]] = []
    multi = MultiSearch(cfg, on_localized=lambda i, _e, t: found.append((i, t)))
    _feed(multi, [(12.0, 9.0), (-20.0, 5.0)])
    e0 = multi.beacons[0].estimate
    assert e0 is not None
    assert not multi.is_localized(np.array([e0.north_m, e0.east_m]), now_s=30.0)  # beacon 1 is left
    assert found == [(0, 30.0)]
    assert multi.unlocalized() == [1]
    e1 = multi.beacons[1].estimate
    assert e1 is not None
    assert multi.is_localized(np.array([e1.north_m, e1.east_m]), now_s=31.0)
    assert [i for i, _ in found] == [0, 1]


def test_a_silent_beacon_does_not_keep_the_others_from_finishing() -> None:
    cfg = replace_path(default_config(), "measurement.sigma_m", 0.3)
    res = simulate_multi(cfg, [(20.0, -10.0), (-15.0, 25.0), (-28.0, -20.0)], 3,
                         planner=planner(), silent_after_s={1: 4.0})
    by_id = {b.beacon_id: b for b in res.beacons}
    assert by_id[0].localized and by_id[2].localized
    assert not by_id[1].localized and by_id[1].estimate_ne_m is not None  # its last estimate
    assert res.time_s < cfg.termination.max_time_s  # finished before t_max
    assert by_id[0].error_m < cfg.termination.radius_m and by_id[2].error_m < cfg.termination.radius_m


def test_two_beacons_closer_than_r_t_are_warned_about() -> None:
    cfg = replace_path(default_config(), "beacon.ids", [0, 1])
    multi = MultiSearch(cfg)
    _feed(multi, [(12.0, 9.0), (12.3, 9.2)])
    e0 = multi.beacons[0].estimate
    assert e0 is not None
    multi.is_localized(np.array([e0.north_m, e0.east_m]), now_s=30.0)
    assert any("cannot tell them apart" in w for w in multi.warnings)
    far = MultiSearch(cfg)
    _feed(far, [(12.0, 9.0), (-12.0, 9.0)])
    e0 = far.beacons[0].estimate
    assert e0 is not None
    far.is_localized(np.array([e0.north_m, e0.east_m]), now_s=30.0)
    assert far.warnings == []


def test_shortest_tour_beats_or_equals_every_order() -> None:
    rng = np.random.default_rng(11)
    for _ in range(20):
        pts = {i: rng.uniform(-35, 35, 2) for i in range(4)}
        p0 = rng.uniform(-35, 35, 2)
        order, length = _shortest_tour(p0, pts)
        assert sorted(order) == [0, 1, 2, 3]
        nn, here, rest = [], p0, set(pts)
        while rest:
            nxt = min(rest, key=lambda i: float(np.hypot(*(pts[i] - here))))
            nn.append(nxt)
            rest.discard(nxt)
            here = pts[nxt]
        assert length <= _tour_length(p0, pts, nn) + 1e-9


@pytest.mark.parametrize("mode", ["joint", "one_at_a_time"])
def test_three_beacons_closed_loop(mode: str) -> None:
    cfg = replace_path(replace_path(default_config(), "measurement.sigma_m", 0.3),
                       "planner.multi_beacon", mode)
    res = simulate_multi(cfg, [(20.0, -10.0), (-15.0, 25.0), (-28.0, -20.0)], 2, planner=planner())
    assert res.all_localized
    assert res.max_error_m < cfg.termination.radius_m
    assert res.first_s is not None and res.first_s < res.time_s


def test_the_reason_names_the_beacons_given_up_as_silent(tmp_path: Path) -> None:
    from fake_mission import CONFIGS, fly_a_circle, make_mission

    from companion.app.result import _localized_reason

    cfg = replace_path(load_config(CONFIGS / "default.yaml"), "beacon.ids", [0, 1, 2])
    mission, clock = make_mission(tmp_path, cfg)
    fly_a_circle(mission, clock, seed=5, targets=((-12.0, 7.0), (9.0, -10.0), (3.0, 20.0)))
    for i in (0, 2):
        e = mission.search.beacons[i].estimate
        assert e is not None
        mission.search.is_localized(np.array([e.north_m, e.east_m]))
    assert _localized_reason(mission) == ("localized 2 of 3 beacons; not localized (silent for more "
                                          f"than {cfg.beacon.silence_timeout_s:g} s): beacon 1")
    one, _clock = make_mission(tmp_path / "one")
    assert _localized_reason(one) == "localized"
