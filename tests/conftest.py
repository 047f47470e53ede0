"""Shared test configuration: hypothesis profiles, the ``slow`` tests, scaled timeouts.

Hypothesis: ``ci`` (the default) is derandomized so that every run draws the same examples and
a failure reproduces; it has no per-example deadline because CasADi graph construction and the
first call of a cached builder are slow on a loaded CI machine. ``dev`` explores more, randomly:
``HYPOTHESIS_PROFILE`` is not read; select it with ``pytest --hypothesis-profile=dev``.

``slow``: the closed-loop and real-time tests (``SLOW_PATHS``, the ``mavsdk`` tests) and any
other test that takes more than about 5 s (``SLOW_TESTS``, ``SLOW_FIXTURES``); ``make test-fast``
deselects them.

Timeouts: each test's pytest-timeout (its marker, else the ini's) is multiplied by
``BEACON_TEST_TIME_SCALE`` (tests/timescale.py), like every other wall-clock bound of the tests.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings
from timescale import ENV, TIME_SCALE

settings.register_profile(
    "ci",
    max_examples=100,
    deadline=None,
    derandomize=True,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", max_examples=500, deadline=None, print_blob=True)
settings.load_profile("ci")

TESTS = Path(__file__).resolve().parent

SLOW_PATHS = (
    "integration/",  # whole missions against the mock subprocess in real time (1-3 min each)
    "test_logs_survive.py",  # the companion and the mock as processes, killed in the search
    "test_long_mission.py",  # 30 simulated minutes of the closed loop under tracemalloc
)
SLOW_MARKERS = ("mavsdk",)  # MAVSDK's server against the mock in real time

SLOW_TESTS = {
    # file under tests/ -> its tests (parameters left off) that take more than about 5 s, with
    # the call time of the slowest case in seconds: -n 0 on the 2-core CI machine under the
    # other jobs' load (pytest --durations)
    "test_estimator.py": {
        "test_nls_covariance_is_consistent": 8.3,
        "test_rss_estimation_beats_range_inversion": 6.5,
    },
    "test_paper.py": {"test_cli_end_to_end": 9.0},
    "test_planner.py": {"test_random_problems_respect_limits_obstacles_box_and_boundary_conditions": 13.1},
    "test_replay.py": {
        "test_every_frame_is_parsed_or_counted": 7.7,
        "test_ardupilot_gap_in_positions_leaves_readings_unpaired": 5.7,
    },
    "test_sim.py": {"test_without_fim_runs_and_differs": 9.8},
    "sitl_mock/test_sitl_ardupilot_mavutil.py": {
        "test_guided_takeoff_move_north_then_hold_when_stream_stops": 7.6,
    },
    "sitl_mock/test_sitl_beacon.py": {
        "test_plain_pymavlink_client_receives_range_with_configured_noise": 6.0,
    },
    # measured -n 2 on the idle machine (make test-fast had grown to 4 min 16 s with them)
    "test_rss_estimation.py": {
        "test_ten_hertz_for_ten_minutes_keeps_the_working_set_bounded": 99.2,
        "test_noise_larger_than_configured_is_absorbed_by_the_chi2_scale": 10.9,
        "test_shadowing_and_antenna_pattern_keep_the_covariance_honest": 9.8,
        "test_p0_offset_moves_the_p0_estimate_by_the_offset": 7.2,
    },
    "test_correlated_errors.py": {
        "test_ar_correlated_errors_are_covered_by_the_widened_covariance": 34.9,
        "test_white_errors_leave_the_covariance_as_it_was": 12.8,
    },
    "test_study_rss.py": {"test_the_same_bytes_on_one_and_two_workers": 17.1},
    "test_study_engine.py": {
        "test_same_bytes_on_a_pool_and_on_a_local_cluster": 14.4,
        "test_a_killed_dask_worker_loses_no_run": 11.3,
    },
}
SLOW_FIXTURES = {
    # file -> fixtures whose setup takes more than about 5 s: every test that uses one is slow
    "test_paper.py": {"outcomes": 26.8},  # four short paper studies, one in a worker pool
}


def _where(item: pytest.Item) -> tuple[str, str]:
    """(file under tests/, test name without its parameters)."""
    name = item.nodeid.split("::", 1)[1].split("[")[0] if "::" in item.nodeid else ""
    return item.path.resolve().relative_to(TESTS).as_posix(), name


def _is_slow(item: pytest.Item) -> bool:
    path, name = _where(item)
    if path.startswith(SLOW_PATHS) or any(item.get_closest_marker(m) for m in SLOW_MARKERS):
        return True
    return name in SLOW_TESTS.get(path, {}) or any(
        f in SLOW_FIXTURES.get(path, {}) for f in item.fixturenames
    )


def _check_slow_tests_exist(items: list[pytest.Item]) -> None:
    """Each ``SLOW_TESTS`` entry whose module was collected names a test of it, each
    ``SLOW_FIXTURES`` entry a fixture of it (none stale)."""
    modules = {_where(item)[0]: item.module for item in items if isinstance(item, pytest.Function)}
    stale = [f"{path}::{name}" for path, tests in SLOW_TESTS.items() if path in modules
             for name in tests if not hasattr(modules[path], name)]  # fmt: skip
    stale += [f"{path}::{name}" for path, fixtures in SLOW_FIXTURES.items() if path in modules
              for name in fixtures if not hasattr(modules[path], name)]  # fmt: skip
    if stale:
        raise pytest.UsageError(f"tests/conftest.py: no such test or fixture: {stale}")


def _env_timeout(config: pytest.Config) -> float | None:
    """pytest-timeout's own order: --timeout, then PYTEST_TIMEOUT, then the ini's ``timeout``."""
    values = (config.getoption("timeout", None), os.environ.get("PYTEST_TIMEOUT"), config.getini("timeout"))
    for value in values:
        if value not in (None, ""):
            return float(value)
    return None


def _scale_timeouts(config: pytest.Config, items: list[pytest.Item], scale: float) -> None:
    default = _env_timeout(config)
    for item in items:
        mark = item.get_closest_marker("timeout")
        kwargs = dict(mark.kwargs) if mark is not None else {}
        base = kwargs.pop("timeout", None)
        if mark is not None and mark.args:
            base = mark.args[0]
        if base is None:
            base = default
        if base:  # None or 0: no timeout, at any scale
            item.add_marker(pytest.mark.timeout(float(base) * scale, **kwargs), append=False)


@pytest.hookimpl(tryfirst=True)  # before -m deselects by the markers added here
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    _check_slow_tests_exist(items)
    for item in items:
        if _is_slow(item):
            item.add_marker(pytest.mark.slow)
    if TIME_SCALE != 1.0:
        _scale_timeouts(config, items, TIME_SCALE)


def pytest_report_header(config: pytest.Config) -> str:
    return f"time scale: {TIME_SCALE:g} ({ENV})"
