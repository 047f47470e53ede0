"""Must show 2, beacon silence: the beacon stops for 20 s during the search, then comes back.

After ``beacon.silence_timeout_s`` without a measurement the companion goes HOLD (failsafe
"beacon"), plans nothing while silent, flies the current plan to its end (it ends in a hover;
not cut short by a brake), then holds there; when measurements come back it RECOVERS, replans,
and localizes the target.
"""

from __future__ import annotations

import math

import pytest
from integration_support import MissionRun

DROPOUT = (15.0, 35.0)  # mock seconds; the search starts at about 10 s
SILENCE_S = 3.0


@pytest.mark.slow
def test_beacon_silence_finishes_the_plan_holds_and_recovers(run_mission) -> None:
    run: MissionRun = run_mission(
        "px4", target=(10.0, 8.0), seed=5, mock_extra=[f"--beacon-dropout={DROPOUT[0]:g}:{DROPOUT[1]:g}"],
        overrides={"beacon.silence_timeout_s": SILENCE_S, "termination.max_time_s": 70.0,
                   # every plan ends within 15 s, so the plan in flight ends during the silence
                   "planner.max_horizon_s": 15.0})

    # the silence as the companion saw it: the longest gap between measurements
    meas = run.kind("measurement")
    gaps = [(b["mission_t"] - a["mission_t"], a, b) for a, b in zip(meas, meas[1:], strict=False)]
    gap, last_before, first_after = max(gaps, key=lambda g: g[0])
    assert gap > DROPOUT[1] - DROPOUT[0] - 1.0

    search = run.first_state("SEARCH")
    assert search is not None and search["mission_t"] < last_before["mission_t"]
    # HOLD, for the beacon, not before the silence timeout
    failsafes = run.kind("failsafe")
    assert [f["reason"] for f in failsafes] == ["beacon"], failsafes
    fs = failsafes[0]
    assert fs["mission_t"] - last_before["mission_t"] >= SILENCE_S - 0.5  # record written after arrival
    assert fs["mission_t"] < first_after["mission_t"]
    hold = run.first_state("HOLD")
    assert hold is not None and (hold["old"], hold["event"]) == ("SEARCH", "failsafe")
    # RECOVERED once the beacon is back, then on to LOCALIZED
    rec = run.first_state("SEARCH", old="HOLD")
    assert rec is not None and rec["event"] == "recovered"
    assert rec["mission_t"] >= first_after["mission_t"]
    seq = [(s["old"], s["new"]) for s in run.states if s["t"] >= hold["t"]]
    assert seq[:3] == [("SEARCH", "HOLD"), ("HOLD", "SEARCH"), ("SEARCH", "LOCALIZED")], seq

    # no replans while silent; one soon after recovering
    plans = run.kind("plan")
    assert not [p for p in plans if fs["t"] <= p["t"] <= rec["t"]]
    assert any(p["t"] > rec["t"] and p["ok"] for p in plans)

    # the plan in flight at the failsafe was flown to its end, then held (not braked at once)
    flying = [p for p in plans if p["t"] < fs["t"] and p["ok"]][-1]
    plan_end_t = flying["t_start"] + flying["horizon_s"]
    assert plan_end_t < rec["mission_t"], "the plan in flight must end during the silence"
    epoch = run.epoch
    held = [f for f in run.setpoints() if epoch + plan_end_t + 0.1 < f.t < rec["t"]]
    assert held, "the companion kept streaming (the hover) while holding"
    end_n, end_e = flying["end"]
    for f in held:
        assert math.hypot(f.msg.x - end_n, f.msg.y - end_e) < 0.01
        assert math.hypot(f.msg.vx, f.msg.vy) < 1e-3
    during = [f for f in run.setpoints() if fs["t"] < f.t < epoch + plan_end_t - 0.5]
    if during:  # the plan was still moving the vehicle after the failsafe
        assert max(math.hypot(f.msg.vx, f.msg.vy) for f in during) > 0.05

    rep = run.report
    assert rep["localized"] is True, rep["reason"]
    run.assert_error_within_reported_uncertainty()
    run.assert_setpoints_safe()
