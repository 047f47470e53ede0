"""The planner: builds the NLP of :mod:`companion.planning.nlp` once, then solves it warm per replan.

Each :meth:`Planner.plan` turns a :class:`PlanRequest` into the NLP's named parameters and an
initial guess (:class:`companion.planning.guesses.InitialGuess`), runs Ipopt, and returns the
trajectory. A failed, late or non-finite solve never raises: the result falls back to the rest
of the previous plan, or to a brake to a hover (:func:`companion.planning.brake.brake_trajectory`).
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np
from numpy.typing import ArrayLike

from companion.config import Config
from companion.maths.bernstein import FloatArray
from companion.maths.trajectory import Trajectory
from companion.planning.brake import brake_trajectory
from companion.planning.guesses import InitialGuess
from companion.planning.nlp import (
    GOAL_FRACTION,
    MISIDENTIFY_COST,
    TOGO_GOAL_FRACTION,
    TOGO_SIGMA_RATIO,
    WEIGHT_NAMES,
    PlannerNlp,
    build_nlp,
    density_domain,
    path_loss_unknowns,
)
from companion.planning.request import PlanRequest, PlanResult

__all__ = ["Planner"]

log = logging.getLogger(__name__)

_SPEED_MARGIN = 0.995
"""The start velocity is clamped to this fraction of v_max (its speed is not a constraint)."""


def _weight_vector(**weights: float) -> FloatArray:
    """The NLP's ``w`` from weights by term name; terms not named get 0."""
    return np.array([weights.get(name, 0.0) for name in WEIGHT_NAMES], dtype=float)


_W = {name: i for i, name in enumerate(WEIGHT_NAMES)}

JOINT_SLOTS = 9
"""Other beacons' slots of the joint NLP: beacon ids are 0..9, so at most 9 besides the focus."""


def joint_capable(cfg: Config) -> bool:
    """The configuration can plan jointly for several beacons: several ids (or ``auto``),
    ``planner.multi_beacon: joint``, the default cost mode, no path-loss unknowns."""
    ids = cfg.beacon.id_list
    return ((ids is None or len(ids) > 1) and cfg.planner.multi_beacon == "joint"
            and not cfg.planner.faithful and path_loss_unknowns(cfg) == 0)


class Planner:
    """Paper Problem 2, parametric, built once. One solve at a time: :meth:`plan` serialises callers."""

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        pc = cfg.planner
        self.m = pc.order
        self.m_el = pc.elevated_order
        self.k_fim = pc.fim_samples
        self.max_order = cfg.density.max_order
        area = cfg.area
        self.domain_n, self.domain_e = density_domain(cfg)
        self.faithful = pc.faithful
        self.v_max = cfg.vehicle.max_speed_m_s
        self.a_max = cfg.vehicle.max_accel_m_s2
        self.n_obs = len(area.obstacles)
        self.var_goal = (GOAL_FRACTION * cfg.termination.max_sigma_m) ** 2
        self.var_go = (TOGO_GOAL_FRACTION * cfg.termination.max_sigma_m) ** 2
        # A CasADi solver is not safe to call from two threads at once (it aborts the process):
        # the mission's final move and a replan still running in the executor both call plan().
        self._lock = threading.Lock()
        self._nlp = build_nlp(cfg)
        self._solver = self._nlp.solver
        # several beacons: the joint NLP beside the one-beacon one (which stays as it is)
        self._joint_nlp: PlannerNlp | None = build_nlp(cfg, joint_slots=JOINT_SLOTS) \
            if joint_capable(cfg) else None
        wc = pc.faithful_weights if self.faithful else pc.weights
        fim_w = wc.fim if pc.fim else 0.0
        estimate_w = 0.0 if self.faithful else 1.0
        self._weights = _weight_vector(time=wc.time, accel=wc.accel, density=wc.density, fim=fim_w,
                                       estimate=estimate_w)
        self._explore_weights = _weight_vector(time=wc.time, accel=wc.accel, estimate=1.0)
        self._to_go_w = 0.0 if self.faithful else fim_w * wc.time
        self._discriminate_w = 0.0 if self.faithful or not pc.fim else wc.fim
        self._obs = np.array([[o.north_m, o.east_m, o.radius_m + area.safe_distance_m]
                              for o in area.obstacles] or [[1e6, 1e6, 0.0]], dtype=float)
        self._guess = InitialGuess(cfg=cfg, m=self.m, v_max=self.v_max, faithful=self.faithful,
                                   domain_n=self.domain_n, domain_e=self.domain_e,
                                   var_goal=self.var_goal, discriminate_w=self._discriminate_w)

    def _nlp_for(self, req: PlanRequest) -> PlannerNlp:
        """The joint NLP for a joint request (when this configuration has one), else the one-beacon NLP."""
        if req.joint and self._joint_nlp is not None:
            return self._joint_nlp
        return self._nlp

    def _joint_params(self, req: PlanRequest) -> dict[str, ArrayLike]:
        """The joint NLP's own parameters: the next beacon (or none: weight 0) and the other
        beacons' slots (unused: weight 0, at the estimate, with a unit prior)."""
        n = JOINT_SLOTS
        phat = np.asarray(req.estimate_ne_m, dtype=float)
        nxt = req.next_ne_m
        oth = np.tile(phat, (n, 1))
        oinfo = np.tile([1.0, 0.0, 1.0], (n, 1))
        ow = np.zeros(n)
        pos_in, inf_in, w_in = req.others_ne_m, req.others_information, req.others_weight
        if pos_in is not None and inf_in is not None and w_in is not None:
            pos = np.asarray(pos_in, dtype=float).reshape(-1, 2)
            inf = np.asarray(inf_in, dtype=float).reshape(-1, 2, 2)
            wts = np.asarray(w_in, dtype=float).reshape(-1)
            k = len(pos)
            if k > n or len(inf) != k or len(wts) != k:
                raise ValueError(f"others: at most {n} beacons, one estimate, information and weight each")
            oth[:k] = pos
            oinfo[:k] = np.column_stack([inf[:, 0, 0], inf[:, 0, 1], inf[:, 1, 1]])
            ow[:k] = wts
        return {"next": phat if nxt is None else np.asarray(nxt, dtype=float),
                "wnext": 0.0 if nxt is None else self._weights[_W["time"]],
                "oth": oth, "oinfo": oinfo, "ow": ow}

    def _params(self, req: PlanRequest, v0: FloatArray) -> FloatArray:
        info = np.asarray(req.information, dtype=float)
        r_t = self.cfg.termination.radius_m
        extra: dict[str, ArrayLike] = {}
        nlp = self._nlp_for(req)
        if nlp.path_loss_unknowns:
            extra = {"full": self._full_information(req, info), "ple": self._path_loss_exponent(req)}
        if nlp is self._joint_nlp:
            extra.update(self._joint_params(req))
        return nlp.parameters(
            p0=np.asarray(req.position_ne_m, float), v0=v0, phat=np.asarray(req.estimate_ne_m, float),
            info=[info[0, 0], info[0, 1], info[1, 1]], sig2=req.sigma_est_m**2 + r_t**2,
            dens=np.asarray(req.density_params, float), alt=req.altitude_m,
            inv_var=1.0 / self._measurement_sigma(req) ** 2,
            w=self._request_weights(req), pair=self._pair(req), obs=self._obs, **extra,
        )

    def _full_information(self, req: PlanRequest, info: FloatArray) -> FloatArray:
        """The prior information over [north, east, P0?, n?]: the request's, or (none given, or
        of another size) the position's beside the path-loss priors."""
        dim = 2 + self._nlp.path_loss_unknowns
        full = req.full_information
        if full is not None:
            f = np.asarray(full, dtype=float)
            if f.shape == (dim, dim) and np.all(np.isfinite(f)):
                return 0.5 * (f + f.T)
        r = self.cfg.measurement.rss
        spreads = [s for s in (r.p0_spread_db, r.path_loss_exponent_spread) if s > 0.0]
        out = np.zeros((dim, dim))
        out[:2, :2] = info
        out[2:, 2:] = np.diag(1.0 / np.square(spreads))
        return out

    def _path_loss_exponent(self, req: PlanRequest) -> float:
        n = req.path_loss_exponent
        if n is None or not np.isfinite(n) or n <= 0:
            return self.cfg.measurement.rss.path_loss_exponent
        return float(n)

    def _altitude_guess(self, req: PlanRequest) -> float:
        """Where the plan's altitude starts: the previous plan's, else the commanded one."""
        lo, hi = self.cfg.vehicle.altitude_bounds_m
        prev = req.previous
        h = -prev.down_m if prev is not None else req.altitude_m
        return float(np.clip(h, lo, hi))

    def _request_weights(self, req: PlanRequest) -> FloatArray:
        w = (self._explore_weights if req.explore else self._weights).copy()
        if req.explore and req.explore_pair_ne is not None:
            w[_W["misidentify"]] = self._discriminate_w * MISIDENTIFY_COST
        elif not req.explore and req.alternative_ne is not None:
            w[_W["discriminate"]] = self._discriminate_w
        if not req.explore and self._fix_within_reach(req):
            w[_W["to_go"]] = self._to_go_w
        return w

    def _fix_within_reach(self, req: PlanRequest) -> bool:
        """The estimate's major 1-sigma axis is below TOGO_SIGMA_RATIO max_sigma (not searching)."""
        info = np.asarray(req.information, dtype=float)
        lam_min = float(np.linalg.eigvalsh(0.5 * (info + info.T))[0])
        limit = TOGO_SIGMA_RATIO * self.cfg.termination.max_sigma_m
        return lam_min > 0 and 1.0 / lam_min < limit * limit

    @staticmethod
    def _pair(req: PlanRequest) -> FloatArray:
        """The two hypotheses of the discrimination term (rows); the same point twice: none."""
        phat = np.asarray(req.estimate_ne_m, dtype=float)
        if req.explore:
            if req.explore_pair_ne is None:
                return np.vstack([phat, phat])
            pair = np.asarray(req.explore_pair_ne, dtype=float)
            if pair.shape != (2, 2):
                raise ValueError(f"explore_pair_ne must have shape (2, 2), got {pair.shape}")
            return pair
        if req.alternative_ne is None:
            return np.vstack([phat, phat])
        return np.vstack([phat, np.asarray(req.alternative_ne, dtype=float)])

    def _measurement_sigma(self, req: PlanRequest) -> float:
        if req.measurement_sigma is not None:
            return float(req.measurement_sigma)
        h = self.cfg.measurement
        return h.rss.sigma_db if h.kind == "rss" else h.sigma_m

    def _clamp_start(self, req: PlanRequest) -> tuple[FloatArray, FloatArray]:
        p0 = np.asarray(req.position_ne_m, dtype=float)
        v0 = np.asarray(req.velocity_ne_m_s, dtype=float).copy()
        speed = float(np.hypot(*v0))
        limit = _SPEED_MARGIN * self.v_max
        if speed > limit:
            v0 *= limit / speed
        area = self.cfg.area
        p0 = np.array([np.clip(p0[0], area.north_min_m, area.north_max_m),
                       np.clip(p0[1], area.east_min_m, area.east_max_m)])
        return p0, v0

    def plan(self, req: PlanRequest) -> PlanResult:
        """Solve one replan. Never raises for a solver failure; falls back and reports.

        Thread-safe: concurrent calls are served one after the other."""
        with self._lock:
            return self._plan(req)

    def _plan(self, req: PlanRequest) -> PlanResult:
        p0, v0 = self._clamp_start(req)
        try:
            params = self._params(req, v0)
            x0, mode = self._guess(req, p0, v0)
        except ValueError as exc:
            return self._fallback(req, p0, v0, f"bad request: {exc}", 0.0, 0)
        if not (np.all(np.isfinite(params)) and np.all(np.isfinite(x0))):
            return self._fallback(req, p0, v0, "non-finite input", 0.0, 0)
        nlp = self._nlp_for(req)
        solver = self._solver if nlp is self._nlp else nlp.solver
        lbx, ubx = nlp.lbx, nlp.ubx
        if nlp.free_altitude:
            h0 = self._altitude_guess(req)
            x0 = np.concatenate([x0, [h0]])
            if req.explore:  # no information term: nothing to choose the altitude by
                lbx, ubx = lbx.copy(), ubx.copy()
                lbx[-1] = ubx[-1] = h0
        x0 = np.clip(x0, lbx, ubx)
        t0 = time.perf_counter()
        sol = solver(x0=x0, p=params, lbx=lbx, ubx=ubx, lbg=nlp.lbg, ubg=nlp.ubg)
        elapsed = time.perf_counter() - t0
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", -1))
        x = np.asarray(sol["x"]).ravel()
        ok = bool(stats.get("success", False)) or status == "Solved_To_Acceptable_Level"
        if elapsed > self.cfg.planner.solver.max_wall_time_s:
            ok = False
            status = f"late ({elapsed * 1e3:.0f} ms)"
        if not ok or not np.all(np.isfinite(x)):
            log.warning("planner failed (%s, %s start, %d iterations); falling back", status, mode, iters)
            return self._fallback(req, p0, v0, status, elapsed, iters)
        traj = self._trajectory(x, p0, v0, req)
        terms = [float(t) for t in nlp.terms(x, params)]
        return PlanResult(traj, True, status, elapsed, iters, float(sol["f"]),
                          terms=dict(zip(nlp.term_names, terms, strict=True)))

    def _trajectory(self, x: np.ndarray, p0: FloatArray, v0: FloatArray, req: PlanRequest) -> Trajectory:
        m = self.m
        T = float(x[0])
        free = np.column_stack([x[1:m], x[m:2 * m - 1]])
        c1 = p0 + v0 * T / m
        cp = np.vstack([p0, c1, free])
        if not self._nlp.free_altitude:
            return Trajectory(cp, req.t_start_s, req.t_start_s + T, -req.altitude_m)
        vc = self.cfg.vehicle
        traj = Trajectory(cp, req.t_start_s, req.t_start_s + T, -float(x[2 * m - 1]))
        return traj.with_climb(-req.altitude_m, vc.max_vertical_speed_m_s, vc.max_accel_m_s2)

    def _fallback(self, req: PlanRequest, p0: FloatArray, v0: FloatArray, status: str,
                  elapsed: float, iters: int) -> PlanResult:
        prev = req.previous
        if prev is not None and prev.t0_s <= req.t_start_s < prev.tf_s - 1e-3:
            return PlanResult(prev.split_at(req.t_start_s), False, status, elapsed, iters, math.nan,
                              fallback="previous")
        return PlanResult(brake_trajectory(p0, v0, req.t_start_s, self.a_max, self.m, -req.altitude_m),
                          False, status, elapsed, iters, math.nan, fallback="brake")


