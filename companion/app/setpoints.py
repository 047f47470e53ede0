"""What the companion commands: the current trajectory, the next one, and the setpoint at "now".

The setpoint stream samples :class:`Commanded` at a fixed rate and never waits on a solve; the
replan loop hands it a new trajectory (to take over at its own start time); the failsafes brake to
a hover. A setpoint is never NaN, never outside the search-area box and never outside the
altitude bounds (``vehicle.min_altitude_m`` .. ``max_altitude_m``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from companion.config import Config
from companion.maths.trajectory import Trajectory
from companion.mavlink.events import Setpoint
from companion.planning import brake_trajectory
from companion.search.tracking import VehicleTrack


class Commanded:
    """The trajectory being streamed and the one queued to take over."""

    def __init__(self, cfg: Config, track: VehicleTrack, clock: Callable[[], float],
                 altitude_m: float) -> None:
        self.cfg = cfg
        self.track = track
        self.now = clock
        self.altitude_m = altitude_m
        self.current: Trajectory | None = None
        self.pending: Trajectory | None = None
        self.clamped = 0  # setpoints moved back into the area box
        self.replaced = 0  # non-finite samples replaced by a brake

    def set(self, traj: Trajectory | None) -> None:
        """Stream ``traj`` from now on (None: nothing to stream)."""
        self.current = traj
        self.pending = None

    def queue(self, traj: Trajectory) -> None:
        """Stream ``traj`` from its start time, or at once if that has come."""
        if traj.t0_s > self.now():
            self.pending = traj
        else:
            self.set(traj)

    def latest(self) -> Trajectory | None:
        """The plan the next one continues from."""
        return self.pending or self.current

    def _active(self, t: float) -> Trajectory | None:
        return self.pending if self.pending is not None and t >= self.pending.t0_s else self.current

    def clamp_ne(self, p: np.ndarray) -> np.ndarray:
        a = self.cfg.area
        return np.array([np.clip(p[0], a.north_min_m, a.north_max_m),
                         np.clip(p[1], a.east_min_m, a.east_max_m)])

    def clamp_down(self, down_m: float) -> float:
        """``down_m`` within the altitude bounds (NED: down = -altitude)."""
        lo, hi = self.cfg.vehicle.altitude_bounds_m
        return float(np.clip(down_m, -hi, -lo))

    def altitude_at(self, t: float) -> float:
        """The commanded altitude at ``t`` (the plan's, within the bounds; the search altitude
        before any plan)."""
        traj = self._active(t)
        if traj is None:
            return self.altitude_m
        return -self.clamp_down(traj.vertical(t)[0])

    def _brake_from(self, t: float, p: np.ndarray, v: np.ndarray) -> None:
        vc = self.cfg
        self.set(brake_trajectory(self.clamp_ne(p), v, t, vc.vehicle.max_accel_m_s2, vc.planner.order,
                                  -self.altitude_at(t)))

    def hold_here(self) -> None:
        """Brake from the commanded (or measured) state to a hover, inside the area."""
        t = self.now()
        self._brake_from(t, *self.state_at(t))

    def hold_commanded(self) -> None:
        """Brake from the setpoint being streamed now to a hover (no measured state needed)."""
        t = self.now()
        traj = self._active(t)
        if traj is None:
            self.hold_here()
            return
        s = traj.sample(t)
        p, v = s.position_ne_m, s.velocity_ne_m_s
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            self.hold_here()
            return
        self._brake_from(t, p, v)

    def state_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The state a new plan starts from: the commanded one while tracking is good, else the
        measured one (extrapolated)."""
        measured = self.track.at(t) or self.track.last
        traj = self._active(t)
        if traj is not None:
            s = traj.sample(t)
            if measured is None:
                return s.position_ne_m, s.velocity_ne_m_s
            err = math.hypot(s.position_ne_m[0] - measured.north_m, s.position_ne_m[1] - measured.east_m)
            if err <= self.cfg.mission.max_tracking_error_m:
                return s.position_ne_m, s.velocity_ne_m_s
        if measured is None:
            return np.zeros(2), np.zeros(2)
        return np.array([measured.north_m, measured.east_m]), np.array([measured.vn_m_s, measured.ve_m_s])

    def setpoint(self, t: float) -> Setpoint | None:
        """The setpoint at mission time ``t``: finite, inside the area box; None if no plan."""
        pending = self.pending
        if pending is not None and t >= pending.t0_s:
            self.set(pending)
        traj = self.current
        if traj is None:
            return None
        s = traj.sample(t)
        p, v, a = s.position_ne_m, s.velocity_ne_m_s, s.accel_ne_m_s2
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))):
            self.replaced += 1
            self.hold_here()
            return self.setpoint(t)
        pc = self.clamp_ne(p)
        if not np.array_equal(pc, p):
            self.clamped += 1
            v = np.where(pc == p, v, 0.0)
            a = np.where(pc == p, a, 0.0)
        down, vd, ad = float(s.down_m), float(s.vd_m_s), float(s.ad_m_s2)
        dc = self.clamp_down(down)
        if not (math.isfinite(vd) and math.isfinite(ad)) or dc != down:
            if dc != down:
                self.clamped += 1
            down, vd, ad = dc, 0.0, 0.0
        return Setpoint(north_m=float(pc[0]), east_m=float(pc[1]), down_m=down,
                        vn_m_s=float(v[0]), ve_m_s=float(v[1]), vd_m_s=vd,
                        an_m_s2=float(a[0]), ae_m_s2=float(a[1]), ad_m_s2=ad)
