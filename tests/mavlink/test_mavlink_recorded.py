"""The endpoint against the two recorded SITL flights (PX4 v1.16 SIH, ArduCopter 4.7 SITL)."""

from __future__ import annotations

import functools
import hashlib
import random
import re
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mavlink_support import ARDUPILOT_LOG, DATA_DIR, PX4_LOG, log_frames, require

from companion.app.recorder import tlog_frames
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import (
    BeaconInputSpec,
    BeaconMeasurement,
    EkfStatus,
    Event,
    Heartbeat,
    LocalPosition,
)

BEACON = BeaconInputSpec(component=158)


def parse_log(path: Path) -> tuple[Endpoint, list[Event]]:
    ep = Endpoint(beacon=BEACON)
    events: list[Event] = []
    for stamp_s, raw in tlog_frames(path):
        events += ep.receive_data(raw, stamp_s)
    return ep, events


def test_px4_log_whole(px4_log: Path) -> None:
    ep, events = parse_log(px4_log)
    stats = ep.stats
    assert stats.frames == 39_452 and stats.bad_frames == 0 and stats.invalid_values == 0
    for unknown in ("UNKNOWN_8", "UNKNOWN_410", "UNKNOWN_411"):
        assert stats.by_message[unknown] > 0
    assert stats.unknown_frames == sum(v for k, v in stats.by_message.items() if k.startswith("UNKNOWN_"))
    beacons = [e for e in events if isinstance(e, BeaconMeasurement)]
    assert len(beacons) == 198 and {(b.component, b.kind) for b in beacons} == {(158, "range")}
    span_s = beacons[-1].received_s - beacons[0].received_s
    assert 95.0 < span_s < 100.0 and 1.9 < len(beacons) / span_s < 2.1
    autopilot = [e for e in events if isinstance(e, Heartbeat) and e.component == 1]
    assert {e.autopilot for e in autopilot} == {12}
    assert any((e.custom_mode >> 16) & 0xFF == 6 and e.armed for e in autopilot)  # OFFBOARD, armed


def test_ardupilot_log_whole(ardupilot_log: Path) -> None:
    ep, events = parse_log(ardupilot_log)
    stats = ep.stats
    assert stats.frames == 38_720 and stats.bad_frames == 0 and stats.unknown_frames == 0
    beacons = [e for e in events if isinstance(e, BeaconMeasurement)]
    assert len(beacons) == 199 and all(b.component == 158 for b in beacons)
    ekf = [e for e in events if isinstance(e, EkfStatus)]
    assert ekf[0].uninitialized and not ekf[0].pos_horiz_abs_ok
    first_ok = next(e for e in ekf if e.pos_horiz_abs_ok and e.pred_pos_horiz_abs_ok)
    boot_hb = next(e for e in events if isinstance(e, Heartbeat) and e.component == 1)
    assert 20.0 < first_ok.received_s - boot_hb.received_s < 60.0  # ~40 s after boot on SITL
    assert any(isinstance(e, Heartbeat) and e.custom_mode == 4 and e.armed for e in events)  # GUIDED


def _window(frames: tuple[tuple[float, bytes], ...], start: int, count: int) -> bytes:
    return b"".join(raw for _, raw in frames[start : start + count])


@functools.cache
def _window_with_unknown(path: Path) -> bytes:
    """800 consecutive frames that include unknown ids (PX4 EVENT / LINK_NODE_STATUS)."""
    frames = log_frames(path)
    probe = Endpoint()
    for i, (_, raw) in enumerate(frames):
        probe.receive_data(raw, 0.0)
        if probe.stats.unknown_frames >= 3 and i > 400:
            return _window(frames, i - 400, 800)
    raise AssertionError(f"no unknown frames in {path.name}")


@functools.cache
def _window_at_first_position(path: Path) -> bytes:
    """600 frames around the first LOCAL_POSITION_NED (ArduPilot: 40 s in, with the first readings)."""
    frames = log_frames(path)
    probe = Endpoint(beacon=BEACON)
    for i, (_, raw) in enumerate(frames):
        if any(isinstance(e, LocalPosition) for e in probe.receive_data(raw, 0.0)):
            return _window(frames, i - 100, 600)
    raise AssertionError(f"no LOCAL_POSITION_NED in {path.name}")


def _reference(stream: bytes) -> tuple[list[Event], int, int]:
    ep = Endpoint(beacon=BEACON)
    events = ep.receive_data(stream, 0.0)
    return events, ep.stats.frames, ep.stats.unknown_frames


def _px4_window() -> bytes:
    stream = _window_with_unknown(require(PX4_LOG))
    events, _, unknown = _reference(stream)
    assert unknown > 0 and len(events) > 50
    return stream


def _ardupilot_window() -> bytes:
    stream = _window_at_first_position(require(ARDUPILOT_LOG))
    events, frames, _ = _reference(stream)
    kinds = {type(e) for e in events}
    assert frames == 600 and {LocalPosition, BeaconMeasurement, EkfStatus} <= kinds
    return stream


# The one "any split of a recorded stream parses the same" property (STYLE.md item 12), over
# both autopilots: PX4's stream has ids the dialect does not know, ArduPilot's the start of its
# local position, EKF status and beacon readings.
@pytest.mark.parametrize("window", [_px4_window, _ardupilot_window], ids=["px4", "ardupilot"])
@settings(max_examples=60)
@given(data=st.data())
def test_any_chunking_parses_the_same(window: Callable[[], bytes], data: st.DataObject) -> None:
    stream = window()
    ref_events, ref_frames, ref_unknown = _reference(stream)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=200)))
    ep = Endpoint(beacon=BEACON)
    events: list[Event] = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        events += ep.receive_data(stream[a:b], 0.0)
    assert events == ref_events
    assert (ep.stats.frames, ep.stats.unknown_frames, ep.stats.bad_frames) == (ref_frames, ref_unknown, 0)


@functools.cache
def _clean_window(path: Path) -> tuple[list[bytes], list[bool], int]:
    """300 frames, whether each is a well-formed frame of a known id, and the unknown count."""
    frames = [raw for _, raw in log_frames(path)[1000:1300]]
    known: list[bool] = []
    for raw in frames:
        probe = Endpoint()
        probe.receive_data(raw + b"\xfd", 0.0)
        known.append(probe.stats.frames == 1 and probe.stats.unknown_frames == 0)
    ep = Endpoint()
    ep.receive_data(b"".join(frames), 0.0)
    return frames, known, ep.stats.unknown_frames


@settings(max_examples=60)
@given(data=st.data())
def test_corrupted_streams_never_raise_and_recover(px4_log: Path, data: st.DataObject) -> None:
    frames, known, clean_unknown = _clean_window(px4_log)
    # Flip one bit in each of a few frames the dialect knows: their CRC catches any single-bit
    # error, so each damaged frame is either a bad frame or (if the flip hit the message id) an
    # unknown one, and never decoded as a message.
    victims = set(data.draw(st.lists(st.sampled_from([i for i, k in enumerate(known) if k]),
                                     min_size=1, max_size=5)))  # fmt: skip
    damaged = list(frames)
    for i in victims:
        buf = bytearray(damaged[i])
        bit = data.draw(st.integers(0, len(buf) * 8 - 1))
        buf[bit // 8] ^= 1 << (bit % 8)
        damaged[i] = bytes(buf)
    got: list[bytes] = []
    ep = Endpoint(beacon=BEACON, on_frame=lambda d, raw, t: got.append(raw))
    ep.receive_data(b"".join(damaged), 0.0)
    stats = ep.stats
    assert stats.bad_frames + (stats.unknown_frames - clean_unknown) >= 1
    got_set = set(got)
    assert not any(damaged[i] in got_set and known_after(damaged[i]) for i in victims)
    intact = [raw for i, raw in enumerate(frames) if i not in victims and known[i]]
    assert all(raw in got_set for raw in intact)  # every undamaged frame survives


def known_after(raw: bytes) -> bool:
    probe = Endpoint()
    probe.receive_data(raw + b"\xfd", 0.0)
    return probe.stats.frames == 1 and probe.stats.unknown_frames == 0


def test_truncation_and_random_garbage_never_raise(px4_log: Path) -> None:
    rng = random.Random(20240611)
    px4_frames = log_frames(px4_log)
    stream = _window(px4_frames, 2000, 300)
    ref_events, _, _ = _reference(stream)
    for _ in range(40):
        cut = rng.randrange(len(stream))
        events, _, _ = _reference(stream[:cut])
        assert events == ref_events[: len(events)]  # truncation yields a prefix
    for _ in range(40):
        noisy = bytearray(stream)
        for _ in range(rng.randrange(1, 30)):
            pos = rng.randrange(len(noisy))
            noisy[pos : pos + 1] = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 8)))
        ep = Endpoint(beacon=BEACON)
        ep.receive_data(bytes(noisy), 0.0)
        assert ep.stats.frames <= len(px4_frames)
    garbage = Endpoint()
    garbage.receive_data(bytes(rng.randrange(256) for _ in range(50_000)), 0.0)
    assert garbage.stats.bad_frames >= 1


def test_tlog_frames_reads_timestamps(px4_log: Path) -> None:
    stamps = [t for t, _ in tlog_frames(px4_log)]
    assert stamps == sorted(stamps) and 98.0 < stamps[-1] - stamps[0] < 100.0


def _readme_sha256() -> dict[str, str]:
    """``file -> sha256 prefix`` from the table rows of tests/data/README.md that end in one."""
    rows: dict[str, str] = {}
    for line in (DATA_DIR / "README.md").read_text(encoding="utf-8").splitlines():
        row = re.fullmatch(r"\| `([\w.]+\.tlog)` \|.*\| `([0-9a-f]{12})` \|", line.strip())
        if row:
            rows[row.group(1)] = row.group(2)
    return rows


def test_the_committed_logs_are_the_described_ones() -> None:
    described = _readme_sha256()
    assert {"px4_sitl_beacon.tlog", "ardupilot_sitl_beacon.tlog"} <= described.keys()
    present = {p.name for p in DATA_DIR.glob("*.tlog")}
    assert present == described.keys(), present ^ described.keys()  # missing or undocumented
    for name, prefix in described.items():
        assert hashlib.sha256((DATA_DIR / name).read_bytes()).hexdigest()[:12] == prefix, name
