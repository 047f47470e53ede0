"""Must show 2, the pilot always wins: the pilot switches mode during the search.

The companion goes OVERRIDDEN and stops commanding at once (no SET_POSITION_TARGET_LOCAL_NED
later than 0.3 s after the first HEARTBEAT showing the pilot's mode, as the companion's tlog
records it), says so in a STATUSTEXT, and with ``mission.reengage: false`` never re-engages,
even when the pilot later puts an ArduPilot vehicle back in GUIDED. (PX4 is not handed back:
OFFBOARD without a setpoint stream fails over within COM_OF_LOSS_T, before a HEARTBEAT shows it.)
"""

from __future__ import annotations

import pytest
from integration_support import COMPANION_CUSTOM_MODE

OVERRIDE_T = 20.0  # mock seconds: the search starts at about 10 s
HAND_BACK_T = 24.0
PILOT_MODE = {"px4": ("POSCTL", None), "ardupilot": ("LOITER", "GUIDED")}
STOP_WITHIN_S = 0.3


@pytest.mark.slow
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_pilot_override_stops_commanding_and_never_reengages(run_mission, flavor: str) -> None:
    pilot_mode, hand_back = PILOT_MODE[flavor]
    extra = [f"--pilot-mode-change={OVERRIDE_T:g}:{pilot_mode}"]
    if hand_back is not None:
        extra.append(f"--pilot-mode-change={HAND_BACK_T:g}:{hand_back}")
    run = run_mission(
        flavor, target=(-25.0, 15.0), seed=2, mock_extra=extra,
        overrides={"mission.reengage": False, "mission.handover_timeout_s": 8.0})

    # the override came during the search, and nothing after it re-engaged
    over = run.first_state("OVERRIDDEN")
    assert over is not None, [(s["old"], s["new"]) for s in run.states]
    assert over["old"] in ("SEARCH", "HOLD") and over["event"] == "mode_lost"
    after = [s for s in run.states if s["t"] >= over["t"]]
    assert [(s["old"], s["event"], s["new"]) for s in after] == [
        ("SEARCH" if over["old"] == "SEARCH" else "HOLD", "mode_lost", "OVERRIDDEN"),
        ("OVERRIDDEN", "timeout", "DONE")]
    assert run.report["final_state"] == "DONE" and not run.report["localized"]
    assert run.report["counters"]["overrides"] == 1

    # the first autopilot HEARTBEAT in the pilot's mode after the search began
    search = run.first_state("SEARCH")
    assert search is not None
    ours = COMPANION_CUSTOM_MODE[flavor]
    hbs = [f for f in run.from_autopilot("HEARTBEAT") if f.t > search["t"]]
    first_pilot = next(f for f in hbs if f.msg.custom_mode != ours)
    assert first_pilot.t > search["t"] + 1.0  # the search was under way
    if hand_back is not None:  # the hand-back was seen (so "never re-engages" is not vacuous)
        assert any(f.msg.custom_mode == ours for f in hbs if f.t > first_pilot.t + 1.0)

    sps = run.setpoints()
    assert any(f.t < first_pilot.t for f in sps)  # it was commanding before
    late = [f.t - first_pilot.t for f in sps if f.t > first_pilot.t + STOP_WITHIN_S]
    assert late == [], f"{len(late)} setpoints after the override, up to {max(late):.2f} s later"
    # the mock agrees: it received no more setpoints than the companion sent before the override
    assert run.stats["setpoints_received"] == len(sps)

    texts = [text for t, text in run.statustexts() if t >= first_pilot.t]
    assert any("pilot took over" in text for text in texts), texts
    assert not any(s["event"] == "reengage" for s in run.states)
