"""Paper Problem 2 as a parametric CasADi NLP, built once per configuration (:func:`build_nlp`).

**Decision variables.** x = [T, c_2..c_m north, c_2..c_m east]: the horizon T = t_f − t_i and the
free control points of the plan p(t), a 2-D Bernstein polynomial of order m (``planner.order``).
The boundary conditions (paper eq. boundaryconditions_disc) are expressions, not constraints:
c_0 = p(t_i) and c_1 = c_0 + T v(t_i) / m.

**Parameters.** Everything that changes between replans, by name (:data:`PARAMETERS`, packed by
:meth:`PlannerNlp.parameters`): ``p0``, ``v0`` the start position and velocity; ``phat`` the
estimate; ``info`` its information matrix (xx, xy, yy); ``sig2`` = σ_est² + r_t²; ``dens`` the
density's elevated control points (2 × ``density.max_order``); ``alt`` the altitude; ``inv_var``
= 1/σ² of the measurements (m⁻² or dB⁻²); ``w`` the weights of the cost terms
(:data:`WEIGHT_NAMES`); ``pair`` the two hypotheses the discrimination terms tell apart (rows);
``obs`` the obstacles (north, east, keep-out radius R_j + d_safe; one far dummy if none).

**Constraints** (paper eq. feasandcoll_disc), on control points degree-elevated to m_el
(``planner.elevated_order``), which bound the curve (convex hull property):
||p'||² ≤ v_max² on every elevated speed coefficient but the first, which equals ||v0||² (a
parameter: the planner clamps the start speed below v_max instead); ||p''||² ≤ a_max²;
||p − o_j||² ≥ (R_j + d_safe)² for each obstacle; c_1 in the search area (it moves with T).
The search-area box on c_2..c_m and T ∈ [``min_horizon_s``, ``max_horizon_s``] are variable
bounds.

**Cost, faithful mode** (``planner.faithful``), the paper's as written:
J = w1 T + w2 ∫||p''||² − w3 ||(f_n, f_e)(p(t_f))|| − w4 det I_plan (+ the terminal pull below,
weighted only on the first leg). I_plan is the FIM (range or RSS, ``measurement.kind``) about
p̂ of K = ``fim_samples`` points of the plan, at t_i + T k/K.

**Cost, default mode**: each term scaled to be O(1) near a typical optimum, so that no term
dwarfs the others whatever the units and the mission phase. Here each of the K points stands
for rate·T/K measurements, J = I_prior + n I_plan is the posterior information and
T_ref = :data:`T_REF_S`.

- ``time``: w1 T / T_ref; one unit of cost is T_ref seconds of flight.
- ``accel``: w2 ∫||p''||² / (a_max² T_ref).
- ``density``: −w3 [log f_n(p_n(t_f)) + log f_e(p_e(t_f))] / 2, the log of the joint density of
  the end point.
- ``fim``: w4 [log(1 + e) / 2 + c e / (1 + e / E)], e = softplus(v − 1),
  v = tr(J⁻¹) / σ_goal², σ_goal = :data:`GOAL_FRACTION` max_sigma, c =
  :data:`VARIANCE_EXCESS_WEIGHT`, E = :data:`EXCESS_CAP`: the A-optimal criterion on the
  posterior, free below the goal (information the termination rule does not need is not bought),
  like a log far above it (scale-free: halving the variance is worth the same whatever σ), with
  a bounded linear price just above it.
- ``estimate``: w5 ||p(t_f) − p̂||² / (2 sig2), a pull of the end point to the estimate: the
  density's resolution (domain width over its order, about 2 m with the paper's settings) is
  coarser than r_t.
- ``discriminate``: −w6 log(1 + D / :data:`DISCRIMINATION_CHI2`) / 2 while the estimate is
  ambiguous, D the expected χ² between the two hypotheses' predicted measurements along the plan
  (the FIM about one candidate cannot see that a path along their line of symmetry tells them
  apart no better than standing still).
- ``misidentify``: w7 / (1 + exp(D / 2)), on the first leg only (w7 = w4 L, L =
  :data:`MISIDENTIFY_COST`): the price of the first replan picking the wrong one of a mirror pair
  across the leg, times its probability.
- ``to_go``: w8 t_go / T_ref (w8 = w4 w1), once the fix is within reach: the seconds of flight
  the termination rule still needs after the plan (:func:`time_to_go`). A hover leaves t_go as it
  is and pays its own time; a loop pays its time and buys t_go down faster.

**Joint planning for several beacons** (``build_nlp(cfg, joint_slots=N)``, N > 0; a separate
NLP: the one-beacon NLP above is built and solved exactly as without it). Extra parameters
(:data:`JOINT_PARAMETERS`): ``next`` the beacon after the plan's (the next of the tour) and
``wnext`` its weight; ``oth``, ``oinfo``, ``ow`` the other unlocalized beacons' estimates,
information (xx, xy, yy) and weights, N slots (weight 0: unused). Extra cost terms:

- ``next``: wnext t_next / T_ref, t_next = √(d² + 1) / v_max + (v_max − v(t_f)·u) / a_max, d
  and u the distance and direction from p(t_f) to ``next``: the seconds from the plan's end to
  the next beacon, a turn included (a U-turn at full speed costs 2 v_max / a_max), so that the
  plan arrives heading on rather than stopping or turning away.
- ``others``: Σ_j ow_j × the ``fim`` term of beacon j's posterior (its prior ``oinfo`` plus
  the plan's measurements about ``oth``): the information the plan buys about the beacons it
  is not flying to; with every ``ow`` 0 the joint NLP is the one-beacon problem (plus ``next``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from companion.config import Config
from companion.maths import bernstein, density, fim
from companion.maths.bernstein import FloatArray

__all__ = [
    "DISCRIMINATION_CHI2",
    "EXCESS_CAP",
    "GOAL_FRACTION",
    "JOINT_PARAMETERS",
    "MISIDENTIFY_COST",
    "PARAMETERS",
    "PATH_LOSS_PARAMETERS",
    "TOGO_GOAL_FRACTION",
    "TOGO_HORIZON_S",
    "TOGO_RATE_FRACTION",
    "TOGO_SIGMA_RATIO",
    "T_REF_S",
    "VARIANCE_EXCESS_WEIGHT",
    "WEIGHT_NAMES",
    "PlannerNlp",
    "build_nlp",
    "density_domain",
    "path_loss_unknowns",
    "time_to_go",
]

T_REF_S = 10.0
"""Reference time for the scaled cost: one unit of cost is worth this many seconds of flight."""

_LOG_FLOOR = 1e-12

GOAL_FRACTION = 0.8
"""The information term aims at a posterior variance of (this fraction of max_sigma)²."""
VARIANCE_EXCESS_WEIGHT = 0.5
"""Slope of the extra information cost once the posterior variance exceeds the goal: the log
term alone flattens there, and a vehicle parked over its estimate (where a range measurement
carries no horizontal information) would never leave it to earn the missing information."""
EXCESS_CAP = 4.0
"""The linear price saturates at VARIANCE_EXCESS_WEIGHT * EXCESS_CAP: far above the goal (an
ambiguous fix, variance ~ 1e3 m^2) the log alone speaks, so no term dwarfs the others."""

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
not as far as a log would."""

WEIGHT_NAMES = ("time", "accel", "density", "fim", "estimate", "discriminate", "misidentify", "to_go")
"""The entries of the ``w`` parameter, in order: one weight per cost term of that name."""


def density_domain(cfg: Config) -> tuple[tuple[float, float], tuple[float, float]]:
    """The density's (north, east) domains: the search area widened by ``density.margin_m``."""
    area = cfg.area
    margin = cfg.density.margin_m
    return (
        (area.north_min_m - margin, area.north_max_m + margin),
        (area.east_min_m - margin, area.east_max_m + margin),
    )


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


def time_to_go(cfg: Config, var_go: float, info: Any, jxx: Any, jxy: Any, jyy: Any, inv_var: Any,
               alt: Any, gain: float) -> Any:
    """Seconds of flight the termination rule still needs after the plan (symbolic).

    The rule asks for the major axis of the estimate's covariance at most max_sigma, i.e.
    the smallest eigenvalue of the posterior information J at least 1 / max_sigma^2 (here
    1 / sigma_go^2 = 1 / ``var_go``, sigma_go = :data:`TOGO_GOAL_FRACTION` max_sigma). The
    missing information, gathered at the rate of a loop of radius rho = altitude about the
    estimate, takes this long: per measurement, a direction gets on average half of
    rho^2 / r^2 (range: 1/4) or gain rho^2 / r^4 (RSS: gain / (8 h^2)), over sigma^2.
    Only the next :data:`TOGO_HORIZON_S` seconds' worth is priced (the goal of this plan
    is the prior's smallest eigenvalue plus that much): with the whole deficit priced
    linearly a far goal rewards every second of flight, and the optimum runs off to the
    longest horizon (Ipopt then stops at its iteration limit).
    """
    per_meas = 0.25 if cfg.measurement.kind == "range" else gain / (8.0 * (alt * alt + 1.0))
    rate = TOGO_RATE_FRACTION * cfg.measurement.rate_hz * inv_var * per_meas
    lam_prior = _lam_min(info[0], info[1], info[2])
    target = ca.fmin(1.0 / var_go, lam_prior + TOGO_HORIZON_S * rate)
    gap_s = (target - _lam_min(jxx, jxy, jyy)) / rate  # at most TOGO_HORIZON_S
    return _softplus(gap_s, 2.0)  # ~ max(0, gap): nothing once the goal is met


def _fim_cost(jxx: Any, jxy: Any, jyy: Any, var_goal: float) -> Any:
    """The ``fim`` term's shape (weight 1) for the posterior information (jxx, jxy, jyy)."""
    var_ratio = (jxx + jyy) / (jxx * jyy - jxy * jxy + 1e-9) / var_goal
    excess = _softplus(var_ratio - 1.0, 8.0)
    return 0.5 * ca.log(1.0 + excess) + VARIANCE_EXCESS_WEIGHT * excess / (1.0 + excess / EXCESS_CAP)


def _joint_terms(sym: dict[str, Any], cp: Any, T: Any, m: int, pts: Any, height: Any, unit: Any,
                 inv_var: Any, n_meas: Any, var_goal: float, v_max: float, a_max: float,
                 slots: int) -> dict[str, Any]:
    """The joint NLP's ``next`` and ``others`` terms (module docstring)."""
    end = cp[m, :]
    v_end = m * (cp[m, :] - cp[m - 1, :]) / T
    gap = sym["next"].T - end
    dist = ca.sqrt(ca.sumsqr(gap) + NEXT_SOFTENING_M2)
    t_next = dist / v_max + (v_max - ca.dot(v_end, gap) / dist) / a_max
    others: Any = 0.0
    for j in range(slots):
        oxx, oxy, oyy = (inv_var * v for v in fim.fim_entries(pts, sym["oth"][j, :].T, height, unit))
        oi = sym["oinfo"]
        others = others + sym["ow"][j] * _fim_cost(oi[j, 0] + n_meas * oxx, oi[j, 1] + n_meas * oxy,
                                                   oi[j, 2] + n_meas * oyy, var_goal)
    return {"next": sym["wnext"] * t_next / T_REF_S, "others": others}


def _parameter_shapes(cfg: Config) -> dict[str, tuple[int, int]]:
    return {
        "p0": (1, 2),
        "v0": (1, 2),
        "phat": (2, 1),
        "info": (3, 1),  # prior information xx, xy, yy
        "sig2": (1, 1),  # sigma_est^2 + r_t^2
        "dens": (2, cfg.density.max_order),
        "alt": (1, 1),
        "inv_var": (1, 1),  # 1 / sigma^2 of the measurements (m^-2 or dB^-2; per replan)
        "w": (len(WEIGHT_NAMES), 1),
        "pair": (2, 2),  # the two hypotheses to tell apart (rows)
        "obs": (max(len(cfg.area.obstacles), 1), 3),  # north, east, keep-out radius
        "full": (2 + path_loss_unknowns(cfg),) * 2,  # prior information over [north, east, P0?, n?]
        "ple": (1, 1),  # the estimated path-loss exponent
    }


PARAMETERS = ("p0", "v0", "phat", "info", "sig2", "dens", "alt", "inv_var", "w", "pair", "obs")
"""The NLP's parameters by name, in the order of the solver's parameter vector."""

PATH_LOSS_PARAMETERS = ("full", "ple")
"""The parameters added when the path loss is estimated (:func:`path_loss_unknowns` > 0): the
full prior information over [north, east, P0?, n?] and the estimated path-loss exponent."""


JOINT_PARAMETERS = ("next", "wnext", "oth", "oinfo", "ow")
"""The parameters of the joint NLP (``joint_slots`` > 0), after the others: the next beacon of the
tour and its weight; the other unlocalized beacons' estimates, information (xx, xy, yy) and
weights, one row per slot."""

NEXT_SOFTENING_M2 = 1.0
"""d² + this under the square root of the ``next`` term: smooth where the end is on the next beacon."""


def _joint_shapes(slots: int) -> dict[str, tuple[int, int]]:
    return {"next": (2, 1), "wnext": (1, 1), "oth": (slots, 2), "oinfo": (slots, 3), "ow": (slots, 1)}


def path_loss_unknowns(cfg: Config) -> int:
    """How many path-loss parameters the estimator estimates with the position (RSS: P0 and/or
    n, those whose prior spread is > 0; range: none)."""
    if cfg.measurement.kind != "rss":
        return 0
    r = cfg.measurement.rss
    return int(r.p0_spread_db > 0.0) + int(r.path_loss_exponent_spread > 0.0)


@dataclass(frozen=True, slots=True, eq=False)
class PlannerNlp:
    """The built NLP: Ipopt's solver, the cost terms as a function, and the bounds.

    ``solver(x0=..., p=..., lbx=..., ubx=..., lbg=..., ubg=...)`` is CasADi's ``nlpsol``;
    ``terms(x, p)`` gives each cost term's value (names in ``term_names``). ``p`` comes from
    :meth:`parameters`.
    """

    solver: Any
    terms: Any
    term_names: tuple[str, ...]
    parameter_shapes: dict[str, tuple[int, int]]
    lbx: FloatArray
    ubx: FloatArray
    lbg: FloatArray
    ubg: FloatArray
    names: tuple[str, ...] = PARAMETERS
    free_altitude: bool = False
    path_loss_unknowns: int = 0

    def parameters(self, **values: ArrayLike) -> FloatArray:
        """The parameter vector from one value per name of ``names`` (:data:`PARAMETERS`, plus
        :data:`PATH_LOSS_PARAMETERS` when the path loss is estimated).

        Each value is flattened column-major (CasADi's order), so a matrix is passed as it is.
        ``ValueError`` when a value has not as many entries as its shape in ``parameter_shapes``.
        """
        if set(values) != set(self.names):
            raise TypeError(f"parameters takes exactly {self.names}, got {tuple(values)}")
        flat = [np.asarray(values[name], float).reshape(-1, order="F") for name in self.names]
        for name, v in zip(self.names, flat, strict=True):
            rows, cols = self.parameter_shapes[name]
            if v.size != rows * cols:
                raise ValueError(f"{name} must have {rows * cols} values ({rows} x {cols}), got {v.size}")
        return np.concatenate(flat)


def build_nlp(cfg: Config, *, joint_slots: int = 0) -> PlannerNlp:
    """Build the NLP of the module docstring for ``cfg`` (symbolic graph and Ipopt, once);
    ``joint_slots`` > 0: the joint NLP for several beacons, with that many other beacons' slots
    (range input, default cost mode only)."""
    if joint_slots and (cfg.planner.faithful or path_loss_unknowns(cfg)):
        raise ValueError("the joint NLP is for the default cost mode without path-loss unknowns")
    pc = cfg.planner
    m, m_el, K = pc.order, pc.elevated_order, pc.fim_samples
    v_max = cfg.vehicle.max_speed_m_s
    a_max = cfg.vehicle.max_accel_m_s2
    n_obs = len(cfg.area.obstacles)
    domain_n, domain_e = density_domain(cfg)
    var_goal = (GOAL_FRACTION * cfg.termination.max_sigma_m) ** 2
    var_go = (TOGO_GOAL_FRACTION * cfg.termination.max_sigma_m) ** 2
    n_q = path_loss_unknowns(cfg)
    names = PARAMETERS + (PATH_LOSS_PARAMETERS if n_q else ())
    shapes = {k: v for k, v in _parameter_shapes(cfg).items() if k in names}
    if joint_slots:
        names = names + JOINT_PARAMETERS
        shapes.update(_joint_shapes(joint_slots))
    T = ca.SX.sym("T")
    free = ca.SX.sym("c", m - 1, 2)  # c_2..c_m
    sym = {name: ca.SX.sym(name, *shapes[name]) for name in names}
    p0, v0, phat, info, sig2 = sym["p0"], sym["v0"], sym["phat"], sym["info"], sym["sig2"]
    dens, alt, inv_var, w, pair, obs = (sym[k] for k in ("dens", "alt", "inv_var", "w", "pair", "obs"))
    alt_lo, alt_hi = cfg.vehicle.altitude_bounds_m
    free_alt = alt_hi > alt_lo
    # the plan's altitude: a decision between the bounds, or the current one (parameter)
    h_var = ca.SX.sym("h") if free_alt else None
    height = h_var if h_var is not None else alt

    c1 = p0 + v0 * T / m
    cp = ca.vertcat(p0, c1, free)  # (m+1, 2)

    e_v = bernstein.elevation_matrix(2 * (m - 1), m_el)
    e_a = bernstein.elevation_matrix(2 * (m - 2), m_el)
    e_d = bernstein.elevation_matrix(2 * m, m_el)
    v2 = ca.mtimes(e_v.T, bernstein.speed_squared(cp, T))
    a2 = ca.mtimes(e_a.T, bernstein.accel_squared(cp, T))

    g = [v2[1:], a2]
    lbg = [np.full(m_el, -np.inf), np.full(m_el + 1, -np.inf)]
    ubg = [np.full(m_el, v_max**2), np.full(m_el + 1, a_max**2)]
    for j in range(n_obs):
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
    fn = density.pdf_symbolic(dens[0, :].T, end[0], *domain_n)
    fe = density.pdf_symbolic(dens[1, :].T, end[1], *domain_e)
    taus = np.arange(1, K + 1) / K
    samp = bernstein.basis(m, taus)  # (K, m+1)
    pts = ca.mtimes(samp, cp)  # (K, 2)
    h = cfg.measurement
    unit = fim.FimModel(kind=h.kind, sigma=1.0, path_loss_exponent=h.rss.path_loss_exponent)
    n_meas = h.rate_hz * T / K  # measurements represented by each sample
    if n_q:
        # the full information over [north, east, P0?, n?], the position's by the Schur complement
        ple = sym["ple"]
        gain: Any = (10.0 * ple / np.log(10.0)) ** 2
        unknown = tuple(k for k, s in (("p0", h.rss.p0_spread_db), ("n", h.rss.path_loss_exponent_spread))
                        if s > 0.0)
        pos_info = fim.schur_position_information(pts, phat, height, ple, h.rss.d0_m, unknown,
                                                  sym["full"], n_meas * inv_var)
    else:
        gain = unit.gain
        pos_info = None
    # the position-only FIM (the paper's; the faithful cost): the unit model's entries carry the
    # Jacobian gain already (RSS: (10 n / ln 10)^2 at the configured n)
    ixx, ixy, iyy = (inv_var * v for v in fim.fim_entries(pts, phat, height, unit))
    n_exp: Any = sym["ple"] if n_q else h.rss.path_loss_exponent
    if pc.faithful:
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
        if pos_info is not None:
            jxx, jxy, jyy = pos_info
        else:
            jxx = info[0] + n_meas * ixx
            jxy = info[1] + n_meas * ixy
            jyy = info[2] + n_meas * iyy
        # posterior variance (trace of the inverse), in units of the variance goal
        var_ratio = (jxx + jyy) / (jxx * jyy - jxy * jxy + 1e-9) / var_goal
        excess = _softplus(var_ratio - 1.0, 8.0)  # ~ max(0, v - 1): free below the goal
        dist2 = ca.sumsqr(end.T - phat)
        # expected chi^2 between the two mirror hypotheses from the planned measurements
        g_best = _predicted(pts, pair[0, :], height, h.kind, n_exp)
        g_alt = _predicted(pts, pair[1, :], height, h.kind, n_exp)
        disc = n_meas * inv_var * ca.sumsqr(g_best - g_alt)
        cost_terms = {
            "time": w[0] * T / T_REF_S,
            "accel": w[1] * accel_int / (a_max**2 * T_REF_S),
            "density": -w[2] * 0.5 * (ca.log(fn + _LOG_FLOOR) + ca.log(fe + _LOG_FLOOR)),
            "fim": w[3] * (0.5 * ca.log(1.0 + excess)
                           + VARIANCE_EXCESS_WEIGHT * excess / (1.0 + excess / EXCESS_CAP)),
            "estimate": w[4] * dist2 / (2.0 * sig2),
            "discriminate": -w[5] * 0.5 * ca.log(1.0 + disc / DISCRIMINATION_CHI2),
            # first leg: the expected cost of telling the wrong one of the pair
            "misidentify": w[6] / (1.0 + ca.exp(ca.fmin(disc / 2.0, 50.0))),
            # the flight the termination rule still needs after this plan, as time
            "to_go": w[7] * time_to_go(cfg, var_go, info, jxx, jxy, jyy, inv_var, height, gain) / T_REF_S,
        }
        if joint_slots:
            cost_terms.update(_joint_terms(sym, cp, T, m, pts, height, unit, inv_var, n_meas, var_goal,
                                           v_max, a_max, joint_slots))
    f = sum(cost_terms.values())

    x = ca.vertcat(T, ca.reshape(free, -1, 1), *([h_var] if h_var is not None else []))
    p = ca.vertcat(*(ca.reshape(sym[name], -1, 1) for name in names))
    sc = pc.solver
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
    solver = ca.nlpsol("bernstein_planner", "ipopt", {"x": x, "p": p, "f": f, "g": ca.vertcat(*g)}, opts)
    terms = ca.Function("terms", [x, p], list(cost_terms.values()), ["x", "p"], list(cost_terms))
    lbx = [pc.min_horizon_s] + [area.north_min_m] * (m - 1) + [area.east_min_m] * (m - 1)
    ubx = [pc.max_horizon_s] + [area.north_max_m] * (m - 1) + [area.east_max_m] * (m - 1)
    if free_alt:
        lbx.append(alt_lo)
        ubx.append(alt_hi)
    return PlannerNlp(
        solver=solver,
        terms=terms,
        term_names=tuple(cost_terms),
        parameter_shapes=shapes,
        lbx=np.array(lbx, dtype=float),
        ubx=np.array(ubx, dtype=float),
        lbg=np.concatenate(lbg),
        ubg=np.concatenate(ubg),
        names=names,
        free_altitude=free_alt,
        path_loss_unknowns=n_q,
    )
