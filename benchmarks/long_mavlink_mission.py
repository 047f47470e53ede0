"""A long real MAVLink mission under all the link faults: memory over time, and no log line lost.

    .venv/bin/python benchmarks/long_mavlink_mission.py [--minutes 30] [--seed 1] [--target N,E]
                                                        [--sample-s 30] [--out DIR] [--json OUT]
                                                        [--snapshots M1,M2 --nframes K]
                                                        [--no-tracemalloc]

Issue #13: "A 30-minute mission under the combined faults keeps memory bounded and loses no log
line." The companion runs in this process (:func:`companion.cli.flight.run_demo_mission`, the
code path of ``companion demo``), the PX4-flavour ``sitl-mock`` as a subprocess over loopback UDP
with 20 % loss each way, 150 ms latency, 5 % duplicated and 5 % reordered frames, 3 m/s of wind
and 0.2 m of position noise (:data:`FAULTS`, as tests/integration/test_integration_lossy_link.py).
The default configuration, except what keeps the mission searching for ``--minutes`` of search
time (:func:`long_overrides`): ``termination.max_sigma_m`` tiny (it never localizes),
``termination.max_time_s`` = minutes * 60, ``mission.on_timeout: hover``, and
``mission.battery_rtl_fraction: 0`` (the mock's battery drains 0.05 %/s, so it falls below the
default 20 % 1600 s after arming and the mission would return to launch after ~26 min), and
``mission.handover_timeout_s: 5`` (a run the autopilot takes over ends soon, as a failure).

A sampler thread wakes every ``--sample-s`` (wall clock): ``gc.collect()``, then tracemalloc's
traced current (tracemalloc is started before the mission, so everything the mission allocates
is seen), the companion's RSS and the mock's RSS (``/proc``), the mission's state and accepted
measurement count (its status callback), and the replans ("plan" records of mission.jsonl) and
setpoints (SET_POSITION_TARGET_LOCAL_NED the companion sent, in flight.tlog) so far, read from
the logs incrementally. The start-up heap is frozen (``gc.freeze()``) before the mission, so that
a sample's collection walks only what the mission made: a full pass over the imports' objects
stalled the event loop long enough for PX4's offboard-loss failsafe (see
:func:`run_long_mission`); the ``gc ms`` column shows what a sample's collection took. Printed:
the table; the traced/RSS growth from the middle to the end of the search (the least traced
sample within a minute of each) and the least-squares slope over the second half; the setpoint
stream's longest pause (tlog stamps). ``--snapshots 5,25 --nframes 3`` also takes tracemalloc
snapshots at those search minutes and prints what grew between them, by line and traceback
(diagnosis only: a snapshot is itself traced, a few hundred KiB, so the samples after one are
higher by that, and deeper tracebacks slow the mission).

Then the checks, each a PASS/FAIL line with its figures:

- searched the whole time: only SEARCH/HOLD from the first SEARCH to the timeout, for at least
  ``max_time_s`` of search, with a replan every ``planner.replan_period_s``;
- mission.jsonl parses line by line to the end, and its last record is the result, with the
  report's counters;
- every measurement the report counts has its "measurement" record (accepted and rejected),
  every replan its "plan" record, every transition its "state" record;
- the tlog parses to its last byte, and its frames by direction (the companion's own frames carry
  its system/component id; tlogs carry no direction) equal the endpoint's counts of frames
  received (``link.frames``) and sent (``link.sent_frames``); its setpoints equal the report's.

Exit status 0 when every check passes.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import struct
import sys
import threading
import time
import tracemalloc
from collections import Counter
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from companion.app.result import Status
from companion.cli.flight import run_demo_mission
from companion.cli.main import DEFAULT_CONFIG
from companion.config import Config, replace_path
from companion.config.loader import load_config

FAULTS = ["--loss=0.2", "--latency-ms=150", "--duplicate=0.05", "--reorder=0.05",
          "--wind=2.12,2.12,0", "--pos-noise=0.2"]
"""The combined link and vehicle faults at the mock (test_integration_lossy_link.ALL_FAULTS)."""
FLAVOUR = "px4"
TARGET = (-18.0, 12.0)
SIGMA_M = 0.3
SETPOINT_MSG_ID = 84  # SET_POSITION_TARGET_LOCAL_NED
SEARCHING = frozenset({"SEARCH", "HOLD"})

_STAMP = struct.Struct(">Q")


def long_overrides(minutes: float) -> dict[str, Any]:
    """What keeps a default-config mission searching for ``minutes`` (see the module docstring)."""
    return {
        "termination.max_sigma_m": 1e-6,
        "termination.max_time_s": minutes * 60.0,
        "mission.on_timeout": "hover",
        "mission.battery_rtl_fraction": 0.0,
        "mission.handover_timeout_s": 5.0,  # taken by the autopilot (a failed run): end, not wait 10 min
    }


def long_config(minutes: float, config: str | Path = DEFAULT_CONFIG) -> Config:
    cfg = load_config(config)
    for key, value in long_overrides(minutes).items():
        cfg = replace_path(cfg, key, value)
    return cfg


# ------------------------------------------------------------------------------- reading the logs


@dataclass(frozen=True, slots=True)
class TlogRecord:
    """One tlog record's header fields (no payload decoding)."""

    t: float
    system: int
    component: int
    msg_id: int


def _frame_header(data: bytes | memoryview, pos: int) -> tuple[int, int, int, int] | None:
    """(length, system, component, msg_id) of the MAVLink frame at ``pos``, or None if cut short."""
    if pos + 10 > len(data):
        return None
    stx = data[pos]
    if stx == 0xFD:
        length = data[pos + 1] + 12 + (13 if data[pos + 2] & 0x01 else 0)
        msg_id = data[pos + 7] | data[pos + 8] << 8 | data[pos + 9] << 16
        return length, data[pos + 5], data[pos + 6], msg_id
    if stx == 0xFE:
        return data[pos + 1] + 8, data[pos + 3], data[pos + 4], data[pos + 5]
    raise ValueError(f"no MAVLink start-of-frame at byte {pos} (0x{stx:02x})")


def parse_tlog(data: bytes) -> tuple[list[TlogRecord], int]:
    """The complete records of ``data`` and the number of bytes they take (the rest is cut short)."""
    out: list[TlogRecord] = []
    pos, n = 0, len(data)
    while pos + 8 < n:
        head = _frame_header(data, pos + 8)
        if head is None or pos + 8 + head[0] > n:
            break
        length, system, component, msg_id = head
        out.append(TlogRecord(_STAMP.unpack_from(data, pos)[0] / 1e6, system, component, msg_id))
        pos += 8 + length
    return out, pos


class TailCounter:
    """Counts what was appended to the mission's logs since the last call (incremental reads)."""

    def __init__(self, system_id: int, component_id: int) -> None:
        self._ours = (system_id, component_id)
        self._tlog_off = 0
        self._jsonl_off = 0
        self.kinds: Counter[str] = Counter()
        self.sent = Counter[int]()  # msg_id -> frames the companion sent
        self.frames_in = 0

    def update(self, log_dir: Path) -> None:
        tlog, jsonl = log_dir / "flight.tlog", log_dir / "mission.jsonl"
        if tlog.exists():
            with open(tlog, "rb") as f:
                f.seek(self._tlog_off)
                records, used = parse_tlog(f.read())
            self._tlog_off += used
            for r in records:
                if (r.system, r.component) == self._ours:
                    self.sent[r.msg_id] += 1
                else:
                    self.frames_in += 1
        if jsonl.exists():
            with open(jsonl, "rb") as f:
                f.seek(self._jsonl_off)
                chunk = f.read()
            end = chunk.rfind(b"\n") + 1  # whole lines only
            self._jsonl_off += end
            for line in chunk[:end].splitlines():
                if line.strip():
                    self.kinds[json.loads(line)["kind"]] += 1


# ------------------------------------------------------------------------------- the sampler


def rss_mib(pid: int | str = "self") -> float | None:
    """Current resident set size of a process (Linux ``/proc``), MiB; None where unreadable."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def child_pids() -> list[int]:
    """Child processes of this one (the mock), from ``/proc/*/stat``."""
    me, out = os.getpid(), []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2 :].split()
        if int(fields[1]) == me:
            out.append(int(d.name))
    return out


@dataclass(frozen=True, slots=True)
class Sample:
    wall_s: float  # since the sampler started
    gc_ms: float  # how long the sample's gc.collect() held the interpreter
    state: str
    mission_s: float
    search_s: float | None
    traced_kib: float
    rss_mib: float | None
    mock_rss_mib: float | None
    accepted: int
    replans: int  # "plan" records in mission.jsonl so far
    setpoints: int  # setpoints in flight.tlog so far
    frames_in: int
    frames_out: int


class Sampler(threading.Thread):
    """Samples memory and progress every ``period_s`` of wall time (see the module docstring).

    ``on_status`` is the mission's status callback (called on the event loop every 0.5 s).
    """

    def __init__(self, out: Path, period_s: float, system_id: int = 1, component_id: int = 191,
                 echo: bool = True, snapshot_minutes: tuple[float, ...] = ()) -> None:
        super().__init__(name="memory-sampler", daemon=True)
        self.out = out
        self.period_s = period_s
        self.echo = echo
        self.samples: list[Sample] = []
        self.status: Status | None = None
        self._tail = TailCounter(system_id, component_id)
        self._stop_event = threading.Event()
        self._t0 = time.monotonic()
        self._log_dir: Path | None = None
        self._mock_pid: int | None = None
        self._old_dirs = set((out / "logs").glob("*"))  # an earlier run's, in the same --out
        self._snapshot_due = sorted(snapshot_minutes)
        self.snapshots: list[tuple[float, tracemalloc.Snapshot]] = []  # (search minute, snapshot)

    def on_status(self, s: Status) -> None:
        self.status = s

    def stop(self) -> None:
        self._stop_event.set()
        self.join()

    def run(self) -> None:
        while not self._stop_event.wait(self.period_s):
            self.sample()

    def _find_log_dir(self) -> Path | None:
        if self._log_dir is None:
            found = sorted(p.parent for p in (self.out / "logs").glob("*/mission.jsonl")
                           if p.parent not in self._old_dirs)
            self._log_dir = found[-1] if found else None
        return self._log_dir

    def sample(self) -> Sample | None:
        s = self.status
        if s is None or s.state == "DONE":  # before the first status, or writing the report
            return None
        t0 = time.perf_counter()
        gc.collect()  # what is retained, not garbage a later collection would free
        gc_ms = (time.perf_counter() - t0) * 1e3
        traced, _ = tracemalloc.get_traced_memory()
        rss = rss_mib()
        if self._mock_pid is None:
            kids = child_pids()
            self._mock_pid = kids[0] if kids else None
        mock = None if self._mock_pid is None else rss_mib(self._mock_pid)
        log_dir = self._find_log_dir()  # the logs are read after the memory, their buffers freed
        if log_dir is not None:
            self._tail.update(log_dir)
        tail = self._tail
        smp = Sample(wall_s=time.monotonic() - self._t0, gc_ms=gc_ms, state=s.state, mission_s=s.elapsed_s,
                     search_s=s.search_s, traced_kib=traced / 1024, rss_mib=rss, mock_rss_mib=mock,
                     accepted=s.measurements, replans=tail.kinds["plan"],
                     setpoints=tail.sent[SETPOINT_MSG_ID], frames_in=tail.frames_in,
                     frames_out=sum(tail.sent.values()))
        self.samples.append(smp)
        if (self._snapshot_due and tracemalloc.is_tracing() and s.search_s is not None
                and s.search_s >= 60.0 * self._snapshot_due[0]):
            self._snapshot_due.pop(0)
            snap = tracemalloc.take_snapshot().filter_traces(_SNAPSHOT_FILTERS)
            self.snapshots.append((s.search_s / 60, snap))
            if not self._snapshot_due and self.echo:  # at once: a run may not reach its end
                for line in snapshot_diff_lines(self.snapshots):
                    print(line, flush=True)
        if self.echo:
            print(_row(smp), flush=True)
        return smp


_SNAPSHOT_FILTERS = (tracemalloc.Filter(False, tracemalloc.__file__),
                     tracemalloc.Filter(False, "<frozen importlib._bootstrap*>"))


def snapshot_diff_lines(snapshots: list[tuple[float, tracemalloc.Snapshot]], top: int = 12,
                        stacks: int = 3) -> Iterator[str]:
    """What grew between the first and the last snapshot: the top sites by line, then the
    full tracebacks (as deep as tracemalloc was started with) of the largest few."""
    if len(snapshots) < 2:
        return
    (m0, s0), (m1, s1) = snapshots[0], snapshots[-1]
    yield f"tracemalloc growth by line, minute {m0:.1f} -> {m1:.1f} (top {top}):"
    for st in s1.compare_to(s0, "lineno")[:top]:
        frame = st.traceback[0]
        yield (f"  {st.size_diff / 1024:+9.1f} KiB {st.count_diff:+8d} blocks  "
               f"{frame.filename}:{frame.lineno}")
    for st in s1.compare_to(s0, "traceback")[:stacks]:
        yield f"  {st.size_diff / 1024:+9.1f} KiB {st.count_diff:+8d} blocks, traceback:"
        for line in st.traceback.format():
            yield "    " + line


def _f(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


HEADER = (f"{'minute':>6} {'state':<9} {'traced KiB':>10} {'RSS MiB':>8} {'mock MiB':>8} "
          f"{'meas':>6} {'replans':>7} {'setpoints':>9} {'frames in':>9} {'out':>6} {'gc ms':>6}")


def _row(s: Sample) -> str:
    minute = None if s.search_s is None else s.search_s / 60
    return (f"{_f(minute, '6.2f'):>6} {s.state:<9} {s.traced_kib:10.0f} {_f(s.rss_mib, '8.1f')} "
            f"{_f(s.mock_rss_mib, '8.1f')} {s.accepted:6d} {s.replans:7d} {s.setpoints:9d} "
            f"{s.frames_in:9d} {s.frames_out:6d} {s.gc_ms:6.1f}")


def searching(samples: list[Sample]) -> list[Sample]:
    return [s for s in samples if s.state in SEARCHING and s.search_s is not None]


def sample_near(samples: list[Sample], minute: float) -> Sample | None:
    """The searching sample whose search time is nearest ``minute``."""
    cands = searching(samples)
    if not cands:
        return None
    return min(cands, key=lambda s: abs((s.search_s or 0.0) - 60.0 * minute))


def floor_near(samples: list[Sample], minute: float, half_width_min: float) -> Sample | None:
    """The searching sample of least traced memory within ``half_width_min`` of ``minute``.

    What a sample catches in flight (a solve's arguments, queued frames, a density being built)
    only adds to what is retained, so the least of a few neighbouring samples is the steadiest
    reading of the retained memory; the nearest sample is used when none is that close."""
    lo, hi = 60.0 * (minute - half_width_min), 60.0 * (minute + half_width_min)
    cands = [s for s in searching(samples) if lo <= (s.search_s or 0.0) <= hi]
    if not cands:
        return sample_near(samples, minute)
    return min(cands, key=lambda s: s.traced_kib)


def slope_kib_per_min(samples: list[Sample], from_minute: float) -> float | None:
    """Least-squares slope of traced memory against search time from ``from_minute`` on."""
    pts = [((s.search_s or 0.0) / 60, s.traced_kib) for s in searching(samples)
           if (s.search_s or 0.0) >= 60.0 * from_minute]
    if len(pts) < 3:
        return None
    mx = sum(x for x, _ in pts) / len(pts)
    my = sum(y for _, y in pts) / len(pts)
    sxx = sum((x - mx) ** 2 for x, _ in pts)
    return sum((x - mx) * (y - my) for x, y in pts) / sxx if sxx > 0 else None


def growth(samples: list[Sample], minute_a: float, minute_b: float,
           half_width_min: float = 0.0) -> dict[str, Any] | None:
    """Traced and RSS growth between the searching samples at the two minutes (with
    ``half_width_min`` > 0: the floors of :func:`floor_near`)."""
    a, b = floor_near(samples, minute_a, half_width_min), floor_near(samples, minute_b, half_width_min)
    if a is None or b is None or a is b:
        return None
    minutes = ((b.search_s or 0.0) - (a.search_s or 0.0)) / 60
    out: dict[str, Any] = {"from_min": (a.search_s or 0.0) / 60, "to_min": (b.search_s or 0.0) / 60,
                           "traced_kib": b.traced_kib - a.traced_kib,
                           "traced_kib_per_min": (b.traced_kib - a.traced_kib) / minutes,
                           "accepted": b.accepted - a.accepted,
                           "frames": (b.frames_in + b.frames_out) - (a.frames_in + a.frames_out)}
    if a.rss_mib is not None and b.rss_mib is not None:
        out["rss_mib"] = b.rss_mib - a.rss_mib
    if a.mock_rss_mib is not None and b.mock_rss_mib is not None:
        out["mock_rss_mib"] = b.mock_rss_mib - a.mock_rss_mib
    return out


# ------------------------------------------------------------------------------- the checks


@dataclass(frozen=True, slots=True)
class Check:
    name: str
    ok: bool
    detail: str

    def line(self) -> str:
        return f"{'PASS' if self.ok else 'FAIL'} {self.name}: {self.detail}"


@dataclass
class LogAudit:
    """What the mission's logs hold, read after it ended."""

    jsonl_lines: int = 0
    jsonl_bad: list[int] = field(default_factory=list)  # 1-based line numbers that do not parse
    jsonl_ends_with_newline: bool = False
    last_kind: str | None = None
    last_counters: dict[str, Any] | None = None  # the result record's
    kinds: Counter[str] = field(default_factory=Counter)
    measurement_accepted: int = 0
    measurement_rejected: int = 0
    tlog_bytes: int = 0
    tlog_parsed_bytes: int = 0
    tlog_in: int = 0
    tlog_out: int = 0
    tlog_out_by_id: Counter[int] = field(default_factory=Counter)
    tlog_stamps_monotonic: bool = True
    setpoint_gap_max_s: float = 0.0  # the longest pause of the companion's setpoint stream
    setpoint_gap_at: float = 0.0  # wall-clock time the pause ended


def audit_logs(log_dir: Path, system_id: int = 1, component_id: int = 191) -> LogAudit:
    a = LogAudit()
    raw = (log_dir / "mission.jsonl").read_bytes()
    a.jsonl_ends_with_newline = raw.endswith(b"\n")
    for i, line in enumerate(raw.splitlines(), 1):
        if not line.strip():
            continue
        a.jsonl_lines += 1
        try:
            rec = json.loads(line)
        except ValueError:
            a.jsonl_bad.append(i)
            continue
        kind = str(rec.get("kind"))
        a.kinds[kind] += 1
        a.last_kind = kind
        if kind == "result":
            a.last_counters = rec.get("counters")
        if kind == "measurement":
            if rec.get("accepted"):
                a.measurement_accepted += 1
            else:
                a.measurement_rejected += 1
    data = (log_dir / "flight.tlog").read_bytes()
    records, used = parse_tlog(data)
    a.tlog_bytes, a.tlog_parsed_bytes = len(data), used
    last_t, last_sp = -math.inf, None
    for r in records:
        if (r.system, r.component) == (system_id, component_id):
            a.tlog_out += 1
            a.tlog_out_by_id[r.msg_id] += 1
            if r.msg_id == SETPOINT_MSG_ID:
                if last_sp is not None and r.t - last_sp > a.setpoint_gap_max_s:
                    a.setpoint_gap_max_s, a.setpoint_gap_at = r.t - last_sp, r.t
                last_sp = r.t
        else:
            a.tlog_in += 1
        a.tlog_stamps_monotonic = a.tlog_stamps_monotonic and r.t >= last_t - 1e-3
        last_t = max(last_t, r.t)
    return a


def check_search(report: dict[str, Any], cfg: Config, samples: list[Sample]) -> list[Check]:
    tr = report["transitions"]
    first = next((i for i, t in enumerate(tr) if t["to"] == "SEARCH"), None)
    if first is None:
        return [Check("searched the whole time", False, f"never reached SEARCH: {report['reason']}")]
    after = tr[first + 1 :]
    states_between = [t["to"] for t in after[:-1]]
    last = after[-1] if after else None
    start_s = tr[first]["t_s"]
    end_s = last["t_s"] if last is not None else math.nan
    search_s = end_s - start_s
    hold_s, t_hold = 0.0, None
    for t in after:
        if t["to"] == "HOLD":
            t_hold = t["t_s"]
        elif t_hold is not None:
            hold_s += t["t_s"] - t_hold
            t_hold = None
    max_time = cfg.termination.max_time_s
    period = cfg.planner.replan_period_s
    c = report["counters"]
    expected_replans = search_s / period
    ok_states = (all(s in SEARCHING for s in states_between) and last is not None
                 and last["event"] == "timeout" and search_s >= max_time)
    sampled = searching(samples)
    in_between = [s.state for s in samples if s.search_s is not None and s.search_s < max_time - 1]
    checks = [
        Check("searched the whole time", ok_states and all(s in SEARCHING for s in in_between),
              f"{search_s:.1f} s from SEARCH to {last['event'] if last else '?'} "
              f"(max_time_s {max_time:g}); states between: {sorted(set(states_between)) or ['-']}; "
              f"held {hold_s:.1f} s; {len(sampled)} samples while searching, states "
              f"{sorted(set(in_between))}; reason: {report['reason']}"),
        Check("replanned every period", c["replans"] >= 0.95 * expected_replans,
              f"{c['replans']} replans in {search_s:.0f} s (one per {period:g} s: "
              f"{expected_replans:.0f}); failures {c['planner_failures']}, late {c['late_solves']}"),
    ]
    return checks


def check_logs(report: dict[str, Any], a: LogAudit) -> list[Check]:
    c, link = report["counters"], report["link"]
    n_tr = len(report["transitions"])
    sp_tlog = a.tlog_out_by_id[SETPOINT_MSG_ID]
    return [
        Check("mission.jsonl parses to the end",
              not a.jsonl_bad and a.jsonl_ends_with_newline and a.last_kind == "result"
              and a.last_counters == c,
              f"{a.jsonl_lines} lines, {len(a.jsonl_bad)} unparsable {a.jsonl_bad[:5]}, "
              f"ends with a newline: {a.jsonl_ends_with_newline}, last record: {a.last_kind}, "
              f"its counters {'=' if a.last_counters == c else '!='} the report's"),
        Check("every measurement logged",
              a.measurement_accepted == c["accepted"] and a.measurement_rejected == c["rejected"],
              f"accepted: {c['accepted']} counted, {a.measurement_accepted} records; rejected: "
              f"{c['rejected']} counted, {a.measurement_rejected} records (unpaired {c['unpaired']}, "
              f"wrong kind {c['wrong_kind']}: no record by design)"),
        Check("every replan and transition logged",
              a.kinds["plan"] == c["replans"] and a.kinds["state"] == n_tr,
              f"plans: {c['replans']} counted, {a.kinds['plan']} records; transitions: {n_tr} "
              f"in the report, {a.kinds['state']} records"),
        Check("tlog parses to the end", a.tlog_parsed_bytes == a.tlog_bytes and a.tlog_stamps_monotonic,
              f"{a.tlog_parsed_bytes} of {a.tlog_bytes} bytes in whole records, "
              f"{a.tlog_in + a.tlog_out} frames; stamps in order: {a.tlog_stamps_monotonic}"),
        Check("tlog frames = endpoint frames",
              a.tlog_in == link["frames"] and a.tlog_out == link["sent_frames"],
              f"in: endpoint {link['frames']}, tlog {a.tlog_in}; out: endpoint {link['sent_frames']}, "
              f"tlog {a.tlog_out} (bad {link['bad_frames']}, unknown {link['unknown_frames']}, "
              f"duplicate measurements {link['duplicate_measurements']})"),
        Check("tlog setpoints = counted setpoints", sp_tlog == c["setpoints_sent"],
              f"counted {c['setpoints_sent']}, tlog {sp_tlog}"),
    ]


# ------------------------------------------------------------------------------- the run


@dataclass
class LongRun:
    report: dict[str, Any]
    stats: dict[str, Any] | None
    cfg: Config
    samples: list[Sample]
    audit: LogAudit
    checks: list[Check]
    wall_s: float
    traced_peak_kib: float
    snapshots: list[tuple[float, tracemalloc.Snapshot]] = field(default_factory=list)
    traced: bool = True  # tracemalloc was on (else the traced figures are 0)

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)


def _import_plotting() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot


def run_long_mission(minutes: float, out: Path, *, seed: int = 1, target: tuple[float, float] = TARGET,
                     sample_s: float = 30.0, echo: bool = True,
                     config: str | Path = DEFAULT_CONFIG,
                     snapshot_minutes: tuple[float, ...] = (), nframes: int = 1,
                     trace: bool = True) -> LongRun:
    """One long mission under :data:`FAULTS`, sampled; tracemalloc is started here (``nframes``
    deep; not at all with ``trace`` False, for the RSS without its bookkeeping) and stopped
    after. ``snapshot_minutes``: search minutes at which to take a snapshot."""
    cfg = replace_path(long_config(minutes, config), "measurement.sigma_m", SIGMA_M)
    sampler = Sampler(out, sample_s, cfg.link.system_id, cfg.link.component_id, echo=echo,
                      snapshot_minutes=snapshot_minutes)
    if echo:
        print(HEADER, flush=True)
    _import_plotting()  # the report's plot imports matplotlib: not the mission's memory, and slow traced
    # The start-up heap (the imports: ~130k objects) into the permanent generation, so that the
    # sampler's gc.collect() walks only what was made since. A full pass over it holds the
    # interpreter 80-160 ms on a loaded 2-core box: with it, one sample stalled the event loop
    # 1.2 s, past PX4's COM_OF_LOSS_T, and the mock landed the vehicle (AUTO.LAND, OVERRIDDEN).
    gc.collect()
    gc.freeze()
    started_here = trace and not tracemalloc.is_tracing()
    if started_here:
        tracemalloc.start(nframes)
    t0 = time.monotonic()
    sampler.start()
    try:
        report, stats = run_demo_mission(cfg, flavour=FLAVOUR, target=target, seed=seed, sigma=SIGMA_M,
                                         out=out, status=sampler.on_status,  # type: ignore[arg-type]
                                         mock_extra=list(FAULTS))
    finally:
        sampler.stop()
        _, peak = tracemalloc.get_traced_memory()
        if started_here:
            tracemalloc.stop()
        gc.unfreeze()
    wall = time.monotonic() - t0
    log_dir = Path(report["log_dir"])
    audit = audit_logs(log_dir, cfg.link.system_id, cfg.link.component_id)
    checks = check_search(report, cfg, sampler.samples) + check_logs(report, audit)
    return LongRun(report=report, stats=stats, cfg=cfg, samples=sampler.samples, audit=audit,
                   checks=checks, wall_s=wall, traced_peak_kib=peak / 1024, snapshots=sampler.snapshots,
                   traced=trace)


def summary_lines(run: LongRun, minutes: float, half_width_min: float = 1.0) -> Iterator[str]:
    if not run.traced:
        half_width_min = 0.0  # nothing to take the least of: the samples nearest the two minutes
    g = growth(run.samples, minutes / 2, minutes, half_width_min)
    if g is None:
        yield "growth: too few samples"
    elif not run.traced:
        yield (f"growth, minute {g['from_min']:.1f} -> {g['to_min']:.1f}: RSS "
               f"{g.get('rss_mib', math.nan):+.1f} MiB, mock RSS {g.get('mock_rss_mib', math.nan):+.1f} MiB "
               "(tracemalloc off)")
    else:
        per_meas = g["traced_kib"] * 1024 / g["accepted"] if g["accepted"] else math.nan
        per_frame = g["traced_kib"] * 1024 / g["frames"] if g["frames"] else math.nan
        yield (f"growth, minute {g['from_min']:.1f} -> {g['to_min']:.1f}: traced {g['traced_kib']:+.0f} KiB "
               f"({g['traced_kib_per_min']:+.1f} KiB/min; {per_meas:.0f} B per accepted measurement, "
               f"{per_frame:.1f} B per frame), RSS {g.get('rss_mib', math.nan):+.1f} MiB, mock RSS "
               f"{g.get('mock_rss_mib', math.nan):+.1f} MiB (least traced sample within "
               f"{half_width_min:g} min of each end)")
        slope = slope_kib_per_min(run.samples, minutes / 2)
        yield f"traced slope over the second half: {_f(slope, '+.1f')} KiB/min (least squares)"
    yield f"tracemalloc peak {run.traced_peak_kib:.0f} KiB; wall time {run.wall_s:.0f} s"
    gcs = [s.gc_ms for s in run.samples]
    a = run.audit
    yield (f"sampler: gc.collect() {max(gcs, default=math.nan):.1f} ms at most; the setpoint stream's "
           f"longest pause {a.setpoint_gap_max_s * 1e3:.0f} ms (tlog stamps)")
    r = run.report
    c = r["counters"]
    yield (f"mission: {r['final_state']} ({r['reason']}); measurements {c['measurements']} received, "
           f"{c['accepted']} accepted; replans {c['replans']}; setpoints {c['setpoints_sent']}; "
           f"link losses {c['link_losses']}, failsafes {c['failsafes']}")
    for chk in run.checks:
        yield chk.line()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="search time (mission minutes)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--target", default=f"{TARGET[0]},{TARGET[1]}", help="true target N,E in metres")
    ap.add_argument("--sample-s", type=float, default=30.0, help="sampling period (wall s)")
    ap.add_argument("--config", default=str(DEFAULT_CONFIG))
    ap.add_argument("--out", default="out/long_mavlink_mission", help="mission output directory")
    ap.add_argument("--json", help="write the samples, growth and checks here")
    ap.add_argument("--snapshots", default="", help="search minutes M1,M2,...: tracemalloc snapshots "
                                                    "there; prints what grew from the first to the last")
    ap.add_argument("--nframes", type=int, default=1, help="tracemalloc traceback depth")
    ap.add_argument("--no-tracemalloc", action="store_true",
                    help="RSS only (tracemalloc's own bookkeeping is in the RSS, not in the traced figure)")
    args = ap.parse_args(argv)
    north, east = (float(v) for v in args.target.split(","))
    out = Path(args.out)
    print(f"long MAVLink mission: {args.minutes:g} min of search, {FLAVOUR} mock with {' '.join(FAULTS)}; "
          f"seed {args.seed}; output in {out}", flush=True)
    marks = tuple(float(v) for v in args.snapshots.split(",") if v.strip())
    run = run_long_mission(args.minutes, out, seed=args.seed, target=(north, east), sample_s=args.sample_s,
                           config=args.config, snapshot_minutes=marks, nframes=args.nframes,
                           trace=not args.no_tracemalloc)
    for line in summary_lines(run, args.minutes):
        print(line)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        doc = {"minutes": args.minutes, "seed": args.seed, "faults": FAULTS, "wall_s": run.wall_s,
               "samples": [asdict(s) for s in run.samples],
               "growth_middle_end": growth(run.samples, args.minutes / 2, args.minutes, 1.0),
               "slope_second_half_kib_per_min": slope_kib_per_min(run.samples, args.minutes / 2),
               "traced_peak_kib": run.traced_peak_kib, "counters": run.report["counters"],
               "link": run.report["link"], "checks": [asdict(c) for c in run.checks]}
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return 0 if run.ok else 1


if __name__ == "__main__":
    sys.exit(main())
