"""When the search is over: the termination test on the own estimate, and what counts as a fix."""

from __future__ import annotations

import numpy as np

from companion.config import Config
from companion.estimation import Estimate
from companion.maths.bernstein import FloatArray


def meets_precision(cfg: Config, est: Estimate | None) -> bool:
    """The estimate is certain enough for the termination rule (unambiguous, enough readings,
    the 1-sigma radius of the position's marginal covariance at most max_sigma): only arriving
    within r_t is missing."""
    if est is None or getattr(est, "ambiguous", False):
        return False
    tc = cfg.termination
    return est.n_measurements >= tc.min_measurements and est.sigma_m <= tc.max_sigma_m


def is_localized(cfg: Config, est: Estimate | None, position_ne_m: FloatArray) -> bool:
    """The termination test: near the own estimate, and the estimate certain enough."""
    if est is None or not meets_precision(cfg, est):
        return False
    d = float(np.hypot(position_ne_m[0] - est.north_m, position_ne_m[1] - est.east_m))
    return d < cfg.termination.radius_m


def finishes(cfg: Config, est: Estimate | None) -> bool:
    """The plan only has to arrive: the estimate meets the precision and ``planner.finish``
    applies to this beacon's kind."""
    mode = cfg.planner.finish
    applies = mode == "always" or (mode == "rss" and cfg.measurement.kind == "rss")
    return applies and not cfg.planner.faithful and meets_precision(cfg, est)


def own_sigma(est: Estimate) -> float:
    """1-sigma radius of the best candidate itself: an ambiguous estimate's covariance is
    inflated by d d^T towards its mirror (d = alternative - best); the terminal pull uses the
    candidate's own spread (the information term keeps the inflated one, which is what makes the
    planner seek the measurements that tell the two apart)."""
    alt = getattr(est, "alternative_ne", None)
    if not getattr(est, "ambiguous", False) or alt is None:
        return float(est.sigma_m)
    d = np.asarray(alt, dtype=float) - np.array([est.north_m, est.east_m])
    own = np.asarray(est.cov, dtype=float) - np.outer(d, d)
    return float(np.sqrt(max(float(np.max(np.linalg.eigvalsh(0.5 * (own + own.T)))), 0.0)))


def is_first_fix(est: Estimate) -> bool:
    """The estimator knows only a range circle (no baseline yet): see estimator's first-fix policy."""
    return bool(getattr(est, "ambiguous", False)) and getattr(est, "alternative_ne", None) is None \
        and not est.converged
