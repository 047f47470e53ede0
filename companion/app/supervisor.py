"""The mission's state machine: every state, event, transition and decision in one place.

After h11's ``_state.py``, whose rule is that everything that affects the state machine lives in
it: :data:`TRANSITIONS` maps (state, event) to the next state, and an event the table does not
list for the current state raises :class:`IllegalTransition` (a bug in the caller, never the
vehicle's doing). :func:`decide` chooses the event from a snapshot of what the mission observed
(:class:`Facts`); :func:`streams` and :func:`plans` say, from the state and the facts, whether
the companion sends setpoints and whether it replans; :func:`vehicle_lost` is the one rule for
"the vehicle is no longer ours". The mission gathers facts, asks, and acts on the state it is
moved to; it never fires an event itself. No I/O, no clock: times come in the facts.

States
------
CONNECTING      waiting for the autopilot's HEARTBEAT
WAIT_POSITION   link up; waiting for a position the autopilot trusts, home and the frame origin
WAIT_HANDOVER   (pilot flies) waiting for the pilot to arm, take off and hand over
TAKEOFF         (auto_takeoff) arming and climbing to the search altitude
ENGAGING        streaming setpoints, switching to OFFBOARD / GUIDED
SEARCH          replanning every ΔT and streaming the plan
HOLD            failsafe hold in the companion's mode; its :class:`Cause` is part of the state
LOCALIZED       target found; carrying out the configured action (hover, land, RTL)
OVERRIDDEN      the pilot took the vehicle (or it disarmed): the companion has stopped commanding
LINK_LOST       the autopilot is gone: streaming stopped, listening, re-acquiring
DONE            mission over (localized, given up, overridden for good, or stopped)
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field


class State(enum.StrEnum):
    CONNECTING = "CONNECTING"
    WAIT_POSITION = "WAIT_POSITION"
    WAIT_HANDOVER = "WAIT_HANDOVER"
    TAKEOFF = "TAKEOFF"
    ENGAGING = "ENGAGING"
    SEARCH = "SEARCH"
    HOLD = "HOLD"
    LOCALIZED = "LOCALIZED"
    OVERRIDDEN = "OVERRIDDEN"
    LINK_LOST = "LINK_LOST"
    DONE = "DONE"


class Event(enum.StrEnum):
    LINK_UP = "link_up"
    POSITION_OK = "position_ok"
    AUTO_TAKEOFF = "auto_takeoff"  # position ok and the config says take off ourselves
    HANDED_OVER = "handed_over"  # armed, in the air, in our mode (or ours to take again)
    AIRBORNE = "airborne"  # the takeoff reached the search altitude
    ENGAGED = "engaged"  # the autopilot accepted OFFBOARD / GUIDED
    ENGAGE_FAILED = "engage_failed"  # takeoff or mode switch refused, or outside the area
    FAILSAFE = "failsafe"  # with a Cause
    RECOVERED = "recovered"  # the hold's cause went away
    LOCALIZED = "localized"
    TIMEOUT = "timeout"  # t > t_max, or a wait ran out
    BATTERY_LOW = "battery_low"
    MODE_LOST = "mode_lost"  # the vehicle left our mode or disarmed: the pilot wins
    REENGAGE = "reengage"  # allowed by config, and the pilot handed back
    LINK_LOST = "link_lost"
    LINK_BACK = "link_back"
    ACTION_DONE = "action_done"
    ABORT = "abort"  # an unrecoverable error, or the user stopped the mission


class Cause(enum.StrEnum):
    """Why the companion holds (HOLD's sub-state)."""

    BEACON = "beacon"  # no beacon measurement for beacon.silence_timeout_s
    PLANNER = "planner"  # mission.max_planner_failures failed replans in a row
    GEOFENCE = "geofence"  # outside the search area by more than the margin
    POSITION = "position"  # no LOCAL_POSITION_NED while the autopilot is still heard


S, E = State, Event

ACTIVE: frozenset[State] = frozenset({S.ENGAGING, S.SEARCH, S.HOLD, S.LOCALIZED})
"""States in which the companion commands the vehicle."""

HANDS_BACK: frozenset[tuple[State, Event]] = frozenset(
    {(st, ev) for st in (S.SEARCH, S.HOLD) for ev in (E.TIMEOUT, E.BATTERY_LOW)})
"""Edges to DONE whose final action (RTL, the timeout action) is carried out on the way out: the
companion keeps streaming until the autopilot accepts that mode."""


def _table() -> dict[tuple[State, Event], State]:
    t: dict[tuple[State, Event], State] = {
        (S.CONNECTING, E.LINK_UP): S.WAIT_POSITION,
        (S.WAIT_POSITION, E.POSITION_OK): S.WAIT_HANDOVER,
        (S.WAIT_POSITION, E.AUTO_TAKEOFF): S.TAKEOFF,
        (S.WAIT_HANDOVER, E.HANDED_OVER): S.ENGAGING,
        (S.TAKEOFF, E.AIRBORNE): S.ENGAGING,
        (S.TAKEOFF, E.ENGAGE_FAILED): S.DONE,
        (S.ENGAGING, E.ENGAGED): S.SEARCH,
        (S.ENGAGING, E.ENGAGE_FAILED): S.DONE,
        (S.SEARCH, E.FAILSAFE): S.HOLD,
        (S.SEARCH, E.LOCALIZED): S.LOCALIZED,
        (S.SEARCH, E.TIMEOUT): S.DONE,
        (S.HOLD, E.RECOVERED): S.SEARCH,
        (S.HOLD, E.LOCALIZED): S.LOCALIZED,
        (S.HOLD, E.TIMEOUT): S.DONE,
        (S.LOCALIZED, E.ACTION_DONE): S.DONE,
        (S.OVERRIDDEN, E.REENGAGE): S.ENGAGING,
        (S.OVERRIDDEN, E.TIMEOUT): S.DONE,
        (S.LINK_LOST, E.LINK_BACK): S.WAIT_POSITION,
        (S.LINK_LOST, E.TIMEOUT): S.DONE,
    }
    for st in (S.SEARCH, S.HOLD):
        t[(st, E.MODE_LOST)] = S.OVERRIDDEN
        t[(st, E.BATTERY_LOW)] = S.DONE  # the action (RTL) is taken on the way out
    for st in State:
        if st is not S.DONE:
            t[(st, E.ABORT)] = S.DONE
        if st not in (S.CONNECTING, S.LINK_LOST, S.LOCALIZED, S.DONE):  # the final action runs out
            t[(st, E.LINK_LOST)] = S.LINK_LOST
    return t


TRANSITIONS: dict[tuple[State, Event], State] = _table()
"""The whole state machine. Anything not listed here is illegal."""


class IllegalTransition(RuntimeError):
    """An event the table does not allow in the current state (a bug in the caller)."""

    def __init__(self, state: State, event: Event) -> None:
        self.state = state
        self.event = event
        super().__init__(f"event {event.value!r} is not allowed in state {state.value}")


@dataclass(frozen=True, slots=True)
class Transition:
    time_s: float
    old: State
    event: Event
    new: State
    reason: str
    cause: Cause | None = None  # the hold's cause: entered (FAILSAFE) or cleared (RECOVERED)


# ---------------------------------------------------------------------------------- facts


@dataclass(frozen=True, slots=True)
class Limits:
    """The timeouts and rules the decisions use, from the configuration."""

    position_timeout_s: float
    handover_timeout_s: float
    takeoff_timeout_s: float
    max_search_s: float
    auto_takeoff: bool
    reengage: bool


@dataclass(frozen=True, slots=True)
class Facts:
    """What the mission observed at one instant (mission time ``time_s``).

    ``None`` for the vehicle's mode and arming means no autopilot HEARTBEAT yet. The outcome of
    a step the mission carries out (takeoff, mode switch, final action) is ``None`` while it
    runs, then an empty string for success or the reason it failed.
    """

    time_s: float
    link_up: bool = False
    link_lost: bool = False
    armed: bool | None = None
    our_mode: bool | None = None
    mode_name: str = ""
    airborne: bool = False
    position_ready: bool = False  # trusted by the autopilot, with home and the frame origin
    position_wait: str = ""  # what WAIT_POSITION still waits for, for the reason of a timeout
    position_fresh: bool = False  # a LOCAL_POSITION_NED within POSITION_STALE_S
    position_age: str = ""
    heard_since_position: bool = False  # the autopilot spoke after the last position
    outside_area: str = ""  # why the vehicle is outside the area (+margin); "" inside or unknown
    battery_low: str = ""  # the battery's level when below the RTL fraction
    localized: str = ""  # the termination test holds: its detail
    beacon_silent: bool = False
    planner_failing: str = ""  # too many failed replans in a row: the last error
    planner_ok: bool = False  # the last replan succeeded
    takeoff: str | None = None
    engage: str | None = None
    action: str | None = None
    engaged_once: bool = False


@dataclass(frozen=True, slots=True)
class Decision:
    event: Event
    reason: str = ""
    cause: Cause | None = None


def vehicle_lost(armed: bool | None, our_mode: bool | None, mode_name: str) -> str | None:
    """The one rule for "the vehicle is no longer ours": why (disarmed, or out of our mode), or
    None. Unknown (no HEARTBEAT yet) is not lost."""
    if armed is None or our_mode is None:
        return None
    if not armed:
        return f"the vehicle disarmed in {mode_name}"
    if not our_mode:
        return f"the pilot took the vehicle ({mode_name})"
    return None


def _search(state: State, f: Facts, lim: Limits, since_search_s: float,
            cause: Cause | None) -> Decision | None:
    if vehicle_lost(f.armed, f.our_mode, f.mode_name) is not None:
        how = f"mode {f.mode_name}" if f.armed else f"disarmed, mode {f.mode_name}"
        return Decision(E.MODE_LOST, how)
    if f.battery_low:
        return Decision(E.BATTERY_LOW, f.battery_low)
    if since_search_s > lim.max_search_s:
        return Decision(E.TIMEOUT, f"not localized within t_max = {lim.max_search_s:g} s")
    if not f.position_fresh:  # nothing below may use a stale position
        if state is S.SEARCH and f.heard_since_position:  # else the link is silent: LINK_LOST comes
            return Decision(E.FAILSAFE, f"no vehicle position ({f.position_age})", Cause.POSITION)
        return None
    if f.localized:
        return Decision(E.LOCALIZED, f.localized)
    if state is S.SEARCH:
        if f.outside_area:
            return Decision(E.FAILSAFE, f.outside_area, Cause.GEOFENCE)
        if f.beacon_silent:
            return Decision(E.FAILSAFE, "no beacon measurement", Cause.BEACON)
        if f.planner_failing:
            return Decision(E.FAILSAFE, f.planner_failing, Cause.PLANNER)
        return None
    cleared = {Cause.BEACON: not f.beacon_silent, Cause.GEOFENCE: not f.outside_area,
               Cause.POSITION: True, Cause.PLANNER: f.planner_ok}
    if cause is not None and cleared[cause]:
        return Decision(E.RECOVERED, f"{cause.value} ok", cause)
    return None


def decide(state: State, f: Facts, lim: Limits, *, entered_s: float, search_start_s: float | None,
           cause: Cause | None = None) -> Decision | None:
    """The event that the facts call for in ``state`` (entered at ``entered_s``), or None.

    Rules are checked in order of precedence: the link, then the pilot, then safety, then
    progress. Everything the mission may do next is decided here.
    """
    in_state = f.time_s - entered_s
    if f.link_lost and (state, E.LINK_LOST) in TRANSITIONS:
        return Decision(E.LINK_LOST, "no autopilot heartbeat")
    if state is S.CONNECTING:
        return Decision(E.LINK_UP, "autopilot heard") if f.link_up else None
    if state is S.WAIT_POSITION:
        if f.position_ready:
            if lim.auto_takeoff and not f.airborne:
                if f.outside_area:
                    return Decision(E.ABORT, f"will not take off: {f.outside_area}")
                return Decision(E.AUTO_TAKEOFF)
            return Decision(E.POSITION_OK)
        if in_state > lim.position_timeout_s:
            return Decision(E.ABORT, f"no {f.position_wait or 'trusted position'} within "
                                     f"{lim.position_timeout_s:g} s")
        return None
    if state is S.WAIT_HANDOVER:
        if f.armed and f.airborne and not f.outside_area:
            take_it = f.engaged_once and (lim.reengage or lim.auto_takeoff)
            if f.our_mode or take_it:
                return Decision(E.HANDED_OVER, f.mode_name)
        if in_state > lim.handover_timeout_s:
            where = f" ({f.outside_area})" if f.outside_area and f.armed and f.airborne else ""
            return Decision(E.ABORT, f"no handover from the pilot{where}")
        return None
    if state is S.TAKEOFF:
        if f.takeoff:
            return Decision(E.ENGAGE_FAILED, f"takeoff failed: {f.takeoff}")
        if f.takeoff == "" and f.airborne:
            return Decision(E.AIRBORNE)
        if in_state > lim.takeoff_timeout_s:
            return Decision(E.ENGAGE_FAILED, "did not reach the search altitude")
        return None
    if state is S.ENGAGING:
        if f.outside_area and f.engage is None:
            return Decision(E.ENGAGE_FAILED, f"not engaged: {f.outside_area}")
        if f.engage:
            return Decision(E.ENGAGE_FAILED, f.engage)
        return Decision(E.ENGAGED) if f.engage == "" else None
    if state in (S.SEARCH, S.HOLD):
        since = f.time_s - (search_start_s if search_start_s is not None else f.time_s)
        return _search(state, f, lim, since, cause)
    if state is S.LOCALIZED:
        return None if f.action is None else Decision(E.ACTION_DONE, f.action)
    if state is S.OVERRIDDEN:
        if lim.reengage and f.armed and f.our_mode:
            return Decision(E.REENGAGE, "pilot handed back")
        if in_state > lim.handover_timeout_s:
            return Decision(E.TIMEOUT, "overridden")
        return None
    if state is S.LINK_LOST:
        if f.link_up:
            return Decision(E.LINK_BACK, "heartbeat again")
        if in_state > lim.handover_timeout_s:
            return Decision(E.TIMEOUT, "link lost for good")
        return None
    return None


def plans(state: State, cause: Cause | None) -> bool:
    """Whether the replan loop may plan: searching, or holding for the planner itself."""
    return state is S.SEARCH or (state is S.HOLD and cause is Cause.PLANNER)


def streams(state: State, f: Facts, *, released: bool, handing_back: bool = False) -> bool:
    """Whether the companion sends setpoints now.

    In its active states, unless the vehicle is no longer ours (at once, before the next
    decision reports it) or it has handed the vehicle back (``released``: the autopilot took
    the final mode). While ``handing_back`` (a final action or a stop under way) it streams in
    any state until released, so that PX4 does not see the stream stop before the new mode.
    Waiting for a handover, it streams a hover once the vehicle is armed, airborne and inside
    the area, so that the pilot's switch to OFFBOARD / GUIDED is accepted.
    """
    if not f.link_up or released:
        return False
    if handing_back:
        return vehicle_lost(f.armed, f.our_mode, f.mode_name) is None
    if state is S.WAIT_HANDOVER:
        return bool(f.armed and f.airborne and not f.outside_area)
    if state not in ACTIVE:
        return False
    if state is S.ENGAGING:
        return not f.outside_area
    return vehicle_lost(f.armed, f.our_mode, f.mode_name) is None


# ---------------------------------------------------------------------------------- supervisor


@dataclass
class Supervisor:
    """The current state (with the hold's cause) and the history; the only place that fires."""

    limits: Limits
    state: State = State.CONNECTING
    cause: Cause | None = None
    released: bool = False
    handing_back: bool = False
    on_change: Callable[[Transition], None] | None = None
    history: list[Transition] = field(default_factory=list)
    entered_s: float = 0.0
    search_start_s: float | None = None

    def step(self, facts: Facts) -> Transition | None:
        """Decide from ``facts`` and apply the event, if any."""
        d = decide(self.state, facts, self.limits, entered_s=self.entered_s,
                   search_start_s=self.search_start_s, cause=self.cause)
        return None if d is None else self._fire(d, facts.time_s)

    def abort(self, time_s: float, reason: str) -> Transition | None:
        """An unrecoverable error or a stop: to DONE, unless already there."""
        return None if self.done else self._fire(Decision(E.ABORT, reason), time_s)

    def hand_back(self) -> None:
        """A final action or a stop hands the vehicle to the autopilot: stream until released."""
        self.handing_back, self.released = True, False

    def release(self) -> None:
        """The autopilot accepted the mode the companion handed it (or the hand-back ended):
        stop streaming."""
        self.released = True

    def streams(self, facts: Facts) -> bool:
        return streams(self.state, facts, released=self.released, handing_back=self.handing_back)

    @property
    def plans(self) -> bool:
        return plans(self.state, self.cause)

    @property
    def commanding(self) -> bool:
        """In an active state, or handing back, and not yet released (what a stop must hand back)."""
        return (self.state in ACTIVE or self.handing_back) and not self.released

    @property
    def done(self) -> bool:
        return self.state is State.DONE

    def _fire(self, d: Decision, time_s: float) -> Transition:
        try:
            new = TRANSITIONS[(self.state, d.event)]
        except KeyError:
            raise IllegalTransition(self.state, d.event) from None
        tr = Transition(time_s, self.state, d.event, new, d.reason, d.cause)
        self.state, self.entered_s = new, time_s
        self.cause = d.cause if new is State.HOLD else None
        if d.event is E.ENGAGED and self.search_start_s is None:
            self.search_start_s = time_s
        if new is State.ENGAGING:
            self.released = self.handing_back = False
        if (tr.old, d.event) in HANDS_BACK:
            self.handing_back = True
        self.history.append(tr)
        if self.on_change is not None:
            self.on_change(tr)
        return tr
