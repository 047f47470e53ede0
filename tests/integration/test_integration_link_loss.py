"""Must show 2, autopilot link loss: a 5 s outage of the link, both ways, during the search.

No autopilot HEARTBEAT for ``link.heartbeat_timeout_s``: LINK_LOST, no setpoint sent while lost
(the companion's own tlog), listening on; the next HEARTBEAT re-acquires the link (LINK_BACK),
and the mission carries on: back in OFFBOARD / GUIDED, replanning, and the target localized.
"""

from __future__ import annotations

import pytest
from integration_support import MissionRun

OUTAGE = (15.0, 20.0)  # mock seconds; the search starts at about 10 s


@pytest.mark.slow
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_link_loss_stops_streaming_and_reacquires(run_mission, flavor: str) -> None:
    run: MissionRun = run_mission(flavor, target=(10.0, 8.0), seed=6,
                                  mock_extra=[f"--outage={OUTAGE[0]:g}:{OUTAGE[1]:g}"],
                                  overrides={"termination.max_time_s": 70.0})
    timeout_s = run.cfg.link.heartbeat_timeout_s

    lost = run.first_state("LINK_LOST")
    assert lost is not None, [(s["old"], s["new"]) for s in run.states]
    assert lost["old"] == "SEARCH" and lost["event"] == "link_lost"
    back = run.first_state("WAIT_POSITION", old="LINK_LOST")
    assert back is not None and back["event"] == "link_back"
    assert run.report["counters"]["link_losses"] == 1

    # the outage as the tlog shows it: the longest gap between autopilot heartbeats
    hbs = run.from_autopilot("HEARTBEAT")
    gap, last_hb, next_hb = max(((b.t - a.t), a, b) for a, b in zip(hbs, hbs[1:], strict=False))
    assert gap > OUTAGE[1] - OUTAGE[0] - 1.5
    # LINK_LOST within about heartbeat_timeout_s of the last heartbeat, not before
    assert timeout_s <= lost["t"] - last_hb.t < timeout_s + 1.0
    assert back["t"] >= next_hb.t

    # not one setpoint while lost; streaming before and again afterwards
    sps = run.setpoints()
    assert not [f for f in sps if lost["t"] <= f.t <= back["t"]]
    assert any(f.t < last_hb.t for f in sps)
    assert any(f.t > back["t"] for f in sps)

    # the mission continued: engaged again, replanned, localized
    after = [(s["old"], s["new"]) for s in run.states if s["t"] >= back["t"]]
    assert ("ENGAGING", "SEARCH") in after, after
    assert any(p["t"] > back["t"] and p["ok"] for p in run.kind("plan"))
    rep = run.report
    assert rep["localized"] is True, rep["reason"]
    run.assert_error_within_reported_uncertainty()
    run.assert_setpoints_safe()
