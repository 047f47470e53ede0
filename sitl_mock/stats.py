"""Setpoint-safety statistics kept at the mock, so tests can check what really arrived.

Times are simulated seconds (the autopilot's clock). `MockStats.to_json_dict()` is the format of
`--stats-json` (see README.md); it is read by `companion bench stream`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from sitl_mock.dynamics import Vec3

STATS_FORMAT_VERSION = 1


@dataclass(frozen=True, slots=True)
class GapStats:
    """Intervals between consecutive events (s)."""

    count: int
    median_s: float | None
    p99_s: float | None
    max_s: float | None

    @staticmethod
    def of(gaps: list[float]) -> GapStats:
        if not gaps:
            return GapStats(0, None, None, None)
        arr = np.asarray(gaps, dtype=float)
        return GapStats(len(gaps), float(np.median(arr)), float(np.percentile(arr, 99)),
                        float(arr.max()))


@dataclass(frozen=True, slots=True)
class BoundingBox:
    min_ned_m: Vec3
    max_ned_m: Vec3


@dataclass(frozen=True, slots=True)
class MockStats:
    flavour: str
    sim_time_s: float
    target_ned_m: Vec3
    setpoints_received: int
    setpoints_non_finite: int
    setpoints_rejected: int
    setpoints_unsupported_frame: int
    type_masks: dict[int, int]
    max_commanded_speed_m_s: float
    max_commanded_horizontal_speed_m_s: float
    max_commanded_accel_m_s2: float
    commanded_position_bbox: BoundingBox | None
    setpoint_gap: GapStats
    companion_heartbeats: int
    companion_heartbeat_gap: GapStats
    frames_received: int
    bad_frames: int
    frames_sent: int
    commands_received: int
    commands_unsupported: int
    unsigned_rejected: int
    bad_signature_rejected: int
    handler_errors: int  # messages whose handling raised (answered FAILED if a command)
    max_flown_speed_m_s: float
    final_position_ned_m: Vec3

    def to_json_dict(self) -> dict[str, object]:
        # the stats format (version 1) names the flavour's key "flavor"
        d = {("flavor" if k == "flavour" else k): v for k, v in asdict(self).items()}
        d["type_masks"] = {str(k): v for k, v in self.type_masks.items()}
        d["format_version"] = STATS_FORMAT_VERSION
        return d


@dataclass(slots=True)
class StatsRecorder:
    """Mutable accumulator; `snapshot()` gives the frozen value."""

    setpoints_received: int = 0
    setpoints_non_finite: int = 0
    setpoints_rejected: int = 0
    setpoints_unsupported_frame: int = 0
    type_masks: dict[int, int] = field(default_factory=dict)
    max_speed: float = 0.0
    max_speed_h: float = 0.0
    max_accel: float = 0.0
    bbox_min: list[float] | None = None
    bbox_max: list[float] | None = None
    setpoint_gaps: list[float] = field(default_factory=list)
    last_setpoint_t: float | None = None
    companion_heartbeats: int = 0
    hb_gaps: list[float] = field(default_factory=list)
    last_hb_t: float | None = None
    frames_received: int = 0
    bad_frames: int = 0
    frames_sent: int = 0
    commands_received: int = 0
    commands_unsupported: int = 0
    unsigned_rejected: int = 0
    bad_signature_rejected: int = 0
    handler_errors: int = 0
    max_flown_speed: float = 0.0

    def setpoint(self, t_s: float, type_mask: int, pos: Vec3, vel: Vec3, acc: Vec3,
                 *, non_finite: bool) -> None:
        """Record one received setpoint; pos/vel/acc hold NaN where the mask ignores them."""
        self.setpoints_received += 1
        self.type_masks[type_mask] = self.type_masks.get(type_mask, 0) + 1
        if self.last_setpoint_t is not None:
            self.setpoint_gaps.append(t_s - self.last_setpoint_t)
        self.last_setpoint_t = t_s
        if non_finite:
            self.setpoints_non_finite += 1
            return
        fv = [x for x in vel if math.isfinite(x)]
        if fv:
            self.max_speed = max(self.max_speed, math.sqrt(sum(x * x for x in fv)))
            h = [x for x in vel[:2] if math.isfinite(x)]
            self.max_speed_h = max(self.max_speed_h, math.sqrt(sum(x * x for x in h)))
        fa = [x for x in acc if math.isfinite(x)]
        if fa:
            self.max_accel = max(self.max_accel, math.sqrt(sum(x * x for x in fa)))
        if any(math.isfinite(x) for x in pos):
            if self.bbox_min is None or self.bbox_max is None:
                self.bbox_min = [math.inf] * 3
                self.bbox_max = [-math.inf] * 3
            for i, x in enumerate(pos):
                if math.isfinite(x):
                    self.bbox_min[i] = min(self.bbox_min[i], x)
                    self.bbox_max[i] = max(self.bbox_max[i], x)

    def companion_heartbeat(self, t_s: float) -> None:
        self.companion_heartbeats += 1
        if self.last_hb_t is not None:
            self.hb_gaps.append(t_s - self.last_hb_t)
        self.last_hb_t = t_s

    def snapshot(self, *, flavour: str, sim_time_s: float, target_ned_m: Vec3,
                 final_position_ned_m: Vec3) -> MockStats:
        bbox = None
        if self.bbox_min is not None and self.bbox_max is not None:
            # An axis that never carried a position (e.g. velocity-only on down) reports 0.
            lo = tuple(x if math.isfinite(x) else 0.0 for x in self.bbox_min)
            hi = tuple(x if math.isfinite(x) else 0.0 for x in self.bbox_max)
            bbox = BoundingBox((lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2]))
        return MockStats(
            flavour=flavour,
            sim_time_s=sim_time_s,
            target_ned_m=target_ned_m,
            setpoints_received=self.setpoints_received,
            setpoints_non_finite=self.setpoints_non_finite,
            setpoints_rejected=self.setpoints_rejected,
            setpoints_unsupported_frame=self.setpoints_unsupported_frame,
            type_masks=dict(self.type_masks),
            max_commanded_speed_m_s=self.max_speed,
            max_commanded_horizontal_speed_m_s=self.max_speed_h,
            max_commanded_accel_m_s2=self.max_accel,
            commanded_position_bbox=bbox,
            setpoint_gap=GapStats.of(self.setpoint_gaps),
            companion_heartbeats=self.companion_heartbeats,
            companion_heartbeat_gap=GapStats.of(self.hb_gaps),
            frames_received=self.frames_received,
            bad_frames=self.bad_frames,
            frames_sent=self.frames_sent,
            commands_received=self.commands_received,
            commands_unsupported=self.commands_unsupported,
            unsigned_rejected=self.unsigned_rejected,
            bad_signature_rejected=self.bad_signature_rejected,
            handler_errors=self.handler_errors,
            max_flown_speed_m_s=self.max_flown_speed,
            final_position_ned_m=final_position_ned_m,
        )
