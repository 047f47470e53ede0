"""The planner's last fallback: a brake to a hover within the acceleration limit."""

from __future__ import annotations

import numpy as np

from companion.maths.bernstein import FloatArray
from companion.maths.trajectory import Trajectory

__all__ = ["brake_trajectory"]


def brake_trajectory(p0: FloatArray, v0: FloatArray, t_start_s: float, a_max: float, order: int,
                     down_m: float) -> Trajectory:
    """Brake from velocity v0 to a hover, within a_max (control points: p0, c1, c1, ..., c1).

    Velocity control points are v0, 0, ..., 0 and acceleration ones -(m-1) v0 / T, 0, ...,
    so T = max(1, (m-1)|v0| / a_max) respects the acceleration limit (convex hull).
    """
    p0 = np.asarray(p0, dtype=float)
    v0 = np.asarray(v0, dtype=float)
    if not (np.all(np.isfinite(p0)) and np.all(np.isfinite(v0))):
        raise ValueError("cannot brake from a non-finite state")
    T = max(1.0, (order - 1) * float(np.hypot(*v0)) / a_max)
    c1 = p0 + v0 * T / order
    cp = np.vstack([p0, np.repeat(c1[None, :], order, axis=0)])
    return Trajectory(cp, t_start_s, t_start_s + T, down_m)
