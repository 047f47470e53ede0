"""Benchmarks that print figures (median, p95, max; ratios against a same-process baseline).

``companion bench planner``: a fixed, reproducible set of planning problems, taken from
closed-loop simulations with seeded targets, each solved single-threaded by a planner built
once. The baseline is the same problems solved cold (no warm start), in the same process. With
an RSS path loss to estimate or a free altitude, the same problems are also solved by the
position-only planner (P0 and n known at their nominal values, the altitude fixed: the NLP of
the 2-D paper problem), in the same process, for the cost of the larger unknown.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable

import numpy as np

from companion.config import Config, replace_path
from companion.planning import Planner, PlanRequest, PlanResult
from companion.study.sim import simulate

log = logging.getLogger(__name__)

BENCH_TARGETS: tuple[tuple[float, float], ...] = (
    (-25.0, 15.0), (30.0, 30.0), (-10.0, -32.0), (5.0, 20.0), (28.0, -12.0), (-33.0, -5.0),
)


def collect_requests(cfg: Config, targets: tuple[tuple[float, float], ...] = BENCH_TARGETS,
                     seed: int = 7) -> list[PlanRequest]:
    """The planning problems met in simulated missions (deterministic for cfg and seed)."""
    planner = Planner(cfg)
    captured: list[PlanRequest] = []
    original = planner.plan

    def recording(req: PlanRequest) -> PlanResult:
        captured.append(req)
        return original(req)

    planner.plan = recording  # type: ignore[method-assign]  # capture the problems met in flight
    for i, tgt in enumerate(targets):
        simulate(cfg, tgt, seed + i, planner=planner)
    return captured


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(np.max(a))}


def position_only(cfg: Config) -> Config | None:
    """``cfg`` with the path loss known at its nominal values and the altitude fixed at
    search_altitude_m (the planner's NLP without the Schur complement and the altitude
    variable); None when ``cfg`` is that already."""
    r = cfg.measurement.rss
    unknown = cfg.measurement.kind == "rss" and (r.p0_spread_db > 0 or r.path_loss_exponent_spread > 0)
    lo, hi = cfg.vehicle.altitude_bounds_m
    if not unknown and lo == hi:
        return None
    for key in ("measurement.rss.p0_spread_db", "measurement.rss.path_loss_exponent_spread"):
        cfg = replace_path(cfg, key, 0.0)
    for key in ("vehicle.min_altitude_m", "vehicle.max_altitude_m"):
        cfg = replace_path(cfg, key, None)
    return cfg


def bench_planner(cfg: Config, progress: Callable[[int, int], None] | None = None) -> dict[str, object]:
    """Solve every collected problem warm (as in flight) and cold (baseline), and with the
    position-only planner when ``cfg`` has more unknowns (:func:`position_only`); return figures."""
    requests = collect_requests(cfg)
    planner = Planner(cfg)
    simple_cfg = position_only(cfg)
    simple = Planner(simple_cfg) if simple_cfg is not None else None
    simple_ms: list[float] = []
    warm_ms: list[float] = []
    cold_ms: list[float] = []
    iters: list[int] = []
    failures = 0
    total = len(requests)
    for i, req in enumerate(requests):
        t0 = time.perf_counter()
        res = planner.plan(req)
        warm_ms.append((time.perf_counter() - t0) * 1e3)
        iters.append(res.iterations)
        failures += 0 if res.ok else 1
        t0 = time.perf_counter()
        planner.plan(dataclasses.replace(req, previous=None))
        cold_ms.append((time.perf_counter() - t0) * 1e3)
        if simple is not None:
            t0 = time.perf_counter()
            simple.plan(req)
            simple_ms.append((time.perf_counter() - t0) * 1e3)
        if progress is not None:
            progress(i + 1, total)
    w = _stats(warm_ms)
    c = _stats(cold_ms)
    out: dict[str, object] = {
        "cases": total,
        "median_ms": w["median"], "p95_ms": w["p95"], "max_ms": w["max"],
        "median_iterations": float(np.median(iters)),
        "failures": failures,
        "baseline_cold": {"median_ms": c["median"], "p95_ms": c["p95"], "max_ms": c["max"]},
        "ratio_median_warm_over_cold": w["median"] / c["median"],
    }
    if simple_ms:
        s = _stats(simple_ms)
        out["baseline_position_only"] = {"median_ms": s["median"], "p95_ms": s["p95"], "max_ms": s["max"]}
        out["ratio_median_over_position_only"] = w["median"] / s["median"]
    return out
