"""Mission time over MAVLink (companion + sitl_mock on loopback) against `companion sim`.

    .venv/bin/python benchmarks/mavlink_vs_sim.py [--flavor px4|ardupilot] [--seed K] [--out DIR]

For five fixed targets, runs the closed-loop simulation (ideal tracking) and the full MAVLink
mission against the mock (same configuration, same seed numbers and noise sigma; the sim and
the mock draw their noise from different generators, so the two see different noise), and
prints the time to localize of each, the ratio MAVLink / sim per target, and the ratio of the
means. The MAVLink time is counted from the start of the search (engaged in OFFBOARD/GUIDED),
like the sim's t = 0.

The time to localize of one target is bimodal in the noise (whether the estimate's sigma
reaches the bound before the vehicle parks over it, or one small loop later: about 8 s), so
one sim run per target is a noisy reference. Each target is therefore also simulated with
``--sim-seeds`` further seeds (cheap) and the MAVLink time is set against that median too.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from companion.cli.flight import run_demo_mission
from companion.cli.main import DEFAULT_CONFIG
from companion.config import replace_path
from companion.config.loader import load_config
from companion.study.sim import simulate

TARGETS = ((-25.0, 15.0), (18.0, -12.0), (30.0, 25.0), (-8.0, -30.0), (10.0, 28.0))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flavor", choices=["px4", "ardupilot"], default="px4")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--sigma", type=float, default=0.3)
    ap.add_argument("--out", default="out/mavlink_vs_sim")
    ap.add_argument("--sim-seeds", type=int, default=20, help="sim runs per target for the median")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    cfg = replace_path(load_config(DEFAULT_CONFIG), "measurement.sigma_m", args.sigma)
    rows = []
    for i, tgt in enumerate(TARGETS):
        seed = args.seed + i
        s = simulate(cfg, tgt, seed)
        many = [simulate(cfg, tgt, 1000 * (i + 1) + k) for k in range(args.sim_seeds)]
        many_t = [m.time_s for m in many if m.localized]
        sim_median = float(np.median(many_t)) if many_t else float("nan")
        report, stats = run_demo_mission(cfg, flavour=args.flavor, target=tgt, seed=seed, sigma=args.sigma,
                                         out=Path(args.out) / f"target{i}")
        t_link = report["time_to_localize_s"]
        rows.append({"target": tgt, "seed": seed, "sim_s": s.time_s if s.localized else None,
                     "mavlink_s": t_link, "mavlink_error_m": report["estimate_error_m"],
                     "sim_error_m": s.eloc_final_m, "sim_median_s": sim_median,
                     "sim_runs_localized": len(many_t), "sim_runs": len(many)})
        ratio = (t_link / s.time_s) if (t_link and s.localized) else float("nan")
        print(f"target ({tgt[0]:6.1f}, {tgt[1]:6.1f})  sim {s.time_s:6.1f} s  mavlink "
              f"{t_link if t_link is not None else float('nan'):6.1f} s  ratio {ratio:5.2f}  "
              f"errors {s.eloc_final_m:.2f} / {report['estimate_error_m'] or float('nan'):.2f} m; "
              f"sim over {len(many)} seeds: median {sim_median:5.1f} s "
              f"(min {min(many_t, default=float('nan')):.1f}, max {max(many_t, default=float('nan')):.1f}), "
              f"mavlink / median {(t_link or float('nan')) / sim_median:5.2f}", flush=True)
    sim_t = [r["sim_s"] for r in rows]
    link_t = [r["mavlink_s"] for r in rows]
    ok = all(x is not None for x in sim_t + link_t)
    if ok:
        ratios = np.array(link_t, dtype=float) / np.array(sim_t, dtype=float)
        print(f"mean sim {np.mean(sim_t):.1f} s, mean mavlink {np.mean(link_t):.1f} s, ratio of means "
              f"{np.mean(link_t) / np.mean(sim_t):.3f}; per target ratio median {np.median(ratios):.3f}, "
              f"max {np.max(ratios):.3f}")
        med = np.array([r["sim_median_s"] for r in rows], dtype=float)
        r_med = np.array(link_t, dtype=float) / med
        print(f"against the sim's per-target medians: mean {np.mean(med):.1f} s, ratio of means "
              f"{np.mean(link_t) / np.mean(med):.3f}; per target median {np.median(r_med):.3f}, "
              f"max {np.max(r_med):.3f}")
    else:
        print("some missions did not localize", file=sys.stderr)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
