"""A degraded radio link with the default configuration: all faults at once, both flavours.

20 % loss each way, 150 ms latency, 5 % duplicated and 5 % reordered frames, with 3 m/s of wind
and 0.2 m of position noise at the mock: the mission localizes the target within r_t, the link
is never declared lost (any frame of the autopilot is a sign of life, not only its 1 Hz
HEARTBEAT), and the commands get through with the default retries. At 40 % loss each way it
either still localizes or ends with a reason that names the link.
"""

from __future__ import annotations

import math

import pytest
from integration_support import MissionRun

TARGET = (-18.0, 12.0)
ALL_FAULTS = ["--loss=0.2", "--latency-ms=150", "--duplicate=0.05", "--reorder=0.05",
              "--wind=2.12,2.12,0", "--pos-noise=0.2"]
LIMITS = {"termination.max_time_s": 150.0, "mission.handover_timeout_s": 5.0}


def _link_losses(run: MissionRun) -> list[dict[str, object]]:
    return [s for s in run.states if s["event"] == "link_lost"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_all_faults_together_localize_with_the_default_config(run_mission, flavor: str, seed: int) -> None:
    run = run_mission(flavor, target=TARGET, seed=seed, mock_extra=ALL_FAULTS, overrides=LIMITS)
    rep = run.report
    transitions = [(s["old"], s["event"], s["new"]) for s in run.states]
    assert rep["localized"] is True, (rep["reason"], rep.get("causes"), transitions)
    est = rep["estimate"]
    error = math.hypot(est["north_m"] - TARGET[0], est["east_m"] - TARGET[1])
    assert error < run.cfg.termination.radius_m, error
    assert _link_losses(run) == [] and rep["counters"]["link_losses"] == 0, transitions
    # ArduPilot ignores a setpoint that reaches it after the final mode change: the stream stops
    # before the command goes out, but 150 ms latency and 50 ms reordering can deliver one later
    run.assert_setpoints_safe(allow_rejected=3)
    # the faults acted: the mock dropped about a fifth of the setpoints
    sent, got = rep["counters"]["setpoints_sent"], run.stats["setpoints_received"]
    assert 0.65 * sent < got < 0.92 * sent, (got, sent)


@pytest.mark.slow
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_forty_percent_loss_localizes_or_names_the_link(run_mission, flavor: str) -> None:
    faults = ["--loss=0.4", *ALL_FAULTS[1:]]
    run = run_mission(flavor, target=TARGET, seed=7, mock_extra=faults, overrides=LIMITS)
    rep = run.report
    if not rep["localized"]:
        assert "link" in rep["reason"], (rep["reason"], rep.get("causes"))
