"""Injected faults: a degraded link, an autopilot reboot, a GPS loss.

The degraded links (loss, latency, duplication, reordering at the mock, both directions where
the flag says so): the mission still localizes the target within r_t, and at the mock no
setpoint was NaN, outside the search-area box, or beyond v_max / a_max.

The reboot in the air (the mock's model: time_boot_ms restarts, disarmed, boot mode): the
companion stops commanding at once (no setpoint later than 0.3 s after the first HEARTBEAT of
the rebooted autopilot), reports a disarm (not a pilot takeover), never re-takes the vehicle,
and ends cleanly.

The GPS loss (no LOCAL_POSITION_NED, and PX4's own failsafe to Descend after COM_POS_FS_DELAY):
with PX4 still in OFFBOARD for a while the companion's position failsafe holds on the commanded
setpoint (no replanning, no localization from a stale position), measurements without a position
are counted as unpaired and not fed to the estimator, and when PX4 leaves OFFBOARD the companion
stops commanding.
"""

from __future__ import annotations

import math

import pytest
from integration_support import COMPANION_CUSTOM_MODE, MissionRun

TARGET = (10.0, 8.0)
STOP_WITHIN_S = 0.3
SHORT = {"termination.max_time_s": 90.0, "mission.handover_timeout_s": 3.0}


def _transitions(run: MissionRun) -> list[tuple[str, str, str]]:
    return [(s["old"], s["event"], s["new"]) for s in run.states]


def _assert_localized(run: MissionRun) -> None:
    rep = run.report
    assert rep["localized"] is True, (rep["reason"], _transitions(run))
    run.assert_error_within_reported_uncertainty()
    est = rep["estimate"]
    assert math.hypot(est["north_m"] - TARGET[0], est["east_m"] - TARGET[1]) == pytest.approx(
        rep["estimate_error_m"])
    assert [s for s in run.states if s["new"] == "LOCALIZED"], _transitions(run)
    assert rep["final_state"] == "DONE"


@pytest.mark.slow
@pytest.mark.parametrize(("flavor", "flags"), [
    ("px4", ["--loss=0.2"]),
    ("px4", ["--latency-ms=200"]),
    ("px4", ["--duplicate=0.3"]),
    ("px4", ["--reorder=0.3"]),
    ("ardupilot", ["--loss=0.1", "--latency-ms=200"]),
], ids=["loss", "latency", "duplicate", "reorder", "ardupilot-loss-latency"])
def test_degraded_link_still_localizes_within_limits(run_mission, flavor: str, flags: list[str]) -> None:
    overrides = dict(SHORT)  # the default link.command_retries are sized for a lossy radio
    run = run_mission(flavor, target=TARGET, seed=4, mock_extra=flags, overrides=overrides)
    _assert_localized(run)
    run.assert_setpoints_safe()
    # the fault really acted on this run, as the companion's own log shows it
    setpoints_sent = run.report["counters"]["setpoints_sent"]
    got = run.stats["setpoints_received"]
    loss = sum(float(f.split("=")[1]) for f in flags if f.startswith("--loss="))
    if loss > 0:
        assert (0.9 - loss) * setpoints_sent < got < (1.1 - loss) * setpoints_sent, (got, setpoints_sent)
    else:  # latency, duplication (outgoing) and reordering lose nothing (a few may be in flight)
        assert setpoints_sent - 10 <= got <= setpoints_sent, (got, setpoints_sent)


REBOOT_T = 20.0  # mock seconds: the search starts at about 10 s


@pytest.mark.slow
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_autopilot_reboot_in_the_air_stops_commanding(run_mission, flavor: str) -> None:
    run = run_mission(flavor, target=(-25.0, 15.0), seed=2, mock_extra=[f"--reboot-at={REBOOT_T:g}"],
                      overrides={**SHORT, "mission.reengage": True})  # even so: never re-take it
    lost = run.first_state("OVERRIDDEN")
    assert lost is not None, _transitions(run)
    assert lost["old"] in ("SEARCH", "HOLD") and lost["event"] == "mode_lost"
    assert lost["reason"].startswith("disarmed")
    after = [(s["old"], s["event"], s["new"]) for s in run.states if s["t"] >= lost["t"]]
    assert after == [(lost["old"], "mode_lost", "OVERRIDDEN"), ("OVERRIDDEN", "timeout", "DONE")]
    rep = run.report
    assert rep["final_state"] == "DONE" and not rep["localized"]
    assert rep["counters"]["disarms"] == 1 and rep["counters"]["overrides"] == 0
    assert rep["reason"].startswith("the vehicle disarmed"), rep["reason"]

    # the tlog: the first HEARTBEAT of the rebooted autopilot (disarmed, not our mode) ...
    search = run.first_state("SEARCH")
    assert search is not None
    ours = COMPANION_CUSTOM_MODE[flavor]
    hbs = [f for f in run.from_autopilot("HEARTBEAT") if f.t > search["t"]]
    first = next(f for f in hbs if not f.msg.base_mode & 128)
    assert first.msg.custom_mode != ours
    assert first.t > search["t"] + 1.0
    # ... time_boot_ms restarted: PX4 streams positions again after a reboot (ArduPilot streams
    # nothing until asked), and the companion counted the reboot once they came back ...
    if flavor == "px4":
        boots = [f.msg.time_boot_ms for f in run.from_autopilot("LOCAL_POSITION_NED")]
        assert any(b < a - 1000 for a, b in zip(boots, boots[1:], strict=False))
        assert rep["counters"]["reboots"] == 1
        assert "rebooted" in rep["reason"]
    # ... and not one setpoint after it, nor a mode or arm command
    sps = run.setpoints()
    assert any(f.t < first.t for f in sps)
    late = [f.t - first.t for f in sps if f.t > first.t + STOP_WITHIN_S]
    assert late == [], f"{len(late)} setpoints after the reboot, up to {max(late):.2f} s later"
    assert run.stats["setpoints_received"] == len(sps)
    commands = [f for f in run.sent("COMMAND_LONG") + run.sent("SET_MODE") if f.t > first.t]
    assert commands == [], [f.msg for f in commands]
    texts = [text for t, text in run.statustexts() if t >= first.t]
    assert any("vehicle disarmed" in text for text in texts), texts
    assert not any("pilot took over" in text for text in texts), texts
    # ArduPilot comes back from a reboot outside GUIDED and refuses the setpoints that reached it
    # before the companion saw the new HEARTBEAT (1 Hz, so the reboot is at most a period before
    # it) or within STOP_WITHIN_S after it; PX4 refuses none
    in_flight = [f for f in sps if f.t > first.t - 1.0] if flavor == "ardupilot" else []
    run.assert_setpoints_safe(allow_rejected=len(in_flight))


GPS_LOSS = (20.0, 30.0)  # mock seconds
POS_FS_DELAY_S = 4.0  # PX4 stays in OFFBOARD this long without a position, then Descend


@pytest.mark.slow
def test_gps_loss_holds_on_the_commanded_setpoint_then_stops(run_mission) -> None:
    run = run_mission("px4", target=(-25.0, 15.0), seed=2,
                      mock_extra=[f"--gps-loss={GPS_LOSS[0]:g}:{GPS_LOSS[1]:g}",
                                  f"--param=COM_POS_FS_DELAY={POS_FS_DELAY_S:g}"],
                      overrides=SHORT)
    tr = _transitions(run)
    fs = run.first_state("HOLD")
    assert fs is not None and fs["old"] == "SEARCH" and fs["event"] == "failsafe", tr
    assert fs["reason"].startswith("no vehicle position"), fs
    failsafes = run.kind("failsafe")
    assert [f["reason"] for f in failsafes] == ["position"]
    lost = run.first_state("OVERRIDDEN")
    assert lost is not None and lost["old"] == "HOLD" and lost["event"] == "mode_lost", tr
    assert "AUTO.LAND" in lost["reason"]
    after = [(s["old"], s["event"], s["new"]) for s in run.states if s["t"] >= fs["t"]]
    assert after == [("SEARCH", "failsafe", "HOLD"), ("HOLD", "mode_lost", "OVERRIDDEN"),
                     ("OVERRIDDEN", "timeout", "DONE")]
    rep = run.report
    assert rep["final_state"] == "DONE" and not rep["localized"]

    # the tlog: the last position before the loss, and the first HEARTBEAT out of OFFBOARD
    pos = run.from_autopilot("LOCAL_POSITION_NED")
    search = run.first_state("SEARCH")
    assert search is not None
    last_pos = max((f for f in pos if f.t < fs["t"]), key=lambda f: f.t)
    assert not [f for f in pos if last_pos.t < f.t <= fs["t"]]
    assert fs["t"] - last_pos.t >= 0.95  # the failsafe came after a second without a position
    ours = COMPANION_CUSTOM_MODE["px4"]
    first_out = next(f for f in run.from_autopilot("HEARTBEAT")
                     if f.t > search["t"] and f.msg.custom_mode != ours)
    assert first_out.t > fs["t"] + 1.0  # PX4 kept OFFBOARD for a while: the companion's hold flew

    # holding: no replanning while the position is gone, the hold brakes from the setpoint it
    # was streaming (where the vehicle was commanded to be, not a stale measured position)
    plans_in_hold = [p for p in run.kind("plan") if p["t"] > fs["t"] + 0.5]
    assert plans_in_hold == []
    sps = run.setpoints()
    before = max((f for f in sps if f.t < fs["t"]), key=lambda f: f.t)
    held = [f for f in sps if fs["t"] < f.t < first_out.t]
    assert len(held) > 10
    end = held[-1].msg
    assert math.hypot(end.vx, end.vy) < 0.05  # braked to a hover
    brake = (before.msg.vx ** 2 + before.msg.vy ** 2) / (2 * run.cfg.vehicle.max_accel_m_s2)
    assert math.hypot(end.x - before.msg.x, end.y - before.msg.y) <= brake + 0.5
    # stopped commanding once PX4 left OFFBOARD
    late = [f.t - first_out.t for f in sps if f.t > first_out.t + STOP_WITHIN_S]
    assert late == [], late

    # measurements without a position: unpaired, not fed to the estimator
    c = rep["counters"]
    assert c["unpaired"] >= 4, c
    meas = run.kind("measurement")
    assert c["accepted"] + c["rejected"] == len(meas)
    assert not [m for m in meas if last_pos.t + 0.6 < m["t"] < first_out.t]
    assert c["measurements"] == c["accepted"] + c["rejected"] + c["unpaired"] + c["wrong_kind"]
    run.assert_setpoints_safe()
