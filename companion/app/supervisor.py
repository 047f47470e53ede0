"""The mission state machine: every state, every event and every transition in one table.

After h11's ``_state.py``: :data:`TRANSITIONS` maps (state, event) to the next state, and an
event that the table does not list for the current state raises :class:`IllegalTransition`
(a programming error, never a vehicle's doing). The mission (``mission.py``) observes the
vehicle, turns what it sees into events, and acts on the state it is moved to. The table has
no I/O and is tested exhaustively.

States
------
CONNECTING      waiting for the autopilot's HEARTBEAT
WAIT_POSITION   link up; waiting for a position the autopilot trusts, and home
WAIT_HANDOVER   (pilot flies) waiting for the pilot to arm, take off and hand over
TAKEOFF         (auto_takeoff) arming and climbing to the search altitude
ENGAGING        pre-streaming setpoints, then switching to OFFBOARD / GUIDED
SEARCH          replanning every ΔT and streaming the plan
HOLD            failsafe hold in the companion's mode (beacon silent, planner failing, geofence)
LOCALIZED       target found; carrying out the configured action (hover, land, RTL)
OVERRIDDEN      the pilot took the vehicle: the companion has stopped commanding
LINK_LOST       no autopilot HEARTBEAT: streaming stopped, listening, re-acquiring
DONE            mission over (localized, given up, or overridden for good)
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
    HANDED_OVER = "handed_over"  # armed, in the air, and the pilot switched to our mode or allows it
    AIRBORNE = "airborne"  # takeoff reached the search altitude
    ENGAGED = "engaged"  # the autopilot confirmed OFFBOARD / GUIDED
    ENGAGE_FAILED = "engage_failed"
    FAILSAFE = "failsafe"  # beacon silent, planner failing, outside the geofence
    RECOVERED = "recovered"  # the failsafe's cause went away
    LOCALIZED = "localized"
    TIMEOUT = "timeout"  # t > t_max
    BATTERY_LOW = "battery_low"
    MODE_LOST = "mode_lost"  # the vehicle left our mode: the pilot wins
    REENGAGE = "reengage"  # allowed by config, vehicle back in a state we may take
    LINK_LOST = "link_lost"
    LINK_BACK = "link_back"
    ACTION_DONE = "action_done"
    ABORT = "abort"  # an unrecoverable error or the user stopped the mission


S, E = State, Event

_ACTIVE = (S.ENGAGING, S.SEARCH, S.HOLD, S.LOCALIZED)
_ANY_BEFORE_DONE = (S.CONNECTING, S.WAIT_POSITION, S.WAIT_HANDOVER, S.TAKEOFF, *_ACTIVE, S.OVERRIDDEN,
                    S.LINK_LOST)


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
        (S.HOLD, E.FAILSAFE): S.HOLD,
        (S.HOLD, E.LOCALIZED): S.LOCALIZED,
        (S.HOLD, E.TIMEOUT): S.DONE,
        (S.LOCALIZED, E.ACTION_DONE): S.DONE,
        (S.OVERRIDDEN, E.REENGAGE): S.ENGAGING,
        (S.OVERRIDDEN, E.TIMEOUT): S.DONE,
        (S.LINK_LOST, E.LINK_BACK): S.WAIT_POSITION,
        (S.LINK_LOST, E.TIMEOUT): S.DONE,
    }
    for st in _ACTIVE:
        t[(st, E.MODE_LOST)] = S.OVERRIDDEN
        t[(st, E.BATTERY_LOW)] = S.DONE  # the action (RTL) is taken on the way out
    t[(S.TAKEOFF, E.MODE_LOST)] = S.OVERRIDDEN
    for st in _ANY_BEFORE_DONE:
        t[(st, E.ABORT)] = S.DONE
        if st not in (S.CONNECTING, S.LINK_LOST):
            t[(st, E.LINK_LOST)] = S.LINK_LOST
    return t


TRANSITIONS: dict[tuple[State, Event], State] = _table()
"""The whole state machine. Anything not listed here is illegal."""

COMMANDING: frozenset[State] = frozenset(_ACTIVE)
"""States in which the companion streams setpoints."""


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


@dataclass
class Supervisor:
    """Holds the current state and the history; calls ``on_change`` after every transition."""

    state: State = State.CONNECTING
    on_change: Callable[[Transition], None] | None = None
    history: list[Transition] = field(default_factory=list)

    def allowed(self, event: Event) -> bool:
        return (self.state, event) in TRANSITIONS

    def fire(self, event: Event, time_s: float, reason: str = "") -> State:
        """Apply ``event``; raise :class:`IllegalTransition` if the table has no such edge."""
        try:
            new = TRANSITIONS[(self.state, event)]
        except KeyError:
            raise IllegalTransition(self.state, event) from None
        tr = Transition(time_s, self.state, event, new, reason)
        self.state = new
        self.history.append(tr)
        if self.on_change is not None:
            self.on_change(tr)
        return new

    @property
    def commanding(self) -> bool:
        return self.state in COMMANDING

    @property
    def done(self) -> bool:
        return self.state is State.DONE
