"""The one time unit of the tests that run against a clock (the mock in real or sped-up time).

``BEACON_TEST_TIME_SCALE`` (default 1) is the knob: a loaded machine gets ``2`` or ``4``. It is
read here only, never by ``companion/`` or ``sitl_mock/``. A test derives from it:

- every wall-clock bound, with :func:`wall_s`: a timeout, a deadline, a poll's patience, the
  pytest-timeout of each test (``tests/conftest.py`` scales those), and any wall-clock pause of
  a client driving the mock: they grow with the scale;
- the mock's speedup, with :func:`mock_speedup`: it shrinks with the scale.

Simulated time is wall time times speedup, so a scenario written in simulated seconds runs the
same at any scale, only ``scale`` times slower, and what the tests assert does not change. The
missions of ``tests/integration`` run the mock at speedup 1 against a companion whose own
timeouts are wall-clock configuration: there only the bounds of the waits scale.
"""

from __future__ import annotations

import math
import os

ENV = "BEACON_TEST_TIME_SCALE"


def _read_scale(raw: str | None) -> float:
    if raw is None or raw.strip() == "":
        return 1.0
    try:
        scale = float(raw)
    except ValueError:
        raise ValueError(f"{ENV} must be a number >= 1, got {raw!r}") from None
    if not (math.isfinite(scale) and scale >= 1.0):
        raise ValueError(f"{ENV} must be a number >= 1, got {raw!r}")
    return scale


TIME_SCALE = _read_scale(os.environ.get(ENV))
"""How many times more wall time the clocked tests get than on an idle machine (>= 1)."""


def wall_s(seconds: float) -> float:
    """A wall-clock duration of a test (timeout, deadline, pause), in seconds at this scale."""
    return seconds * TIME_SCALE


def mock_speedup(speedup: float) -> float:
    """The mock's speedup for a test written for ``speedup`` on an idle machine."""
    return speedup / TIME_SCALE
