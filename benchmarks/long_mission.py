"""Long missions: estimator and planner cost, and memory, over 30 minutes of simulated time.

    .venv/bin/python benchmarks/long_mission.py [--config configs/default.yaml] [--minutes 30]
                                                [--target N,E] [--seed K] [--json OUT]

The closed loop of ``companion.study.sim.simulate`` (ideal tracking, a range every 1/rate_hz s,
replans every ``planner.replan_period_s``), driven here step by step so that each call can be
timed and the state sizes read; the mission never terminates (no localization test, and
``termination.max_sigma_m`` is made tiny so the planner keeps asking for information, as a
mission that cannot localize would). Beside the sim, the vehicle's position goes into a
:class:`companion.search.tracking.VehicleTrack` of the mission's size at 10 Hz, as LOCAL_POSITION_NED
would.

Two passes over the same seeded mission (identical results): a timing pass without tracemalloc
(estimator update + estimate per measurement; density and NLP solve per replan), and a memory
pass under tracemalloc (traced current and peak at each probe) in a fresh interpreter traced
from its first allocation (:func:`traced_long_mission`). Printed: median and p95 of the
estimator's time per update in a window of updates around n = 100, 1000 and 3600 and the ratio
n = 3600 / n = 100 (bounded cost: about 1); the planner's solve time and the density's build
time over the first and the last 20 replans; working set, prior and history sizes; tracemalloc
peak and each pass's peak RSS (``resource.getrusage``). ``--json OUT`` writes the same figures.

Why a fresh interpreter: tracemalloc counts what was allocated after it started, and a free of
a block allocated before is not subtracted. The interpreter's own tables are allocated early
and rebuilt later: the table of interned strings is rebuilt once insertions have used up its
free slots, and every replan inserts and deletes some (``Function.stats()`` builds a dict whose
keys ``PyDict_SetItemString`` interns; they die with the dict). Started late, in a process that
has run other code, tracemalloc sees such a rebuild as one new block the size of the whole
table, the old one not subtracted: in a test session, 3,844,800 bytes (a str-keyed dict of
2**18 slots) between n = 1800 and n = 3600, with nothing retained. Traced from the start, a
rebuild counts as the new table minus the old.
"""

from __future__ import annotations

import argparse
import gc
import json
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import Config, replace_path
from companion.config.loader import load_config
from companion.estimation import Measurement
from companion.maths.trajectory import Trajectory, hover
from companion.planning import Planner
from companion.search.history import DensityHistory
from companion.search.models import make_estimator_from_config, measurement_model
from companion.search.request import make_request
from companion.search.tracking import TrackPoint, VehicleTrack

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = ROOT / "configs" / "default.yaml"
PROBES = (100, 1000, 1800, 2400, 3000, 3600)
"""Measurement counts at which state sizes (and, under tracemalloc, memory) are read."""
TRACK_RATE_HZ = 10.0
TRACK_MAXLEN = 4000
"""The mission's VehicleTrack size (companion/app/mission.py)."""


def long_config(cfg: Config, minutes: float) -> Config:
    """``cfg`` for a mission that runs ``minutes`` and never localizes."""
    cfg = replace_path(cfg, "termination.max_time_s", minutes * 60.0)
    return replace_path(cfg, "termination.max_sigma_m", 1e-6)


@dataclass(frozen=True, slots=True)
class Probe:
    """State sizes after the ``n``-th measurement."""

    n: int
    t_s: float
    working_set: int | None  # least squares: window + reservoir in use
    prior_count: int | None  # least squares: measurements folded into the prior
    accepted: int
    history_len: int
    track_len: int
    density_order: int | None
    density_params: int | None
    traced_bytes: int | None  # tracemalloc current (memory pass only)
    traced_peak_bytes: int | None


@dataclass(frozen=True, slots=True)
class Replan:
    t_s: float
    n: int
    ok: bool
    fallback: str
    solve_s: float
    density_s: float


@dataclass(slots=True)
class LongRun:
    """One long mission: per-update times, per-replan records, probes and the final state."""

    update_s: np.ndarray
    replans: list[Replan]
    probes: dict[int, Probe]
    final_ne_m: tuple[float, float] | None
    final_sigma_m: float | None


def long_mission(
    cfg: Config,
    target_ne_m: tuple[float, float],
    seed: int,
    *,
    planner: Planner | None = None,
    probes: Sequence[int] = PROBES,
    traced: bool = False,
    on_probe: Callable[[Probe], None] | None = None,
) -> LongRun:
    """The closed loop of :func:`companion.study.sim.simulate` for ``termination.max_time_s``, without
    the termination test. Deterministic for (cfg, target, seed). ``traced``: read tracemalloc
    (started by the caller) at each probe."""
    rng = np.random.default_rng(seed)
    planner = planner if planner is not None else Planner(cfg)
    model = measurement_model(cfg)
    estimator = make_estimator_from_config(cfg, model)
    history = DensityHistory(cfg, planner.domain_n, planner.domain_e)
    track = VehicleTrack(maxlen=TRACK_MAXLEN)
    alt = cfg.vehicle.search_altitude_m
    target = np.asarray(target_ne_m, dtype=float)
    start = np.array([cfg.vehicle.start_north_m, cfg.vehicle.start_east_m])
    period = cfg.planner.replan_period_s
    traj: Trajectory = hover(start, 0.0, period, -alt)
    dt = 1.0 / cfg.measurement.rate_hz
    n_steps = int(np.floor(cfg.termination.max_time_s / dt + 1e-9))
    sub = max(1, round(TRACK_RATE_HZ * dt))
    wanted = set(probes)

    update_s = np.empty(n_steps)
    replans: list[Replan] = []
    out: dict[int, Probe] = {}
    est = None
    next_replan = 0.0
    order: int | None = None
    params: int | None = None
    for k in range(n_steps):
        t = k * dt
        for j in range(sub):  # the autopilot's position reports since the last measurement
            tj = t - dt + (j + 1) * dt / sub
            if tj >= 0.0:
                s_j = traj.sample(tj)
                p, v = s_j.position_ne_m, s_j.velocity_ne_m_s
                track.add(TrackPoint(tj, float(p[0]), float(p[1]), -alt, float(v[0]), float(v[1]), 0.0))
        s = traj.sample(t)
        pos = s.position_ne_m
        z = model.predict(np.array([pos[0], pos[1], -alt]), target) + model.sigma * rng.standard_normal()
        m = Measurement(time_s=t, sensor_north_m=float(pos[0]), sensor_east_m=float(pos[1]),
                        sensor_down_m=-alt, value=float(z), kind=model.kind)  # fmt: skip
        t0 = time.perf_counter()
        estimator.update(m)
        est = estimator.estimate()
        update_s[k] = time.perf_counter() - t0
        if est is not None:
            history.add(est)
        if t + 1e-9 >= next_replan and est is not None:
            t0 = time.perf_counter()
            dens = history.density()
            t1 = time.perf_counter()
            req = make_request(cfg, t, pos, s.velocity_ne_m_s, est, dens, alt, traj)
            res = planner.plan(req)
            traj = res.trajectory
            order = int(dens.order)
            params = int(req.density_params.size)
            replans.append(
                Replan(t, k + 1, bool(res.ok), str(res.fallback), float(res.solve_time_s), t1 - t0)
            )
            next_replan = t + period
        n = k + 1
        if n in wanted:
            if traced:  # what is retained, not garbage a later collection would free
                gc.collect()
            cur, peak = tracemalloc.get_traced_memory() if traced else (None, None)
            # least squares only (the EKF's state is fixed-size): None for the EKF
            ws, pc = getattr(estimator, "working_set_size", None), getattr(estimator, "prior_count", None)
            probe = Probe(n=n, t_s=t, working_set=ws, prior_count=pc, accepted=estimator.accepted,
                          history_len=len(history), track_len=len(track), density_order=order,
                          density_params=params, traced_bytes=cur, traced_peak_bytes=peak)  # fmt: skip
            out[n] = probe
            if on_probe is not None:
                on_probe(probe)
    return LongRun(
        update_s=update_s, replans=replans, probes=out,
        final_ne_m=None if est is None else (float(est.north_m), float(est.east_m)),
        final_sigma_m=None if est is None else float(est.sigma_m),
    )  # fmt: skip


def traced_long_mission(
    config_path: Path,
    minutes: float,
    target_ne_m: tuple[float, float],
    seed: int,
    *,
    timeout_s: float | None = None,
) -> LongRun:
    """The memory pass of :func:`long_mission` (``long_config`` of ``config_path``) in a new
    interpreter under ``python -X tracemalloc``: traced from its first allocation and free of
    whatever this process ran before (see the module docstring). Raises
    ``subprocess.CalledProcessError`` (with the child's stderr) or ``TimeoutExpired``."""
    with tempfile.TemporaryDirectory(prefix="long_mission_") as tmp:
        out = Path(tmp) / "traced.json"
        cmd = [sys.executable, "-X", "tracemalloc", "-m", "benchmarks.long_mission",
               "--config", str(config_path), "--minutes", repr(minutes),
               f"--target={target_ne_m[0]!r},{target_ne_m[1]!r}", "--seed", str(seed),
               "--traced-pass", str(out)]  # fmt: skip
        subprocess.run(cmd, cwd=ROOT, check=True, timeout=timeout_s, stdout=subprocess.DEVNULL,
                       stderr=subprocess.PIPE)  # fmt: skip
        return _run_from_json(json.loads(out.read_text(encoding="utf-8")))


def _run_to_json(run: LongRun) -> dict[str, Any]:
    return {"update_s": run.update_s.tolist(), "replans": [asdict(r) for r in run.replans],
            "probes": [asdict(p) for p in run.probes.values()], "final_ne_m": run.final_ne_m,
            "final_sigma_m": run.final_sigma_m}  # fmt: skip


def _run_from_json(d: dict[str, Any]) -> LongRun:
    probes = [Probe(**p) for p in d["probes"]]
    return LongRun(
        update_s=np.asarray(d["update_s"], dtype=float), replans=[Replan(**r) for r in d["replans"]],
        probes={p.n: p for p in probes},
        final_ne_m=None if d["final_ne_m"] is None else (d["final_ne_m"][0], d["final_ne_m"][1]),
        final_sigma_m=d["final_sigma_m"],
    )  # fmt: skip


def _rss_peak_mb(who: int = resource.RUSAGE_SELF) -> float:
    """Peak resident set size of this process or its largest child (Linux: ru_maxrss in KiB)."""
    kib = resource.getrusage(who).ru_maxrss
    return kib / 1024 if sys.platform != "darwin" else kib / 2**20


def _window(update_s: np.ndarray, n: int, half: int = 50) -> np.ndarray:
    """Update times of measurements n - half .. n + half (clipped to the run), 1-based n."""
    lo = max(0, n - 1 - half)
    hi = min(len(update_s), n + half)
    return update_s[lo:hi]


def figures(
    timed: LongRun, traced: LongRun, rss_timing_mb: float, rss_memory_mb: float, window_half: int = 50
) -> dict[str, Any]:
    est: dict[str, Any] = {}
    for n in (100, 1000, 3600):
        if n > len(timed.update_s):
            continue
        w = _window(timed.update_s, n, window_half)
        est[str(n)] = {"median_ms": float(np.median(w) * 1e3), "p95_ms": float(np.percentile(w, 95) * 1e3),
                       "max_ms": float(w.max() * 1e3), "window": len(w)}  # fmt: skip
    if "100" in est and "3600" in est:
        est["ratio_median_3600_100"] = est["3600"]["median_ms"] / est["100"]["median_ms"]
        est["ratio_p95_3600_100"] = est["3600"]["p95_ms"] / est["100"]["p95_ms"]
    k = min(20, len(timed.replans) // 2)
    early, late = timed.replans[1 : k + 1], timed.replans[-k:]  # the first replan builds caches

    def stats(rs: list[Replan], attr: str) -> dict[str, float]:
        a = np.array([getattr(r, attr) for r in rs]) * 1e3
        return {
            "median_ms": float(np.median(a)),
            "p95_ms": float(np.percentile(a, 95)),
            "max_ms": float(a.max()),
        }

    planner: dict[str, Any] = {
        "replans": len(timed.replans),
        "failures": sum(not r.ok for r in timed.replans),
        "fallbacks": sum(bool(r.fallback) for r in timed.replans),
        "early": {"t_s": [early[0].t_s, early[-1].t_s], "solve": stats(early, "solve_s"),
                  "density": stats(early, "density_s")},
        "late": {"t_s": [late[0].t_s, late[-1].t_s], "solve": stats(late, "solve_s"),
                 "density": stats(late, "density_s")},
    }  # fmt: skip
    planner["ratio_solve_median_late_early"] = (
        planner["late"]["solve"]["median_ms"] / planner["early"]["solve"]["median_ms"]
    )
    planner["ratio_density_median_late_early"] = (
        planner["late"]["density"]["median_ms"] / planner["early"]["density"]["median_ms"]
    )
    tp = traced.probes
    memory: dict[str, Any] = {
        "tracemalloc_peak_mb": max((p.traced_peak_bytes or 0) for p in tp.values()) / 2**20,
        "tracemalloc_current_mb": {str(n): (p.traced_bytes or 0) / 2**20 for n, p in sorted(tp.items())},
        "rss_peak_timing_pass_mb": rss_timing_mb,
        "rss_peak_memory_pass_mb": rss_memory_mb,
    }
    if 1800 in tp and 3600 in tp:
        memory["tracemalloc_growth_1800_3600_kb"] = (
            (tp[3600].traced_bytes or 0) - (tp[1800].traced_bytes or 0)
        ) / 1024
    return {
        "measurements": len(timed.update_s),
        "estimator_update": est,
        "planner": planner,
        "memory": memory,
        "probes": {str(n): asdict(p) for n, p in sorted(tp.items())},
        "final_estimate": {"ne_m": timed.final_ne_m, "sigma_m": timed.final_sigma_m},
        "passes_identical": timed.final_ne_m == traced.final_ne_m,
    }


def print_table(fig: dict[str, Any]) -> None:
    e = fig["estimator_update"]
    print(f"long mission: {fig['measurements']} measurements "
          f"({fig['measurements'] / 2 / 60:.0f} min at 2 Hz)")  # fmt: skip
    print("estimator update (update + estimate), window of updates around n:")
    print(f"  {'n':>6} {'median ms':>10} {'p95 ms':>8} {'max ms':>8}")
    for n in ("100", "1000", "3600"):
        if n in e:
            print(f"  {n:>6} {e[n]['median_ms']:10.3f} {e[n]['p95_ms']:8.3f} {e[n]['max_ms']:8.3f}")
    if "ratio_median_3600_100" in e:
        print(
            f"  ratio n=3600 / n=100: median {e['ratio_median_3600_100']:.2f}, "
            f"p95 {e['ratio_p95_3600_100']:.2f}"
        )
    p = fig["planner"]
    print(f"planner: {p['replans']} replans, {p['failures']} failures, {p['fallbacks']} fallbacks")
    print(f"  {'':8} {'t (s)':>13} {'solve med':>10} {'p95':>8} {'max':>8} {'density med':>12} {'p95':>7}")
    for key in ("early", "late"):
        r = p[key]
        print(f"  {key:8} {r['t_s'][0]:6.0f}-{r['t_s'][1]:<6.0f} {r['solve']['median_ms']:10.1f} "
              f"{r['solve']['p95_ms']:8.1f} {r['solve']['max_ms']:8.1f} {r['density']['median_ms']:12.2f} "
              f"{r['density']['p95_ms']:7.2f}")  # fmt: skip
    print(
        f"  ratio late / early: solve {p['ratio_solve_median_late_early']:.2f}, "
        f"density {p['ratio_density_median_late_early']:.2f}"
    )
    print("state sizes:")
    print(f"  {'n':>6} {'working set':>12} {'prior':>6} {'history':>8} {'track':>6} {'traced MB':>10}")
    for n, pr in fig["probes"].items():
        traced = (pr["traced_bytes"] or 0) / 2**20
        print(f"  {n:>6} {pr['working_set']!s:>12} {pr['prior_count']!s:>6} {pr['history_len']:8d} "
              f"{pr['track_len']:6d} {traced:10.2f}")  # fmt: skip
    m = fig["memory"]
    print(
        f"memory: tracemalloc peak {m['tracemalloc_peak_mb']:.2f} MB, growth n=1800..3600 "
        f"{m.get('tracemalloc_growth_1800_3600_kb', float('nan')):.0f} KiB; peak RSS "
        f"{m['rss_peak_timing_pass_mb']:.0f} MB in the timing pass, "
        f"{m['rss_peak_memory_pass_mb']:.0f} MB in the memory pass (traced)"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(DEFAULT_CONFIG))
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--target", default="-25,15", help="true target N,E in metres")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--traced-pass", metavar="OUT", help=argparse.SUPPRESS)  # traced_long_mission's child
    args = ap.parse_args(argv)
    north, east = (float(v) for v in args.target.split(","))
    cfg = long_config(load_config(args.config), args.minutes)
    if args.traced_pass:
        if not tracemalloc.is_tracing():
            ap.error("--traced-pass needs python -X tracemalloc")
        traced = long_mission(cfg, (north, east), args.seed, traced=True)
        Path(args.traced_pass).write_text(json.dumps(_run_to_json(traced)), encoding="utf-8")
        return 0
    t0 = time.perf_counter()
    timed = long_mission(cfg, (north, east), args.seed)
    wall = time.perf_counter() - t0
    rss_timing = _rss_peak_mb()
    traced = traced_long_mission(Path(args.config), args.minutes, (north, east), args.seed)
    fig = figures(timed, traced, rss_timing, _rss_peak_mb(resource.RUSAGE_CHILDREN))
    fig["timing_pass_wall_s"] = wall
    fig["config"] = {"path": args.config, "minutes": args.minutes, "target": [north, east], "seed": args.seed}
    print_table(fig)
    print(f"timing pass: {wall:.1f} s wall")
    if args.json:
        Path(args.json).write_text(json.dumps(fig, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
