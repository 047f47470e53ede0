"""Integration fixtures: the companion against the ``sitl-mock`` subprocess over real loopback UDP.

Each test runs one whole mission in real time (the mock runs at speedup 1), through
:func:`companion.cli.flight.run_demo_mission` (the code path of ``companion demo``): the mock is a
child process that ``mock_process`` always stops (SIGINT, then SIGKILL) in a ``finally``, also
when a test fails or times out. The outcome is read where it can be checked independently:

- at the mock: its stats JSON (what it received and flew);
- in the companion's ``flight.tlog``: every frame both ways, decoded here with pymavlink's own
  parser (not the companion's endpoint), stamped with the companion's wall clock;
- in the companion's ``mission.jsonl``: state changes, plans, failsafes, measurements.

Tests assert behaviour (states, orderings, positions), never durations of the machine; times
used in assertions are measured on the same clock (tlog and jsonl both use ``time.time``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
from integration_support import MissionRun, mission_config

from companion.cli.flight import run_demo_mission
from companion.config import Config, replace_path
from companion.planning import Planner

RunMission = Callable[..., MissionRun]


@pytest.fixture
def run_mission(tmp_path: Path) -> Iterator[RunMission]:
    """``run_mission(flavor, target=..., seed=..., mock_extra=[...], overrides={...}, planner_factory=...)``.

    Runs one mission against a fresh mock subprocess (its own UDP port) and returns a
    :class:`MissionRun`. ``overrides`` are dotted config keys (``termination.max_time_s``).
    """
    counter = iter(range(1000))

    def run(flavor: str, *, target: tuple[float, float] = (10.0, 8.0), seed: int = 1, sigma: float = 0.3,
            mock_extra: Sequence[str] = (), overrides: dict[str, Any] | None = None,
            planner_factory: Callable[[Config], Planner] | None = None) -> MissionRun:
        cfg = replace_path(mission_config(overrides), "measurement.sigma_m", sigma)
        out = tmp_path / f"{flavor}-{next(counter)}"
        report, stats = run_demo_mission(cfg, flavour=flavor, target=target, seed=seed, sigma=sigma, out=out,
                                         mock_extra=list(mock_extra), planner_factory=planner_factory)
        assert stats is not None, f"the mock wrote no stats; its log: {(out / 'mock_stderr.log').read_text()}"
        return MissionRun(flavor=flavor, cfg=cfg, report=report, stats=stats, out=out,
                          log_dir=Path(report["log_dir"]))

    yield run
