"""Fuzz the two MAVLink receive paths: the companion's ``Endpoint.receive_data`` and the mock's
``MockAutopilot.receive_data`` (issue #7, item 1).

    python tools/fuzz_mavlink.py --cases 1000000 --seed 7

Every case is ``A + body + B`` fed (split at one or two random points) to four receivers: the
companion endpoint without and with required signing, and a flying PX4-flavour mock without and
with required signing. ``A`` and ``B`` are sentinel HEARTBEATs from component 191, correctly
signed, with a running number in ``custom_mode``; ``body`` is a frame of a random message (random
field values, a third of them extreme: NaN, +-inf, +-3.4e38, integer type limits, negative counts)
from one of three codecs (unsigned, signed with the right key, signed with a wrong key), then one
mutation: none, bit flips, truncation, wrong length byte, bad CRC, unknown message id (CRC made
with a random CRC_EXTRA), MAVLink 1 framing, a garbage signature, a duplicate (replay), junk bytes
spliced in, or random junk alone.

Checked: no exception escapes a receiver; good, bad, unknown and rejected frames are counted; no
event the companion emits carries a non-finite float (PARAM_VALUE excepted: a parameter may be
NaN); the mock's vehicle state stays finite; sentinels still parse around the garbage
(``sentinels lost`` counts those that never came out; a random junk header that claims an unknown
id and happens to end on a start-of-frame byte can swallow the next frame, by design of the
endpoint's resynchronisation). Exits 1 if any exception escaped.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
import time
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import Heartbeat, ParamValue
from companion.mavlink.signing import SigningSpec, timestamp_from_unix
from sitl_mock.autopilot import MockAutopilot
from sitl_mock.config import Flavour, MockConfig
from sitl_mock.signing import SigningConfig

FIXED_UNIX_S = 1_750_000_000.0  # the receivers' wall clock: runs are reproducible
KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))
SENTINEL_SRC = (1, 191)
DT_S = 0.02
CASES_PER_STEP = 5  # the mocks advance one physics step every this many cases

# What a companion and an autopilot receive, plus a few others.
MESSAGES = [
    "HEARTBEAT", "LOCAL_POSITION_NED", "NAMED_VALUE_FLOAT", "GLOBAL_POSITION_INT", "COMMAND_ACK",
    "PARAM_VALUE", "STATUSTEXT", "SYS_STATUS", "BATTERY_STATUS", "EXTENDED_SYS_STATE",
    "HOME_POSITION", "DISTANCE_SENSOR", "EKF_STATUS_REPORT", "ESTIMATOR_STATUS",
    "COMMAND_LONG", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED", "SET_MODE", "PARAM_SET",
    "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "REQUEST_DATA_STREAM", "ATTITUDE",
    "RADIO_STATUS", "SETUP_SIGNING", "TIMESYNC",
]
MUTATIONS = ["none", "none", "none", "bitflip", "truncate", "length", "crc", "unknown_id",
             "mavlink1", "garbage_signature", "duplicate", "splice", "junk"]
_FLOAT_EXTREMES = [math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, -0.0, 0.0]
_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}
_ADDRESSED = {"target_system": 1, "target_component": 1, "coordinate_frame": mavlink.MAV_FRAME_LOCAL_NED}
_KNOWN_IDS = set(mavlink.mavlink_map)
_UNKNOWN_IDS = [i for i in range(0, 2**12) if i not in _KNOWN_IDS]


# ------------------------------------------------------------------------------ generation


def _scalar(ftype: str, rng: np.random.Generator, extreme: bool) -> float | int:
    if ftype in ("float", "double"):
        if extreme:
            return _FLOAT_EXTREMES[int(rng.integers(len(_FLOAT_EXTREMES)))]
        return float(rng.normal(0.0, 100.0))
    lo, hi = _INT_RANGES[ftype]
    if extreme:
        return int((lo, hi, 0, -1 if lo < 0 else 1)[int(rng.integers(4))])
    return int(rng.integers(lo, hi, endpoint=True, dtype=np.int64 if hi < 2**63 else np.uint64))


def random_message(name: str, rng: np.random.Generator) -> Any:
    """A message of type ``name`` with random field values, a third of them extreme."""
    cls = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args = []
    for fname in cls.fieldnames:
        ftype, n = types[fname], lengths[fname]
        extreme = bool(rng.random() < 0.33)
        if ftype == "char":
            size = n or 1
            text = rng.integers(0, 256, int(rng.integers(0, size + 1)), dtype=np.uint8).tobytes()
            if name == "NAMED_VALUE_FLOAT" and rng.random() < 0.5:
                text = (b"BCN_RNG", b"BCN_RSS")[int(rng.integers(2))]
            args.append(text)
        elif n:
            args.append([_scalar(ftype, rng, extreme) for _ in range(n)])
        elif fname in _ADDRESSED and rng.random() < 0.8:
            args.append(_ADDRESSED[fname])  # mostly for the mock (1/1), in its LOCAL_NED frame
        else:
            args.append(_scalar(ftype, rng, extreme))
    return cls(*args)


def _crc(frame: bytearray, crc_extra: int, signed: bool) -> None:
    """Recompute a MAVLink 2 frame's CRC in place with ``crc_extra``."""
    end = len(frame) - (13 if signed else 0)
    crc = mavlink.x25crc(bytes(frame[1 : end - 2]))
    crc.accumulate(bytes([crc_extra]))
    frame[end - 2 : end] = crc.crc.to_bytes(2, "little")


@dataclass
class Generator:
    """Cases from one seed; the codecs' signing timestamps start at the receivers' clock."""

    seed: int
    rng: np.random.Generator = field(init=False)
    codecs: list[Any] = field(init=False)
    sentinel: Any = field(init=False)
    sentinel_number: int = 0
    mutations: Counter[str] = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        ts = timestamp_from_unix(FIXED_UNIX_S)

        def codec(src: tuple[int, int], key: bytes | None) -> Any:
            mav = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
            if key is not None:
                mav.signing.secret_key = key
                mav.signing.sign_outgoing = True
                mav.signing.timestamp = ts
            return mav

        self.codecs = [codec(src, key) for src in ((1, 1), (1, 158), (255, 190))
                       for key in (None, KEY, WRONG_KEY)]
        self.sentinel = codec(SENTINEL_SRC, KEY)

    def sentinel_frame(self) -> bytes:
        self.sentinel_number += 1
        msg = self.sentinel.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                             mavlink.MAV_AUTOPILOT_INVALID, 0,
                                             self.sentinel_number, mavlink.MAV_STATE_ACTIVE)
        return bytes(msg.pack(self.sentinel))

    def body(self) -> tuple[bytes, str]:
        rng = self.rng
        mav = self.codecs[int(rng.integers(len(self.codecs)))]
        msg = random_message(MESSAGES[int(rng.integers(len(MESSAGES)))], rng)
        kind = MUTATIONS[int(rng.integers(len(MUTATIONS)))]
        self.mutations[kind] += 1
        if kind == "mavlink1" and msg.id < 256:
            return bytes(msg.pack(mav, force_mavlink1=True)), kind
        frame = bytearray(msg.pack(mav))
        signed = bool(frame[2] & 0x01)
        if kind == "bitflip":
            for _ in range(int(rng.integers(1, 9))):
                bit = int(rng.integers(len(frame) * 8))
                frame[bit // 8] ^= 1 << (bit % 8)
        elif kind == "truncate":
            frame = frame[: int(rng.integers(1, len(frame)))]
        elif kind == "length":
            frame[1] = int(rng.integers(256))
        elif kind == "crc":
            i = len(frame) - (13 if signed else 0) - 2 + int(rng.integers(2))
            frame[i] ^= int(rng.integers(1, 256))
        elif kind == "unknown_id":
            mid = _UNKNOWN_IDS[int(rng.integers(len(_UNKNOWN_IDS)))]
            frame[7:10] = mid.to_bytes(3, "little")
            _crc(frame, int(rng.integers(256)), signed)
        elif kind == "garbage_signature":
            if not signed:
                frame[2] |= 0x01
                frame += rng.integers(0, 256, 13, dtype=np.uint8).tobytes()
                _crc(frame, msg.crc_extra, True)
            else:
                frame[-6:] = rng.integers(0, 256, 6, dtype=np.uint8).tobytes()
        elif kind == "duplicate":
            frame = frame + frame
        elif kind == "splice":
            at = int(rng.integers(len(frame)))
            junk = rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
            frame = frame[:at] + junk + frame[at:]
        elif kind == "junk":
            frame = bytearray(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
        return bytes(frame), kind

    def case(self) -> tuple[bytes, list[int], str]:
        """One case's bytes, the split points, and the mutation."""
        a = self.sentinel_frame()
        body, kind = self.body()
        b = self.sentinel_frame()
        data = a + body + b
        cuts = sorted(int(x) for x in self.rng.integers(0, len(data) + 1, int(self.rng.integers(0, 3))))
        return data, cuts, kind


# ------------------------------------------------------------------------------ receivers


@dataclass
class Totals:
    name: str
    exceptions: int = 0
    first_exception: str = ""
    sentinels: set[int] = field(default_factory=set)
    non_finite_events: int = 0
    non_finite_state: int = 0
    counters: dict[str, int] = field(default_factory=dict)

    def fail(self) -> None:
        self.exceptions += 1
        if not self.first_exception:
            self.first_exception = traceback.format_exc()


def _non_finite(event: Any) -> bool:
    if isinstance(event, ParamValue) or not dataclasses.is_dataclass(event):
        return False
    return any(isinstance(v, float) and not math.isfinite(v)
               for v in (getattr(event, f.name) for f in dataclasses.fields(event)))


class CompanionReceiver:
    def __init__(self, name: str, signing: SigningSpec | None) -> None:
        self.totals = Totals(name)
        self.ep = Endpoint(clock=lambda: FIXED_UNIX_S, signing=signing)

    def feed(self, chunks: list[bytes], t_s: float) -> None:
        tot = self.totals
        for chunk in chunks:
            try:
                events = self.ep.receive_data(chunk, t_s)
            except Exception:
                tot.fail()
                continue
            for e in events:
                if isinstance(e, Heartbeat) and (e.system, e.component) == SENTINEL_SRC:
                    tot.sentinels.add(e.custom_mode)
                elif _non_finite(e):
                    tot.non_finite_events += 1

    def step(self, t_s: float) -> None:
        pass

    def finish(self) -> Totals:
        s = self.ep.stats
        self.totals.counters = {"frames": s.frames, "bad": s.bad_frames, "unknown": s.unknown_frames,
                                "invalid_values": s.invalid_values}
        sg = self.ep.signing_stats
        if sg is not None:
            self.totals.counters |= {"unsigned_rejected": sg.unsigned_rejected,
                                     "bad_signature_rejected": sg.bad_signature_rejected,
                                     "replay_rejected": sg.replay_rejected}
        return self.totals


def flying_mock(signing: SigningConfig | None) -> MockAutopilot:
    """A PX4-flavour mock hovering at 10 m in OFFBOARD on a position setpoint."""
    # ready at boot (no pre-arm delay): the fuzzing starts once it hovers, its boot is not under test
    ap = MockAutopilot(MockConfig(flavour=Flavour.PX4, ekf_delay_s=0.5, beacon=None, signing=signing,
                                  ready_after_s=0.0))
    tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if signing is not None:
        tx.signing.secret_key = signing.key
        tx.signing.sign_outgoing = True
        tx.signing.timestamp = timestamp_from_unix(FIXED_UNIX_S)
    t = 0.0

    def run(duration_s: float, each: Callable[[], Any] | None = None) -> None:
        nonlocal t
        end = t + duration_s
        while t < end:
            if each is not None:
                ap.receive_data(each().pack(tx), t)
            t += DT_S
            ap.step(t, DT_S)
            ap.data_to_send()

    run(1.0)
    ap.receive_data(tx.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 10.0,
                                        mavlink.MAV_PARAM_TYPE_REAL32).pack(tx), t)
    ap.receive_data(tx.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                           1, 0, 0, 0, 0, 0, 0).pack(tx), t)
    ap.receive_data(tx.command_long_encode(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0,
                                           *[math.nan] * 7).pack(tx), t)
    run(12.0)
    hover = lambda: tx.set_position_target_local_ned_encode(  # noqa: E731
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 3576, 0, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0)
    run(1.5, hover)
    ap.receive_data(tx.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0,
                                           0, 0, 0, 0).pack(tx), t)
    ap.data_to_send()
    if ap.mode.name != "OFFBOARD" or not ap.armed:
        raise RuntimeError(f"mock setup failed: mode {ap.mode.name}, armed {ap.armed}")
    return ap


class MockReceiver:
    def __init__(self, name: str, signing: SigningConfig | None) -> None:
        self.totals = Totals(name)
        self.ap = flying_mock(signing)
        self.t0 = self.ap.t_s
        self._hb0 = self.ap.stats().companion_heartbeats

    def feed(self, chunks: list[bytes], t_s: float) -> None:
        for chunk in chunks:
            try:
                self.ap.receive_data(chunk, self.t0 + t_s)
            except Exception:
                self.totals.fail()

    def step(self, t_s: float) -> None:
        try:
            self.ap.step(self.t0 + t_s, DT_S)
            self.ap.data_to_send()
        except Exception:
            self.totals.fail()
        st = self.ap.state
        if not all(math.isfinite(x) for x in st.pos_ned_m + st.vel_ned_m_s):
            self.totals.non_finite_state += 1

    def finish(self) -> Totals:
        s = self.ap.stats()
        self.totals.counters = {
            "frames": s.frames_received, "bad": s.bad_frames, "commands": s.commands_received,
            "setpoints": s.setpoints_received, "setpoints_non_finite": s.setpoints_non_finite,
            "unsigned_rejected": s.unsigned_rejected,
            "bad_signature_rejected": s.bad_signature_rejected,
            "sentinels_counted": s.companion_heartbeats - self._hb0,
        }
        return self.totals


@dataclass
class Result:
    cases: int
    seed: int
    seconds: float
    sentinels: int
    mutations: dict[str, int]
    receivers: list[Totals]

    @property
    def exceptions(self) -> int:
        return sum(r.exceptions for r in self.receivers)

    def lost(self, r: Totals) -> int:
        if "sentinels_counted" in r.counters:
            return self.sentinels - r.counters["sentinels_counted"]
        return self.sentinels - len(r.sentinels)


def receivers() -> list[CompanionReceiver | MockReceiver]:
    return [
        CompanionReceiver("companion", None),
        CompanionReceiver("companion+signing", SigningSpec(key=KEY, require_signed=True)),
        MockReceiver("mock", None),
        MockReceiver("mock+signing", SigningConfig(key=KEY, require=True, base_unix_s=FIXED_UNIX_S)),
    ]


def run(cases: int, seed: int, progress: Callable[[int, float], None] | None = None,
        progress_every: int = 10_000) -> Result:
    gen = Generator(seed)
    recv = receivers()
    start = time.perf_counter()
    t_s = 0.0
    for i in range(cases):
        data, cuts, _kind = gen.case()
        bounds = [0, *cuts, len(data)]
        chunks = [data[a:b] for a, b in zip(bounds, bounds[1:], strict=False) if b > a]
        for r in recv:
            r.feed(chunks, t_s)
        if i % CASES_PER_STEP == CASES_PER_STEP - 1:
            t_s += DT_S
            for r in recv:
                r.step(t_s)
        if progress is not None and (i + 1) % progress_every == 0:
            progress(i + 1, time.perf_counter() - start)
    # flush: enough clean sentinels to complete any frame still waiting for bytes
    for _ in range(20):
        frame = gen.sentinel_frame()
        for r in recv:
            r.feed([frame], t_s)
    return Result(cases, seed, time.perf_counter() - start, gen.sentinel_number,
                  dict(gen.mutations), [r.finish() for r in recv])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--progress-every", type=int, default=10_000)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)  # the mock warns once per rejected setpoint

    def progress(done: int, elapsed: float) -> None:
        rate = done / elapsed if elapsed > 0 else 0.0
        eta = (args.cases - done) / rate if rate > 0 else 0.0
        print(f"\r{done}/{args.cases} cases, {rate:,.0f} cases/s, ETA {eta:,.0f} s",
              end="", file=sys.stderr, flush=True)

    res = run(args.cases, args.seed, progress, args.progress_every)
    print(file=sys.stderr)
    print(f"fuzz_mavlink: {res.cases} cases, seed {res.seed}, {res.seconds:.1f} s, "
          f"{res.cases / res.seconds:,.0f} cases/s (4 receivers each)")
    print("mutations: " + ", ".join(f"{k} {v}" for k, v in sorted(res.mutations.items())))
    for r in res.receivers:
        counts = ", ".join(f"{k} {v}" for k, v in r.counters.items())
        print(f"{r.name:18s}: {counts}, exceptions {r.exceptions}, "
              f"sentinels lost {res.lost(r)}/{res.sentinels}, "
              f"non-finite events {r.non_finite_events}, non-finite states {r.non_finite_state}")
        if r.first_exception:
            print(r.first_exception, file=sys.stderr)
    print(f"exceptions: {res.exceptions}")
    return 1 if res.exceptions else 0


if __name__ == "__main__":
    sys.exit(main())
