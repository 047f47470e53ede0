"""The planning problem posed at each replan: the point to aim at, the information, the density."""

from __future__ import annotations

import numpy as np

from companion.config import Config
from companion.estimation import Estimate
from companion.maths import density
from companion.maths.bernstein import FloatArray
from companion.maths.trajectory import Trajectory
from companion.planning import PlanRequest
from companion.search.termination import finishes, is_first_fix, own_sigma


def _alternative_of(est: Estimate) -> FloatArray | None:
    alt = getattr(est, "alternative_ne", None)
    if not getattr(est, "ambiguous", False) or alt is None:
        return None
    return np.asarray(alt, dtype=float)


def information_of(est: Estimate) -> FloatArray:
    """The information matrix (inverse covariance) of an estimate, regularised."""
    cov = np.asarray(est.cov, dtype=float)
    cov = 0.5 * (cov + cov.T) + 1e-9 * np.eye(2)
    return np.linalg.inv(cov)


EXPLORE_PAIR_BEARING_DEG = 45.0
"""Bearing, from straight on, of the mirror pair the first leg is bent to tell apart."""


def _explore_direction(cfg: Config, pos: FloatArray, vel: FloatArray,
                       previous: Trajectory | None) -> FloatArray:
    """The unit vector "straight on": the current velocity if moving, else the direction of the
    previous plan, else towards the centre of the search area (north when already there)."""
    a = cfg.area
    p = np.asarray(pos, dtype=float)
    d = np.asarray(vel, dtype=float)
    if float(np.hypot(*d)) < 0.2 and previous is not None:
        d = previous.end - previous.start
    if float(np.hypot(*d)) < 0.2:
        d = np.array([(a.north_min_m + a.north_max_m) / 2, (a.east_min_m + a.east_max_m) / 2]) - p
    n = float(np.hypot(*d))
    return d / n if n > 1.0 else np.array([1.0, 0.0])


def _circle_radius(est: Estimate) -> float:
    """Radius of the range circle of a first fix (its covariance is R^2 I), at least 1 m."""
    return float(np.sqrt(max(np.max(np.linalg.eigvalsh(np.asarray(est.cov))), 1.0)))


def exploration_point(cfg: Config, pos: FloatArray, vel: FloatArray, est: Estimate,
                      previous: Trajectory | None) -> FloatArray:
    """Where to fly while only a range circle is known: straight on, one replan period away.

    With a single range every point of the circle is equally likely, so any direction breaks the
    symmetry as well as another, and keeping it avoids flying back and forth. The NLP with its
    FIM term would otherwise face a rotationally symmetric problem (a continuum of optima). The
    point is at most ``v_max * replan_period_s`` ahead (or on the circle, if nearer): the leg is
    flown for one period only, and one polynomial stretched to a point 30-50 m away would still
    be ramping up to half speed when the next replan comes.
    """
    direction = _explore_direction(cfg, pos, vel, previous)
    reach = cfg.vehicle.max_speed_m_s * cfg.planner.replan_period_s
    return np.asarray(pos, dtype=float) + direction * min(_circle_radius(est), reach)


def explore_pair(cfg: Config, pos: FloatArray, vel: FloatArray, est: Estimate,
                 previous: Trajectory | None) -> FloatArray:
    """A mirror pair of the range circle across the first leg (rows: right, left of it).

    A straight leg cannot tell a target from its mirror image across the line of travel. The
    planner with its information term bends the leg so that its measurements tell this pair
    apart (``PlanRequest.explore_pair_ne``), and the first replan mostly picks the right side;
    without the FIM term the leg stays straight and the first replan picks one of two equally
    likely candidates. The pair lies at :data:`EXPLORE_PAIR_BEARING_DEG` either side of
    straight on: a pair at bearing phi is 2 R sin(phi) apart and a small bend separates their
    ranges by a part proportional to sin(phi), so the pair at 45 degrees asks for twice the
    bend that tells the pair abeam apart, and covers the half of the circle where a wrong pick
    costs most.
    """
    d = _explore_direction(cfg, pos, vel, previous)
    right = np.array([-d[1], d[0]])
    centre = np.array([est.north_m, est.east_m])
    r = _circle_radius(est)
    phi = np.radians(EXPLORE_PAIR_BEARING_DEG)
    return np.vstack([centre + r * (np.cos(phi) * d + np.sin(phi) * right),
                      centre + r * (np.cos(phi) * d - np.sin(phi) * right)])


def full_information_of(state: tuple[FloatArray, FloatArray] | None, est: Estimate) -> FloatArray | None:
    """The information over the estimator's whole state [north, east, P0?, n?] (the inverse of
    its full covariance, ``state`` = (θ, covariance) as ``state_estimate()`` gives them), with
    the position block's Schur complement equal to the estimate's own information; None when
    the state is the position only or not known."""
    if state is None:
        return None
    cov = np.asarray(state[1], dtype=float)
    if cov.ndim != 2 or cov.shape[0] <= 2 or cov.shape[0] != cov.shape[1] or not np.all(np.isfinite(cov)):
        return None
    cov = 0.5 * (cov + cov.T)
    cov[:2, :2] = np.asarray(est.cov, dtype=float)  # the published marginal (ambiguity included)
    cov = cov + 1e-9 * np.eye(cov.shape[0])
    try:
        info = np.linalg.inv(cov)
    except np.linalg.LinAlgError:
        return None
    return np.asarray(0.5 * (info + info.T))


def make_request(cfg: Config, t_s: float, pos: FloatArray, vel: FloatArray, est: Estimate,
                 dens: density.Density2D, altitude_m: float, previous: Trajectory | None, *,
                 state: tuple[FloatArray, FloatArray] | None = None) -> PlanRequest:
    """The planning problem at ``t_s`` from the vehicle's state (``altitude_m`` its commanded
    altitude), the estimate and the density; ``state`` the estimator's full (θ, covariance)."""
    first = is_first_fix(est)
    # the finish: the estimate is certain enough and only arriving is missing. A plan that
    # still buys information (its goal is stricter than the rule's) would end at the estimate
    # only after a loop, and each replan would put the arrival off by one more loop.
    finish = not first and finishes(cfg, est)
    explore = first or finish
    if first:
        target = exploration_point(cfg, pos, vel, est, previous)
    else:
        target = np.array([est.north_m, est.east_m])
    pair = explore_pair(cfg, pos, vel, est, previous) if first else None
    return PlanRequest(
        t_start_s=t_s, position_ne_m=pos, velocity_ne_m_s=vel,
        estimate_ne_m=target, information=information_of(est),
        sigma_est_m=0.0 if explore else own_sigma(est),
        density_params=dens.fixed_size_parameters(cfg.density.max_order),
        altitude_m=altitude_m, previous=None if explore else previous, explore=explore,
        alternative_ne=_alternative_of(est) if not explore else None, explore_pair_ne=pair,
        measurement_sigma=cfg.measurement.rss.sigma_db if cfg.measurement.kind == "rss"
        else cfg.measurement.sigma_m,
        full_information=full_information_of(state, est) if cfg.measurement.kind == "rss" else None,
        path_loss_exponent=est.path_loss_exponent)
