"""Shared test configuration: hypothesis profiles, scaled timeouts.

Hypothesis: ``ci`` (the default) is derandomized so that every run draws the same examples and
a failure reproduces; it has no per-example deadline because CasADi graph construction and the
first call of a cached builder are slow on a loaded CI machine. ``dev`` explores more, randomly:
``HYPOTHESIS_PROFILE`` is not read; select it with ``pytest --hypothesis-profile=dev``.

Timeouts: each test's pytest-timeout (its marker, else the ini's) is multiplied by
``BEACON_TEST_TIME_SCALE`` (tests/timescale.py), like every other wall-clock bound of the tests.
"""

from __future__ import annotations

import os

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


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if TIME_SCALE != 1.0:
        _scale_timeouts(config, items, TIME_SCALE)


def pytest_report_header(config: pytest.Config) -> str:
    return f"time scale: {TIME_SCALE:g} ({ENV})"
