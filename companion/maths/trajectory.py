"""The Trajectory value: a 2-D Bernstein polynomial on [t0, tf] at an altitude.

Planned trajectories are immutable values handed from the planner to the setpoint streamer.
Horizontal axes are (north, east) in local NED metres (the paper's (x, y)); the altitude is
``down_m`` (negative up), reached from ``climb_from_down_m`` (when given) by a smooth climb or
descent on [``climb_t0_s``, ``climb_t1_s``]: down(τ) = from + (down_m − from)(3τ² − 2τ³), whose
speed and acceleration peak at 1.5 |Δ| / D and 6 |Δ| / D² for a duration D
(:func:`climb_duration_s` picks D within the vehicle's limits).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.maths import bernstein
from companion.maths.bernstein import FloatArray


@dataclass(frozen=True, slots=True)
class TrajectorySample:
    """Position, velocity and acceleration at one time (local NED, SI units)."""

    time_s: float
    position_ne_m: FloatArray
    velocity_ne_m_s: FloatArray
    accel_ne_m_s2: FloatArray
    down_m: float
    vd_m_s: float = 0.0
    ad_m_s2: float = 0.0


@dataclass(frozen=True, slots=True, eq=False)
class Trajectory:
    """Bernstein polynomial with control points ``(m+1, 2)`` (north, east) on ``[t0_s, tf_s]``.

    Sampling before ``t0_s`` returns the start; after ``tf_s`` it holds the end point with
    zero velocity and acceleration (a plan that runs out never extrapolates).
    """

    control_points: FloatArray
    t0_s: float
    tf_s: float
    down_m: float = 0.0
    climb_from_down_m: float | None = None
    climb_t0_s: float = 0.0
    climb_t1_s: float = 0.0
    _vel_cp: FloatArray = field(init=False, repr=False, compare=False)
    _acc_cp: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        cp = np.array(self.control_points, dtype=float)
        if cp.ndim != 2 or cp.shape[1] != 2 or cp.shape[0] < 3:
            raise ValueError(f"control points must have shape (m+1, 2) with m >= 2, got {cp.shape}")
        if not np.all(np.isfinite(cp)):
            raise ValueError("control points must be finite")
        if not (np.isfinite(self.t0_s) and np.isfinite(self.tf_s) and self.tf_s > self.t0_s):
            raise ValueError(f"need finite t0 < tf, got [{self.t0_s}, {self.tf_s}]")
        if not np.isfinite(self.down_m):
            raise ValueError("down_m must be finite")
        if self.climb_from_down_m is not None and not (
                np.isfinite(self.climb_from_down_m) and np.isfinite(self.climb_t0_s)
                and np.isfinite(self.climb_t1_s) and self.climb_t1_s > self.climb_t0_s):
            raise ValueError("a climb needs a finite start altitude and finite t0 < t1, got "
                             f"{self.climb_from_down_m} on [{self.climb_t0_s}, {self.climb_t1_s}]")
        cp.setflags(write=False)
        horizon = self.tf_s - self.t0_s
        vel = bernstein.derivative(cp, 0.0, horizon)
        acc = bernstein.derivative(vel, 0.0, horizon)
        vel.setflags(write=False)
        acc.setflags(write=False)
        object.__setattr__(self, "control_points", cp)
        object.__setattr__(self, "_vel_cp", vel)
        object.__setattr__(self, "_acc_cp", acc)

    @property
    def order(self) -> int:
        return int(self.control_points.shape[0] - 1)

    @property
    def duration_s(self) -> float:
        return self.tf_s - self.t0_s

    @property
    def start(self) -> FloatArray:
        return self.control_points[0]

    @property
    def end(self) -> FloatArray:
        return self.control_points[-1]

    def vertical(self, t_s: float) -> tuple[float, float, float]:
        """(down, vertical speed, vertical acceleration) at ``t_s``: the climb, then ``down_m``."""
        start = self.climb_from_down_m
        if start is None or t_s >= self.climb_t1_s:
            return self.down_m, 0.0, 0.0
        if t_s <= self.climb_t0_s:
            return start, 0.0, 0.0
        d = self.climb_t1_s - self.climb_t0_s
        tau = (t_s - self.climb_t0_s) / d
        delta = self.down_m - start
        return (start + delta * tau * tau * (3.0 - 2.0 * tau), delta * 6.0 * tau * (1.0 - tau) / d,
                delta * (6.0 - 12.0 * tau) / (d * d))

    def sample(self, t_s: float) -> TrajectorySample:
        """Position, velocity and acceleration at time ``t_s`` (clamped to the interval)."""
        if not np.isfinite(t_s):
            raise ValueError(f"sample time must be finite, got {t_s}")
        down, vd, ad = self.vertical(t_s)
        if t_s >= self.tf_s:
            zero = np.zeros(2)
            return TrajectorySample(t_s, self.end.copy(), zero, zero.copy(), down, vd, ad)
        tau = max(0.0, (t_s - self.t0_s) / self.duration_s)
        p = bernstein.de_casteljau(self.control_points, tau)
        v = bernstein.de_casteljau(self._vel_cp, tau)
        a = bernstein.de_casteljau(self._acc_cp, tau)
        if t_s < self.t0_s:
            v = np.zeros(2)
            a = np.zeros(2)
        return TrajectorySample(t_s, np.asarray(p), np.asarray(v), np.asarray(a), down, vd, ad)

    def positions(self, times_s: FloatArray) -> FloatArray:
        """Positions ``(len(times), 2)`` at many times inside the interval (vectorised)."""
        t = np.clip(np.asarray(times_s, dtype=float), self.t0_s, self.tf_s)
        return bernstein.evaluate(self.control_points, t, self.t0_s, self.tf_s)

    def velocities(self, times_s: FloatArray) -> FloatArray:
        """Velocities ``(len(times), 2)``; zero outside the interval, as in :meth:`sample`."""
        return self._held(self._vel_cp, times_s)

    def accelerations(self, times_s: FloatArray) -> FloatArray:
        """Accelerations ``(len(times), 2)``; zero outside the interval, as in :meth:`sample`."""
        return self._held(self._acc_cp, times_s)

    def _held(self, cp: FloatArray, times_s: FloatArray) -> FloatArray:
        raw = np.atleast_1d(np.asarray(times_s, dtype=float))
        t = np.clip(raw, self.t0_s, self.tf_s)
        out = bernstein.evaluate(cp, t, self.t0_s, self.tf_s)
        outside = (raw < self.t0_s) | (raw > self.tf_s)
        return np.where(outside[:, None], 0.0, out)

    def split_at(self, t_s: float) -> Trajectory:
        """The part of this trajectory from ``t_s`` to ``tf_s`` as a Trajectory of the same order.

        Exact subdivision by de Casteljau: the right-hand control points are the last entries
        of each de Casteljau row. Used to warm-start the next plan.
        """
        if not self.t0_s <= t_s < self.tf_s:
            raise ValueError(f"split time {t_s} outside [{self.t0_s}, {self.tf_s})")
        tau = (t_s - self.t0_s) / self.duration_s
        rows = list(self.control_points)
        right = [rows[-1]]
        while len(rows) > 1:
            rows = [(1 - tau) * a + tau * b for a, b in zip(rows[:-1], rows[1:], strict=True)]
            right.append(rows[-1])
        cp = np.array(right[::-1])
        return Trajectory(cp, t_s, self.tf_s, self.down_m, self.climb_from_down_m, self.climb_t0_s,
                          self.climb_t1_s)

    def with_climb(self, from_down_m: float, max_speed_m_s: float, max_accel_m_s2: float) -> Trajectory:
        """This trajectory reaching ``down_m`` from ``from_down_m`` by a climb that starts at
        ``t0_s`` and keeps within the vertical limits (itself when the two are the same)."""
        delta = abs(self.down_m - from_down_m)
        if delta < 1e-6:
            return self
        d = climb_duration_s(delta, max_speed_m_s, max_accel_m_s2)
        return Trajectory(self.control_points, self.t0_s, self.tf_s, self.down_m, float(from_down_m),
                          self.t0_s, self.t0_s + d)


def climb_duration_s(delta_m: float, max_speed_m_s: float, max_accel_m_s2: float) -> float:
    """The shortest duration of the smooth climb over ``delta_m`` within the speed and
    acceleration limits: max(1.5 |Δ| / v, sqrt(6 |Δ| / a))."""
    delta = abs(delta_m)
    return max(1.5 * delta / max_speed_m_s, float(np.sqrt(6.0 * delta / max_accel_m_s2)), 1e-3)


def hover(position_ne_m: FloatArray, t0_s: float, duration_s: float, down_m: float,
          order: int = 2) -> Trajectory:
    """A trajectory that stays at one point (all control points equal)."""
    cp = np.repeat(np.asarray(position_ne_m, dtype=float)[None, :], order + 1, axis=0)
    return Trajectory(cp, t0_s, t0_s + duration_s, down_m)
