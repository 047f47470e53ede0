"""The motion planner: paper Problem 2 as a CasADi NLP, built once and solved warm.

Decision variables are the horizon T = t_f - t_i and the free control points c_2..c_m of a
2-D Bernstein polynomial of order m (north, east). The boundary conditions (paper eq.
boundaryconditions_disc) fix c_0 = p(t_i) and c_1 = c_0 + T v(t_i) / m, so they hold exactly
and are not constraints. Everything that changes between replans (start state, estimate,
its information, the density, obstacles, weights) is an NLP *parameter*; the symbolic
problem and Ipopt's structures are built once at start-up (:class:`Planner`).

Constraints (paper eq. feasandcoll_disc), all on degree-elevated control points (convex
hull property): ||p'||^2 <= v_max^2, ||p''||^2 <= a_max^2, ||p - o_j||^2 >= (R_j + d_safe)^2,
and the search-area box on c_2..c_m (the curve lies in the hull of its control points; c_0 is
the current position and c_1 lies within T v / m of it). The first elevated speed coefficient
equals ||v(t_i)||^2, a parameter, so it is not a constraint and the start speed is clamped
below v_max.

Cost. ``faithful`` mode is the paper's as written:
    J = w1 T + w2 int ||p''||^2 - w3 ||f_mn(p(t_f))|| - w4 det I(p)
with I the range FIM of the planned points about the current estimate.

The default mode rescales each term to be O(1) near a typical optimum, so that no term
dwarfs the others whatever the units and the mission phase:
    J = w1 T / T_ref
      + w2 int ||p''||^2 / (a_max^2 T_ref)
      - w3 [log f_n(p_n(t_f)) + log f_e(p_e(t_f))] / 2         (joint density, log scale)
      + w4 [log(1 + e) / 2 + c e / (1 + e / 4)],  e = softplus(v - 1),
                                                 v = tr((I_prior + I_plan)^-1) / sigma_goal^2
      + w5 ||p(t_f) - p_hat||^2 / (2 (sigma_hat^2 + r_t^2))      (terminal pull to the estimate)
      - w4 log(1 + D / 9) / 2     (only while the estimate is ambiguous)
      + w4 L / (1 + exp(D / 2))   (only on the first leg, D about the leg's mirror pair)
      + w4 w1 t_go / T_ref        (only once the fix is within reach, see below)
with T_ref = :data:`T_REF_S`, sigma_goal = ``termination.max_sigma_m`` and I_plan the FIM of
the planned points, each standing for rate * T / K measurements. The information term is the
A-optimal criterion on the *posterior* (I_prior = inverse of the estimator's covariance): while
the variance is far above the goal it behaves like a log (scale-free: halving the variance is
worth the same whatever sigma, like log det), and once the variance is below the goal it
costs nothing (e ~ max(0, v - 1)), so the planner stops trading flight time for information it
does not need
(with log det(I_prior + I_plan) the planner kept circling a well-localized target: more
samples always add information). The terminal pull is needed because the Bernstein density's
resolution is the domain width over its order (about 2 m with the paper's settings), coarser
than r_t. The softplus term (slope c = :data:`VARIANCE_EXCESS_WEIGHT`) keeps a price on
variance above the goal, but a bounded one: it cannot make a vehicle that reached its estimate
too early leave it (with sigma >= 1 m and max_sigma 0.27 m the vehicle hovered over the target
until t_max, where a range carries no horizontal information). The time-to-go term t_go does:
it is the flight, in seconds, that the *termination rule* (major axis of the covariance, not the
trace) still needs after the plan, the missing information in the weakest direction at half the
rate of a loop of radius = altitude about the estimate (:meth:`Planner._time_to_go`). A hover
leaves t_go as it is and pays its own 5 s; a loop pays its time and buys t_go down faster than
its time. Only the next :data:`TOGO_HORIZON_S` seconds' worth is priced, and only while the
estimate's major axis is below :data:`TOGO_SIGMA_RATIO` max_sigma (not while searching).
While the estimator reports a mirror ambiguity,
D is the expected chi^2 between the two candidates' predicted measurements along the plan: the
FIM about one candidate cannot see that a path along the line of symmetry tells them apart
no better than standing still. On the first leg (only a range circle is known, see
``companion.study.sim.exploration_point``) the leg flies straight on, and with the FIM term it also
prices the chance of the first replan picking the wrong one of a mirror pair across the leg
(L = :data:`MISIDENTIFY_COST`, D the pair's expected chi^2): a bend of about a decimetre (at
sigma = 0.1 m) is then worth its cost, and the first replan mostly picks the right side of the leg.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from companion.config import Config
from companion.maths import bernstein, density, fim
from companion.maths.bernstein import FloatArray
from companion.maths.trajectory import Trajectory

log = logging.getLogger(__name__)

T_REF_S = 10.0
"""Reference time for the scaled cost: one unit of cost is worth this many seconds of flight."""

_LOG_FLOOR = 1e-12
VARIANCE_EXCESS_WEIGHT = 0.5
GOAL_FRACTION = 0.8
EXCESS_CAP = 4.0
"""The linear price saturates at VARIANCE_EXCESS_WEIGHT * EXCESS_CAP: far above the goal (an
ambiguous fix, variance ~ 1e3 m^2) the log alone speaks, so no term dwarfs the others."""
"""Slope of the extra information cost once the posterior variance exceeds the goal: the log
term alone flattens there, and a vehicle parked over its estimate (where a range measurement
carries no horizontal information) would never leave it to earn the missing information."""


TOGO_GOAL_FRACTION = 0.9
"""The time-to-go term aims at a major 1-sigma axis of this fraction of max_sigma (a margin for
the planner's linearised posterior; the termination rule itself is unchanged)."""
TOGO_SIGMA_RATIO = 10.0
"""The time-to-go term is on once the estimate's major 1-sigma axis is below this many max_sigma."""
TOGO_HORIZON_S = 30.0
"""At most this many seconds (at the reference rate) of missing information are priced per plan:
pricing a far goal linearly rewards every second of flight and the optimum runs to the longest
horizon (Ipopt stops at its iteration limit)."""
TOGO_RATE_FRACTION = 0.5
"""The reference rate is this fraction of a loop's: information now is worth twice as much as
the same amount later, so a loop beats hover-then-loop by a clear margin, not by one period."""

DISCRIMINATION_CHI2 = 9.0
"""Scale of the mirror-discrimination term: the estimator calls a fix ambiguous while the two
candidates' costs differ by less than this chi^2 (its ``ambiguity_chi2``)."""


MISIDENTIFY_COST = 2.0
"""Cost (in units of T_REF_S of flight) of the first replan picking the wrong one of the first
leg's mirror pair; the first leg's term is this times the probability of that mistake,
1 / (1 + exp(D / 2)) for an expected chi^2 D between the two (the likelihood ratio of the pair
is exp(-chi^2 / 2)). It saturates: once D is ~15 the bend costs more than it still gains, so
the leg bends just enough by its own measure (about 0.1 m at sigma = 0.1 m, 1 m at sigma = 1 m),
not as far as a log would. The measure holds the pair fixed across the line straight on, so part
of the bend only turns the leg: against the mirror across the leg as flown, the evidence is an
expected chi^2 of 3-5 for a target 45-90 degrees off the leg at sigma = 0.1 m, enough for the
first replan to pick the right side in most runs instead of half. (A pair carried along the
leg's own chord bends more, chi^2 12-20, but did worse in scenario B; docs/paper.md.)"""


def _predicted(points: Any, target: Any, alt: Any, kind: str, n: float) -> Any:
    """Predicted measurements (up to a constant) at ``points`` for a target: slant range, or
    the RSS path-loss term -10 n log10(r) (P0 cancels in differences)."""
    dx = points[:, 0] - target[0]
    dy = points[:, 1] - target[1]
    r = ca.sqrt(dx * dx + dy * dy + alt * alt)
    return r if kind == "range" else -10.0 * n * ca.log10(r)


def _lam_min(a: Any, b: Any, c: Any) -> Any:
    """Smooth lower bound on the smallest eigenvalue of the information [[a, b], [b, c]] (symbolic).

    (l1^-4 + l2^-4)^(-1/4) = tr(C^4)^(-1/4), C the inverse: the smallest eigenvalue where the two
    differ, 2^(-1/4) = 0.84 of it where they are equal. The exact eigenvalue has a kink there,
    and maximising it drives a plan to exactly that kink (Ipopt then fails to converge).
    """
    det2 = (a * c - b * b) ** 2 + 1e-30
    s11 = (c * c + b * b) / det2
    s12 = b * (a + c) / det2
    s22 = (a * a + b * b) / det2
    return (s11 * s11 + 2.0 * s12 * s12 + s22 * s22) ** -0.25


def _softplus(x: Any, k: float) -> Any:
    """Smooth max(0, x) with sharpness k, without overflow: max(x, 0) + log(1 + e^-k|x|) / k."""
    return ca.fmax(x, 0.0) + ca.log(1.0 + ca.exp(-k * ca.fabs(x))) / k
_SPEED_MARGIN = 0.995


@dataclass(frozen=True, slots=True)
class PlanRequest:
    """Everything one replan depends on, in local NED metres and seconds."""

    t_start_s: float
    position_ne_m: FloatArray
    velocity_ne_m_s: FloatArray
    estimate_ne_m: FloatArray
    information: FloatArray  # 2x2 information matrix of the current estimate (inverse cov)
    sigma_est_m: float
    density_params: FloatArray  # (2, max_order) elevated PDF control points
    altitude_m: float
    previous: Trajectory | None = None
    explore: bool = False  # fly to ``estimate_ne_m`` only (no FIM/density terms): first leg
    measurement_sigma: float | None = None  # noise of the measurements (m or dB); None: config
    alternative_ne: FloatArray | None = None  # mirror candidate of an ambiguous estimate
    # first leg only: two points the leg should tell apart (rows), e.g. the two abeam points of
    # the range circle, which a straight leg cannot; None: a leg that only flies on
    explore_pair_ne: FloatArray | None = None


@dataclass(frozen=True, slots=True)
class PlanResult:
    trajectory: Trajectory
    ok: bool
    status: str
    solve_time_s: float
    iterations: int
    cost: float
    fallback: str = ""  # "", "previous" or "brake"
    terms: dict[str, float] = field(default_factory=dict)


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
        margin = cfg.density.margin_m
        self.domain_n = (area.north_min_m - margin, area.north_max_m + margin)
        self.domain_e = (area.east_min_m - margin, area.east_max_m + margin)
        self.faithful = pc.faithful
        self.v_max = cfg.vehicle.max_speed_m_s
        self.a_max = cfg.vehicle.max_accel_m_s2
        self.n_obs = len(area.obstacles)
        self.var_goal = (GOAL_FRACTION * cfg.termination.max_sigma_m) ** 2
        self.var_go = (TOGO_GOAL_FRACTION * cfg.termination.max_sigma_m) ** 2
        # A CasADi solver is not safe to call from two threads at once (it aborts the process):
        # the mission's final move and a replan still running in the executor both call plan().
        self._lock = threading.Lock()
        self._build()
        self._prev_sol: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ build

    def _build(self) -> None:
        m, m_el, K = self.m, self.m_el, self.k_fim
        cfg = self.cfg
        T = ca.SX.sym("T")
        free = ca.SX.sym("c", m - 1, 2)  # c_2..c_m
        p0 = ca.SX.sym("p0", 1, 2)
        v0 = ca.SX.sym("v0", 1, 2)
        phat = ca.SX.sym("phat", 2)
        info = ca.SX.sym("info", 3)  # prior information xx, xy, yy
        sig2 = ca.SX.sym("sig2")  # sigma_est^2 + r_t^2
        dens = ca.SX.sym("dens", 2, self.max_order)
        alt = ca.SX.sym("alt")
        inv_var = ca.SX.sym("inv_var")  # 1 / sigma^2 of the measurements (m^-2 or dB^-2; per replan)
        w = ca.SX.sym("w", 8)
        pair = ca.SX.sym("pair", 2, 2)  # the two hypotheses to tell apart (rows)
        obs = ca.SX.sym("obs", max(self.n_obs, 1), 3)  # north, east, keep-out radius

        c1 = p0 + v0 * T / m
        cp = ca.vertcat(p0, c1, free)  # (m+1, 2)

        e_v = bernstein.elevation_matrix(2 * (m - 1), m_el)
        e_a = bernstein.elevation_matrix(2 * (m - 2), m_el)
        e_d = bernstein.elevation_matrix(2 * m, m_el)
        v2 = ca.mtimes(e_v.T, bernstein.speed_squared(cp, T))
        a2 = ca.mtimes(e_a.T, bernstein.accel_squared(cp, T))

        g = [v2[1:], a2]
        lbg = [np.full(m_el, -np.inf), np.full(m_el + 1, -np.inf)]
        ubg = [np.full(m_el, self.v_max**2), np.full(m_el + 1, self.a_max**2)]
        for j in range(self.n_obs):
            d2 = ca.mtimes(e_d.T, bernstein.distance_squared(cp, obs[j, :2]))
            g.append(d2 - obs[j, 2] ** 2)
            lbg.append(np.zeros(m_el + 1))
            ubg.append(np.full(m_el + 1, np.inf))
        # c_1 inside the area too (it moves with T); the box on c_2..c_m is a variable bound.
        g.append(c1.T)
        area = cfg.area
        lbg.append(np.array([area.north_min_m, area.east_min_m]))
        ubg.append(np.array([area.north_max_m, area.east_max_m]))

        # --- cost terms
        accel_int = bernstein.integral(bernstein.accel_squared(cp, T), 0.0, T)
        end = cp[m, :]
        fn = density.pdf_symbolic(dens[0, :].T, end[0], *self.domain_n)
        fe = density.pdf_symbolic(dens[1, :].T, end[1], *self.domain_e)
        taus = np.arange(1, K + 1) / K
        samp = bernstein.basis(m, taus)  # (K, m+1)
        pts = ca.mtimes(samp, cp)  # (K, 2)
        h = self.cfg.measurement
        unit = fim.FimModel(kind=h.kind, sigma=1.0, path_loss_exponent=h.rss.path_loss_exponent)
        # the unit model's entries carry the Jacobian gain already (RSS: (10 n / ln 10)^2)
        ixx, ixy, iyy = (inv_var * v for v in fim.fim_entries(pts, phat, alt, unit))
        n_meas = h.rate_hz * T / K  # measurements represented by each sample
        if self.faithful:
            fim_det = ixx * iyy - ixy * ixy
            cost_terms = {
                "time": w[0] * T,
                "accel": w[1] * accel_int,
                "density": -w[2] * ca.sqrt(fn**2 + fe**2 + 1e-12),
                "fim": -w[3] * fim_det,
                # weight 0 except on the first leg (explore), which both modes fly the same way
                "estimate": w[4] * ca.sumsqr(end.T - phat) / (2.0 * sig2),
            }
        else:
            jxx = info[0] + n_meas * ixx
            jxy = info[1] + n_meas * ixy
            jyy = info[2] + n_meas * iyy
            # posterior variance (trace of the inverse), in units of the variance goal
            var_ratio = (jxx + jyy) / (jxx * jyy - jxy * jxy + 1e-9) / self.var_goal
            excess = _softplus(var_ratio - 1.0, 8.0)  # ~ max(0, v - 1): free below the goal
            dist2 = ca.sumsqr(end.T - phat)
            # expected chi^2 between the two mirror hypotheses from the planned measurements
            g_best = _predicted(pts, pair[0, :], alt, h.kind, h.rss.path_loss_exponent)
            g_alt = _predicted(pts, pair[1, :], alt, h.kind, h.rss.path_loss_exponent)
            disc = n_meas * inv_var * ca.sumsqr(g_best - g_alt)
            cost_terms = {
                "time": w[0] * T / T_REF_S,
                "accel": w[1] * accel_int / (self.a_max**2 * T_REF_S),
                "density": -w[2] * 0.5 * (ca.log(fn + _LOG_FLOOR) + ca.log(fe + _LOG_FLOOR)),
                "fim": w[3] * (0.5 * ca.log(1.0 + excess)
                               + VARIANCE_EXCESS_WEIGHT * excess / (1.0 + excess / EXCESS_CAP)),
                "estimate": w[4] * dist2 / (2.0 * sig2),
                "discriminate": -w[5] * 0.5 * ca.log(1.0 + disc / DISCRIMINATION_CHI2),
                # first leg: the expected cost of telling the wrong one of the pair
                "misidentify": w[6] / (1.0 + ca.exp(ca.fmin(disc / 2.0, 50.0))),
                # the flight the termination rule still needs after this plan, as time
                "to_go": w[7] * self._time_to_go(info, jxx, jxy, jyy, inv_var, alt, unit.gain) / T_REF_S,
            }
        f = sum(cost_terms.values())

        x = ca.vertcat(T, ca.reshape(free, -1, 1))
        p = ca.vertcat(ca.reshape(p0, -1, 1), ca.reshape(v0, -1, 1), phat, info, sig2,
                       ca.reshape(dens, -1, 1), alt, inv_var, w, ca.reshape(pair, -1, 1),
                       ca.reshape(obs, -1, 1))
        self._n_p = p.shape[0]
        sc = cfg.planner.solver
        opts: dict[str, Any] = {
            "ipopt.print_level": sc.print_level,
            "print_time": False,
            "ipopt.sb": "yes",
            "ipopt.max_iter": sc.max_iter,
            "ipopt.tol": sc.tol,
            "ipopt.acceptable_tol": max(sc.tol * 100, 1e-4),
            "ipopt.acceptable_iter": 5,
            "ipopt.max_wall_time": sc.max_wall_time_s,
            "ipopt.mu_strategy": "adaptive",
            "error_on_fail": False,
        }
        opts.update({f"ipopt.{k}": v for k, v in sc.ipopt.items()})
        self._solver = ca.nlpsol("bernstein_planner", "ipopt", {"x": x, "p": p, "f": f, "g": ca.vertcat(*g)},
                                 opts)
        self._terms_fn = ca.Function("terms", [x, p], list(cost_terms.values()))
        self._term_names = list(cost_terms)
        self._lbg = np.concatenate(lbg)
        self._ubg = np.concatenate(ubg)
        lbx = [cfg.planner.min_horizon_s] + [area.north_min_m] * (m - 1) + [area.east_min_m] * (m - 1)
        ubx = [cfg.planner.max_horizon_s] + [area.north_max_m] * (m - 1) + [area.east_max_m] * (m - 1)
        self._lbx = np.array(lbx, dtype=float)
        self._ubx = np.array(ubx, dtype=float)
        wc = cfg.planner.faithful_weights if self.faithful else cfg.planner.weights
        fim_w = wc.fim if cfg.planner.fim else 0.0
        estimate_w = 0.0 if self.faithful else 1.0
        self._weights = np.array([wc.time, wc.accel, wc.density, fim_w, estimate_w, 0.0, 0.0, 0.0],
                                 dtype=float)
        self._explore_weights = np.array([wc.time, wc.accel, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], dtype=float)
        self._to_go_w = 0.0 if self.faithful else fim_w * wc.time
        self._discriminate_w = 0.0 if self.faithful or not cfg.planner.fim else wc.fim
        obs_arr = np.array([[o.north_m, o.east_m, o.radius_m + area.safe_distance_m]
                            for o in area.obstacles] or [[1e6, 1e6, 0.0]], dtype=float)
        self._obs = obs_arr

    def _time_to_go(self, info: Any, jxx: Any, jxy: Any, jyy: Any, inv_var: Any, alt: Any,
                    gain: float) -> Any:
        """Seconds of flight the termination rule still needs after the plan (symbolic).

        The rule asks for the major axis of the estimate's covariance at most max_sigma, i.e.
        the smallest eigenvalue of the posterior information J at least 1 / max_sigma^2 (here
        1 / sigma_go^2, sigma_go = :data:`TOGO_GOAL_FRACTION` max_sigma). The missing
        information, gathered at the rate of a loop of radius rho = altitude about the
        estimate, takes this long: per measurement, a direction gets on average half of
        rho^2 / r^2 (range: 1/4) or gain rho^2 / r^4 (RSS: gain / (8 h^2)), over sigma^2.
        Only the next :data:`TOGO_HORIZON_S` seconds' worth is priced (the goal of this plan
        is the prior's smallest eigenvalue plus that much): with the whole deficit priced
        linearly a far goal rewards every second of flight, and the optimum runs off to the
        longest horizon (Ipopt then stops at its iteration limit).
        """
        per_meas = 0.25 if self.cfg.measurement.kind == "range" else gain / (8.0 * (alt * alt + 1.0))
        rate = TOGO_RATE_FRACTION * self.cfg.measurement.rate_hz * inv_var * per_meas
        lam_prior = _lam_min(info[0], info[1], info[2])
        target = ca.fmin(1.0 / self.var_go, lam_prior + TOGO_HORIZON_S * rate)
        gap_s = (target - _lam_min(jxx, jxy, jyy)) / rate  # at most TOGO_HORIZON_S
        return _softplus(gap_s, 2.0)  # ~ max(0, gap): nothing once the goal is met

    # ------------------------------------------------------------------ solve

    def _params(self, req: PlanRequest, v0: FloatArray) -> np.ndarray:
        info = np.asarray(req.information, dtype=float)
        r_t = self.cfg.termination.radius_m
        return np.concatenate([
            np.asarray(req.position_ne_m, float), v0, np.asarray(req.estimate_ne_m, float),
            [info[0, 0], info[0, 1], info[1, 1]], [req.sigma_est_m**2 + r_t**2],
            np.asarray(req.density_params, float).reshape(-1, order="F"), [req.altitude_m],
            [1.0 / self._measurement_sigma(req) ** 2],
            self._request_weights(req), self._pair(req).reshape(-1, order="F"),
            self._obs.reshape(-1, order="F"),
        ])

    def _request_weights(self, req: PlanRequest) -> np.ndarray:
        w = (self._explore_weights if req.explore else self._weights).copy()
        if req.explore and req.explore_pair_ne is not None:
            w[6] = self._discriminate_w * MISIDENTIFY_COST
        elif not req.explore and req.alternative_ne is not None:
            w[5] = self._discriminate_w
        if not req.explore and self._fix_within_reach(req):
            w[7] = self._to_go_w
        return w

    def _fix_within_reach(self, req: PlanRequest) -> bool:
        """The estimate's major 1-sigma axis is below TOGO_SIGMA_RATIO max_sigma (not searching)."""
        info = np.asarray(req.information, dtype=float)
        lam_min = float(np.linalg.eigvalsh(0.5 * (info + info.T))[0])
        limit = TOGO_SIGMA_RATIO * self.cfg.termination.max_sigma_m
        return lam_min > 0 and 1.0 / lam_min < limit * limit

    @staticmethod
    def _pair(req: PlanRequest) -> np.ndarray:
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

    def _initial_guess(self, req: PlanRequest, p0: FloatArray, v0: FloatArray) -> tuple[np.ndarray, str]:
        """Warm start from the rest of the previous plan, or a straight line to the estimate."""
        m = self.m
        pc = self.cfg.planner
        prev = req.previous
        if prev is not None and prev.t0_s <= req.t_start_s < prev.tf_s - 1e-3 and prev.order == m:
            rest = prev.split_at(req.t_start_s)
            end = rest.end
            if not self.faithful and self._stale(end, req):
                return self._line_guess(p0, v0, req), "reseed"
            if not self.faithful and self._parked(rest, req):
                return self._loop_guess(p0, v0, req), "loop"
            T0 = float(np.clip(rest.duration_s, pc.min_horizon_s, pc.max_horizon_s))
            free = rest.control_points[2:]
            return np.concatenate([[T0], free[:, 0], free[:, 1]]), "warm"
        if not self.faithful and not req.explore and float(np.hypot(*v0)) < 0.25 * self.v_max \
                and self._short_of_goal(p0, req):
            # no previous plan left (a hover of exactly one replan period ends now): the line
            # guess would start a hover again, so the loop is offered here too
            return self._loop_guess(p0, v0, req), "loop"
        return self._line_guess(p0, v0, req), "cold"

    def _parked(self, rest: Trajectory, req: PlanRequest) -> bool:
        """The warm start hovers over the estimate while the estimate is still too uncertain.

        Hovering right over the target is a stationary point of every cost term (a range taken
        from above carries no horizontal information, and any small move gains only to second
        order), so a warm start there never leaves; a loop around the estimate is offered
        instead and the solver decides whether it pays.
        """
        if self.v_max * 0.25 < float(np.max(np.linalg.norm(rest.control_points - rest.start, axis=1))):
            return False
        return self._short_of_goal(rest.start, req)

    def _short_of_goal(self, position: FloatArray, req: PlanRequest) -> bool:
        """Within r_t of the estimate, and its variance still above the planner's goal."""
        offset = np.asarray(position, dtype=float) - np.asarray(req.estimate_ne_m, dtype=float)
        near = float(np.hypot(*offset)) < self.cfg.termination.radius_m
        info = np.asarray(req.information, dtype=float)
        det = float(np.linalg.det(info))
        var = float(np.trace(info)) / det if det > 0 else math.inf
        return near and var > self.var_goal

    def _loop_guess(self, p0: FloatArray, v0: FloatArray, req: PlanRequest) -> np.ndarray:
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

    def _stale(self, end: FloatArray, req: PlanRequest) -> bool:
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

    def _line_guess(self, p0: FloatArray, v0: FloatArray, req: PlanRequest) -> np.ndarray:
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
        if req.explore and req.explore_pair_ne is not None and self._discriminate_w > 0:
            # a straight leg is a saddle of the discrimination term (left and right mirror each
            # other): start from a slight bend towards the first of the pair
            side = np.asarray(req.explore_pair_ne, dtype=float)[0] - p0
            chord = (target - p0) / dist
            lateral = side - float(side @ chord) * chord
            norm = float(np.hypot(*lateral))
            if norm > 1e-6:
                free = free + (0.5 * np.sin(np.pi * s))[:, None] * (lateral / norm)[None, :]
        return np.concatenate([[T0], free[:, 0], free[:, 1]])

    def plan(self, req: PlanRequest) -> PlanResult:
        """Solve one replan. Never raises for a solver failure; falls back and reports.

        Thread-safe: concurrent calls are served one after the other."""
        with self._lock:
            return self._plan(req)

    def _plan(self, req: PlanRequest) -> PlanResult:
        p0, v0 = self._clamp_start(req)
        try:
            params = self._params(req, v0)
            x0, mode = self._initial_guess(req, p0, v0)
        except ValueError as exc:
            return self._fallback(req, p0, v0, f"bad request: {exc}", 0.0, 0)
        if not (np.all(np.isfinite(params)) and np.all(np.isfinite(x0))):
            return self._fallback(req, p0, v0, "non-finite input", 0.0, 0)
        x0 = np.clip(x0, self._lbx, self._ubx)
        t0 = time.perf_counter()
        sol = self._solver(x0=x0, p=params, lbx=self._lbx, ubx=self._ubx, lbg=self._lbg, ubg=self._ubg)
        elapsed = time.perf_counter() - t0
        stats = self._solver.stats()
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
        terms = [float(t) for t in self._terms_fn(x, params)]
        return PlanResult(traj, True, status, elapsed, iters, float(sol["f"]),
                          terms=dict(zip(self._term_names, terms, strict=True)))

    def _trajectory(self, x: np.ndarray, p0: FloatArray, v0: FloatArray, req: PlanRequest) -> Trajectory:
        m = self.m
        T = float(x[0])
        free = np.column_stack([x[1:m], x[m:2 * m - 1]])
        c1 = p0 + v0 * T / m
        cp = np.vstack([p0, c1, free])
        return Trajectory(cp, req.t_start_s, req.t_start_s + T, -req.altitude_m)

    def _fallback(self, req: PlanRequest, p0: FloatArray, v0: FloatArray, status: str,
                  elapsed: float, iters: int) -> PlanResult:
        prev = req.previous
        if prev is not None and prev.t0_s <= req.t_start_s < prev.tf_s - 1e-3:
            return PlanResult(prev.split_at(req.t_start_s), False, status, elapsed, iters, math.nan,
                              fallback="previous")
        return PlanResult(brake_trajectory(p0, v0, req.t_start_s, self.a_max, self.m, -req.altitude_m),
                          False, status, elapsed, iters, math.nan, fallback="brake")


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
