"""The Trajectory value: a 2-D Bernstein polynomial on [t0, tf] at a fixed altitude.

Planned trajectories are immutable values handed from the planner to the setpoint streamer.
Horizontal axes are (north, east) in local NED metres (the paper's (x, y)); altitude is held
at ``down_m`` (negative up).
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

    def sample(self, t_s: float) -> TrajectorySample:
        """Position, velocity and acceleration at time ``t_s`` (clamped to the interval)."""
        if not np.isfinite(t_s):
            raise ValueError(f"sample time must be finite, got {t_s}")
        if t_s >= self.tf_s:
            zero = np.zeros(2)
            return TrajectorySample(t_s, self.end.copy(), zero, zero.copy(), self.down_m)
        tau = max(0.0, (t_s - self.t0_s) / self.duration_s)
        p = bernstein.de_casteljau(self.control_points, tau)
        v = bernstein.de_casteljau(self._vel_cp, tau)
        a = bernstein.de_casteljau(self._acc_cp, tau)
        if t_s < self.t0_s:
            v = np.zeros(2)
            a = np.zeros(2)
        return TrajectorySample(t_s, np.asarray(p), np.asarray(v), np.asarray(a), self.down_m)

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
        return Trajectory(cp, t_s, self.tf_s, self.down_m)


def hover(position_ne_m: FloatArray, t0_s: float, duration_s: float, down_m: float,
          order: int = 2) -> Trajectory:
    """A trajectory that stays at one point (all control points equal)."""
    cp = np.repeat(np.asarray(position_ne_m, dtype=float)[None, :], order + 1, axis=0)
    return Trajectory(cp, t0_s, t0_s + duration_s, down_m)
