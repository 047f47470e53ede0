"""Two beacons over real UDP: the mock sends BCN_RNG and BCN_RNG1, the companion localizes both,
reports each as found (STATUSTEXT on the wire and an event, the first while the search goes on)
and lists them in report.json; the one-beacon fields stay beacon 0's."""

from __future__ import annotations

import math

import pytest
from integration_support import MissionRun

TARGETS = ((10.0, 8.0), (-8.0, 6.0))


@pytest.mark.slow
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_two_beacons_are_each_found_and_reported(run_mission, flavor: str) -> None:
    run: MissionRun = run_mission(flavor, target=TARGETS[0], seed=3,
                                  mock_extra=[f"--target={TARGETS[1][0]},{TARGETS[1][1]}"],
                                  overrides={"beacon.ids": [0, 1], "termination.max_time_s": 150.0})
    rep = run.report
    assert rep["localized"], rep["reason"]
    beacons = {b["id"]: b for b in rep["beacons"]}
    assert sorted(beacons) == [0, 1]
    for i, (n, e) in enumerate(TARGETS):
        b = beacons[i]
        assert b["localized"] and b["time_to_localize_s"] is not None
        est = b["estimate"]
        assert math.hypot(est["north_m"] - n, est["east_m"] - e) < run.cfg.termination.radius_m
        assert est["lat"] is not None
    assert beacons[0]["error_m"] < run.cfg.termination.radius_m
    assert beacons[1]["error_m"] is None  # its truth came to the mock only (mock_extra), not the report
    # the one-beacon fields: beacon 0's estimate
    assert rep["estimate"]["north_m"] == beacons[0]["estimate"]["north_m"]

    found = run.kind("beacon_localized")
    assert [f["beacon"] for f in found] in ([0, 1], [1, 0])
    first, second = found
    assert first["left"] == [second["beacon"]] and second["left"] == []
    # the first was found during the search: the mission went on searching after it
    localized = run.first_state("LOCALIZED")
    assert localized is not None and first["mission_t"] < second["mission_t"] <= localized["mission_t"] + 0.5
    texts = [f.msg.text for f in run.sent("STATUSTEXT")]
    assert any(f"beacon {first['beacon']} found " in t for t in texts), texts
    assert any(f"beacon {second['beacon']} found " in t for t in texts), texts
    # each beacon's estimate was logged with its id
    ids = {r.get("beacon") for r in run.kind("estimate")}
    assert ids == {0, 1}
    assert rep["link"]["unknown_beacon_ids"] == 0


@pytest.mark.slow
def test_a_beacon_silent_for_good_is_reported_with_its_last_estimate_and_the_other_is_found(
        run_mission) -> None:
    run: MissionRun = run_mission("px4", target=TARGETS[0], seed=4,
                                  mock_extra=[f"--target={TARGETS[1][0]},{TARGETS[1][1]}",
                                              "--beacon-silent-after", "1:12"],
                                  overrides={"beacon.ids": [0, 1], "termination.max_time_s": 150.0})
    rep = run.report
    beacons = {b["id"]: b for b in rep["beacons"]}
    assert beacons[0]["localized"], rep["reason"]
    assert not beacons[1]["localized"] and beacons[1]["silent"]
    assert beacons[1]["estimate"] is not None  # its last estimate, reported
    assert [f["beacon"] for f in run.kind("beacon_localized")] == [0]
    # the silent one did not keep the vehicle from finishing: it ended before t_max, saying why
    assert rep["final_state"] == "DONE" and rep["localized"]
    assert rep["time_to_localize_s"] < run.cfg.termination.max_time_s
    reason = rep["reason"]
    assert reason.startswith("localized 1 of 2 beacons; not localized (silent for more than"), reason
    assert reason.endswith("beacon 1")
