"""The bound on t_f that every run of a study is compared with.

Range input: :func:`lower_bound_s`, the straight-line flight to within r_t of the target.
RSS input: :func:`rss_bound_s`, the flight to the best circle plus the samples the termination
rule needs at the best altitude's information rate (:func:`rss_samples_needed`; docs/rss.md).
"""

from __future__ import annotations

import math

from companion.config import Config


def lower_bound_s(distance_m: float, radius_m: float, v_max_m_s: float, a_max_m_s2: float) -> float:
    """Minimum time to cover ``distance_m - radius_m`` from rest, speed <= v_max, accel <= a_max.

    No terminal-velocity constraint (the vehicle may arrive at full speed), so with
    d' = d - r_t: t = sqrt(2 d' / a) if d' <= v^2 / (2 a) (never reaches v_max), else
    d' / v + v / (2 a) (accelerate for v / a, then cruise); 0 if d' <= 0. An omniscient
    bound: a vehicle that knew the target would still need this long to come within r_t.
    """
    if v_max_m_s <= 0 or a_max_m_s2 <= 0:
        raise ValueError(f"limits must be positive, got v_max={v_max_m_s}, a_max={a_max_m_s2}")
    d = distance_m - radius_m
    if d <= 0:
        return 0.0
    if d <= v_max_m_s**2 / (2.0 * a_max_m_s2):
        return math.sqrt(2.0 * d / a_max_m_s2)
    return d / v_max_m_s + v_max_m_s / (2.0 * a_max_m_s2)


def rss_samples_needed(path_loss_exponent: float, sigma_db: float, altitude_m: float,
                       max_sigma_m: float) -> int:
    """The fewest RSS samples from altitude h after which the position's 1-sigma can be below max_sigma_m.

    A sample RSS = P0 - 10 n log10(sqrt(rho^2 + h^2)) + N(0, sigma^2) at horizontal distance rho
    from the target has the gradient g(rho) u with respect to the target's horizontal position,
    u the unit vector from the receiver to the target and g(rho) = (10 n / ln 10) rho / (rho^2 + h^2),
    largest on the circle rho = h: g* = 10 n / (2 h ln 10). With P0 and n known, N samples give the
    information J = sum g_k^2 u_k u_k^T / sigma^2, whose trace is at most N g*^2 / sigma^2, so its
    smallest eigenvalue is at most half that (equality: on the circle, in evenly spread directions).
    The termination rule asks for a major-axis 1-sigma <= s, i.e. lambda_min(J) >= 1 / s^2, hence
    N >= 2 sigma^2 / (g*^2 s^2) = 8 h^2 sigma^2 (ln 10)^2 / (100 n^2 s^2). Unknown P0 and n only
    take information away (a Schur complement), so the bound holds for them too.
    """
    for name, x in (("path_loss_exponent", path_loss_exponent), ("sigma_db", sigma_db),
                    ("altitude_m", altitude_m), ("max_sigma_m", max_sigma_m)):
        if not x > 0:
            raise ValueError(f"{name} must be positive, got {x}")
    g_best = 10.0 * path_loss_exponent / (2.0 * altitude_m * math.log(10.0))
    return math.ceil(2.0 * sigma_db**2 / (g_best**2 * max_sigma_m**2) - 1e-9)


def rss_bound_s(cfg: Config, target_ne_m: tuple[float, float]) -> float:
    """The information bound of an RSS run: the flight from the start to the best circle (radius
    h_min around the target, h_min the lowest altitude allowed) plus the samples the termination
    rule needs there (:func:`rss_samples_needed`, at least ``termination.min_measurements``) at
    ``measurement.rate_hz``. The simulated beacon's truth (``sim.truth_*``) gives n and sigma.
    """
    v, r, sc = cfg.vehicle, cfg.measurement.rss, cfg.sim
    h = v.altitude_bounds_m[0]
    n = r.path_loss_exponent if sc.truth_path_loss_exponent is None else sc.truth_path_loss_exponent
    sigma = r.sigma_db if sc.truth_sigma_db is None else sc.truth_sigma_db
    t = cfg.termination
    samples = max(rss_samples_needed(n, sigma, h, t.max_sigma_m), t.min_measurements)
    d = math.hypot(target_ne_m[0] - v.start_north_m, target_ne_m[1] - v.start_east_m)
    return lower_bound_s(d, h, v.max_speed_m_s, v.max_accel_m_s2) + samples / cfg.measurement.rate_hz


def bound_for(cfg: Config, target_ne_m: tuple[float, float]) -> float:
    """The bound of a run: :func:`lower_bound_s` from the start to within r_t of the target for
    range input, :func:`rss_bound_s` for RSS input."""
    if cfg.measurement.kind == "rss":
        return rss_bound_s(cfg, target_ne_m)
    v = cfg.vehicle
    d = math.hypot(target_ne_m[0] - v.start_north_m, target_ne_m[1] - v.start_east_m)
    return lower_bound_s(d, cfg.termination.radius_m, v.max_speed_m_s, v.max_accel_m_s2)


def tour_bound_for(cfg: Config, targets_ne_m: list[tuple[float, float]]) -> float:
    """Several targets: the shortest open tour from the start through all of them at full speed
    (each leg shortened by r_t), with one acceleration from rest: an omniscient lower bound."""
    import itertools

    v = cfg.vehicle
    r_t = cfg.termination.radius_m
    start = (v.start_north_m, v.start_east_m)
    best = math.inf
    for order in itertools.permutations(range(len(targets_ne_m))):
        here, d = start, 0.0
        for i in order:
            d += max(math.hypot(targets_ne_m[i][0] - here[0], targets_ne_m[i][1] - here[1]) - r_t, 0.0)
            here = targets_ne_m[i]
        best = min(best, d)
    return lower_bound_s(best + r_t, r_t, v.max_speed_m_s, v.max_accel_m_s2)
