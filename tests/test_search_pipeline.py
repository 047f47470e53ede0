"""The search pipeline (companion/search/pipeline.py): one search for the mission, replay and sim.

The recorded-mission test feeds the companion's own recordings of live missions
(tests/data/mock_px4_mission.tlog and its ArduPilot twin) once through ``companion replay``'s
code and once through the mission's own measurement handler (``Mission._on_measurement``, with
positions added as ``Mission._ingest_positions`` adds them), both on the log's clock: the
estimates must be equal float for float, so the mission and the replay cannot drift apart
unnoticed. The unit tests drive the pipeline with hand-made tracks and readings.
"""

from __future__ import annotations

import ast
import functools
import math
from pathlib import Path

import numpy as np
import pytest

from companion.app.mission import Mission
from companion.app.recorder import tlog_frames
from companion.config import Config
from companion.config.loader import load_config
from companion.errors import InputError
from companion.estimation import Measurement
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import BeaconMeasurement, LocalPosition
from companion.planning import PlanRequest, PlanResult
from companion.search.pipeline import SearchPipeline
from companion.search.tracking import TrackPoint
from companion.study.replay import beacon_spec, replay_tlog

ROOT = Path(__file__).resolve().parents[1]
PX4_MISSION = ROOT / "tests" / "data" / "mock_px4_mission.tlog"
ARDUPILOT_MISSION = ROOT / "tests" / "data" / "mock_ardupilot_mission.tlog"
ALT_M = 10.0
TARGET = np.array([12.0, 9.0])


class _NoPlanner:
    """The mission's planner where nothing is planned (building the NLP takes seconds)."""

    def plan(self, req: PlanRequest) -> PlanResult:
        raise RuntimeError("no plan in these tests")


@functools.cache
def default_config() -> Config:
    return load_config(ROOT / "configs" / "default.yaml")


# --------------------------------------------------------------------------------------------
# A recorded mission: replay and the mission's own calls give the same estimates
# --------------------------------------------------------------------------------------------


def _as_the_mission(log: Path, cfg: Config, tmp_path: Path) -> Mission:
    """Feed the log's frames to a mission's pipeline through the calls mission.py makes."""
    m = Mission(cfg, log_dir=tmp_path, planner=_NoPlanner())  # type: ignore[arg-type]
    ep = Endpoint(target_system=1, target_component=1, beacon=beacon_spec(cfg))
    frames = list(tlog_frames(log))
    m.epoch = frames[0][0]  # mission time = log time since the first record, as in the replay
    for stamp_s, raw in frames:
        for ev in ep.receive_data(raw, stamp_s):
            if isinstance(ev, LocalPosition) and (ev.system, ev.component) == (1, 1):
                t = ev.received_s - m.epoch  # as Mission._ingest_positions
                m.search.add_position(TrackPoint(t, ev.north_m, ev.east_m, ev.down_m,
                                                 ev.vn_m_s, ev.ve_m_s, ev.vd_m_s))
            elif isinstance(ev, BeaconMeasurement):
                m._on_measurement(ev)
    return m


@pytest.mark.parametrize(("log", "received", "unpaired"), [(PX4_MISSION, 77, 3), (ARDUPILOT_MISSION, 87, 7)],
                         ids=["px4", "ardupilot"])
def test_a_recorded_mission_gives_the_same_estimates_live_and_in_replay(
        log: Path, received: int, unpaired: int, tmp_path: Path) -> None:
    cfg = default_config()
    replay = replay_tlog(log, cfg)
    m = _as_the_mission(log, cfg, tmp_path)

    replayed = [(e.time_s, e.north_m, e.east_m, e.sigma_m) for e in replay.estimates]
    assert len(replayed) == received - unpaired  # tests/data/README.md
    assert list(m.estimates) == replayed  # exact: same pairing, same estimator, same order
    live, fin = m.search.estimate, replay.final_estimate
    assert live is not None and fin is not None
    assert (live.north_m, live.east_m, live.sigma_m, live.n_measurements) == \
        (fin.north_m, fin.east_m, fin.sigma_m, fin.n_measurements)
    assert live.cov.tolist() == [list(row) for row in fin.cov]
    c, r = m.counters, replay.measurements
    assert (c.measurements, c.unpaired, c.wrong_kind, c.accepted, c.rejected) == \
        (r.received, r.unpaired, r.wrong_kind, r.accepted, r.rejected) == \
        (received, unpaired, 0, received - unpaired, 0)


# --------------------------------------------------------------------------------------------
# The pipeline alone
# --------------------------------------------------------------------------------------------


def _circle_track(search: SearchPipeline, n: int, *, t0: float = 0.0, radius_m: float = 15.0,
                  dt_s: float = 0.5) -> list[float]:
    """Positions on a circle at ALT_M, one every ``dt_s``; returns their times."""
    times = []
    for k in range(n):
        t = t0 + k * dt_s
        a = 0.3 * k
        assert search.add_position(TrackPoint(t, radius_m * math.cos(a), radius_m * math.sin(a), -ALT_M))
        times.append(t)
    return times


def _range_at(search: SearchPipeline, t: float) -> float:
    p = search.track.at(t)
    assert p is not None
    return float(math.sqrt((p.north_m - TARGET[0]) ** 2 + (p.east_m - TARGET[1]) ** 2 + p.down_m**2))


def _established(cfg: Config, n: int = 30) -> SearchPipeline:
    """A pipeline that has seen ``n`` exact ranges to TARGET from a circle around it."""
    search = SearchPipeline(cfg)
    for t in _circle_track(search, n):
        assert search.add_measurement(t, _range_at(search, t), "range").accepted
    return search


def test_a_reading_without_a_position_is_counted_unpaired_and_goes_no_further() -> None:
    search = SearchPipeline(default_config())
    out = search.add_measurement(0.0, 20.0, "range")  # no position yet
    assert out.status == "unpaired" and out.measurement is None and out.estimate is None
    search.add_position(TrackPoint(1.0, 0.0, 0.0, -ALT_M))
    assert search.add_measurement(0.9, 20.0, "range").status == "unpaired"  # before the track
    assert search.add_measurement(1.0 + 0.6, 20.0, "range").status == "unpaired"  # too far past its end
    assert search.counts.unpaired == 3 and search.counts.received == 3
    assert search.estimator.accepted == 0 and search.estimate is None and len(search.history) == 0


def test_a_reading_of_the_other_kind_is_counted_and_ignored() -> None:
    search = SearchPipeline(default_config())  # range
    search.add_position(TrackPoint(0.0, 0.0, 0.0, -ALT_M))
    assert search.add_measurement(0.0, -60.0, "rss").status == "wrong_kind"
    assert search.counts.wrong_kind == 1 and search.estimator.accepted == 0
    with pytest.raises(InputError):  # a caller that pairs its own readings chose the kind
        search.add_paired(Measurement(time_s=0.0, sensor_north_m=0.0, sensor_east_m=0.0,
                                      sensor_down_m=-ALT_M, value=-60.0, kind="rss"))
    assert search.counts.received == 1


def test_a_paired_reading_is_the_track_position_at_its_arrival() -> None:
    search = SearchPipeline(default_config())
    search.add_position(TrackPoint(0.0, 0.0, 0.0, -ALT_M))
    search.add_position(TrackPoint(1.0, 2.0, 4.0, -ALT_M - 2.0))
    out = search.add_measurement(0.25, 20.0, "range")
    m = out.measurement
    assert out.status == "accepted" and m is not None
    assert (m.time_s, m.sensor_north_m, m.sensor_east_m, m.sensor_down_m, m.value) == \
        (0.25, 0.5, 1.0, -ALT_M - 0.5, 20.0)


def test_a_gated_reading_is_counted_rejected_and_leaves_estimate_and_history_alone() -> None:
    search = _established(default_config())
    before, n_hist = search.estimate, len(search.history)
    assert before is not None and before.converged and not before.ambiguous
    t = 30 * 0.5
    search.add_position(TrackPoint(t, 15.0, 0.0, -ALT_M))
    out = search.add_measurement(t, _range_at(search, t) + 5.0, "range")  # 5 m off, sigma 0.3 m
    assert out.status == "rejected" and out.result is not None and out.result.reason == "gated"
    assert out.estimate is None
    assert search.counts.rejected == 1 and search.estimator.rejected_gated == 1
    after = search.estimate
    assert after is not None and (after.north_m, after.east_m) == (before.north_m, before.east_m)
    assert len(search.history) == n_hist  # only estimates after accepted readings join it


def test_the_history_skips_a_first_fix_and_takes_each_accepted_estimate() -> None:
    search = SearchPipeline(default_config())
    search.add_position(TrackPoint(0.0, 0.0, 0.0, -ALT_M))
    out = search.add_measurement(0.0, 20.0, "range")
    assert out.accepted and out.estimate is not None and out.estimate.ambiguous
    assert len(search.history) == 0  # a range circle's centre is not a position of the target
    search = _established(default_config())
    assert 0 < len(search.history) <= search.counts.accepted == 30


def test_termination_needs_a_certain_estimate_and_the_vehicle_near_it() -> None:
    cfg = default_config()
    search = SearchPipeline(cfg)
    assert not search.is_localized(TARGET)  # no estimate
    for t in _circle_track(search, 5):  # too few readings for a certain fix
        search.add_measurement(t, _range_at(search, t), "range")
    assert not search.is_localized(TARGET)
    search = _established(cfg)
    est = search.estimate
    assert est is not None and est.sigma_m <= cfg.termination.max_sigma_m
    here = np.array([est.north_m, est.east_m])
    assert search.is_localized(here)
    assert search.is_localized(here + [0.9 * cfg.termination.radius_m, 0.0])
    assert not search.is_localized(here + [1.1 * cfg.termination.radius_m, 0.0])


def test_a_plan_request_needs_an_estimate_and_carries_it() -> None:
    cfg = default_config()
    search = SearchPipeline(cfg)
    with pytest.raises(ValueError, match="no estimate"):
        search.plan_request(0.0, np.zeros(2), np.zeros(2), ALT_M, None)
    search = _established(cfg)
    est = search.estimate
    assert est is not None
    req = search.plan_request(15.0, np.array([15.0, 0.0]), np.array([0.0, 1.0]), ALT_M, None)
    assert not req.explore and req.estimate_ne_m.tolist() == [est.north_m, est.east_m]
    assert req.t_start_s == 15.0 and req.altitude_m == ALT_M
    dens = search.last_density
    assert dens is not None
    assert np.array_equal(req.density_params, dens.fixed_size_parameters(cfg.density.max_order))


# --------------------------------------------------------------------------------------------
# The layer rule (DESIGN.md): search/ imports numpy/scipy/casadi/filterpy and lower layers only
# --------------------------------------------------------------------------------------------

_ALLOWED_TOP = {"numpy", "scipy", "casadi", "filterpy", "__future__", "bisect", "collections",
                "dataclasses", "math", "typing", "functools", "itertools", "enum"}
_ALLOWED_COMPANION = ("companion.maths", "companion.estimation", "companion.planning",
                      "companion.config", "companion.errors", "companion.search")


def _imports(path: Path) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module is not None and node.level == 0:
            out.append(node.module)
    return out


def _allowed(name: str) -> bool:
    if name == "companion" or name.startswith("companion."):
        return any(name == p or name.startswith(p + ".") for p in _ALLOWED_COMPANION)
    return name.split(".", maxsplit=1)[0] in _ALLOWED_TOP


def test_the_search_layer_imports_only_what_the_layer_rule_allows() -> None:
    files = sorted((ROOT / "companion" / "search").glob("*.py"))
    assert any(f.name == "pipeline.py" for f in files)
    bad = {f"{f.name}: {name}" for f in files for name in _imports(f) if not _allowed(name)}
    assert not bad
    assert not _allowed("companion.mavlink.events") and not _allowed("asyncio") and not _allowed("time")
