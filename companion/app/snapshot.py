"""A read-only snapshot of a running :class:`~companion.app.mission.Mission` as plain JSON-able data.

What the operator's page (:mod:`companion.app.web`) draws: the search area and obstacles, the
vehicle's path and position, the setpoint being streamed and the plan it is sampled from, each beacon's
estimate with its 1-σ ellipse, the target density, the supervisor's state, link health and the
replans. Only dicts, lists, strings, bools, ints and finite floats (a non-finite value becomes
``None``), local NED metres with north first, seconds of mission time.

It only reads the mission: nothing here changes a counter, a queue or a trajectory (the
commanded trajectory is sampled, never advanced: :meth:`Commanded.setpoint` would switch to the
pending plan, the streamer's job). The web server calls :meth:`Snapshotter.take` from its own
task a few times a second, the density about once a second, so the cost stays off the setpoint
stream's path; everything is O(path length) at most, a few milliseconds on a companion board.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.estimation import Estimate
from companion.maths import bernstein
from companion.maths.trajectory import Trajectory

if TYPE_CHECKING:
    from companion.app.mission import Mission

__all__ = ["Snapshotter", "sigma_ellipse_ne"]

MAX_PATH_POINTS = 2000  # longer paths are thinned for the page (every k-th point, the last kept)
MAX_TRAIL_POINTS = 600  # the estimates' trail likewise
PLAN_SAMPLES = 40  # points of the plan being flown (start to end) drawn as a polyline
DENSITY_SAMPLES = 64  # per axis; the page draws the product f_n(n) f_e(e) as an image
ELLIPSE_POINTS = 64
SOLVE_HISTORY = 30  # the last solve times shown as a sparkline
FRAME_RATE_WINDOW_S = 2.0  # frames/s is averaged over about this long


def sigma_ellipse_ne(north_m: float, east_m: float, cov: np.ndarray, n: int = ELLIPSE_POINTS) -> np.ndarray:
    """The 1-σ ellipse {p : (p - μ)ᵀ Σ⁻¹ (p - μ) = 1} of a 2-D Gaussian as a closed ring ``(n+1, 2)``
    of (north, east) points, counter-clockwise seen with east to the right and north up (the
    right-hand rule of GeoJSON, RFC 7946 §3.1.6), first point repeated last.

    With Σ = V diag(λ) Vᵀ (eigh), p(θ) = μ + V diag(√λ) (cos θ, sin θ); a negative eigenvalue
    (rounding) counts as 0, so a degenerate covariance gives a segment, never NaN.
    """
    c = np.asarray(cov, dtype=float).reshape(2, 2)
    c = 0.5 * (c + c.T)
    lam, vec = np.linalg.eigh(c)
    axes = np.sqrt(np.clip(lam, 0.0, None))
    theta = np.linspace(0.0, 2.0 * math.pi, n + 1)
    unit = np.vstack([np.cos(theta), np.sin(theta)])  # (2, n+1)
    pts = (vec @ (axes[:, None] * unit)).T + np.array([north_m, east_m])
    # orientation: the shoelace sum over (x, y) = (east, north) is > 0 for counter-clockwise
    x, y = pts[:, 1], pts[:, 0]
    if float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1])) < 0.0:
        pts = pts[::-1].copy()
    pts[-1] = pts[0]
    return pts


def ellipse_axes(cov: np.ndarray) -> dict[str, float]:
    """Semi-axes (1 σ) of the covariance and the bearing of the major one (degrees from north
    towards east, in [0, 180))."""
    lam, vec = np.linalg.eigh(0.5 * (np.asarray(cov, dtype=float) + np.asarray(cov, dtype=float).T))
    major = vec[:, 1]
    bearing = math.degrees(math.atan2(float(major[1]), float(major[0]))) % 180.0
    return {"major_m": math.sqrt(max(float(lam[1]), 0.0)), "minor_m": math.sqrt(max(float(lam[0]), 0.0)),
            "major_bearing_deg": bearing}


def _finite(x: float | None, digits: int | None = None) -> float | None:
    if x is None:
        return None
    v = float(x)
    if not math.isfinite(v):
        return None
    return v if digits is None else round(v, digits)


def _thin(points: list[list[float]], limit: int) -> list[list[float]]:
    """At most about ``limit`` points, evenly strided, always keeping the last (the newest)."""
    if len(points) <= limit:
        return points
    k = math.ceil(len(points) / limit)
    out = points[::k]
    if out[-1] is not points[-1]:
        out.append(points[-1])
    return out


def _stats_ms(values_s: Sequence[float]) -> dict[str, float] | None:
    if not values_s:
        return None
    a = np.asarray(values_s, dtype=float) * 1e3
    return {"last": float(a[-1]), "median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "max": float(a.max())}


class Snapshotter:
    """Takes snapshots of one mission; keeps what it converted before (the path, the trail) so
    that each snapshot converts only what is new, and the density for ``density_period_s``."""

    def __init__(self, mission: Mission, *, density_period_s: float = 1.0) -> None:
        self.m = mission
        self.density_period_s = density_period_s
        self.path: list[list[float]] = []  # (north, east) rounded to cm
        self._path_seen = (-1, 0)  # (generation, rows) of the mission's series converted
        self._trail: list[list[float]] = []
        self._trail_seen = (-1, 0)
        self._density: dict[str, Any] | None = None
        self._density_t: float | None = None
        self._density_n = -1
        self._frames: list[tuple[float, int]] = []  # (mission time, endpoint frames) for frames/s
        self._beacon_of: dict[int, tuple[Estimate, dict[str, Any]]] = {}  # each beacon's last, converted
        self._plan_of: tuple[Trajectory, list[list[float]]] | None = None  # the active plan, sampled
        self._solves_of: tuple[int, dict[str, Any]] | None = None  # (solves seen, their figures)
        self.taken = 0
        self._area = self._area_dict()

    # ------------------------------------------------------------------ the parts

    def _area_dict(self) -> dict[str, Any]:
        a = self.m.cfg.area
        return {"north_min_m": a.north_min_m, "north_max_m": a.north_max_m, "east_min_m": a.east_min_m,
                "east_max_m": a.east_max_m, "safe_distance_m": a.safe_distance_m,
                "obstacles": [{"north_m": o.north_m, "east_m": o.east_m, "radius_m": o.radius_m}
                              for o in a.obstacles]}

    def _path_points(self) -> list[list[float]]:
        src = self.m.path  # appended by the mission at 2 Hz; rewritten only when it thins
        gen, seen = self._path_seen
        if gen != src.generation:
            self.path, seen = [], 0
        for _t, n, e in src.kept[seen:]:
            self.path.append([round(n, 2), round(e, 2)])
        self._path_seen = (src.generation, len(src.kept))
        return _thin(self.path, MAX_PATH_POINTS)

    def _trail_points(self) -> list[list[float]]:
        src = self.m.estimates
        gen, seen = self._trail_seen
        if gen != src.generation:
            self._trail, seen = [], 0
        for _t, n, e, _s in src.kept[seen:]:
            self._trail.append([round(n, 3), round(e, 3)])
        self._trail_seen = (src.generation, len(src.kept))
        return _thin(self._trail, MAX_TRAIL_POINTS)

    def _vehicle(self) -> dict[str, Any] | None:
        p = self.m.track.last
        if p is None:
            return None
        return {"t_s": _finite(p.time_s, 3), "north_m": _finite(p.north_m, 3), "east_m": _finite(p.east_m, 3),
                "down_m": _finite(p.down_m, 3), "vn_m_s": _finite(p.vn_m_s, 3),
                "ve_m_s": _finite(p.ve_m_s, 3), "speed_m_s": _finite(math.hypot(p.vn_m_s, p.ve_m_s), 3)}

    def _active(self, t: float) -> Trajectory | None:
        """The trajectory the streamer samples at ``t`` (the pending one once its start came)."""
        c = self.m.commanded
        pending, current = c.pending, c.current
        return pending if pending is not None and t >= pending.t0_s else current

    def _setpoint_and_plan(self, t: float) -> tuple[dict[str, Any] | None, list[list[float]]]:
        traj = self._active(t)
        if traj is None:
            return None, []
        s = traj.sample(t)
        p = self.m.commanded.clamp_ne(s.position_ne_m)  # what the streamer sends: inside the box
        setpoint = {"north_m": _finite(p[0], 3), "east_m": _finite(p[1], 3), "down_m": _finite(s.down_m, 3),
                    "vn_m_s": _finite(s.velocity_ne_m_s[0], 3), "ve_m_s": _finite(s.velocity_ne_m_s[1], 3),
                    "streaming": bool(self.m.streaming)}
        return setpoint, self._plan(traj)

    def _plan(self, traj: Trajectory) -> list[list[float]]:
        """The whole active trajectory, start to end, as a polyline: sampled once per plan (a
        new one comes with each replan), so that it changes on the page only when the plan does."""
        if self._plan_of is not None and self._plan_of[0] is traj:
            return self._plan_of[1]
        plan: list[list[float]] = []
        if traj.tf_s > traj.t0_s:
            ts = np.linspace(traj.t0_s, traj.tf_s, PLAN_SAMPLES)
            pts = bernstein.evaluate(traj.control_points, ts, traj.t0_s, traj.tf_s)
            if np.all(np.isfinite(pts)):
                plan = np.round(pts, 2).tolist()
        self._plan_of = (traj, plan)
        return plan

    def _beacon(self, beacon_id: int, est: Estimate) -> dict[str, Any]:
        """A beacon's estimate, its ellipse and lat/lon; converted once per estimate (a new one
        comes with each accepted measurement, 2 Hz a beacon, and the snapshots come faster)."""
        done = self._beacon_of.get(beacon_id)
        if done is not None and done[0] is est:
            return done[1]
        cov = np.asarray(est.cov, dtype=float)
        finite = bool(np.all(np.isfinite(cov)))
        ring = sigma_ellipse_ne(est.north_m, est.east_m, cov) if finite else None
        lat, lon = self.m.latlon(est.north_m, est.east_m)
        out = {
            "id": beacon_id,
            "north_m": _finite(est.north_m), "east_m": _finite(est.east_m), "sigma_m": _finite(est.sigma_m),
            "cov": [[_finite(cov[0, 0]), _finite(cov[0, 1])], [_finite(cov[1, 0]), _finite(cov[1, 1])]],
            "axes": ellipse_axes(cov) if finite else None,
            "ellipse": [] if ring is None else np.round(ring, 4).tolist(),
            "lat": lat, "lon": lon,
            "n_measurements": est.n_measurements, "converged": est.converged, "ambiguous": est.ambiguous,
            "alternative_ne": None if est.alternative_ne is None else [float(x) for x in est.alternative_ne],
            "rejected": est.rejected, "t_s": _finite(est.time_s, 3),
        }
        self._beacon_of[beacon_id] = (est, out)
        return out

    def _beacons(self, t: float) -> list[dict[str, Any]]:
        """Every beacon with an estimate, by id: the estimate (:meth:`_beacon`) and where its
        search stands: ``localized`` and ``localized_at_s`` (mission time), ``silent`` (given up
        as silent for ``beacon.silence_timeout_s``), ``focus`` (the beacon being planned for)."""
        s = self.m.search
        out = []
        for st in s.states(t):
            if st.estimate is None:
                continue
            # one beacon: the mission's own verdict (MultiSearch marks only several beacons)
            at = self.m.localized_at if s.single else st.localized_at_s
            out.append({**self._beacon(st.beacon_id, st.estimate), "localized": at is not None,
                        "localized_at_s": _finite(at, 2), "silent": st.silent and at is None,
                        "focus": st.beacon_id == s.focus_id})
        return out

    def _density_dict(self, t: float) -> dict[str, Any] | None:
        """The target density (per-axis marginals on the planner's domain), about once a second:
        recomputed only when the period passed and new estimates came."""
        h = self.m.search.history
        fresh = self._density_t is not None and t - self._density_t < self.density_period_s
        if self._density is not None and (fresh or len(h) == self._density_n):
            return self._density
        d = h.density()
        gn = np.linspace(d.north.lo_m, d.north.hi_m, DENSITY_SAMPLES)
        ge = np.linspace(d.east.lo_m, d.east.hi_m, DENSITY_SAMPLES)
        fn, fe = d.north.pdf(gn), d.east.pdf(ge)
        if not (np.all(np.isfinite(fn)) and np.all(np.isfinite(fe))):
            return self._density
        self._density = {"north_m": [d.north.lo_m, d.north.hi_m], "east_m": [d.east.lo_m, d.east.hi_m],
                         "f_north": np.round(np.clip(fn, 0.0, None), 6).tolist(),
                         "f_east": np.round(np.clip(fe, 0.0, None), 6).tolist(),
                         "n_estimates": d.n_estimates, "order": d.order, "t_s": round(t, 3)}
        self._density_t, self._density_n = t, len(h)
        return self._density

    def _link(self, t: float) -> dict[str, Any] | None:
        link = self.m.link
        if link is None:
            return None
        st = link.endpoint.stats
        self._frames.append((t, st.frames))
        while len(self._frames) > 2 and t - self._frames[0][0] > FRAME_RATE_WINDOW_S:
            self._frames.pop(0)
        (t0, f0) = self._frames[0]
        rate = (st.frames - f0) / (t - t0) if t > t0 else None
        hb = link.autopilot
        age = None if hb is None else self.m.clock() - hb.received_s  # stamped with the mission's clock
        return {"state": link.state.value, "frames": st.frames, "frames_per_s": _finite(rate, 1),
                "bad_frames": st.bad_frames, "sent_frames": st.sent_frames,
                "heartbeat_age_s": _finite(age, 2),
                "autopilot": None if hb is None else {"system": hb.system, "component": hb.component,
                                                      "armed": hb.armed, "custom_mode": hb.custom_mode},
                "flavour": None if self.m.ap is None else self.m.ap.flavour.value}

    def _replans(self) -> dict[str, Any]:
        c = self.m.counters
        times = self.m.replanner.solve_times_s
        if self._solves_of is None or self._solves_of[0] != len(times):  # figures once per solve
            solves = list(times)
            recent = [round(s * 1e3, 1) for s in solves[-SOLVE_HISTORY:]]
            self._solves_of = (len(solves), {"solve_ms": _stats_ms(solves), "recent_ms": recent})
        return {"count": c.replans, "failures": c.planner_failures, "late": c.late_solves,
                "consecutive_failures": self.m.replanner.consecutive_failures,
                **self._solves_of[1], "late_solve_ms": self.m.cfg.mission.late_solve_s * 1e3}

    # ------------------------------------------------------------------ the snapshot

    def take(self) -> dict[str, Any]:
        """Everything the page shows, now."""
        m = self.m
        t = m.now()
        sup = m.sup
        setpoint, plan = self._setpoint_and_plan(t)
        start = sup.search_start_s
        self.taken += 1
        return {
            "seq": self.taken,
            "t_s": round(t, 3),
            "state": sup.state.value,
            "hold_cause": None if sup.cause is None else sup.cause.value,
            "search_s": None if start is None else round(t - start, 2),
            "localized": m.localized_at is not None,
            "reason": m.reason,
            "area": self._area,
            "origin_lla": None if m.origin is None else list(m.origin),
            "vehicle": self._vehicle(),
            "path": self._path_points(),
            "setpoint": setpoint,
            "plan": plan,
            "beacons": self._beacons(t),
            "trail": self._trail_points(),
            "density": self._density_dict(t),
            "link": self._link(t),
            "replans": self._replans(),
            "counters": dict(vars(m.counters)),
            "termination": {"radius_m": m.cfg.termination.radius_m,
                            "max_sigma_m": m.cfg.termination.max_sigma_m},
        }
