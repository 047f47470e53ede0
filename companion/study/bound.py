"""The omniscient bound on t_f that every run of a study is compared with."""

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


def bound_for(cfg: Config, target_ne_m: tuple[float, float]) -> float:
    """:func:`lower_bound_s` from the configured start point to a target."""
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
