"""Setpoint gaps with the operator's page open in headless browsers (0 and 5 by default), in one run.

    .venv/bin/python benchmarks/web_load.py [--browsers 0,5] [--seed K] [--out DIR] [--json FILE]

For each browser count, runs the mission of ``companion bench stream`` (``flight.bench_stream``:
the PX4-flavour mock on loopback, with replanning) in this process with the page served on a
free port. For N > 0 a helper subprocess (this script with ``--open URL N``) first launches N
separate headless Chromium browsers (Debian's /usr/bin/chromium, through Playwright), then the
mission starts, and each browser opens the page as soon as it listens and keeps it open until
the mission ends; in a process of its own, so that driving them takes nothing from the
mission's interpreter. ``--nice K`` runs the browsers at that niceness: a stand-in for where
they are in the field, on the ground station's laptop, not on the companion's cores. Playwright
starts each browser in a session of its own, and with the kernel's autogroup scheduling (on
here) a session is weighed as much as the companion's whole session whatever the niceness of
its processes, so ``--nice`` sets the niceness of the browsers' autogroups too
(/proc/PID/autogroup; root).

Prints, per browser count, the gaps between setpoints:

- at the mock (what the autopilot sees, the figures of ``bench stream``): median, p99, max (the
  mock's statistics have no p95);
- as sent, from the companion's tlog (SET_POSITION_TARGET_LOCAL_NED stamps): median, p95,
  p99, max, over the streaming stretch (gaps > 1 s, where the supervisor stopped streaming, left
  out);

and what the page server did (pages open at most, snapshots taken and their median cost,
dropped), the CPU time of the companion's process over the mission and that of the browsers
(every process under the helper: Chromium's and Playwright's driver), all on this machine's
cores, and the machine's load average. On a vehicle the browsers run on the ground station's
laptop, not beside the companion.

Why a gap is late: a probe on the mission's event loop (a 20 Hz ticker beside the streamer,
started from the page's ``on_web``) counts its ticks more than 30 ms late and the CPU time the
loop's thread used in them. Little CPU in a late tick means the process was waiting for a core
(the machine was busy), not working (a snapshot, a send, a garbage collection).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import resource
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.app.recorder import tlog_frames
from companion.cli.flight import bench_stream
from companion.cli.main import DEFAULT_CONFIG
from companion.config import replace_path
from companion.config.loader import load_config

CHROMIUM = "/usr/bin/chromium"
SET_POSITION_TARGET_LOCAL_NED = 84
COMPANION_COMPONENT = 191
STREAM_PAUSE_S = 1.0
PROBE_LATE_S = 0.03


def proc_table() -> dict[int, tuple[int, int]]:
    """pid -> (parent pid, CPU ticks user + system) of every process (Linux /proc)."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat", encoding="ascii", errors="replace") as f:
                stat = f.read()
        except OSError:
            continue
        rest = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) ": state ppid ... utime stime
        out[int(d)] = (int(rest[1]), int(rest[11]) + int(rest[12]))
    return out


def descendants(root: int, table: dict[int, tuple[int, int]]) -> list[int]:
    out = []
    for pid, (ppid, _ticks) in table.items():
        p = ppid
        while p not in (0, 1, root):
            p = table[p][0] if p in table else 0
        if p == root:
            out.append(pid)
    return out


def tree_cpu_s(root: int) -> float:
    """CPU seconds (user + system) of the living processes under ``root``."""
    table = proc_table()
    return sum(table[p][1] for p in descendants(root, table)) / os.sysconf("SC_CLK_TCK")


def cpu_by_kind(root: int) -> dict[str, float]:
    """CPU seconds of the living processes under ``root`` by Chromium process kind (its
    ``--type=`` switch: renderer, gpu-process, utility, zygote; "browser" without one; "driver"
    for Playwright's node driver)."""
    table = proc_table()
    out: dict[str, float] = {}
    for pid in descendants(root, table):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = f.read().replace(b"\0", b" ").split()  # Chromium rewrites its own as one string
        except OSError:
            continue
        kind = "browser" if argv and b"chrom" in argv[0] else "driver"
        for a in argv:
            if a.startswith(b"--type="):
                kind = a[7:].decode(errors="replace")
        out[kind] = out.get(kind, 0.0) + table[pid][1] / os.sysconf("SC_CLK_TCK")
    return out


PAGE_METRICS = ("TaskDuration", "ScriptDuration", "LayoutDuration", "RecalcStyleDuration")


def renice_tree(root: int, nice: int, spare_sid: int) -> None:
    """The niceness of every process under ``root`` and of their autogroups (sessions), except
    the autogroup of session ``spare_sid`` (the benchmark's: an autogroup's niceness is the
    whole session's, the companion's too)."""
    for pid in descendants(root, proc_table()):
        try:
            os.setpriority(os.PRIO_PROCESS, pid, nice)
            if os.getsid(pid) != spare_sid:
                with open(f"/proc/{pid}/autogroup", "w", encoding="ascii") as f:
                    f.write(str(nice))
        except OSError:  # gone, or not ours to renice
            continue


def open_pages(url: str, n: int, nice: int = 0, spare_sid: int = -1) -> int:
    """The helper: N headless browsers, "ready" once launched; each opens ``url`` once it
    answers and keeps it until stdin closes (the mission ended); then prints the CPU seconds
    the browsers took after "ready"."""
    from playwright.sync_api import Error, sync_playwright

    with sync_playwright() as pw:
        pages = [pw.chromium.launch(executable_path=CHROMIUM, headless=True).new_page(
            viewport={"width": 1440, "height": 960}) for _ in range(n)]
        if nice:
            renice_tree(os.getpid(), nice, spare_sid)
        launched_s = tree_cpu_s(os.getpid())
        launched_kind = cpu_by_kind(os.getpid())
        print("ready", flush=True)
        deadline = time.monotonic() + 120.0
        for page in pages:
            while True:
                try:
                    page.goto(url)
                    break
                except Error:  # not listening yet: the mission is still starting
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)
        if nice:  # the renderers started with the pages
            renice_tree(os.getpid(), nice, spare_sid)
        cdp = [page.context.new_cdp_session(page) for page in pages]
        for c in cdp:
            c.send("Performance.enable")
        sys.stdin.read()  # until the parent closes it
        # what the renderers' main threads spent, summed over the pages (Chrome's Performance domain)
        totals = dict.fromkeys(PAGE_METRICS, 0.0)
        for c in cdp:
            with contextlib.suppress(Error):
                for m in c.send("Performance.getMetrics")["metrics"]:
                    if m["name"] in totals:
                        totals[m["name"]] += float(m["value"])
        kinds = cpu_by_kind(os.getpid())
        by_kind = {k: round(v - launched_kind.get(k, 0.0), 2) for k, v in sorted(kinds.items())}
        print("page " + json.dumps({"main_thread_s": {k: round(v, 2) for k, v in totals.items()},
                                    "cpu_s_by_process": by_kind}), flush=True)
        print(f"cpu_s {tree_cpu_s(os.getpid()) - launched_s:.2f}", flush=True)
        for page in pages:
            page.context.browser.close()  # type: ignore[union-attr]
    return 0


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def sent_gaps_ms(log_dir: Path) -> np.ndarray:
    """Gaps between the setpoints the companion sent, from its tlog (MAVLink 2 frames: message
    id in bytes 7-9, component in byte 6), within streaming stretches."""
    stamps = []
    for t, raw in tlog_frames(log_dir / "flight.tlog"):
        if raw[0] == 0xFD and raw[6] == COMPANION_COMPONENT and \
                int.from_bytes(raw[7:10], "little") == SET_POSITION_TARGET_LOCAL_NED:
            stamps.append(t)
    gaps = np.diff(np.asarray(stamps))
    return gaps[gaps < STREAM_PAUSE_S] * 1e3


def probe_summary(late: list[tuple[float, float]], ticks: int) -> dict[str, Any]:
    a = np.array(late).reshape(-1, 2) * 1e3
    return {"ticks": ticks, "late": len(late),
            "late_median_ms": float(np.median(a[:, 0])) if late else None,
            "cpu_in_late_median_ms": float(np.median(a[:, 1])) if late else None,
            "cpu_in_late_max_ms": float(a[:, 1].max()) if late else None}


def one_run(n: int, seed: int, out: Path, nice: int) -> dict[str, Any]:
    port = free_tcp_port()
    cfg = load_config(DEFAULT_CONFIG)
    cfg = replace_path(replace_path(cfg, "web.enabled", True), "web.port", port)
    helpers: list[subprocess.Popen[str]] = []
    servers: list[Any] = []
    if n > 0:  # the browsers are up before the mission starts; they open the page once it listens
        cmd = [sys.executable, __file__, "--open", f"http://127.0.0.1:{port}/", str(n), str(nice),
               str(os.getsid(0))]
        h = subprocess.Popen(cmd, start_new_session=True,  # a session (autogroup) apart from ours
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        helpers.append(h)
        assert h.stdout is not None
        if h.stdout.readline().strip() != "ready":
            raise SystemExit("the browsers did not start")

    probe: list[tuple[float, float]] = []  # (lateness s, loop-thread CPU s) per late tick
    ticks = [0]
    tasks: list[asyncio.Task[None]] = []

    async def probe_loop() -> None:
        loop = asyncio.get_running_loop()
        period = 0.05
        nxt, cpu = loop.time(), time.thread_time()
        while True:
            nxt += period
            await asyncio.sleep(max(nxt - loop.time(), 0.0))
            late, c = loop.time() - nxt, time.thread_time()
            ticks[0] += 1
            if late > PROBE_LATE_S:
                probe.append((late, c - cpu))
            cpu = c
            if late > period:  # as the streamer: resynchronise, don't burst
                nxt = loop.time()

    def on_web(server: Any) -> None:
        servers.append(server)
        tasks.append(asyncio.get_running_loop().create_task(probe_loop(), name="lateness probe"))

    t0 = time.monotonic()
    load0 = os.getloadavg()[0]
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    browser_cpu_s = None
    browser_detail: dict[str, Any] | None = None
    try:
        result = bench_stream(cfg, seed=seed, out=out / f"browsers{n}", on_web=on_web)
    finally:
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        for h in helpers:
            try:
                said, _ = h.communicate("", timeout=60)  # closes its stdin: the mission ended
                for line in said.splitlines():
                    if line.startswith("cpu_s "):
                        browser_cpu_s = float(line.split()[-1])
                    elif line.startswith("page "):
                        browser_detail = json.loads(line[5:])
            except subprocess.TimeoutExpired:
                h.send_signal(signal.SIGTERM)
                h.wait(10)
    if result is None:
        raise SystemExit(f"{n} browsers: the mock wrote no statistics, or received fewer than two setpoints "
                         "(the mission did not fly: see the log above)")
    sent = sent_gaps_ms(Path(result["log_dir"]))
    web = servers[0].stats() if servers else {}
    sent_ms = {"median": float(np.median(sent)), "p95": float(np.percentile(sent, 95)),
               "p99": float(np.percentile(sent, 99)), "max": float(sent.max()), "n": int(sent.size)}
    return {"browsers": n, "nice": nice if n else None, "wall_s": time.monotonic() - t0,
            "mock_gap_ms": result["setpoint_gap_ms"],
            "sent_gap_ms": sent_ms, "setpoints": result["setpoints"], "replans": result["replans"],
            "localized": result["localized"], "pages_at_most": web.get("peak_clients", 0),
            "snapshots": web.get("snapshots", 0), "snapshot_ms_median": web.get("snapshot_ms_median"),
            "snapshot_ms_max": web.get("snapshot_ms_max"), "dropped": web.get("dropped", 0),
            "sent_to_pages": web.get("sent", 0),
            "companion_cpu_s": (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime),
            "load_avg_1min": [load0, os.getloadavg()[0]],
            "probe": probe_summary(probe, ticks[0]),
            "browser_cpu_s": browser_cpu_s, "browsers_detail": browser_detail,
            "bytes_to_pages": web.get("bytes_sent", 0)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--browsers", default="0,5", help="browser counts, comma-separated (default 0,5)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--nice", type=int, default=0,
                    help="niceness of the browsers (default 0: the companion's)")
    ap.add_argument("--out", default="out/web_load")
    ap.add_argument("--json")
    ap.add_argument("--open", nargs=4, metavar=("URL", "N", "NICE", "SID"), help=argparse.SUPPRESS)  # helper
    args = ap.parse_args(argv)
    if args.open:
        return open_pages(args.open[0], int(args.open[1]), int(args.open[2]), int(args.open[3]))
    header = (f"{'browsers':>8} {'pages':>5} {'setpoints':>9} | at the mock (ms): {'median':>6} {'p99':>6} "
              f"{'max':>6} | as sent (ms): {'median':>6} {'p95':>6} {'p99':>6} {'max':>6} | snapshots "
              f"(median ms) dropped | CPU s: companion, browsers")
    rows = []
    for n in args.browsers.split(","):  # each row printed as it comes
        r = one_run(int(n), args.seed, Path(args.out), args.nice)
        rows.append(r)
        if len(rows) == 1:
            print(header)
        m, s = r["mock_gap_ms"], r["sent_gap_ms"]
        pr = r["probe"]
        snap = "-" if r["snapshot_ms_median"] is None else f"{r['snapshot_ms_median']:.2f}"
        print(f"{r['browsers']:>8} {r['pages_at_most']:>5} {r['setpoints']:>9} | {'':>17} "
              f"{m['median']:6.1f} {m['p99']:6.1f} {m['max']:6.1f} | {'':>13} {s['median']:6.1f} "
              f"{s['p95']:6.1f} {s['p99']:6.1f} {s['max']:6.1f} | {r['snapshots']:>5} ({snap}) "
              f"{r['dropped']} | {r['companion_cpu_s']:.1f}, "
              f"{'-' if r['browser_cpu_s'] is None else format(r['browser_cpu_s'], '.1f')}")
        cpu = "" if pr["late"] == 0 else (f", the loop's thread using {pr['cpu_in_late_median_ms']:.1f} ms "
                                          f"CPU in them (median; max {pr['cpu_in_late_max_ms']:.1f} ms)")
        if r["browsers_detail"]:
            d = r["browsers_detail"]
            mt = ", ".join(f"{k.removesuffix('Duration').lower()} {v:.1f}"
                           for k, v in d["main_thread_s"].items())
            pk = ", ".join(f"{k} {v:.1f}" for k, v in d["cpu_s_by_process"].items())
            print(f"{'':>8} browsers' CPU s by process: {pk}; pages' main threads (s): {mt}; "
                  f"{r['bytes_to_pages'] / 1e6:.1f} MB sent to the pages")
        print(f"{'':>8} load average {r['load_avg_1min'][0]:.1f} -> {r['load_avg_1min'][1]:.1f}; "
              f"probe: {pr['late']} of {pr['ticks']} ticks > {PROBE_LATE_S * 1e3:.0f} ms late{cpu}",
              flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
