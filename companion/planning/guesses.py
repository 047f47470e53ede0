"""Initial guesses for the planner's NLP: the rest of the previous plan, a line, or a loop.

A guess is x = [T, c_2..c_m north, c_2..c_m east] (see :mod:`companion.planning.nlp`); Ipopt
starts from it. Each guess avoids a stationary point of the cost that Ipopt would not leave.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.config import Config
from companion.maths import density
from companion.maths.bernstein import FloatArray
from companion.maths.trajectory import Trajectory
from companion.planning.request import PlanRequest

__all__ = ["InitialGuess"]


@dataclass(frozen=True, slots=True, kw_only=True)
class InitialGuess:
    """Chooses and builds the initial guess of one replan (call it with the request and start).

    ``m`` the plan's order, ``domain_n``/``domain_e`` the density's, ``var_goal`` the planner's
    variance goal (m²), ``discriminate_w`` the weight of the discrimination terms (0: off).
    """

    cfg: Config
    m: int
    v_max: float
    faithful: bool
    domain_n: tuple[float, float]
    domain_e: tuple[float, float]
    var_goal: float
    discriminate_w: float

    def __call__(self, req: PlanRequest, p0: FloatArray, v0: FloatArray) -> tuple[np.ndarray, str]:
        """The guess and its kind: "warm" (the rest of the previous plan), "reseed", "loop" or "cold"."""
        m = self.m
        pc = self.cfg.planner
        prev = req.previous
        if prev is not None and prev.t0_s <= req.t_start_s < prev.tf_s - 1e-3 and prev.order == m:
            rest = prev.split_at(req.t_start_s)
            end = rest.end
            if not self.faithful and self.stale(end, req):
                return self.line(p0, v0, req), "reseed"
            if not self.faithful and self.parked(rest, req):
                return self.loop(p0, v0, req), "loop"
            T0 = float(np.clip(rest.duration_s, pc.min_horizon_s, pc.max_horizon_s))
            free = rest.control_points[2:]
            return np.concatenate([[T0], free[:, 0], free[:, 1]]), "warm"
        if not self.faithful and not req.explore and float(np.hypot(*v0)) < 0.25 * self.v_max \
                and self.short_of_goal(p0, req):
            # no previous plan left (a hover of exactly one replan period ends now): the line
            # guess would start a hover again, so the loop is offered here too
            return self.loop(p0, v0, req), "loop"
        return self.line(p0, v0, req), "cold"

    def parked(self, rest: Trajectory, req: PlanRequest) -> bool:
        """The warm start hovers over the estimate while the estimate is still too uncertain.

        Hovering right over the target is a stationary point of every cost term (a range taken
        from above carries no horizontal information, and any small move gains only to second
        order), so a warm start there never leaves; a loop around the estimate is offered
        instead and the solver decides whether it pays.
        """
        if self.v_max * 0.25 < float(np.max(np.linalg.norm(rest.control_points - rest.start, axis=1))):
            return False
        return self.short_of_goal(rest.start, req)

    def short_of_goal(self, position: FloatArray, req: PlanRequest) -> bool:
        """Within r_t of the estimate, and its variance still above the planner's goal."""
        offset = np.asarray(position, dtype=float) - np.asarray(req.estimate_ne_m, dtype=float)
        near = float(np.hypot(*offset)) < self.cfg.termination.radius_m
        info = np.asarray(req.information, dtype=float)
        det = float(np.linalg.det(info))
        var = float(np.trace(info)) / det if det > 0 else math.inf
        return near and var > self.var_goal

    def loop(self, p0: FloatArray, v0: FloatArray, req: PlanRequest) -> np.ndarray:
        """Control points on a circle of radius ~ the altitude around the estimate, ending on it."""
        m = self.m
        pc = self.cfg.planner
        centre = np.asarray(req.estimate_ne_m, dtype=float)
        radius = max(2.0, 0.5 * req.altitude_m)
        T0 = float(np.clip(2 * math.pi * radius / self.v_max + 2.0, pc.min_horizon_s, pc.max_horizon_s))
        start = math.atan2(p0[1] - centre[1], p0[0] - centre[0]) if np.hypot(*(p0 - centre)) > 0.1 else 0.0
        angles = start + np.linspace(0.0, 2 * math.pi, m - 1, endpoint=False)[1:]
        ring = centre[None, :] + radius * np.column_stack([np.cos(angles), np.sin(angles)])
        free = np.vstack([ring, centre[None, :]])  # c_2 .. c_m
        area = self.cfg.area
        free[:, 0] = np.clip(free[:, 0], area.north_min_m, area.north_max_m)
        free[:, 1] = np.clip(free[:, 1], area.east_min_m, area.east_max_m)
        return np.concatenate([[T0], free[:, 0], free[:, 1]])

    def stale(self, end: FloatArray, req: PlanRequest) -> bool:
        """The warm start ends on a stale bump of the density (an axis far below its peak)."""
        dp = np.asarray(req.density_params)
        for axis, dom in ((0, self.domain_n), (1, self.domain_e)):
            peak = float(np.max(dp[axis]))
            if peak <= 0:
                continue
            val = float(density.pdf_symbolic(dp[axis], float(end[axis]), *dom))
            if val < 0.25 * peak:
                return True
        return False

    def line(self, p0: FloatArray, v0: FloatArray, req: PlanRequest) -> np.ndarray:
        """A straight leg to the estimate (clipped to the area), T = 1.3 × the time at v_max + 2 s.

Straight on (or north) instead when the estimate is where the vehicle is; bent slightly
towards the first of the pair on a first leg with a pair to tell apart."""
        m = self.m
        pc = self.cfg.planner
        target = np.asarray(req.estimate_ne_m, dtype=float)
        area = self.cfg.area
        target = np.array([np.clip(target[0], area.north_min_m, area.north_max_m),
                           np.clip(target[1], area.east_min_m, area.east_max_m)])
        dist = float(np.hypot(*(target - p0)))
        if dist < 1.0:
            # the estimate is where we are (a first fix): every cost term is stationary at a
            # path that stays put, so start from a straight leg on (or north) instead
            d = v0 if float(np.hypot(*v0)) > 0.1 else np.array([1.0, 0.0])
            target = p0 + d / float(np.hypot(*d)) * self.v_max * pc.min_horizon_s
            dist = float(np.hypot(*(target - p0)))
        T0 = float(np.clip(dist / self.v_max * 1.3 + 2.0, pc.min_horizon_s, pc.max_horizon_s))
        c1 = p0 + v0 * T0 / m
        s = np.linspace(0.0, 1.0, m)[1:]
        free = c1[None, :] + s[:, None] * (target - c1)[None, :]
        if req.explore and req.explore_pair_ne is not None and self.discriminate_w > 0:
            # a straight leg is a saddle of the discrimination term (left and right mirror each
            # other): start from a slight bend towards the first of the pair
            side = np.asarray(req.explore_pair_ne, dtype=float)[0] - p0
            chord = (target - p0) / dist
            lateral = side - float(side @ chord) * chord
            norm = float(np.hypot(*lateral))
            if norm > 1e-6:
                free = free + (0.5 * np.sin(np.pi * s))[:, None] * (lateral / norm)[None, :]
        return np.concatenate([[T0], free[:, 0], free[:, 1]])
