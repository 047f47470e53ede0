"""The vehicle's recent position track, to pair each beacon measurement with where it was taken.

A measurement is stamped on arrival; the vehicle position at that instant is interpolated
linearly between the two position reports around it (or extrapolated with the last velocity
for at most ``max_extrapolation_s``). Bounded: only the last ``maxlen`` reports are kept.
Times are the receiver's clock (wall clock live, the tlog stamp in a replay), so the same
pairing happens live and in replay.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class TrackPoint:
    time_s: float
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0


class VehicleTrack:
    """Bounded, time-ordered position reports with interpolation."""

    def __init__(self, maxlen: int = 2000, max_extrapolation_s: float = 0.5) -> None:
        if maxlen < 2:
            raise ValueError(f"maxlen must be >= 2, got {maxlen}")
        self._pts: deque[TrackPoint] = deque(maxlen=maxlen)
        self._times: deque[float] = deque(maxlen=maxlen)
        self.max_extrapolation_s = max_extrapolation_s
        self.out_of_order = 0

    def __len__(self) -> int:
        return len(self._pts)

    @property
    def last(self) -> TrackPoint | None:
        return self._pts[-1] if self._pts else None

    def add(self, p: TrackPoint) -> bool:
        """Append a report; reports older than the newest one (reordered packets) are dropped."""
        values = (p.time_s, p.north_m, p.east_m, p.down_m, p.vn_m_s, p.ve_m_s, p.vd_m_s)
        if not all(math.isfinite(v) for v in values):
            return False
        if self._times and p.time_s < self._times[-1]:
            self.out_of_order += 1
            return False
        self._pts.append(p)
        self._times.append(p.time_s)
        return True

    def clear(self) -> None:
        self._pts.clear()
        self._times.clear()

    def at(self, t_s: float) -> TrackPoint | None:
        """Position at ``t_s``: interpolated inside the track, extrapolated briefly past its end.

        None when the track is empty, ``t_s`` is before its start, or too far past its end.
        """
        if not self._pts:
            return None
        times = self._times
        if t_s >= times[-1]:
            last = self._pts[-1]
            dt = t_s - last.time_s
            if dt > self.max_extrapolation_s:
                return None
            return TrackPoint(t_s, last.north_m + last.vn_m_s * dt, last.east_m + last.ve_m_s * dt,
                              last.down_m + last.vd_m_s * dt, last.vn_m_s, last.ve_m_s, last.vd_m_s)
        if t_s < times[0]:
            return None
        i = bisect.bisect_right(times, t_s)
        a, b = self._pts[i - 1], self._pts[i]
        span = b.time_s - a.time_s
        w = 0.0 if span <= 0 else (t_s - a.time_s) / span

        def lerp(x: float, y: float) -> float:
            return x + w * (y - x)

        return TrackPoint(t_s, lerp(a.north_m, b.north_m), lerp(a.east_m, b.east_m), lerp(a.down_m, b.down_m),
                          lerp(a.vn_m_s, b.vn_m_s), lerp(a.ve_m_s, b.ve_m_s), lerp(a.vd_m_s, b.vd_m_s))
