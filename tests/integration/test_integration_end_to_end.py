"""Must show 1: a whole mission over real UDP against the mock, for both flavours.

The target is localized before t_max with a final estimate error below r_t, and at the mock no
setpoint was NaN, faster than v_max, harder than a_max, or outside the search area box.
"""

from __future__ import annotations

import math

import pytest

TARGETS = {"px4": (12.0, -9.0), "ardupilot": (-10.0, 8.0)}
START = (6.0, -4.0)  # the vehicle boots and arms away from the EKF origin: home is not the origin


@pytest.mark.slow
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_mission_localizes_the_target_within_limits(run_mission, flavor: str) -> None:
    target = TARGETS[flavor]
    run = run_mission(flavor, target=target, seed=3, overrides={"termination.max_time_s": 150.0},
                      mock_extra=["--start", f"{START[0]:g},{START[1]:g}"])
    rep = run.report
    r_t = run.cfg.termination.radius_m

    assert rep["localized"] is True, (rep["reason"], rep["transitions"])
    assert rep["flavour"] == flavor
    assert rep["time_to_localize_s"] is not None
    assert 0.0 < rep["time_to_localize_s"] < run.cfg.termination.max_time_s
    run.assert_error_within_reported_uncertainty()
    est = rep["estimate"]
    assert math.hypot(est["north_m"] - target[0], est["east_m"] - target[1]) == pytest.approx(
        rep["estimate_error_m"])
    # one beacon: report.json's beacons list it with the one-beacon fields' values
    (b,) = rep["beacons"]
    assert (b["id"], b["localized"], b["time_to_localize_s"], b["error_m"]) == (
        0, True, rep["time_to_localize_s"], rep["estimate_error_m"])
    assert (b["estimate"]["north_m"], b["estimate"]["lat"]) == (est["north_m"], est["lat"])
    assert not run.kind("beacon_localized")  # one beacon: reported once, as before (LOCALIZED)
    # the estimate's geodetic position is consistent with its local one (EKF origin 46.55, 7.98;
    # home, where the vehicle armed, is START from it: ArduPilot's HOME_POSITION does not say so)
    assert est["lat"] is not None and est["lon"] is not None
    lat0, lon0 = 46.55, 7.98
    north = math.radians(est["lat"] - lat0) * 6_378_137.0
    east = math.radians(est["lon"] - lon0) * 6_378_137.0 * math.cos(math.radians(lat0))
    assert north == pytest.approx(est["north_m"], abs=0.5)
    assert east == pytest.approx(est["east_m"], abs=0.5)
    # the path: engaged, searched, localized, done
    path = [(t["from"], t["to"]) for t in rep["transitions"]]
    assert ("ENGAGING", "SEARCH") in path and ("SEARCH", "LOCALIZED") in path
    assert rep["final_state"] == "DONE"
    assert rep["counters"]["replans"] >= 2 and rep["counters"]["planner_failures"] == 0

    # the mock's true target is the one the estimate is compared with
    assert run.stats["target_ned_m"][:2] == pytest.approx(list(target))
    assert run.stats["flavor"] == flavor
    run.assert_setpoints_safe()
    # the mock flew the vehicle over the estimate at the end
    fn, fe, _ = run.stats["final_position_ned_m"]
    assert math.hypot(fn - est["north_m"], fe - est["east_m"]) < 2.0 * r_t

    png = run.out / "mission.png"
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (run.out / "report.json").exists()
    assert (run.log_dir / "flight.tlog").stat().st_size > 0
