"""Replay of recorded tlogs through endpoint -> track -> estimator (-> planner): companion/study/replay.py.

The two committed logs are real autopilots in SITL with a simulated beacon (tests/data/README.md):
PX4 v1.16 (target at (18, -12)) and ArduCopter 4.7 (target at (-14, 22)).
"""

from __future__ import annotations

import functools
import json
import math
import random
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.app.recorder import TlogWriter, tlog_frames
from companion.cli.main import main
from companion.config import Config, replace_path
from companion.config.loader import load_config
from companion.errors import InputError
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import BeaconInputSpec, Event
from companion.study.replay import ReplayResult, replay_tlog, tlog_records

DATA = Path(__file__).resolve().parent / "data"
PX4 = DATA / "px4_sitl_beacon.tlog"
ARDUPILOT = DATA / "ardupilot_sitl_beacon.tlog"
DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "default.yaml"
TARGETS = {PX4.name: (18.0, -12.0), ARDUPILOT.name: (-14.0, 22.0)}
LOGS = pytest.mark.parametrize("log", [PX4, ARDUPILOT], ids=["px4", "ardupilot"])

_LPN = 32  # LOCAL_POSITION_NED
_NVF = 251  # NAMED_VALUE_FLOAT


@functools.cache
def default_config() -> Config:
    return load_config(DEFAULT_CONFIG)


@functools.cache
def replayed(log: Path) -> ReplayResult:
    return replay_tlog(log, default_config())


@functools.cache
def records(log: Path) -> tuple[tuple[float, bytes], ...]:
    return tuple(tlog_frames(log))


def msg_id(raw: bytes) -> int:
    """Message id of a raw frame, read from the header (independently of the endpoint)."""
    return raw[7] | raw[8] << 8 | raw[9] << 16 if raw[0] == 0xFD else raw[5]


def src(raw: bytes) -> tuple[int, int]:
    return (raw[5], raw[6]) if raw[0] == 0xFD else (raw[3], raw[4])


def write_tlog(path: Path, recs: list[tuple[float, bytes]] | tuple[tuple[float, bytes], ...]) -> Path:
    with TlogWriter(path) as tlog:
        for t, raw in recs:
            tlog.write(raw, t)
    return path


# --------------------------------------------------------------------------------------------
# The committed logs, whole
# --------------------------------------------------------------------------------------------


@LOGS
def test_every_frame_is_parsed_or_counted(log: Path) -> None:
    res = replayed(log)
    n = len(records(log))
    assert n == {PX4.name: 39_452, ARDUPILOT.name: 38_720}[log.name]  # the shared README's counts
    assert res.records == n
    assert res.frames + res.bad_frames == n and res.bad_frames == 0
    assert sum(res.by_message.values()) == res.frames
    assert res.unknown_frames == sum(v for k, v in res.by_message.items() if k.startswith("UNKNOWN_"))
    assert (res.tlog_resyncs, res.tlog_skipped_bytes, res.tlog_truncated_bytes) == (0, 0, 0)
    assert res.autopilot == (1, 1) and res.autopilot_type == {PX4.name: 12, ARDUPILOT.name: 3}[log.name]
    stamps = [t for t, _ in records(log)]
    assert res.start_s == stamps[0] and res.duration_s == pytest.approx(stamps[-1] - stamps[0])


def test_px4_unknown_messages_are_counted() -> None:
    res = replayed(PX4)
    assert res.unknown_frames == 235
    for unknown in ("UNKNOWN_8", "UNKNOWN_410", "UNKNOWN_411"):  # LINK_NODE_STATUS, EVENT, ...
        assert res.by_message[unknown] > 0
    assert replayed(ARDUPILOT).unknown_frames == 0


@LOGS
def test_intact_logs_read_exactly_as_tlog_frames(log: Path) -> None:
    assert tuple(tlog_records(log.read_bytes())) == records(log)


@LOGS
def test_position_track_is_the_autopilots_local_position(log: Path) -> None:
    conn = mavutil.mavlink_connection(str(log), dialect="ardupilotmega")
    oracle = []
    while (msg := conn.recv_match(type="LOCAL_POSITION_NED")) is not None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 1):
            oracle.append((msg._timestamp, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
    res = replayed(log)
    assert len(oracle) > 900
    assert [(p.north_m, p.east_m, p.down_m, p.vn_m_s, p.ve_m_s, p.vd_m_s) for p in res.positions] == [
        o[1:] for o in oracle
    ]
    assert [p.time_s + res.start_s for p in res.positions] == pytest.approx([o[0] for o in oracle], abs=1e-5)
    assert res.positions_untrusted == 0 and res.positions_out_of_order == 0


@LOGS
def test_real_logs_find_their_targets(log: Path) -> None:
    res = replayed(log)
    fe = res.final_estimate
    assert fe is not None
    target = TARGETS[log.name]
    assert math.hypot(fe.north_m - target[0], fe.east_m - target[1]) < 0.5
    assert fe.converged and not fe.ambiguous
    # sigma_m is the 1-sigma radius: the largest eigenvalue lies between max(diag) and the trace
    lam_max = fe.sigma_m**2 * (1 + 1e-9)
    assert max(fe.cov[0][0], fe.cov[1][1]) <= lam_max <= (fe.cov[0][0] + fe.cov[1][1]) * (1 + 1e-9)
    assert fe.cov[0][1] == fe.cov[1][0] and fe.cov[0][0] > 0 and fe.cov[1][1] > 0
    m = res.measurements
    n_beacon = sum(1 for _, raw in records(log) if msg_id(raw) == _NVF and src(raw) == (1, 158))
    assert m.received == n_beacon and m.unpaired == 0 and m.wrong_kind == 0
    assert m.accepted + m.rejected_invalid + m.rejected_gated == m.received
    assert m.accepted > 150 and len(res.estimates) == m.accepted
    last = res.estimates[-1]
    assert (last.north_m, last.east_m, last.sigma_m) == (fe.north_m, fe.east_m, fe.sigma_m)
    times = [e.time_s for e in res.estimates]
    assert times == sorted(times)


@LOGS
def test_with_the_logs_noise_level_nothing_is_gated(log: Path) -> None:
    res = replay_tlog(log, replace_path(default_config(), "measurement.sigma_m", 0.3))
    fe = res.final_estimate
    assert fe is not None and res.measurements.rejected == 0
    target = TARGETS[log.name]
    error = math.hypot(fe.north_m - target[0], fe.east_m - target[1])
    assert error < 0.5 and error < 5 * fe.sigma_m  # the reported 1-sigma is honest at the right noise


@LOGS
def test_replays_are_bit_identical(log: Path) -> None:
    a = replayed(log)
    b = replay_tlog(log, default_config())
    assert a == b
    assert json.dumps(a.to_dict()) == json.dumps(b.to_dict())


def test_heartbeat_identified_autopilot_gives_the_same_replay() -> None:
    res = replay_tlog(PX4, default_config(), autopilot="heartbeat")
    assert res.autopilot == (1, 1) and res.autopilot_type == 12
    recs = records(PX4)
    first_hb = next(t for t, raw in recs if msg_id(raw) == 0 and src(raw) == (1, 1)) - recs[0][0]
    assert 0.5 < first_hb < 2.0  # PX4 streams positions before its first HEARTBEAT: those are ignored
    assert res.positions == tuple(p for p in replayed(PX4).positions if p.time_s > first_hb)
    fe = res.final_estimate
    assert fe is not None and math.hypot(fe.north_m - 18.0, fe.east_m + 12.0) < 0.5


# --------------------------------------------------------------------------------------------
# Byte streams: any chunking, damage, truncation
# --------------------------------------------------------------------------------------------

BEACON = BeaconInputSpec(component=158)


@functools.cache
def ardupilot_window() -> bytes:
    """600 frames around the start of ArduPilot's local position and the beacon readings."""
    recs = records(ARDUPILOT)
    first = next(i for i, (_, raw) in enumerate(recs) if msg_id(raw) == _LPN)
    return b"".join(raw for _, raw in recs[first - 100 : first + 500])


def reference(stream: bytes) -> tuple[list[Event], int]:
    ep = Endpoint(beacon=BEACON)
    return ep.receive_data(stream, 0.0), ep.stats.frames


def test_a_truncated_log_replays(tmp_path: Path) -> None:
    data = PX4.read_bytes()
    ends = [0]
    for _, raw in records(PX4):
        ends.append(ends[-1] + 8 + len(raw))
    keep = 20_000
    cut = ends[keep] + 8 + 5  # the next record's stamp and the first bytes of its frame
    res = replay_bytes(tmp_path, data[:cut])
    assert res.records == keep and res.frames == keep and res.bad_frames == 0
    assert res.tlog_truncated_bytes == 13
    assert res.positions == tuple(p for p in replayed(PX4).positions if p.time_s <= res.duration_s)


def test_a_corrupted_log_replays_with_bad_frames_counted(tmp_path: Path) -> None:
    rng = random.Random(6)
    data = bytearray(ARDUPILOT.read_bytes())
    offsets = [0]
    for _, raw in records(ARDUPILOT):
        offsets.append(offsets[-1] + 8 + len(raw))
    victims = sorted(rng.sample(range(1000, len(offsets) - 1000), 40))
    for k, i in enumerate(victims):
        pos = offsets[i]
        if k % 4 == 0:
            data[pos + 9] ^= 0x5A  # the frame's length byte: the record framing is lost
        elif k % 4 == 1:
            data[pos] ^= 0xFF  # the stamp's top byte: a stamp years away
        else:
            data[pos + 8 + rng.randrange(10, 20)] ^= 1 << rng.randrange(8)  # header or payload
    (tmp_path / "strict.tlog").write_bytes(bytes(data))
    with pytest.raises(InputError):  # the strict reader gives up at the first lost framing
        list(tlog_frames(tmp_path / "strict.tlog"))
    res = replay_bytes(tmp_path, bytes(data))
    clean = replayed(ARDUPILOT)
    assert res.tlog_resyncs >= 10 and res.bad_frames >= 10
    assert clean.frames - 2 * len(victims) <= res.frames < clean.frames
    fe = res.final_estimate
    assert fe is not None
    assert math.hypot(fe.north_m - TARGETS[ARDUPILOT.name][0], fe.east_m - TARGETS[ARDUPILOT.name][1]) < 0.5


def test_garbage_and_empty_files_replay(tmp_path: Path) -> None:
    rng = random.Random(7)
    res = replay_bytes(tmp_path, bytes(rng.randrange(256) for _ in range(20_000)))
    assert res.final_estimate is None and res.frames <= 3 and res.measurements.received == 0
    empty = replay_bytes(tmp_path, b"")
    assert (empty.records, empty.frames, empty.final_estimate) == (0, 0, None)
    prefixed = replay_bytes(tmp_path, b"\x00junk\xfd" + b"".join(
        t.to_bytes(8, "big") + raw for t, raw in ((int(s * 1e6), r) for s, r in records(PX4)[:500])
    ))  # fmt: skip
    assert prefixed.records == 500 and prefixed.tlog_resyncs == 1 and prefixed.bad_frames >= 1


def replay_bytes(tmp_path: Path, data: bytes) -> ReplayResult:
    path = tmp_path / f"log{len(list(tmp_path.iterdir()))}.tlog"
    path.write_bytes(data)
    return replay_tlog(path, default_config())


# --------------------------------------------------------------------------------------------
# Pairing: what cannot be paired is counted, never fed
# --------------------------------------------------------------------------------------------


def test_measurements_without_a_valid_position_are_unpaired(tmp_path: Path) -> None:
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    other = mavlink.MAVLink(None, srcSystem=1, srcComponent=2)
    rx = mavlink.MAVLink(None, srcSystem=1, srcComponent=158)
    t0 = 1_700_000_000.0

    def pos(codec: mavlink.MAVLink, t_ms: int, north: float) -> bytes:
        return bytes(codec.local_position_ned_encode(t_ms, north, 0.0, -10.0, 1.0, 0.0, 0.0).pack(codec))

    def ekf(flags: int) -> bytes:
        return bytes(ap.ekf_status_report_encode(flags, 0.1, 0.1, 0.1, 0.1, 0.0).pack(ap))

    def beacon(name: bytes, value: float) -> bytes:
        return bytes(rx.named_value_float_encode(0, name, value).pack(rx))

    ok = mavlink.EKF_ATTITUDE | mavlink.EKF_POS_HORIZ_REL | mavlink.EKF_POS_HORIZ_ABS
    log = write_tlog(tmp_path / "pairing.tlog", [
        (t0 + 0.0, ekf(mavlink.EKF_UNINITIALIZED)),
        (t0 + 0.1, pos(ap, 100, 0.0)),  # EKF not ready: not a valid position
        (t0 + 0.2, beacon(b"BCN_RNG", 12.0)),  # unpaired: no valid position yet
        (t0 + 1.0, ekf(ok)),
        (t0 + 1.1, pos(ap, 1100, 5.0)),
        (t0 + 1.15, pos(other, 0, 99.0)),  # not the autopilot: ignored
        (t0 + 1.2, beacon(b"BCN_RNG", 12.0)),  # paired: 0.1 s past the last report, extrapolated
        (t0 + 1.3, beacon(b"BCN_RSS", -60.0)),  # RSS while the model is range
        (t0 + 3.0, beacon(b"BCN_RNG", 12.0)),  # unpaired: 1.9 s after the last report
        (t0 + 3.1, ekf(ok)),
    ])  # fmt: skip
    res = replay_tlog(log, default_config())
    assert res.frames == 10 and res.bad_frames == 0
    assert res.positions_untrusted == 1
    assert [(p.time_s, p.north_m) for p in res.positions] == [(pytest.approx(1.1), 5.0)]
    m = res.measurements
    assert (m.received, m.unpaired, m.wrong_kind, m.accepted, m.rejected) == (4, 2, 1, 1, 0)
    assert [e.time_s for e in res.estimates] == [pytest.approx(1.2)]


def test_ardupilot_gap_in_positions_leaves_readings_unpaired(tmp_path: Path) -> None:
    recs = records(ARDUPILOT)
    t_first = next(t for t, raw in recs if msg_id(raw) == _LPN)
    lo, hi = t_first + 20.0, t_first + 30.0  # drop ten seconds of LOCAL_POSITION_NED
    kept = [(t, raw) for t, raw in recs if not (msg_id(raw) == _LPN and lo <= t < hi)]
    last_before = max(t for t, raw in kept if msg_id(raw) == _LPN and t < lo)
    first_after = min(t for t, raw in kept if msg_id(raw) == _LPN and t >= hi)
    expected = sum(1 for t, raw in kept if msg_id(raw) == _NVF and src(raw) == (1, 158)
                   and last_before + 0.5 < t < first_after)  # fmt: skip
    res = replay_tlog(write_tlog(tmp_path / "gap.tlog", kept), default_config())
    assert expected >= 18 and res.measurements.unpaired == expected
    m = res.measurements
    assert m.accepted + m.rejected + m.unpaired == m.received
    fe = res.final_estimate
    assert fe is not None and math.hypot(fe.north_m + 14.0, fe.east_m - 22.0) < 0.5


# --------------------------------------------------------------------------------------------
# Planner on real data
# --------------------------------------------------------------------------------------------


def test_planner_runs_on_a_slice_without_nan(tmp_path: Path) -> None:
    recs = records(PX4)
    t0 = recs[0][0]
    slice_ = [(t, raw) for t, raw in recs if 15.0 <= t - t0 < 40.0]
    log = write_tlog(tmp_path / "slice.tlog", slice_)
    res = replay_tlog(log, default_config(), plan=True)
    assert len(res.replans) >= 4
    assert any(r.ok for r in res.replans)
    for r in res.replans:
        values = (r.time_s, r.horizon_s, r.end_north_m, r.end_east_m, r.solve_time_s)
        assert all(math.isfinite(v) for v in values) and r.horizon_s > 0
        assert r.ok == (r.cost is not None) and (r.cost is None or math.isfinite(r.cost))
    steps = [b.time_s - a.time_s for a, b in zip(res.replans, res.replans[1:], strict=False)]
    assert all(5.0 <= s < 5.5 for s in steps)  # every replan period, on the log's clock
    assert all(math.isfinite(e.north_m) and math.isfinite(e.sigma_m) for e in res.estimates)
    without = replay_tlog(log, default_config())
    assert without.estimates == res.estimates and without.replans == ()  # plans are not flown
    summary = res.summary()["planner"]
    assert summary["replans"] == len(res.replans)
    assert summary["failures"] == sum(not r.ok for r in res.replans)


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def test_cli_replay_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "replay.json"
    assert main(["replay", str(ARDUPILOT), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "estimate" in text and "-14." in text
    got = json.loads(out.read_text(encoding="utf-8"))
    for key in ("frames", "bad_frames", "unknown_frames", "measurements", "final_estimate",
                "estimate_track", "position_track"):  # fmt: skip
        assert key in got
    res = replayed(ARDUPILOT)
    assert (got["frames"], got["bad_frames"], got["unknown_frames"]) == (38_720, 0, 0)
    fe = got["final_estimate"]
    assert res.final_estimate is not None
    assert (fe["north_m"], fe["east_m"], fe["sigma_m"]) == (
        res.final_estimate.north_m, res.final_estimate.east_m, res.final_estimate.sigma_m)
    assert fe["cov"] == [list(r) for r in res.final_estimate.cov]
    assert got["measurements"]["accepted"] == res.measurements.accepted
    assert got["measurements"]["unpaired"] == 0
    assert len(got["estimate_track"]) == len(res.estimates)
