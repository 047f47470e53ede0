"""The supervisor's table walked edge by edge, every illegal event, and the decisions behind them."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from companion.app.supervisor import (
    ACTIVE,
    HANDS_BACK,
    TRANSITIONS,
    Cause,
    Decision,
    Event,
    Facts,
    IllegalTransition,
    Limits,
    State,
    Supervisor,
    decide,
    plans,
    streams,
    vehicle_lost,
)

S, E = State, Event
LIMITS = Limits(position_timeout_s=60.0, handover_timeout_s=30.0, takeoff_timeout_s=60.0,
                max_search_s=400.0, auto_takeoff=False, reengage=False)
OURS = {"link_up": True, "armed": True, "our_mode": True, "mode_name": "OFFBOARD", "airborne": True}
SEARCHING = {**OURS, "position_fresh": True, "planner_ok": True}


def _f(t: float = 10.0, **kw: Any) -> Facts:
    return Facts(time_s=t, **kw)


def _decide(state: State, facts: Facts, *, limits: Limits = LIMITS, entered_s: float = 0.0,
            search_start_s: float | None = 0.0, cause: Cause | None = None) -> Decision | None:
    return decide(state, facts, limits, entered_s=entered_s, search_start_s=search_start_s, cause=cause)


# Facts (and limits) that make decide() choose each edge of the table, from its state.
EDGE_FACTS: dict[tuple[State, Event], tuple[dict[str, Any], dict[str, Any]]] = {
    (S.CONNECTING, E.LINK_UP): ({"link_up": True}, {}),
    (S.WAIT_POSITION, E.POSITION_OK): ({"position_ready": True}, {}),
    (S.WAIT_POSITION, E.AUTO_TAKEOFF): ({"position_ready": True}, {"auto_takeoff": True}),
    (S.WAIT_HANDOVER, E.HANDED_OVER): (OURS, {}),
    (S.TAKEOFF, E.AIRBORNE): ({"takeoff": "", "airborne": True}, {}),
    (S.TAKEOFF, E.ENGAGE_FAILED): ({"takeoff": "ARM rejected"}, {}),
    (S.ENGAGING, E.ENGAGED): ({"engage": ""}, {}),
    (S.ENGAGING, E.ENGAGE_FAILED): ({"engage": "could not enter OFFBOARD"}, {}),
    (S.SEARCH, E.FAILSAFE): ({**SEARCHING, "beacon_silent": True}, {}),
    (S.SEARCH, E.LOCALIZED): ({**SEARCHING, "localized": "sigma 0.1 m"}, {}),
    (S.SEARCH, E.TIMEOUT): ({**SEARCHING, "time_s": 401.0}, {}),
    (S.SEARCH, E.MODE_LOST): ({**SEARCHING, "our_mode": False}, {}),
    (S.SEARCH, E.BATTERY_LOW): ({**SEARCHING, "battery_low": "battery 20%"}, {}),
    (S.HOLD, E.RECOVERED): ({**SEARCHING}, {}),
    (S.HOLD, E.LOCALIZED): ({**SEARCHING, "beacon_silent": True, "localized": "sigma 0.1 m"}, {}),
    (S.HOLD, E.TIMEOUT): ({**SEARCHING, "beacon_silent": True, "time_s": 401.0}, {}),
    (S.HOLD, E.MODE_LOST): ({**SEARCHING, "armed": False}, {}),
    (S.HOLD, E.BATTERY_LOW): ({**SEARCHING, "battery_low": "battery 20%"}, {}),
    (S.LOCALIZED, E.ACTION_DONE): ({"action": "hover after localized"}, {}),
    (S.OVERRIDDEN, E.REENGAGE): (OURS, {"reengage": True}),
    (S.OVERRIDDEN, E.TIMEOUT): ({"link_up": True, "time_s": 31.0}, {}),
    (S.LINK_LOST, E.LINK_BACK): ({"link_up": True}, {}),
    (S.LINK_LOST, E.TIMEOUT): ({"time_s": 31.0}, {}),
}
for _st in (S.WAIT_POSITION, S.WAIT_HANDOVER, S.TAKEOFF, S.ENGAGING, S.SEARCH, S.HOLD, S.OVERRIDDEN):
    EDGE_FACTS[(_st, E.LINK_LOST)] = ({**SEARCHING, "link_lost": True, "link_up": False}, {})
EDGE_FACTS[(S.WAIT_POSITION, E.ABORT)] = ({"time_s": 61.0}, {})
EDGE_FACTS[(S.WAIT_HANDOVER, E.ABORT)] = ({"time_s": 31.0}, {})


def test_every_edge_is_listed_with_the_facts_that_take_it() -> None:
    decided = {edge for edge in TRANSITIONS if edge[1] is not E.ABORT}
    assert decided <= set(EDGE_FACTS), sorted(decided - set(EDGE_FACTS))
    assert set(EDGE_FACTS) <= set(TRANSITIONS)


@pytest.mark.parametrize(("edge"), sorted(EDGE_FACTS), ids=lambda e: f"{e[0]}-{e[1]}")
def test_decide_takes_each_edge_from_its_facts(edge: tuple[State, Event]) -> None:
    state, event = edge
    facts, limits = EDGE_FACTS[edge]
    facts = {"time_s": 10.0, **facts}
    cause = Cause.BEACON if state is S.HOLD else None
    d = _decide(state, Facts(**facts), limits=dataclasses.replace(LIMITS, **limits), cause=cause)
    assert d is not None and d.event is event, d
    sup = Supervisor(limits=LIMITS, state=state, cause=cause)
    tr = sup._fire(d, facts["time_s"])
    assert (tr.old, tr.event, tr.new) == (state, event, TRANSITIONS[edge])
    assert sup.state is TRANSITIONS[edge] and sup.history == [tr]


@pytest.mark.parametrize("state", list(State))
@pytest.mark.parametrize("event", list(Event))
def test_every_event_the_table_does_not_list_is_illegal(state: State, event: Event) -> None:
    sup = Supervisor(limits=LIMITS, state=state)
    if (state, event) in TRANSITIONS:
        assert sup._fire(Decision(event), 1.0).new is TRANSITIONS[(state, event)]
        return
    with pytest.raises(IllegalTransition) as exc:
        sup._fire(Decision(event), 1.0)
    assert (exc.value.state, exc.value.event) == (state, event)
    assert sup.state is state and sup.history == []  # nothing changed


def test_abort_reaches_done_from_every_state_and_done_is_final() -> None:
    for st in State:
        sup = Supervisor(limits=LIMITS, state=st)
        sup.abort(1.0, "stopped")
        assert sup.done
        assert sup.abort(2.0, "again") is None  # a stop after the end changes nothing
    assert not any(src is S.DONE for src, _ in TRANSITIONS)


def test_the_decision_precedence_while_searching() -> None:
    """The link first, then the pilot, then safety (battery, t_max, a stale position), then
    progress (localized before any failsafe)."""
    everything = {**SEARCHING, "our_mode": False, "battery_low": "battery 5%", "time_s": 500.0,
                  "localized": "sigma 0.1 m", "beacon_silent": True, "outside_area": "out"}
    order = [("link_lost", False, E.LINK_LOST), ("our_mode", True, E.MODE_LOST),
             ("battery_low", "", E.BATTERY_LOW), ("time_s", 10.0, E.TIMEOUT),
             ("localized", "", E.LOCALIZED), ("outside_area", "", E.FAILSAFE)]
    facts = {**everything, "link_lost": True}
    for key, cleared, event in order:
        d = _decide(S.SEARCH, Facts(**facts))
        assert d is not None and d.event is event, (key, d)
        facts[key] = cleared
    d = _decide(S.SEARCH, Facts(**facts))
    assert d is not None and d.cause is Cause.BEACON


@pytest.mark.parametrize(("key", "value", "cause"), [
    ("outside_area", "outside the search area", Cause.GEOFENCE),
    ("beacon_silent", True, Cause.BEACON),
    ("planner_failing", "3 planner failures", Cause.PLANNER),
])
def test_each_hold_cause_and_only_its_own_recovery(key: str, value: Any, cause: Cause) -> None:
    d = _decide(S.SEARCH, _f(**{**SEARCHING, key: value, "planner_ok": key != "planner_failing"}))
    assert d is not None and (d.event, d.cause) == (E.FAILSAFE, cause)
    sup = Supervisor(limits=LIMITS, state=S.SEARCH)
    sup._fire(d, 10.0)
    assert (sup.state, sup.cause) == (S.HOLD, cause)
    assert sup.plans is (cause is Cause.PLANNER)
    # the cause still there: no recovery; other causes gone does not matter
    still = {**SEARCHING, key: value, "planner_ok": False}
    assert _decide(S.HOLD, _f(**still), cause=cause) is None
    gone = {**SEARCHING, "planner_ok": True}
    r = _decide(S.HOLD, _f(**gone), cause=cause)
    assert r is not None and (r.event, r.cause) == (E.RECOVERED, cause)
    sup._fire(r, 11.0)
    assert (sup.state, sup.cause) == (S.SEARCH, None)


def test_a_stale_position_holds_only_while_the_autopilot_is_heard() -> None:
    stale = {**SEARCHING, "position_fresh": False, "position_age": "1.5 s old"}
    d = _decide(S.SEARCH, _f(**stale, heard_since_position=True))
    assert d is not None and (d.event, d.cause) == (E.FAILSAFE, Cause.POSITION)
    assert _decide(S.SEARCH, _f(**stale, heard_since_position=False)) is None  # LINK_LOST will come
    # nothing below uses a stale position: no localization, no geofence from it
    assert _decide(S.SEARCH, _f(**stale, localized="sigma 0.1 m", outside_area="out")) is None
    r = _decide(S.HOLD, _f(**SEARCHING), cause=Cause.POSITION)
    assert r is not None and r.event is E.RECOVERED


def test_waits_time_out_from_when_the_state_was_entered() -> None:
    assert _decide(S.WAIT_POSITION, _f(t=100.0), entered_s=50.0) is None
    d = _decide(S.WAIT_POSITION, _f(t=111.0, position_wait="GPS_GLOBAL_ORIGIN"), entered_s=50.0)
    assert d is not None and d.event is E.ABORT and "GPS_GLOBAL_ORIGIN" in d.reason
    assert _decide(S.TAKEOFF, _f(t=59.0, takeoff="")) is None
    d = _decide(S.TAKEOFF, _f(t=61.0, takeoff=None))
    assert d is not None and d.event is E.ENGAGE_FAILED
    d = _decide(S.SEARCH, _f(t=450.0, **{k: v for k, v in SEARCHING.items()}), search_start_s=100.0)
    assert d is None or d.event is not E.TIMEOUT  # 350 s of search: within t_max = 400 s


def test_auto_takeoff_is_refused_outside_the_area_and_not_needed_in_the_air() -> None:
    auto = dataclasses.replace(LIMITS, auto_takeoff=True)
    d = _decide(S.WAIT_POSITION, _f(position_ready=True, outside_area="60 m out"), limits=auto)
    assert d is not None and d.event is E.ABORT and "will not take off" in d.reason
    d = _decide(S.WAIT_POSITION, _f(position_ready=True, airborne=True), limits=auto)
    assert d is not None and d.event is E.POSITION_OK


def test_no_handover_outside_the_area_or_in_another_mode_unless_ours_to_take() -> None:
    assert _decide(S.WAIT_HANDOVER, _f(**OURS, outside_area="out")) is None
    assert _decide(S.WAIT_HANDOVER, _f(**{**OURS, "our_mode": False})) is None
    again = _f(**{**OURS, "our_mode": False}, engaged_once=True)
    d = _decide(S.WAIT_HANDOVER, again, limits=dataclasses.replace(LIMITS, reengage=True))
    assert d is not None and d.event is E.HANDED_OVER
    d = _decide(S.WAIT_HANDOVER, _f(t=31.0, **OURS, outside_area="N 90 m"))
    assert d is not None and d.event is E.ABORT and "N 90 m" in d.reason
    assert _decide(S.ENGAGING, _f(outside_area="out")) == Decision(E.ENGAGE_FAILED, "not engaged: out")


@pytest.mark.parametrize(("armed", "our_mode", "lost"), [
    (None, None, None), (True, True, None), (False, True, "disarmed"), (True, False, "the pilot took"),
    (False, False, "disarmed"),
])
def test_one_rule_for_the_vehicle_no_longer_ours(armed: bool | None, our_mode: bool | None,
                                                   lost: str | None) -> None:
    why = vehicle_lost(armed, our_mode, "POSCTL")
    assert (why is None) if lost is None else (why is not None and lost in why)
    f = _f(**{**OURS, "armed": armed, "our_mode": our_mode})
    for st in (S.SEARCH, S.HOLD, S.LOCALIZED):
        assert streams(st, f, released=False) is (lost is None)  # unknown (no HEARTBEAT yet) is ours


def test_streaming_is_derived_from_the_state() -> None:
    for st in State:
        expected = st in ACTIVE or st is S.WAIT_HANDOVER
        assert streams(st, _f(**OURS), released=False) is expected, st
        assert not streams(st, _f(**{**OURS, "link_up": False}), released=False)
        assert not streams(st, _f(**OURS), released=True)
        assert streams(st, _f(**OURS), released=False, handing_back=True)  # until the mode is taken
    assert not streams(S.WAIT_HANDOVER, _f(**OURS, outside_area="out"), released=False)
    assert not streams(S.WAIT_HANDOVER, _f(**{**OURS, "airborne": False}), released=False)
    assert not streams(S.ENGAGING, _f(**OURS, outside_area="out"), released=False)
    assert streams(S.ENGAGING, _f(**{**OURS, "our_mode": False}), released=False)  # not ours yet


def test_plans_only_searching_or_holding_for_the_planner() -> None:
    assert {st for st in State if plans(st, None)} == {S.SEARCH}
    assert plans(S.HOLD, Cause.PLANNER) and not plans(S.HOLD, Cause.BEACON)


def test_a_timeout_or_low_battery_hands_back_streaming_until_released() -> None:
    for edge in HANDS_BACK:
        sup = Supervisor(limits=LIMITS, state=edge[0], cause=Cause.BEACON if edge[0] is S.HOLD else None)
        sup._fire(Decision(edge[1]), 1.0)
        assert sup.done and sup.handing_back and sup.streams(_f(**OURS)) and sup.commanding
        sup.release()
        assert not sup.streams(_f(**OURS)) and not sup.commanding
    sup = Supervisor(limits=LIMITS, state=S.OVERRIDDEN)
    sup._fire(Decision(E.TIMEOUT), 1.0)
    assert sup.done and not sup.handing_back and not sup.streams(_f(**OURS))


def test_engaging_again_clears_the_hand_back_and_the_search_clock_starts_once() -> None:
    sup = Supervisor(limits=LIMITS, state=S.ENGAGING)
    sup._fire(Decision(E.ENGAGED), 5.0)
    assert sup.search_start_s == 5.0
    sup._fire(Decision(E.MODE_LOST), 6.0)
    sup.release()
    sup._fire(Decision(E.REENGAGE), 7.0)
    assert not sup.released and not sup.handing_back
    sup._fire(Decision(E.ENGAGED), 8.0)
    assert sup.search_start_s == 5.0


def test_step_fires_what_decide_chose_and_reports_it() -> None:
    seen = []
    sup = Supervisor(limits=LIMITS, on_change=seen.append)
    assert sup.step(_f(link_up=False)) is None and sup.history == []
    tr = sup.step(_f(t=1.0, link_up=True))
    assert tr is not None and seen == [tr] and sup.state is S.WAIT_POSITION and sup.entered_s == 1.0
