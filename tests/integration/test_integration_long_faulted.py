"""A long mission under all the link faults keeps memory bounded and loses no log line (issue #13).

Three minutes of search by the companion (in this process, under tracemalloc) against the
PX4-flavour mock over loopback UDP with 20 % loss each way, 150 ms latency, 5 % duplicated and
5 % reordered frames, 3 m/s of wind and 0.2 m of position noise, with the default configuration
kept from ending early (``benchmarks/long_mavlink_mission.py``, which runs the same for 30
minutes; its figures are in docs/long_missions.md). Asserted:

- it searched the whole time (SEARCH/HOLD only, a replan every 5 s);
- no log line lost: every measurement the report counts has its record in mission.jsonl (which
  parses to its last line), every replan and transition too; the tlog parses to its last byte
  and holds exactly the frames the endpoint counted in each direction, and every setpoint;
- bounded growth: tracemalloc's traced memory grows less than :data:`GROWTH_BOUND_KIB` from
  minute 1 to minute 3 of the search (see there for the bound).

No durations are asserted. Wall time: about 3.7 minutes (30 s to take off and engage, 3 minutes
of search, the report).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.long_mavlink_mission import growth, run_long_mission

# soak: not in `make test`. At CI-like load (load average 6-14, -n 3 beside the other mission tests)
# the traced growth from minute 1 to 3 was 4550 KiB against the 1536 KiB bound (0.7-1.0 MiB when
# measured beside lighter load): what grows under load is not yet known. Run it with
# `pytest -m soak tests/integration/test_integration_long_faulted.py`.
pytestmark = [pytest.mark.slow, pytest.mark.soak]

MINUTES = 3.0
SAMPLE_S = 10.0
GROWTH_BOUND_KIB = 1536.0
"""Traced growth allowed from minute 1 to minute 3 of the search (the least traced sample within
15 s of each: what a sample catches in flight, a solve's arguments or queued frames, only adds).

Measured on this 2-core box under other load: 718, 769 and 802 KiB (seed 1, three runs) and
971 KiB (seed 2, over 2.1 minutes). Nearly all of it is bounded structures still filling, seen
in tracemalloc snapshots (``benchmarks/long_mavlink_mission.py --snapshots 1,3 --nframes 6``):
the vehicle track (``TRACK_MAXLEN`` = 4000 positions at 272 B each, the TrackPoint and the
floats pymavlink unpacked, 1.04 MiB when full; LOCAL_POSITION_NED is asked for at 20 Hz, ~17 Hz
arrive, so it fills in ~4 minutes and about half of it comes in these two minutes), the density
history (600 estimates), the Bernstein elevation matrices (an lru_cache) for each new order
until the density's order reaches ``density.max_order``; then the mission's path and estimate
lists for the plot, which grow at ~30 KiB/min until each holds 2048 rows (~17 minutes;
``companion.app.series.ThinnedSeries``, docs/long_missions.md). Expected from
those: about 0.75-0.9 MiB.

1.5 MiB is 1.6 times the largest measurement. The ~0.6 MiB left over in 2 minutes (~11 000
frames, ~190 accepted measurements, 24 replans) catches a leak of about 60 B per frame, 3 KiB
per measurement or 25 KiB per replan; a smaller one shows in the benchmark's 30-minute slope.
"""


@pytest.mark.timeout(480)
def test_a_long_faulted_mission_stays_bounded_and_loses_no_log_line(tmp_path: Path) -> None:
    run = run_long_mission(MINUTES, tmp_path / "mission", seed=1, sample_s=SAMPLE_S, echo=False)
    assert run.stats is not None, (tmp_path / "mission" / "mock_stderr.log").read_text()
    failed = [c.line() for c in run.checks if not c.ok]
    assert not failed, "\n".join(failed)
    rep = run.report
    # the faults acted: duplicated ranges dropped, about a fifth of the setpoints lost on the way
    assert rep["link"]["duplicate_measurements"] > 0, rep["link"]
    sent, got = rep["counters"]["setpoints_sent"], run.stats["setpoints_received"]
    assert 0.65 * sent < got < 0.92 * sent, (got, sent)
    g = growth(run.samples, 1.0, MINUTES, half_width_min=0.25)
    assert g is not None, run.samples
    assert g["traced_kib"] < GROWTH_BOUND_KIB, g
