"""The mission's counters, its live status and its result (what the report is built from)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.app.supervisor import Transition
from companion.estimation import Estimate

if TYPE_CHECKING:
    from companion.app.mission import Mission
    from companion.mavlink.endpoint import Endpoint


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
    # several beacons: the one the estimate is of (the one being flown to), and how many of how
    # many are localized; None with one beacon
    beacon_id: int | None = None
    beacons_localized: int | None = None
    beacons: int | None = None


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


def result_of(m: Mission, endpoint: Endpoint) -> MissionResult:
    """What mission ``m`` gives at its end (read from the mission; ``endpoint`` its link's)."""
    est = m.search.estimate
    localized = m.localized_at is not None
    start = m.sup.search_start_s
    tt = None
    if start is not None and m.localized_at is not None:
        tt = m.localized_at - start
    st, signing = endpoint.stats, endpoint.signing_stats
    m.counters.setpoints_clamped = m.commanded.clamped
    m.counters.setpoints_replaced = m.commanded.replaced
    if not m.search.single:  # the one-beacon fields are the lowest id's
        est = m.search.beacons[m.search.primary_id].estimate
    return MissionResult(
        localized=localized, time_to_localize_s=tt, estimate=est, origin_lla=m.origin,
        flavour=None if m.ap is None else m.ap.flavour.value, final_state=m.sup.state.value,
        reason=m.reason or (_localized_reason(m) if localized else ""), log_dir=m.log_dir,
        counters=m.counters, transitions=list(m.sup.history), path=list(m.path),
        estimates=list(m.estimates), solve_times_s=list(m.replanner.solve_times_s),
        endpoint_stats={"frames": st.frames, "bad_frames": st.bad_frames,
                        "unknown_frames": st.unknown_frames, "invalid_values": st.invalid_values,
                        "duplicate_measurements": st.duplicate_measurements,
                        "unknown_beacon_ids": st.unknown_beacon_ids,
                        "sent_frames": st.sent_frames,
                        "signing": None if signing is None else dataclasses.asdict(signing)},
        stopped_by=m.stop_request, causes=m.causes.chain(), beacons=beacon_results(m),
        beacon_estimates={i: list(v) for i, v in m.beacon_estimates.items()},
        beacon_fixes=[(b.beacon_id, b.estimate, b.localized_at_s is not None or
                       (m.search.single and localized)) for b in m.search.states()])

def beacon_results(m: Mission) -> list[dict[str, Any]]:
    """Each beacon's outcome for report.json (``beacons``)."""
    start = m.sup.search_start_s
    out = []
    for st in m.search.states(m.now()):
        est = st.estimate
        lat, lon = (None, None) if est is None else m.latlon(est.north_m, est.east_m)
        at = m.localized_at if m.search.single else st.localized_at_s  # one beacon: the mission's
        out.append({
            "id": st.beacon_id, "localized": at is not None,
            "time_to_localize_s": None if at is None or start is None else at - start,
            "estimate": None if est is None else {"north_m": est.north_m, "east_m": est.east_m,
                                                  "lat": lat, "lon": lon, "sigma_m": est.sigma_m},
            "silent": st.silent and at is None})
    return out


def _localized_reason(m: Mission) -> str:
    """"localized"; with several beacons, the ones given up as silent named."""
    left = [] if m.search.single else m.search.unlocalized()
    if not left:
        return "localized"
    n = len(m.search.beacons)
    ids = ", ".join(str(i) for i in sorted(left))
    return (f"localized {n - len(left)} of {n} beacons; not localized (silent for more than "
            f"{m.cfg.beacon.silence_timeout_s:g} s): beacon {ids}")
