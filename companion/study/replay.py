"""Deterministic replay of a tlog: endpoint -> search pipeline (track, estimator, history) (-> planner).

Every record of the log is fed, in file order, to a sans-I/O :class:`Endpoint` with the record's
own timestamp as ``now_s``: the log's clock replaces the wall clock, and the positions and
readings go to the :class:`companion.search.pipeline.SearchPipeline` the live mission uses, so
the pairing of beacon measurements with vehicle positions happens exactly as it did (or would
have) live.

- Positions: LOCAL_POSITION_NED from the autopilot (system 1, component 1 by default, or the first
  component whose HEARTBEAT names PX4 or ArduPilot) go into a :class:`VehicleTrack`, while the
  autopilot's estimator status (EKF_STATUS_REPORT / ESTIMATOR_STATUS, when it sends one) reports
  a usable horizontal position. ArduPilot's local NED origin is its EKF origin and it only streams
  LOCAL_POSITION_NED once that origin is set (about 40 s after boot on SITL).
- Measurements: each beacon reading is paired on arrival with the vehicle position interpolated
  (or briefly extrapolated, see :mod:`companion.search.tracking`) at its arrival time; the slant range is
  to the target on the ground (down = 0) from the vehicle's ``down_m``. A reading that arrives
  before a valid position, or in a gap of the track, cannot be paired: it is counted as
  *unpaired* and never reaches the estimator. Readings of the other kind (RSS while the model is
  range, or vice versa) are counted and ignored.
- Planner (``plan=True``): every ``planner.replan_period_s`` of log time, once there is an
  estimate, one replan from the vehicle's latest position and velocity, as the live mission would
  do. The plans are not flown (the log's vehicle went where it went); the point is to exercise the
  planner on real data and report its solve statistics.

Times in the result are seconds since the first record of the log (``start_s`` is that record's
stamp, seconds since the epoch). Determinism: the same log and configuration give an equal
:class:`ReplayResult` (bit-identical floats); only the planner's wall-clock solve times (excluded
from comparisons) and, under heavy load, a solve that overruns ``planner.solver.max_wall_time_s``
can differ.

The tlog is read by :func:`tlog_records`, which unlike :func:`companion.app.recorder.tlog_frames`
resynchronises after a damaged record instead of raising: the bytes it skips go to the endpoint,
whose framing recovers any good frame among them and counts the rest as bad frames.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from companion.config import Config
from companion.errors import InputError, VehicleError
from companion.estimation import Estimate
from companion.maths.trajectory import Trajectory
from companion.mavlink.autopilot import flavour_of
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import BeaconInputSpec, BeaconMeasurement, EkfStatus, Heartbeat, LocalPosition
from companion.planning import Planner
from companion.search.pipeline import SearchPipeline
from companion.search.tracking import TrackPoint

log = logging.getLogger(__name__)

__all__ = [
    "EstimatePoint",
    "FinalEstimate",
    "MeasurementCounts",
    "ReplanRecord",
    "ReadStats",
    "ReplayResult",
    "beacon_spec",
    "check_tlog",
    "link_target",
    "replay_tlog",
    "tlog_records",
]

_STX_V1 = 0xFE
_STX_V2 = 0xFD
_SIGNATURE_LEN = 13
_MAX_STAMP_STEP_US = 86_400 * 1_000_000
"""Consecutive tlog stamps further apart than a day mark a damaged record (resynchronise)."""


# --------------------------------------------------------------------------------------------
# Reading the log
# --------------------------------------------------------------------------------------------


def _head(data: bytes, pos: int, prev_us: int | None) -> int | None:
    """Claimed end of a record at ``pos`` whose stamp is near ``prev_us`` and whose frame starts
    with a start-of-frame marker (the end may lie past the data: a truncated record), else None."""
    if pos + 11 > len(data):
        return None
    if prev_us is not None and abs(int.from_bytes(data[pos : pos + 8], "big") - prev_us) > _MAX_STAMP_STEP_US:
        return None
    stx = data[pos + 8]
    if stx == _STX_V2:
        return pos + 8 + data[pos + 9] + 12 + (_SIGNATURE_LEN if data[pos + 10] & 0x01 else 0)
    if stx == _STX_V1:
        return pos + 8 + data[pos + 9] + 8
    return None


def _record_ok(data: bytes, pos: int, prev_us: int | None) -> int | None:
    """End of a whole record at ``pos`` that is followed by the start of another one (or by the
    end of the data, or by fewer bytes than a record header), else None."""
    n = len(data)
    end = _head(data, pos, prev_us)
    if end is None or end > n:
        return None
    if n - end < 11 or _head(data, end, int.from_bytes(data[pos : pos + 8], "big")) is not None:
        return end
    return None


_SNIFF_BYTES = 65536


def check_tlog(path: str | os.PathLike[str]) -> None:
    """InputError unless the file at ``path`` has a whole tlog record (an 8-byte stamp, a MAVLink
    frame, then the start of the next record or the end) within its first 64 KiB: for a command
    line to say that a text file, an empty file or another kind of log is not a tlog, where
    :func:`replay_tlog` would read it as one long damaged record."""
    with open(path, "rb") as f:
        head = f.read(_SNIFF_BYTES + 300)
    name = os.fspath(path)
    if not head:
        raise InputError(f"{name}: empty file, not a tlog")
    for stx in (_STX_V2, _STX_V1):
        at = head.find(bytes([stx]), 8)
        while 0 <= at - 8 < _SNIFF_BYTES:
            if _record_ok(head, at - 8, None) is not None:
                return
            at = head.find(bytes([stx]), at + 1)
    raise InputError(f"{name}: not a tlog (no MAVLink record in its first "
                     f"{min(len(head), _SNIFF_BYTES)} bytes)")


@dataclass(slots=True)
class ReadStats:
    """Counters of :func:`tlog_records`."""

    records: int = 0
    resyncs: int = 0
    skipped_bytes: int = 0
    truncated_bytes: int = 0


def tlog_records(data: bytes, stats: ReadStats | None = None) -> Iterator[tuple[float, bytes]]:
    """Yield ``(timestamp_s, bytes)`` for each record of tlog ``data``, in file order.

    A well-formed record yields its frame (on an intact log: exactly what
    :func:`companion.app.recorder.tlog_frames` yields). After a damaged record (no start-of-frame
    after the stamp, a stamp more than a day from the previous one, a length that does not lead
    to the next record) the reader scans forward to the next record followed by another one and
    yields the skipped bytes as one chunk stamped with the last good time, for the endpoint's
    framing to sort out. A record cut short at the end of the data is dropped and counted.
    """
    st = stats if stats is not None else ReadStats()
    n = len(data)
    pos = 0
    prev_us: int | None = None
    while pos < n:
        end = _record_ok(data, pos, prev_us)
        if end is not None:
            prev_us = int.from_bytes(data[pos : pos + 8], "big")
            st.records += 1
            yield prev_us / 1e6, data[pos + 8 : end]
            pos = end
            continue
        head = _head(data, pos, prev_us)
        if pos + 11 > n or (head is not None and head > n):
            st.truncated_bytes += n - pos
            log.warning("tlog: truncated record at byte %d, stopping", pos)
            return
        start = pos
        pos += 1
        while pos < n and _record_ok(data, pos, prev_us) is None:
            pos += 1
        st.resyncs += 1
        st.skipped_bytes += pos - start
        log.warning("tlog: damaged record at byte %d, resynchronised at byte %d", start, pos)
        yield (prev_us or 0) / 1e6, data[start:pos]


# --------------------------------------------------------------------------------------------
# Result values
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class EstimatePoint:
    """The estimate after one accepted measurement (log time, local NED metres)."""

    time_s: float
    north_m: float
    east_m: float
    sigma_m: float
    n_measurements: int


@dataclass(frozen=True, slots=True)
class FinalEstimate:
    north_m: float
    east_m: float
    cov: tuple[tuple[float, float], tuple[float, float]]
    sigma_m: float
    n_measurements: int
    converged: bool
    ambiguous: bool

    @classmethod
    def of(cls, est: Estimate) -> FinalEstimate:
        c = est.cov
        return cls(
            north_m=float(est.north_m), east_m=float(est.east_m),
            cov=((float(c[0, 0]), float(c[0, 1])), (float(c[1, 0]), float(c[1, 1]))),
            sigma_m=float(est.sigma_m), n_measurements=est.n_measurements,
            converged=est.converged, ambiguous=est.ambiguous,
        )  # fmt: skip


@dataclass(frozen=True, slots=True)
class MeasurementCounts:
    """What became of the beacon readings the endpoint decoded.

    ``received`` = ``unpaired`` + ``wrong_kind`` + readings given to the estimator, which are
    ``accepted`` + ``rejected_invalid`` + ``rejected_gated`` (the estimator's own counters; after a
    lockout recovery previously gated readings are accepted again and move between the two).
    """

    received: int
    unpaired: int
    wrong_kind: int
    accepted: int
    rejected_invalid: int
    rejected_gated: int
    lockout_recoveries: int

    @property
    def rejected(self) -> int:
        return self.rejected_invalid + self.rejected_gated


@dataclass(frozen=True, slots=True)
class ReplanRecord:
    """One planner call on the log's clock. ``solve_time_s`` is wall clock (not compared)."""

    time_s: float
    ok: bool
    status: str
    iterations: int
    fallback: str
    horizon_s: float
    end_north_m: float
    end_east_m: float
    cost: float | None
    solve_time_s: float = field(compare=False)


@dataclass(frozen=True, slots=True)
class ReplayResult:
    """Everything a replay found. Times are seconds since the first record (``start_s``, epoch)."""

    path: str
    start_s: float
    duration_s: float
    records: int
    frames: int
    bad_frames: int
    unknown_frames: int
    invalid_values: int
    by_message: dict[str, int]
    tlog_resyncs: int
    tlog_skipped_bytes: int
    tlog_truncated_bytes: int
    autopilot: tuple[int, int] | None
    autopilot_type: int | None
    positions_untrusted: int
    positions_out_of_order: int
    measurements: MeasurementCounts
    final_estimate: FinalEstimate | None
    estimates: tuple[EstimatePoint, ...]
    positions: tuple[TrackPoint, ...]
    replans: tuple[ReplanRecord, ...] = ()

    def summary(self) -> dict[str, Any]:
        """Strict-JSON figures (no tracks): what ``companion replay --json`` writes, minus tracks."""
        fe = self.final_estimate
        out: dict[str, Any] = {
            "path": self.path, "start_s": self.start_s, "duration_s": self.duration_s,
            "records": self.records, "frames": self.frames, "bad_frames": self.bad_frames,
            "unknown_frames": self.unknown_frames, "invalid_values": self.invalid_values,
            "by_message": dict(sorted(self.by_message.items())),
            "tlog": {"resyncs": self.tlog_resyncs, "skipped_bytes": self.tlog_skipped_bytes,
                     "truncated_bytes": self.tlog_truncated_bytes},
            "autopilot": None if self.autopilot is None else
            {"system": self.autopilot[0], "component": self.autopilot[1], "type": self.autopilot_type},
            "positions": {"count": len(self.positions), "untrusted": self.positions_untrusted,
                          "out_of_order": self.positions_out_of_order},
            "measurements": {**_asdict(self.measurements), "rejected": self.measurements.rejected},
            "final_estimate": None if fe is None else _asdict(fe),
        }  # fmt: skip
        if self.replans:
            st = np.array([r.solve_time_s for r in self.replans])
            out["planner"] = {
                "replans": len(self.replans),
                "failures": sum(not r.ok for r in self.replans),
                "fallbacks": sum(bool(r.fallback) for r in self.replans),
                "iterations_median": float(np.median([r.iterations for r in self.replans])),
                "solve_time_ms": {"median": float(np.median(st) * 1e3),
                                  "p95": float(np.percentile(st, 95) * 1e3), "max": float(st.max() * 1e3)},
            }  # fmt: skip
        return out

    def to_dict(self) -> dict[str, Any]:
        """:meth:`summary` plus the estimate, position and replan tracks."""
        out = self.summary()
        out["estimate_track"] = [_asdict(e) for e in self.estimates]
        out["position_track"] = [_asdict(p) for p in self.positions]
        if self.replans:
            out["replans"] = [_asdict(r) for r in self.replans]
        return out


# --------------------------------------------------------------------------------------------
# The replay
# --------------------------------------------------------------------------------------------


def _asdict(value: Any) -> dict[str, Any]:
    out: dict[str, Any] = dataclasses.asdict(value)
    return out


ProgressHook = Callable[[EstimatePoint], None]
"""Called with each new point of the estimate track, as the replay goes."""


def beacon_spec(cfg: Config) -> BeaconInputSpec:
    """The beacon input of ``cfg``'s ``beacon`` section, or the endpoint's default without one."""
    bc = getattr(cfg, "beacon", None)
    if bc is None:
        return BeaconInputSpec()
    return BeaconInputSpec(source=bc.source, range_name=bc.range_name, rss_name=bc.rss_name,
                           component=bc.component, sensor_id=bc.sensor_id, ids=bc.id_list)  # fmt: skip


def link_target(cfg: Config) -> tuple[int, int]:
    """The autopilot's (system, component): ``cfg``'s ``link`` section, or (1, 1) without one."""
    lc = getattr(cfg, "link", None)
    if lc is None:
        return (1, 1)
    return (int(lc.target_system), int(lc.target_component))


def replay_tlog(
    path: str | os.PathLike[str],
    cfg: Config,
    *,
    plan: bool = False,
    progress: ProgressHook | None = None,
    beacon: BeaconInputSpec | None = None,
    autopilot: tuple[int, int] | Literal["heartbeat"] | None = None,
    planner: Planner | None = None,
) -> ReplayResult:
    """Replay the tlog at ``path`` through the endpoint, the vehicle track and the estimator.

    ``beacon``: where the measurements come from (default: the configuration's ``beacon``
    section when it has one, else the endpoint's default, NAMED_VALUE_FLOAT ``BCN_RNG`` /
    ``BCN_RSS`` from any component). ``autopilot``: the (system, component) whose
    LOCAL_POSITION_NED is the vehicle's position; None: the configuration's link target (system
    1, component 1 without a ``link`` section); ``"heartbeat"``: the first component whose
    HEARTBEAT names PX4 or ArduPilot (positions before that HEARTBEAT are ignored). ``plan``: also run the
    planner every replan period (``planner``: a prebuilt :class:`companion.planning.planner.Planner` for
    ``cfg``, to save building one).
    """
    data = Path(path).read_bytes()
    search = SearchPipeline(cfg)
    spec = beacon if beacon is not None else beacon_spec(cfg)
    configured = link_target(cfg)
    ident = configured if autopilot is None else None if autopilot == "heartbeat" else autopilot
    target = ident if ident is not None else configured
    ep = Endpoint(target_system=target[0], target_component=target[1], beacon=spec)
    read = ReadStats()

    if not plan:
        planner = None
    elif planner is None:
        planner = Planner(cfg)
    period = cfg.planner.replan_period_s
    altitude = cfg.vehicle.search_altitude_m

    ap_type: int | None = None
    trusted = True
    untrusted = 0
    positions: list[TrackPoint] = []
    estimates: list[EstimatePoint] = []
    replans: list[ReplanRecord] = []
    previous: Trajectory | None = None
    next_replan: float | None = None
    start_s: float | None = None
    t_rel = 0.0

    for stamp_s, chunk in tlog_records(data, read):
        if start_s is None:
            start_s = stamp_s
        t_rel = stamp_s - start_s
        for ev in ep.receive_data(chunk, stamp_s):
            if isinstance(ev, Heartbeat):
                if ident is None:
                    try:
                        flavour_of(ev)
                    except VehicleError:
                        continue
                    ident = (ev.system, ev.component)
                if (ev.system, ev.component) == ident:
                    ap_type = ev.autopilot
            elif isinstance(ev, EkfStatus):
                if (ev.system, ev.component) == ident:
                    trusted = not ev.uninitialized and (ev.pos_horiz_rel_ok or ev.pos_horiz_abs_ok)
            elif isinstance(ev, LocalPosition):
                if (ev.system, ev.component) != ident:
                    continue
                if not trusted:
                    untrusted += 1
                    continue
                tp = TrackPoint(ev.received_s - start_s, ev.north_m, ev.east_m, ev.down_m,
                                ev.vn_m_s, ev.ve_m_s, ev.vd_m_s)  # fmt: skip
                if not search.add_position(tp):
                    continue
                positions.append(tp)
                due = next_replan is not None and tp.time_s >= next_replan
                if due and planner is not None:
                    rec, previous = _replan(search, planner, tp, altitude, previous)
                    replans.append(rec)
                    next_replan = tp.time_s + period
            elif isinstance(ev, BeaconMeasurement):
                if ev.beacon_id != 0:  # the replay follows beacon 0 (one beacon: the only one)
                    continue
                t_m = ev.received_s - start_s
                outcome = search.add_measurement(t_m, ev.value, ev.kind)
                est = outcome.estimate
                if est is None:
                    continue
                if next_replan is None:
                    next_replan = t_m
                point = EstimatePoint(t_m, float(est.north_m), float(est.east_m), float(est.sigma_m),
                                      est.n_measurements)  # fmt: skip
                estimates.append(point)
                if progress is not None:
                    progress(point)

    stats = ep.stats
    final = search.estimate
    counts = search.counts
    estimator = search.estimator
    return ReplayResult(
        path=os.fspath(path),
        start_s=start_s if start_s is not None else math.nan,
        duration_s=t_rel,
        records=read.records,
        frames=stats.frames,
        bad_frames=stats.bad_frames,
        unknown_frames=stats.unknown_frames,
        invalid_values=stats.invalid_values,
        by_message=dict(stats.by_message),
        tlog_resyncs=read.resyncs,
        tlog_skipped_bytes=read.skipped_bytes,
        tlog_truncated_bytes=read.truncated_bytes,
        autopilot=ident,
        autopilot_type=ap_type,
        positions_untrusted=untrusted,
        positions_out_of_order=search.track.out_of_order,
        measurements=MeasurementCounts(
            received=counts.received, unpaired=counts.unpaired, wrong_kind=counts.wrong_kind,
            accepted=estimator.accepted, rejected_invalid=estimator.rejected_invalid,
            rejected_gated=estimator.rejected_gated, lockout_recoveries=estimator.lockout_recoveries,
        ),  # fmt: skip
        final_estimate=None if final is None else FinalEstimate.of(final),
        estimates=tuple(estimates),
        positions=tuple(positions),
        replans=tuple(replans),
    )


def _replan(search: SearchPipeline, planner: Planner, at: TrackPoint, altitude_m: float,
            previous: Trajectory | None) -> tuple[ReplanRecord, Trajectory]:
    """One planner call from the vehicle's state ``at``, as the live mission would make it."""
    pos = np.array([at.north_m, at.east_m])
    vel = np.array([at.vn_m_s, at.ve_m_s])
    req = search.plan_request(at.time_s, pos, vel, altitude_m, previous)
    res = planner.plan(req)
    traj: Trajectory = res.trajectory
    end = traj.end
    cost = float(res.cost)
    return ReplanRecord(
        time_s=at.time_s, ok=bool(res.ok), status=str(res.status), iterations=int(res.iterations),
        fallback=str(res.fallback), horizon_s=float(traj.duration_s),
        end_north_m=float(end[0]), end_east_m=float(end[1]),
        cost=cost if math.isfinite(cost) else None, solve_time_s=float(res.solve_time_s),
    ), traj  # fmt: skip
