"""The companion's own recordings: tlogs written by ``companion demo`` against the mock (issue #6).

Each ``tests/data/mock_*_mission.tlog`` is the ``flight.tlog`` of one live mission (PX4 and
ArduPilot flavours of ``sitl_mock``); the JSON beside it holds that run's final estimate and
counters from its report.json (tests/data/README.md). The live mission and the replay both pair
each beacon reading with the vehicle track at its arrival stamp, so the replay reproduces the
live estimate to within rounding: the tlog keeps stamps to the microsecond (the live mission
used the unrounded float clock) and counts time from the first record instead of the mission's
start, which shifts the interpolation weights by about 1e-9. The replay also sees the readings
that arrived after the mission stopped consuming them (recorded by the endpoint while the
mission shut down), so its final estimate can hold a measurement or two more than the live one.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.app.recorder import tlog_frames
from companion.config import Config
from companion.config.loader import load_config
from companion.study.replay import ReplayResult, replay_tlog, tlog_records

DATA = Path(__file__).resolve().parent / "data"
DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "default.yaml"
PX4 = DATA / "mock_px4_mission.tlog"
ARDUPILOT = DATA / "mock_ardupilot_mission.tlog"
LOGS = pytest.mark.parametrize("log", [PX4, ARDUPILOT], ids=["px4", "ardupilot"])

LIVE_TOLERANCE_M = 0.3
"""The replay's final estimate against the live one (the brief's bound; observed: < 1e-4 m)."""
SAME_N_TOLERANCE_M = 1e-4
"""After the same number of measurements (observed: < 1e-6 m, rounding of the stamps only)."""

_COMPANION = (1, 191)
_AUTOPILOT = (1, 1)
_BEACON = (1, 158)


@functools.cache
def default_config() -> Config:
    cfg = load_config(DEFAULT_CONFIG)
    assert cfg.measurement.sigma_m == 0.3  # the mock's noise, as in the live runs
    return cfg


@functools.cache
def meta(log: Path) -> dict[str, Any]:
    out: dict[str, Any] = json.loads(log.with_suffix(".json").read_text(encoding="utf-8"))
    return out


@functools.cache
def replayed(log: Path) -> ReplayResult:
    return replay_tlog(log, default_config())


@functools.cache
def records(log: Path) -> tuple[tuple[float, bytes], ...]:
    return tuple(tlog_frames(log))


def src(raw: bytes) -> tuple[int, int]:
    return (raw[5], raw[6]) if raw[0] == 0xFD else (raw[3], raw[4])


def msg_id(raw: bytes) -> int:
    return raw[7] | raw[8] << 8 | raw[9] << 16 if raw[0] == 0xFD else raw[5]


@LOGS
def test_the_log_is_the_one_described(log: Path) -> None:
    m = meta(log)
    data = log.read_bytes()
    assert m["log"] == log.name and m["bytes"] == len(data) < 1_000_000
    assert hashlib.sha256(data).hexdigest() == m["sha256"]
    assert m["flavour"] == {PX4: "px4", ARDUPILOT: "ardupilot"}[log]


@LOGS
def test_every_frame_is_parsed(log: Path) -> None:
    recs = records(log)
    assert sum(8 + len(raw) for _, raw in recs) == log.stat().st_size  # nothing left over
    assert tuple(tlog_records(log.read_bytes())) == recs
    res = replayed(log)
    assert res.records == res.frames == len(recs)
    assert (res.bad_frames, res.unknown_frames, res.invalid_values) == (0, 0, 0)
    assert (res.tlog_resyncs, res.tlog_skipped_bytes, res.tlog_truncated_bytes) == (0, 0, 0)
    assert sum(res.by_message.values()) == res.frames
    # every frame the live endpoint received and every frame it sent, nothing else
    link = meta(log)["link"]
    assert link["bad_frames"] == 0 and len(recs) == link["frames"] + link["sent_frames"]
    sent = sum(1 for _, raw in recs if src(raw) == _COMPANION)
    assert sent == link["sent_frames"]
    setpoints = sum(1 for _, raw in recs if src(raw) == _COMPANION and msg_id(raw) == 84)
    assert (
        setpoints
        == meta(log)["counters"]["setpoints_sent"]
        == res.by_message["SET_POSITION_TARGET_LOCAL_NED"]
    )
    stamps = [t for t, _ in recs]
    assert stamps == sorted(stamps)
    assert res.autopilot == _AUTOPILOT and res.autopilot_type == {PX4: 12, ARDUPILOT: 3}[log]


@LOGS
def test_pymavlink_reads_every_frame(log: Path) -> None:
    conn = mavutil.mavlink_connection(str(log), dialect="ardupilotmega")
    got = []
    while (msg := conn.recv_msg()) is not None:
        assert msg.get_type() != "BAD_DATA"
        got.append((msg._timestamp, msg.get_msgId(), msg.get_srcSystem(), msg.get_srcComponent()))
    recs = records(log)
    assert [g[1:] for g in got] == [(msg_id(raw), *src(raw)) for _, raw in recs]
    assert [g[0] for g in got] == pytest.approx([t for t, _ in recs], abs=1e-6)


@LOGS
def test_position_track_is_the_autopilots_local_position(log: Path) -> None:
    conn = mavutil.mavlink_connection(str(log), dialect="ardupilotmega")
    oracle = []
    trusted, untrusted = True, 0  # ArduPilot's EKF_STATUS_REPORT: a horizontal position yet?
    while (msg := conn.recv_match(type=["LOCAL_POSITION_NED", "EKF_STATUS_REPORT"])) is not None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) != _AUTOPILOT:
            continue
        if msg.get_type() == "EKF_STATUS_REPORT":
            trusted = not msg.flags & mavlink.EKF_UNINITIALIZED and bool(
                msg.flags & (mavlink.EKF_POS_HORIZ_REL | mavlink.EKF_POS_HORIZ_ABS)
            )
        elif trusted:
            oracle.append((msg._timestamp, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
        else:
            untrusted += 1
    res = replayed(log)
    assert len(oracle) > 300 and res.positions_untrusted == untrusted
    assert [(p.north_m, p.east_m, p.down_m, p.vn_m_s, p.ve_m_s, p.vd_m_s) for p in res.positions] == [
        o[1:] for o in oracle
    ]
    assert [p.time_s + res.start_s for p in res.positions] == pytest.approx([o[0] for o in oracle], abs=1e-5)
    assert res.positions_out_of_order == 0


@LOGS
def test_replay_reproduces_the_live_estimate(log: Path) -> None:
    live = meta(log)["live_final_estimate"]
    res = replayed(log)
    fe = res.final_estimate
    assert fe is not None and fe.converged and not fe.ambiguous and not live["ambiguous"]
    assert math.hypot(fe.north_m - live["north_m"], fe.east_m - live["east_m"]) < LIVE_TOLERANCE_M
    assert abs(fe.sigma_m - live["sigma_m"]) < 0.1 * live["sigma_m"]
    # readings recorded after the live mission stopped consuming them: a few at most
    assert live["n_measurements"] <= fe.n_measurements <= live["n_measurements"] + 2
    same_n = [e for e in res.estimates if e.n_measurements == live["n_measurements"]]
    assert len(same_n) == 1
    e = same_n[0]
    assert math.hypot(e.north_m - live["north_m"], e.east_m - live["east_m"]) < SAME_N_TOLERANCE_M
    assert e.sigma_m == pytest.approx(live["sigma_m"], rel=1e-6)


@LOGS
def test_replay_counts_match_the_live_mission(log: Path) -> None:
    c = meta(log)["counters"]
    m = replayed(log).measurements
    n_beacon = sum(1 for _, raw in records(log) if src(raw) == _BEACON and msg_id(raw) == 251)
    assert m.received == n_beacon
    assert c["measurements"] <= m.received <= c["measurements"] + 2
    assert m.unpaired == c["unpaired"] and m.wrong_kind == c["wrong_kind"] == 0
    assert m.rejected == c["rejected"]
    assert m.accepted - c["accepted"] == m.received - c["measurements"]


@LOGS
def test_the_estimate_is_near_the_true_target(log: Path) -> None:
    fe = replayed(log).final_estimate
    truth = meta(log)["truth"]
    assert fe is not None
    # ArduPilot's run ends 1.26 m off with a 1-sigma of 0.29 m (tests/data/README.md)
    assert math.hypot(fe.north_m - truth["north_m"], fe.east_m - truth["east_m"]) < 2.0


@LOGS
def test_replays_are_bit_identical(log: Path) -> None:
    a = replayed(log)
    b = replay_tlog(log, default_config())
    c = replay_tlog(log, default_config())
    assert a == b == c
    assert json.dumps(a.to_dict()) == json.dumps(b.to_dict())
