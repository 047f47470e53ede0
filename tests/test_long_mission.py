"""Memory over a long mission: what grows and what stays bounded in 30 simulated minutes.

Issue #7 item 6. The closed loop of ``benchmarks/long_mission.py`` (the loop of
:func:`companion.study.sim.simulate` without the termination test; 3600 range measurements at 2 Hz,
a replan every 5 s, the vehicle track fed at 10 Hz like LOCAL_POSITION_NED) runs once under
tracemalloc. No timing is asserted here; the benchmark prints those figures.

Bounded: the estimator's working set (window + reservoir; older measurements are folded into
the information prior, so nothing is lost), the vehicle track (a deque of the mission's size),
the density's parameter vector (fixed size for the NLP), and the density history: the default
configuration keeps the last ``density.window`` = 600 estimates (5 minutes at 2 Hz). Only
``density.window: 0`` (the paper's ECDF over every estimate, configs/paper.yaml) grows, about
140 bytes an estimate, with an O(n) density build per replan.
"""

from __future__ import annotations

import functools
import tracemalloc

import pytest

from benchmarks.long_mission import PROBES, TRACK_MAXLEN, LongRun, long_config, long_mission
from companion.cli.main import DEFAULT_CONFIG
from companion.config import Config
from companion.config.loader import load_config

pytestmark = pytest.mark.slow

GROWTH_BOUND_BYTES = 1 << 20
"""tracemalloc growth allowed from n = 1800 to n = 3600: about four times what the history's
1800 new estimates take (measured: 238-245 KiB in all). It catches a leak of more than about
0.45 KiB per measurement (an array or a plan request kept per step, 2 KiB per replan); smaller
ones show in the benchmark's traced-memory column."""


@functools.cache
def config() -> Config:
    return long_config(load_config(DEFAULT_CONFIG), 30.0)


def run() -> LongRun:
    tracemalloc.start()
    try:
        return long_mission(config(), (-25.0, 15.0), 1, traced=True)
    finally:
        tracemalloc.stop()


def test_a_30_minute_mission_stays_bounded() -> None:
    """One test, one run: under pytest-xdist, separate tests could each repeat the 30-s run."""
    r = run()
    assert len(r.update_s) == 3600 and sorted(r.probes) == sorted(PROBES)
    assert len(r.replans) == 360
    assert r.final_ne_m is not None and r.final_sigma_m is not None
    check_estimator_working_set(r)
    check_vehicle_track(r)
    check_density_history(r)
    check_traced_memory_growth(r)


def check_estimator_working_set(r: LongRun) -> None:
    p = r.probes
    ws = {n: p[n].working_set for n in PROBES}
    prior = {n: p[n].prior_count for n in PROBES}
    accepted = {n: p[n].accepted for n in PROBES}
    bound = config().estimator.window + 64  # LeastSquaresEstimator's default reservoir_size
    assert ws[100] == accepted[100]  # young: every measurement solved exactly
    for n in (1000, 1800, 3600):
        w = ws[n]
        assert w is not None and w <= bound
    assert ws[1800] == ws[3600]
    # what leaves the window is summarised in the prior, not dropped
    a, b, w = prior[1800], prior[3600], ws[3600]
    assert a is not None and b is not None and w is not None
    assert b - a == accepted[3600] - accepted[1800] > 1500
    assert b + w == accepted[3600]


def check_vehicle_track(r: LongRun) -> None:
    p = r.probes
    assert p[100].track_len < TRACK_MAXLEN
    assert p[1800].track_len == p[3600].track_len == TRACK_MAXLEN


def check_density_history(r: LongRun) -> None:
    """The history keeps the configured window of estimates; the NLP's parameters are fixed."""
    p = r.probes
    cfg = config()
    assert cfg.density.window > 0
    assert p[1800].history_len == p[3600].history_len == cfg.density.window
    assert p[1800].density_params == p[3600].density_params == 2 * cfg.density.max_order
    assert p[3600].density_order is not None and p[3600].density_order <= cfg.density.max_order


def check_traced_memory_growth(r: LongRun) -> None:
    p = r.probes
    a, b = p[1800].traced_bytes, p[3600].traced_bytes
    assert a is not None and b is not None and a > 0
    assert b - a < GROWTH_BOUND_BYTES, f"grew {(b - a) / 1024:.0f} KiB from n=1800 to n=3600"
