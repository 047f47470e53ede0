"""The mission's counters, its live status and its result (what the report is built from)."""

from __future__ import annotations

from collections.abc import Callable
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
    causes: list[dict[str, Any]] = field(default_factory=list)  # what went wrong, first first
    beacons: list[dict[str, Any]] = field(default_factory=list)  # each beacon's outcome (report.json)
    beacon_estimates: dict[int, list[tuple[float, float, float, float]]] = field(default_factory=dict)
    beacon_fixes: list[tuple[int, Estimate | None, bool]] = field(default_factory=list)  # id, last, localized


QUIET_NOTE_S = 0.5
"""A gap without any frame of the autopilot this long is remembered as a quiet link."""
QUIET_BLAME_S = 5.0
"""A mode loss this soon after a quiet link is put down to the autopilot's own loss failsafe."""


class Causes:
    """What went wrong during the mission, in order, so that the report names the first cause
    of the chain (a quiet link, then the autopilot's failsafe, then the lost mode), not the last
    symptom. Each new cause is also written to the mission log."""

    def __init__(self, log_event: Callable[..., None]) -> None:
        self._log_event = log_event
        self.items: list[tuple[float, str]] = []
        self._quiet_since: float | None = None
        self._last_quiet: tuple[float, float] | None = None  # (end time, length)

    def note(self, time_s: float, text: str) -> None:
        if self.items and self.items[-1][1] == text:
            return
        self.items.append((time_s, text))
        self._log_event("cause", text=text, index=len(self.items))

    def link_tick(self, time_s: float, quiet_s: float) -> None:
        """The time since the autopilot's last frame, sampled by the supervision tick."""
        if quiet_s >= QUIET_NOTE_S:
            if self._quiet_since is None:
                self._quiet_since = time_s - quiet_s
        elif self._quiet_since is not None:
            self._last_quiet = (time_s, time_s - self._quiet_since)
            self._quiet_since = None

    def quiet_before(self, time_s: float) -> float | None:
        """How long the link was quiet, if it is now or was within QUIET_BLAME_S."""
        if self._quiet_since is not None:
            return time_s - self._quiet_since
        if self._last_quiet is not None and time_s - self._last_quiet[0] <= QUIET_BLAME_S:
            return self._last_quiet[1]
        return None

    def reason(self, final: str) -> str:
        """``final``, led by the first cause when something came before it."""
        if not self.items or self.items[0][1] == final:
            return final
        return f"{self.items[0][1]} -> {final}"

    def chain(self) -> list[dict[str, Any]]:
        return [{"time_s": round(t, 3), "cause": text} for t, text in self.items]
