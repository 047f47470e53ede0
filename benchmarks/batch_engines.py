"""The paper's batch on a local process pool and on a Dask LocalCluster, in one process.

Flies ``companion paper``'s batch (4 rows x ``--runs`` runs, plus the figure pair) through the
batch engine twice, once on a pool of ``--workers`` spawn processes and once on a
``LocalCluster`` of as many worker processes (``--scheduler local:N``), and prints the wall
time of each (from the call to its outcome: starting the workers, their imports and NLP builds
included, as a user pays them), the CPU time of the processes that flew it (the work done,
which another job on the machine does not inflate as it does the wall time), their ratios,
and whether ``results.json`` and ``runs.csv`` came out byte-identical. Needs
``pip install 'beacon-search[cluster]'``.

    .venv/bin/python benchmarks/batch_engines.py --runs 50 --seed 1 --workers 2
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

from companion.config.loader import load_config
from companion.study.outputs import write_results_json, write_runs_csv
from companion.study.paper import PAPER_CONFIG, paper_batch
from companion.study.pool import Where
from companion.study.summary import summarize_all


def _cpu_s() -> float:
    """CPU seconds of this process and of its children that have ended (pool workers, a
    LocalCluster's nannies and, through them, its workers)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def fly(where: Where, runs: int, seed: int,
        out_dir: Path) -> tuple[float, float, dict[str, bytes], list[float], int]:
    """Wall and CPU time of one batch, its two deterministic files, the table runs' wall times, the runs
    flown. The CPU time is the work done, whatever else the machine runs; the wall time is not."""
    base = load_config(PAPER_CONFIG)
    batch = paper_batch(base, runs=runs, seed=seed)
    t0, c0 = time.perf_counter(), _cpu_s()
    outcome = batch.run(where, progress=False)
    wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
    out_dir.mkdir(parents=True, exist_ok=True)
    write_results_json(summarize_all(outcome.records), out_dir / "results.json")
    write_runs_csv(outcome.records, out_dir / "runs.csv")
    files = {n: (out_dir / n).read_bytes() for n in ("results.json", "runs.csv")}
    return wall, cpu, files, [t.wall_s for t in outcome.timings], outcome.flown


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=50, help="runs per row (default 50)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--workers", type=int, default=2, help="pool processes, and LocalCluster workers")
    p.add_argument("--out", help="write each engine's results.json and runs.csv under this directory")
    p.add_argument("--repeat", type=int, default=1,
                   help="fly each engine this many times, alternating (pool, dask, dask, pool, ...), so that "
                   "a change in the machine's load falls on both")
    args = p.parse_args(argv)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="batch_engines_"))
    engines = {"pool": Where(args.workers), "dask": Where(args.workers, f"local:{args.workers}")}
    order = [name for k in range(args.repeat)
             for name in (("pool", "dask") if k % 2 == 0 else ("dask", "pool"))]
    walls: dict[str, list[float]] = {"pool": [], "dask": []}
    cpus: dict[str, list[float]] = {"pool": [], "dask": []}
    files: dict[str, dict[str, bytes]] = {}
    for k, name in enumerate(order):
        where = engines[name]
        print(f"[{k + 1}/{len(order)}] flying the paper's batch ({args.runs} runs per row) on "
              f"{where.describe()} ...", file=sys.stderr)
        wall, cpu, got, per_run, n = fly(where, args.runs, args.seed, out / name)
        walls[name].append(wall)
        cpus[name].append(cpu)
        if files.setdefault(name, got) != got:
            print(f"{name}: the files differ from its first batch", file=sys.stderr)
        print(f"{name:4s}: {wall:7.1f} s wall, {cpu:7.1f} s CPU for {n} runs on {where.describe()} "
              f"(per-run wall median {statistics.median(per_run):.2f} s, sum {sum(per_run):.1f} s)",
              flush=True)
    w_pool, w_dask = statistics.median(walls["pool"]), statistics.median(walls["dask"])
    c_pool, c_dask = statistics.median(cpus["pool"]), statistics.median(cpus["dask"])
    if args.repeat > 1:
        print(f"median of {args.repeat}: pool {w_pool:.1f} s wall, {c_pool:.1f} s CPU; "
              f"dask {w_dask:.1f} s wall, {c_dask:.1f} s CPU")
    print(f"ratio dask / pool: wall {w_dask / w_pool:.3f}, CPU {c_dask / c_pool:.3f}")
    same = files["pool"] == files["dask"]
    print(f"results.json and runs.csv byte-identical: {'yes' if same else 'NO'} (files under {out})")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
