"""The mission's counters, its live status and its result (what the report is built from)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.app.supervisor import Transition
from companion.estimation import Estimate


@dataclass
class MissionCounters:
    measurements: int = 0
    accepted: int = 0
    rejected: int = 0
    unpaired: int = 0
    wrong_kind: int = 0
    setpoints_sent: int = 0
    setpoints_clamped: int = 0
    setpoints_replaced: int = 0
    replans: int = 0
    planner_failures: int = 0
    late_solves: int = 0
    failsafes: int = 0
    link_losses: int = 0
    overrides: int = 0
    disarms: int = 0  # disarmed while engaged (an in-air reboot among them)
    reboots: int = 0  # time_boot_ms went back


@dataclass(frozen=True, slots=True)
class Status:
    """What the CLI's status line shows."""

    state: str
    elapsed_s: float
    search_s: float | None
    estimate_ne_m: tuple[float, float] | None
    sigma_m: float | None
    distance_to_estimate_m: float | None
    measurements: int


@dataclass
class MissionResult:
    localized: bool
    time_to_localize_s: float | None
    estimate: Estimate | None
    origin_lla: tuple[float, float, float] | None
    flavour: str | None
    final_state: str
    reason: str
    log_dir: Path
    counters: MissionCounters
    transitions: list[Transition]
    path: list[tuple[float, float, float]]  # (t, north, east) at ~2 Hz
    estimates: list[tuple[float, float, float, float]]  # (t, north, east, sigma)
    solve_times_s: list[float]
    endpoint_stats: dict[str, Any] = field(default_factory=dict)
    stopped_by: str | None = None  # SIGTERM, SIGINT, ...: the mission was stopped, not finished
