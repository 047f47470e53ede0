"""The estimator's cost per update against the number of measurements: bounded, whatever the rate.

    .venv/bin/python benchmarks/estimator_cost.py [--config configs/rss.yaml] [--rate 10]
                                                  [--count 5000] [--seed 1] [--json OUT]

The estimator the configuration names (configs/rss.yaml: least squares over north, east, P0 and
n, the search area as a box, the covariance inflation), fed a seeded RSS beacon — the mock's
beacon of issue #14: target (14, −23) m, P0 −46 dBm, n 2.4, σ 3 dB — from a vehicle 10 m up
that spirals out from the start at 1 m/s and then circles the area's centre, at ``--rate`` Hz
(10 by default: the fastest beacon the estimator is meant for). Each update (``update`` +
``estimate``) is timed with ``time.perf_counter``. Printed: median and p95 of the update time
over the 100 updates up to n = 100, 1000 and 5000 measurements, each with its ratio to n = 100
(a bounded cost: the ratio stops growing once the window is full, n ≥ window), the working set
and prior sizes at each, and the final fix. ``--json OUT`` writes the same figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from companion.config import replace_path
from companion.config.loader import load_config
from companion.estimation import LeastSquaresEstimator, Measurement
from companion.maths.measurement import RssModel
from companion.search.models import make_estimator_from_config, measurement_model

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "rss.yaml"
PROBES = (100, 1000, 5000)
BLOCK = 100
"""Updates timed per probe: the BLOCK updates that end at the probe's measurement count."""
TARGET = np.array([14.0, -23.0])
TRUTH = {"p0_dbm": -46.0, "path_loss_exponent": 2.4, "sigma_db": 3.0}


def path(count: int, rate_hz: float, altitude_m: float) -> np.ndarray:
    """Sensor positions (count, 3): an Archimedean spiral out to 30 m at 1 m/s, then circling."""
    t = np.arange(count) / rate_hz
    # arc length of r = a·φ is ≈ a φ² / 2: φ(t) = sqrt(2 t / a) for 1 m/s, a = 30 / (6 π)
    a = 30.0 / (6.0 * np.pi)
    phi = np.sqrt(2.0 * t / a)
    r = np.minimum(a * phi, 30.0)
    spiral_end = (6.0 * np.pi) ** 2 * a / 2.0
    phi = np.where(t < spiral_end, phi, 6.0 * np.pi + (t - spiral_end) / 30.0)
    return np.stack((r * np.cos(phi), r * np.sin(phi), np.full(count, -altitude_m)), axis=1)


def run(config: str, rate_hz: float, count: int, seed: int) -> dict[str, object]:
    cfg = replace_path(load_config(config), "measurement.rate_hz", rate_hz)
    model = measurement_model(cfg)
    if not isinstance(model, RssModel):
        raise SystemExit(f"{config}: measurement.kind must be rss for this benchmark")
    truth = model.with_path_loss(TRUTH["p0_dbm"], TRUTH["path_loss_exponent"])
    est = make_estimator_from_config(cfg, model)
    rng = np.random.default_rng(seed)
    sensors = path(count, rate_hz, cfg.vehicle.search_altitude_m)
    z = truth.predict_many(sensors, TARGET) + TRUTH["sigma_db"] * rng.standard_normal(count)
    times = np.empty(count)
    sizes: dict[int, tuple[int, int]] = {}
    for k in range(count):
        m = Measurement(time_s=k / rate_hz, sensor_north_m=float(sensors[k, 0]),
                        sensor_east_m=float(sensors[k, 1]), sensor_down_m=float(sensors[k, 2]),
                        value=float(z[k]), kind="rss")
        t0 = time.perf_counter()
        est.update(m)
        est.estimate()
        times[k] = time.perf_counter() - t0
        if k + 1 in PROBES and isinstance(est, LeastSquaresEstimator):
            sizes[k + 1] = (est.working_set_size, est.prior_count)
    probes = {}
    for n in PROBES:
        if n > count:
            continue
        block = times[n - BLOCK: n] * 1e3
        probes[n] = {"median_ms": float(np.median(block)), "p95_ms": float(np.percentile(block, 95)),
                     "working_set": sizes.get(n, (0, 0))[0], "prior_count": sizes.get(n, (0, 0))[1]}
    base = probes[PROBES[0]]
    for p in probes.values():
        p["ratio_median"] = p["median_ms"] / base["median_ms"]
        p["ratio_p95"] = p["p95_ms"] / base["p95_ms"]
    e = est.estimate()
    final = None if e is None else {
        "north_m": e.north_m, "east_m": e.east_m, "sigma_m": e.sigma_m,
        "error_m": float(np.hypot(e.north_m - TARGET[0], e.east_m - TARGET[1])),
        "p0_dbm": e.p0_dbm, "p0_sigma_db": e.p0_sigma_db, "path_loss_exponent": e.path_loss_exponent,
        "path_loss_exponent_sigma": e.path_loss_exponent_sigma}
    return {"config": str(config), "rate_hz": rate_hz, "count": count, "seed": seed,
            "estimator": cfg.estimator.kind, "window": cfg.estimator.window, "probes": probes,
            "final": final}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(DEFAULT_CONFIG))
    ap.add_argument("--rate", type=float, default=10.0, help="measurement rate (Hz)")
    ap.add_argument("--count", type=int, default=max(PROBES))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    out = run(args.config, args.rate, args.count, args.seed)
    print(f"estimator {out['estimator']} (window {out['window']}), {args.rate:g} Hz, "
          f"{args.count} RSS measurements, P0 and n unknown")
    probes = out["probes"]
    assert isinstance(probes, dict)
    for n, p in probes.items():
        print(f"n = {n:5d}: median {p['median_ms']:6.2f} ms, p95 {p['p95_ms']:6.2f} ms "
              f"(x{p['ratio_median']:.2f} / x{p['ratio_p95']:.2f} of n = {PROBES[0]}); "
              f"working set {p['working_set']}, prior {p['prior_count']}")
    f = out["final"]
    if isinstance(f, dict):
        print(f"final fix {f['error_m']:.2f} m from the target, 1-sigma {f['sigma_m']:.2f} m; "
              f"P0 {f['p0_dbm']:.1f} +- {f['p0_sigma_db']:.1f} dBm, "
              f"n {f['path_loss_exponent']:.2f} +- {f['path_loss_exponent_sigma']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
