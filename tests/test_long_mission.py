"""Memory over a long mission: what grows and what stays bounded in 30 simulated minutes.

Issue #7 item 6. The closed loop of ``benchmarks/long_mission.py`` (the loop of
:func:`companion.study.sim.simulate` without the termination test; 3600 range measurements at 2 Hz,
a replan every 5 s, the vehicle track fed at 10 Hz like LOCAL_POSITION_NED) runs once under
tracemalloc, in a fresh interpreter traced from its first allocation: what earlier tests in the
same pytest worker imported and allocated must not enter the figures (the benchmark's module
docstring says how it did). No timing is asserted here; the benchmark prints those figures.

Bounded: the estimator's working set (window + reservoir; older measurements are folded into
the information prior, so nothing is lost), the vehicle track (a deque of the mission's size),
the density's parameter vector (fixed size for the NLP), and the density history: the default
configuration keeps the last ``density.window`` = 600 estimates (5 minutes at 2 Hz). Only
``density.window: 0`` (the paper's ECDF over every estimate, configs/paper.yaml) grows, about
140 bytes an estimate, with an O(n) density build per replan.
"""

from __future__ import annotations

import functools
import itertools

import pytest
from timescale import wall_s

from benchmarks.long_mission import PROBES, TRACK_MAXLEN, LongRun, long_config, traced_long_mission
from companion.cli.main import DEFAULT_CONFIG
from companion.config import Config
from companion.config.loader import load_config

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]  # scaled by tests/conftest.py

MINUTES = 30.0
GROWTH_WINDOWS = (1800, 2400, 3000, 3600)
"""Three windows of 600 measurements (60 replans) once the track, the estimator's window and
the density history are full."""
GROWTH_BOUND_BYTES = 256 << 10
"""tracemalloc growth allowed in the least-growing window: a leak of more than about 0.43 KiB a
measurement (an array kept per step) or 4.3 KiB a replan grows every window past it (480 bytes
kept a measurement: +305 to +316 KiB in each). Measured: -5 to +8 KiB a window. A one-off step,
such as an interpreter table doubling, shows in one window only."""


@functools.cache
def config() -> Config:
    return long_config(load_config(DEFAULT_CONFIG), MINUTES)


def run() -> LongRun:
    return traced_long_mission(DEFAULT_CONFIG, MINUTES, (-25.0, 15.0), 1, timeout_s=wall_s(540.0))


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
    traced: list[tuple[int, int]] = []
    for n in GROWTH_WINDOWS:
        b = r.probes[n].traced_bytes
        assert b is not None and b > 0
        traced.append((n, b))
    growth = {f"n={n0}..{n1}": b1 - b0 for (n0, b0), (n1, b1) in itertools.pairwise(traced)}
    shown = ", ".join(f"{k}: {v / 1024:+.0f} KiB" for k, v in growth.items())
    assert min(growth.values()) < GROWTH_BOUND_BYTES, f"grew in every window: {shown}"
