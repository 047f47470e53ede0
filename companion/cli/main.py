"""The ``companion`` command line: ``run``, ``demo``, ``sim``, ``paper``, ``study``, ``replay``, ``bench``.

The CLI prints for people (progress, a summary) and writes machine-readable JSON where asked
with ``--json``. Library modules only log.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

from companion.cli.area import outside_area, warn_target_outside
from companion.cli.paths import input_file, output_dir, output_file
from companion.config import Config, config_from_dict, replace_path
from companion.config.loader import load_config
from companion.errors import CompanionError, ConfigError, InputError

log = logging.getLogger("companion")

EXIT_INTERNAL_ERROR = 70  # EX_SOFTWARE: 0 localized, 1 not, 2 bad config or usage, 128 + n signal n
DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "default.yaml"


def parse_pair(text: str) -> tuple[float, float]:
    """``"N,E"`` -> (north_m, east_m)."""
    try:
        a, b = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two numbers as N,E, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise argparse.ArgumentTypeError(f"expected two finite numbers as N,E, got {text!r}")
    return a, b


def _load(path: str | None) -> Config:
    if path is None:
        return load_config(DEFAULT_CONFIG) if DEFAULT_CONFIG.exists() else config_from_dict({})
    return load_config(path)


def _write_json(path: str, data: Any) -> None:
    """Write ``data`` to ``path``, whose directory :func:`output_file` checked before the work."""
    Path(path).write_text(json.dumps(data, indent=2, default=float) + "\n", encoding="utf-8")


def cmd_sim(args: argparse.Namespace) -> int:
    from companion.cli.flight import apply_overrides
    from companion.study.sim import simulate

    cfg = _load(args.config)
    if args.json:
        output_file(args.json)
    if args.sigma is not None:
        cfg = replace_path(cfg, "measurement.sigma_m", args.sigma)
    if args.no_fim:
        cfg = replace_path(cfg, "planner.fim", False)
    if args.faithful:
        cfg = replace_path(cfg, "planner.faithful", True)
    cfg = apply_overrides(cfg, args.set or [])
    targets = args.target or [(-25.0, 15.0)]
    for t in targets:
        warn_target_outside(cfg, t)
    if len(targets) > 1:
        return _sim_multi(cfg, targets, args)
    args.target = targets[0]
    res = simulate(cfg, args.target, args.seed)
    s = res.summary()
    est = s["estimate"]
    print(f"target        : ({args.target[0]:.2f}, {args.target[1]:.2f}) m"
          + ("" if outside_area(cfg, *args.target) is None else ", outside the search area"))
    if est is not None:
        assert isinstance(est, dict)
        print(f"estimate      : ({est['north_m']:.2f}, {est['east_m']:.2f}) m, "
              f"1-sigma {est['sigma_m']:.3f} m"
              + ("" if outside_area(cfg, est["north_m"], est["east_m"]) is None
                 else ", outside the search area"))
    state = "LOCALIZED" if res.localized else "NOT localized (t_max reached)"
    print(f"result        : {state}")
    print(f"t_f           : {res.time_s:.1f} s")
    print(f"e_loc(t_f)    : {res.eloc_final_m:.3f} m")
    print(f"e_loc(20 s)   : {res.eloc_20_m:.3f} m")
    st = s["solve_time_ms"]
    assert isinstance(st, dict)
    print(f"replans       : {s['replans']} (failures {s['planner_failures']}), solve median "
          f"{st['median']:.1f} ms, p95 {st['p95']:.1f} ms, max {st['max']:.1f} ms")
    if args.json:
        _write_json(args.json, s)
    return 0 if res.localized else 1


def _sim_multi(cfg: Any, targets: list[tuple[float, float]], args: argparse.Namespace) -> int:
    from companion.study.multi_sim import simulate_multi

    res = simulate_multi(cfg, targets, args.seed)
    for b in res.beacons:
        est = "no estimate" if b.estimate_ne_m is None else \
            f"estimate ({b.estimate_ne_m[0]:.2f}, {b.estimate_ne_m[1]:.2f}) m, 1-sigma {b.sigma_m:.3f} m"
        when = f"localized at {b.time_to_localize_s:.1f} s" if b.localized else "NOT localized"
        print(f"beacon {b.beacon_id}      : target ({b.target_ne_m[0]:.2f}, {b.target_ne_m[1]:.2f}) m, "
              f"{when}, {est}, error {b.error_m:.3f} m")
    state = "ALL LOCALIZED" if res.all_localized else "NOT all localized"
    print(f"result        : {state} ({cfg.planner.multi_beacon})")
    print(f"t_f           : {res.time_s:.1f} s (first {res.first_s or float('nan'):.1f} s)")
    print(f"replans       : {len(res.replans)} (failures {sum(not r.ok for r in res.replans)})")
    if args.json:
        _write_json(args.json, res.summary())
    return 0 if res.all_localized else 1


def cmd_bench(args: argparse.Namespace) -> int:
    if args.json:
        output_file(args.json)
    if args.what == "stream":
        output_dir(args.out)
        from companion.cli.flight import cmd_bench_stream

        return cmd_bench_stream(args, _load(args.config))
    if args.what == "planner":
        from companion.study.bench import bench_planner

        cfg = _load(args.config)

        def progress(i: int, n: int) -> None:
            print(f"\rsolving {i}/{n}", end="", file=sys.stderr, flush=True)

        out = bench_planner(cfg, progress)
        print(file=sys.stderr)
        b = out["baseline_cold"]
        assert isinstance(b, dict)
        print(f"planner: {out['cases']} cases, median {out['median_ms']:.2f} ms, p95 {out['p95_ms']:.2f} ms, "
              f"max {out['max_ms']:.2f} ms, median iterations {out['median_iterations']:.0f}, "
              f"failures {out['failures']}")
        print(f"baseline (cold start, same process): median {b['median_ms']:.2f} ms, "
              f"p95 {b['p95_ms']:.2f} ms, "
              f"max {b['max_ms']:.2f} ms; warm/cold median ratio {out['ratio_median_warm_over_cold']:.2f}")
        s = out.get("baseline_position_only")
        if isinstance(s, dict):
            print(f"baseline (position-only planner: path loss known, fixed altitude, same process): "
                  f"median {s['median_ms']:.2f} ms, p95 {s['p95_ms']:.2f} ms, max {s['max_ms']:.2f} ms; "
                  f"median ratio {out['ratio_median_over_position_only']:.2f}")
        if args.json:
            _write_json(args.json, out)
        return 0 if out["failures"] == 0 else 1
    raise SystemExit(f"unknown benchmark {args.what!r}")


def cmd_paper(args: argparse.Namespace) -> int:
    from companion.study.paper import run_command

    if args.out:
        output_dir(args.out)
    return run_command(config=args.config, runs=args.runs, seed=args.seed, workers=args.workers,
                       faithful=args.faithful, out=args.out, scheduler=args.scheduler, dry_run=args.dry_run,
                       fresh=args.fresh)


def cmd_study(args: argparse.Namespace) -> int:
    from companion.study.command import study_command

    if args.out:
        output_dir(args.out)
    if args.spec == "multi":
        from companion.study.multi_study import multi_command

        return multi_command(beacons=args.beacons, runs=args.runs, seed=args.seed, out=args.out,
                             workers=args.workers, scheduler=args.scheduler, dry_run=args.dry_run,
                             config=args.config, fresh=args.fresh)
    if args.beacons is not None:
        print("companion study: --beacons is an option of the multi study only", file=sys.stderr)
        return 2

    return study_command(spec=args.spec, runs=args.runs, seed=args.seed, out=args.out, workers=args.workers,
                         scheduler=args.scheduler, dry_run=args.dry_run, config=args.config, fresh=args.fresh)


def _add_batch_options(p: Any) -> None:
    """Where a batch runs, and what to do with an earlier batch in the same directory."""
    p.add_argument("--workers", type=int,
                   help="local worker processes (default: os.cpu_count(); 1: this process)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask cluster: tcp://HOST:8786, or local:N to start a LocalCluster of N "
                   "worker processes (needs pip install 'beacon-search[cluster]')")
    p.add_argument("--dry-run", action="store_true", help="say how many missions it means, and stop")
    p.add_argument("--fresh", action="store_true",
                   help="start over: set aside the results file of an earlier batch in --out")


def _add_paper_parser(sub: Any) -> None:
    """``companion paper``: the paper's Table I and figures (see companion/study/paper/)."""
    pp = sub.add_parser("paper", help="reproduce the paper's Table I and its three figures")
    pp.add_argument("--config", help="YAML config (default: configs/paper.yaml)")
    pp.add_argument("--runs", type=int, default=50, help="runs per row (default 50; the paper: 25)")
    pp.add_argument("--seed", type=int, default=1, help="seed of the targets, sigmas and noise (>= 0)")
    pp.add_argument("--faithful", action="store_true",
                    help="the paper's formulation as written (raw det FIM, norm of the marginals)")
    pp.add_argument("--out", help="output directory (default out/paper, or out/paper_faithful); a batch "
                    "started again there flies only the runs it is missing")
    _add_batch_options(pp)
    pp.set_defaults(func=cmd_paper)


def _add_study_parser(sub: Any) -> None:
    """``companion study``: a study from a spec file (see companion/study/spec.py, docs/studies.md)."""
    sp = sub.add_parser("study", help="run a study from a spec file: rows of config overrides x scenarios "
                        "x runs")
    sp.add_argument("spec", help="the spec file (YAML), or the name of a built-in study (paper, rss)")
    sp.add_argument("--runs", type=int, help="runs per scenario and row (default: the spec's)")
    sp.add_argument("--seed", type=int, help="seed of the draws and the noise, >= 0 (default: the spec's)")
    sp.add_argument("--config", help="base YAML config (default: the spec's, else configs/default.yaml)")
    sp.add_argument("--beacons", type=int, help="(multi) beacons a run, 2..10 (default: the spec's, 3)")
    sp.add_argument("--out", help="output directory (default out/study/<study>); a batch started again there "
                    "flies only the runs it is missing")
    _add_batch_options(sp)
    sp.set_defaults(func=cmd_study)


def cmd_replay(args: argparse.Namespace) -> int:
    from companion.study.replay import EstimatePoint, check_tlog, replay_tlog

    log_path = input_file(args.log, "tlog")
    check_tlog(log_path)
    if args.json:
        output_file(args.json)
    cfg = _load(args.config)
    next_line = [0.0]

    def progress(e: EstimatePoint) -> None:
        if e.time_s >= next_line[0]:
            print(f"t {e.time_s:7.1f} s  estimate ({e.north_m:8.2f}, {e.east_m:8.2f}) m  "
                  f"1-sigma {e.sigma_m:7.3f} m  n {e.n_measurements}")
            next_line[0] = e.time_s + args.every

    res = replay_tlog(log_path, cfg, plan=args.plan, progress=progress)
    m = res.measurements
    print(f"log           : {res.path}, {res.duration_s:.1f} s, {res.records} records")
    print(f"frames        : {res.frames} good, {res.bad_frames} bad, {res.unknown_frames} unknown, "
          f"{res.invalid_values} invalid values")
    print(f"measurements  : {m.received} received, {m.accepted} accepted, {m.rejected} rejected "
          f"({m.rejected_gated} gated, {m.rejected_invalid} invalid), {m.unpaired} unpaired")
    fe = res.final_estimate
    if fe is None:
        print("estimate      : none")
    else:
        state = "converged" if fe.converged else "not converged"
        print(f"estimate      : ({fe.north_m:.2f}, {fe.east_m:.2f}) m, 1-sigma {fe.sigma_m:.3f} m, "
              f"{state}{', ambiguous' if fe.ambiguous else ''}")
    if args.plan:
        pl = res.summary().get("planner")
        if pl is None:
            print("planner       : no replan (no estimate)")
        else:
            st = pl["solve_time_ms"]
            print(f"planner       : {pl['replans']} replans (failures {pl['failures']}), median "
                  f"{pl['iterations_median']:.0f} iterations, solve median {st['median']:.1f} ms, "
                  f"max {st['max']:.1f} ms")
    if args.json:
        _write_json(args.json, res.to_dict())
    return 0 if fe is not None else 1


def _add_replay_parser(sub: Any) -> None:
    """``companion replay``: a tlog through the endpoint, track and estimator (companion/study/replay.py)."""
    rp = sub.add_parser("replay", help="replay a tlog through the estimator (and planner)")
    rp.add_argument("log", help="the .tlog file")
    rp.add_argument("--config", help="YAML config (default: configs/default.yaml)")
    rp.add_argument("--json", help="write the result (figures and tracks) as JSON here")
    rp.add_argument("--plan", action="store_true", help="also run the planner every replan period")
    rp.add_argument("--every", type=float, default=5.0, help="seconds of log time between lines")
    rp.set_defaults(func=cmd_replay)


def cmd_run(args: argparse.Namespace) -> int:
    from companion.cli.flight import cmd_run as run

    if args.log_dir:
        output_dir(args.log_dir, "--log-dir")
    return run(args, _load(args.config))


def cmd_demo(args: argparse.Namespace) -> int:
    from companion.cli.flight import cmd_demo as demo

    output_dir(args.out)
    return demo(args, _load(args.config))


def _add_app_parsers(sub: Any) -> None:
    """``companion run`` and ``companion demo``: the MAVLink application (companion/cli/flight.py)."""
    r = sub.add_parser("run", help="fly a mission on a real vehicle or SITL")
    r.add_argument("--config", required=True,
                   help="YAML config of the vehicle (start from configs/px4.yaml or configs/ardupilot.yaml); "
                   "required: the demo's configs/default.yaml takes off on its own")
    r.add_argument("--url", help="connection string, overrides link.url (udpin:0.0.0.0:14540, "
                   "tcp:127.0.0.1:5760, /dev/ttyAMA0,921600)")
    r.add_argument("--flavour", "--flavor", dest="flavour", choices=["auto", "px4", "ardupilot"],
                   help="overrides link.flavour")
    r.add_argument("--auto-takeoff", action="store_true", help="arm and take off (mission.auto_takeoff)")
    r.add_argument("--log-dir", help="base directory of the mission logs (overrides mission.log_dir)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override any config key, e.g. --set planner.order=8 (repeatable)")
    r.set_defaults(func=cmd_run)

    d = sub.add_parser("demo", help="mock autopilot + beacon + companion on loopback, end to end")
    d.add_argument("--config", help="YAML config (default: configs/default.yaml)")
    d.add_argument("--flavour", "--flavor", dest="flavour", choices=["px4", "ardupilot"], default="px4")
    d.add_argument("--target", type=parse_pair, action="append", default=None,
                   help="true target N,E in metres (default -25,15); repeat for several beacons "
                        "(ids 0, 1, 2 ... in order)")
    d.add_argument("--seed", type=int, default=1)
    d.add_argument("--sigma", type=float, default=0.3, help="beacon range noise std dev (m)")
    d.add_argument("--out", default="out/demo", help="output directory (report.json, mission.png, logs)")
    d.add_argument("--set", action="append", metavar="KEY=VALUE", help="override any config key")
    d.set_defaults(func=cmd_demo)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="companion", description=__doc__.splitlines()[0])
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("sim", help="closed-loop simulation without MAVLink")
    s.add_argument("--config", help="YAML config (default: configs/default.yaml)")
    s.add_argument("--target", type=parse_pair, action="append", default=None,
                   help="true target N,E in metres (default -25,15); repeat for several beacons")
    s.add_argument("--sigma", type=float, help="range noise std dev (m), overrides the config")
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--no-fim", action="store_true", help="drop the FIM term from the cost")
    s.add_argument("--faithful", action="store_true", help="the paper's cost as written")
    s.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override any config key (after the other options), e.g. sim.truth_p0_dbm=-46")
    s.add_argument("--json", help="write the result as JSON here")
    s.set_defaults(func=cmd_sim)

    b = sub.add_parser("bench", help="benchmarks that print figures")
    b.add_argument("what", choices=["planner", "stream"])
    b.add_argument("--config")
    b.add_argument("--json")
    b.add_argument("--seed", type=int, default=1, help="(stream) seed of the mock")
    b.add_argument("--out", default="out/bench_stream", help="(stream) output directory")
    b.set_defaults(func=cmd_bench)
    _add_app_parsers(sub)
    _add_paper_parser(sub)
    _add_study_parser(sub)
    _add_replay_parser(sub)
    return p


_PAIR_OPTIONS = ("--target", "--home", "--target-latlon")


def _join_negative_pairs(argv: list[str]) -> list[str]:
    """Let ``--target -25,15`` through: argparse takes "-25,15" for an option otherwise."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in _PAIR_OPTIONS and i + 1 < len(argv) and argv[i + 1].startswith("-") and "," in argv[i + 1]:
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(_join_negative_pairs(list(sys.argv[1:] if argv is None else argv)))
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except ConfigError as exc:
        print(f"companion: config error: {exc}", file=sys.stderr)
        return 2
    except InputError as exc:  # a file, a path or a value from the command line that cannot be used
        print(f"companion: {exc}", file=sys.stderr)
        return 2
    except CompanionError as exc:
        print(f"companion: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # a bug: say so, with the traceback in the log, and a distinct status
        log.critical("internal error", exc_info=True)
        print(f"companion: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())
