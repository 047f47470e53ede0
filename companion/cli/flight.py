"""``companion run``, ``companion demo`` and ``companion bench stream``: the MAVLink application.

``run`` flies a real vehicle or SITL from a config file (every key overridable with
``--set key=value``); ``demo`` starts the bundled mock autopilot and beacon (``sitl-mock``) as a
subprocess on loopback and runs a whole mission against it over real UDP; ``bench stream`` runs
such a mission and reads, at the mock, the gaps between setpoints and between heartbeats.

The operator's page (:mod:`companion.app.web`, ``web.enabled``) is served on the mission's event
loop for the time of the mission: ``run`` serves it when the config asks, ``demo`` always (unless
``--set web.enabled=false``) and prints its URL.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import logging
import math
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from contextlib import asynccontextmanager, contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from companion.app.exports import write_exports
from companion.app.mission import Mission, MissionResult, Status
from companion.app.report import build_report, plot_mission, write_report
from companion.cli.area import outside_area, warn_target_outside
from companion.config import Config, replace_path
from companion.errors import CompanionError, ConfigError
from companion.planning import Planner

if TYPE_CHECKING:
    from companion.app.web import WebServer

log = logging.getLogger(__name__)

OnWeb = Callable[["WebServer"], None]
"""Called once the operator's page listens (to print its URL, or to open browsers on it)."""


def apply_overrides(cfg: Config, sets: list[str]) -> Config:
    """``--set planner.order=8``: each value parsed as YAML (numbers, booleans, strings)."""
    for item in sets:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(item, "expected KEY=VALUE, e.g. planner.order=8")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(key, f"value {raw!r} is not valid YAML: {exc}") from exc
        cfg = replace_path(cfg, key.strip(), value)
    return cfg


def mission_dir(base: Path) -> Path:
    """A new log directory per mission, named by local time (suffixed if it exists)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    d = base / stamp
    k = 1
    while d.exists():
        d = base / f"{stamp}-{k}"
        k += 1
    return d


NO_HEARTBEAT_EVERY_S = 10.0
"""While no autopilot answers, how often the status says so (with the URL and what to check)."""


class StatusLine:
    """A one-line live status on stderr: on a terminal rewritten in place, cut to the terminal's
    width, with log records printed on lines of their own above it (:meth:`install`); otherwise
    one line every 2 s. While the link waits for the autopilot's first HEARTBEAT it says so every
    ``NO_HEARTBEAT_EVERY_S``, naming ``url`` and what to check."""

    def __init__(self, url: str | None = None, *, stream: Any = None, tty: bool | None = None) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.tty = self.stream.isatty() if tty is None else tty
        self.url = url
        self._last = -math.inf
        self._last_waiting = 0.0
        self.current = ""  # the status line on the terminal now ("" when none is shown)
        self._handlers: list[tuple[logging.StreamHandler[Any], Any]] = []

    def width(self) -> int:
        return max(shutil.get_terminal_size((100, 24)).columns - 1, 20)

    def __call__(self, s: Status) -> None:
        if s.state == "CONNECTING":
            if s.elapsed_s - self._last_waiting >= NO_HEARTBEAT_EVERY_S:
                self._last_waiting = s.elapsed_s
                where = f" from {self.url}" if self.url else ""
                self.say(f"no HEARTBEAT yet{where} after {s.elapsed_s:.0f} s: check that the autopilot "
                         "is on, "
                         "that it sends MAVLink to this address and port (link.url, --url; a serial port's "
                         "baud rate), and that no other program holds the port")
            return
        if not self.tty and s.elapsed_s - self._last < 2.0:
            return
        self._last = s.elapsed_s
        est = "-" if s.estimate_ne_m is None else f"({s.estimate_ne_m[0]:6.1f}, {s.estimate_ne_m[1]:6.1f}) m"
        sig = "-" if s.sigma_m is None else f"{s.sigma_m:6.2f} m"
        dist = "-" if s.distance_to_estimate_m is None else f"{s.distance_to_estimate_m:5.1f} m"
        search = "" if s.search_s is None else f" (search from {s.elapsed_s - s.search_s:.1f} s)"
        of = "" if s.beacon_id is None else f" of {s.beacon_id}"
        found = "" if s.beacons is None else f"  found {s.beacons_localized}/{s.beacons}"
        line = (f"{s.state:<13} t {s.elapsed_s:6.1f} s{search}{found}  estimate{of} {est}  1-sigma {sig}  "
                f"distance {dist}  n {s.measurements}")
        if self.tty:
            w = self.width()
            self.current = line if len(line) <= w else line[: w - 1] + "…"
            self.stream.write("\r\x1b[2K" + self.current)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def say(self, text: str) -> None:
        """A line of its own (above the status line on a terminal)."""
        self.write_above(text + "\n")

    def write_above(self, text: str) -> None:
        if self.tty and self.current:
            self.stream.write("\r\x1b[2K")
        self.stream.write(text)
        if self.tty and self.current and text.endswith("\n"):
            self.stream.write(self.current)
        self.stream.flush()

    def install(self) -> None:
        """Route the root logger's stderr handlers through :meth:`write_above`, so that a log
        record never runs into the status line."""
        for h in logging.getLogger().handlers:
            if isinstance(h, logging.StreamHandler) and h.stream is self.stream:
                self._handlers.append((h, h.stream))
                h.setStream(_Above(self))

    def close(self) -> None:
        for h, stream in self._handlers:
            h.setStream(stream)
        self._handlers.clear()
        if self.tty and self.current:
            self.stream.write("\n")
            self.stream.flush()
        self.current = ""


class _Above:
    """A stream for a logging handler that writes above the status line."""

    def __init__(self, line: StatusLine) -> None:
        self.line = line

    def write(self, text: str) -> int:
        self.line.write_above(text)
        return len(text)

    def flush(self) -> None:
        self.line.stream.flush()


def summarize(report: dict[str, Any], cfg: Config | None = None) -> str:
    """The run's result for people; with ``cfg``, an estimate outside the search area is said to be."""
    state = "LOCALIZED" if report["localized"] else "NOT localized"
    lines = [f"result        : {state} ({report['reason']})"]
    if report["time_to_localize_s"] is not None:
        at = report.get("localized_at_s")
        start = report.get("search_start_s")
        clock = ("" if at is None or start is None
                 else f" (mission time {at:.1f} s; the search started at {start:.1f} s)")
        lines.append(f"time          : {report['time_to_localize_s']:.1f} s from the start of the "
                     f"search{clock}")
    est = report["estimate"]
    if est is not None:
        ll = "" if est["lat"] is None else f"  (lat {est['lat']:.7f}, lon {est['lon']:.7f})"
        lines.append(f"estimate      : N {est['north_m']:.2f} m, E {est['east_m']:.2f} m, "
                     f"1-sigma {est['sigma_m']:.2f} m{ll}")
        why = None if cfg is None else outside_area(cfg, est["north_m"], est["east_m"])
        if why is not None:
            lines.append(f"warning       : the estimate is {why}")
    if report["estimate_error_m"] is not None:
        lines.append(f"error         : {report['estimate_error_m']:.2f} m from the true target")
    beacons = report.get("beacons") or []
    if len(beacons) > 1:
        for b in beacons:
            e = b["estimate"]
            where = "no estimate" if e is None else f"N {e['north_m']:.2f} m, E {e['east_m']:.2f} m, " \
                f"1-sigma {e['sigma_m']:.2f} m"
            when = f"localized at {b['time_to_localize_s']:.1f} s" if b["localized"] and \
                b["time_to_localize_s"] is not None else ("localized" if b["localized"] else "NOT localized")
            err = "" if b.get("error_m") is None else f", error {b['error_m']:.2f} m"
            lines.append(f"beacon {b['id']}      : {when}: {where}{err}")
    c = report["counters"]
    lines.append(f"measurements  : {c['accepted']} accepted, {c['rejected']} rejected, "
                 f"{c['unpaired']} unpaired; replans {c['replans']} (failures {c['planner_failures']}), "
                 f"setpoints {c['setpoints_sent']}")
    return "\n".join(lines)


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@asynccontextmanager
async def web_page(mission: Mission, on_web: OnWeb | None = None, *,
                   any_port: bool = False) -> AsyncIterator[WebServer | None]:
    """The operator's page for the time of the ``async with``, if ``web.enabled`` (else None).

    ``any_port`` (the demo): if the configured port is taken, serve on a free one instead of
    failing; ``run`` fails, before anything starts, as for any other config it cannot honour.
    aiohttp is imported only when the page is on.
    """
    wc = mission.cfg.web
    if not wc.enabled:
        yield None
        return
    from companion.app.web import WebServer

    server = WebServer(mission, wc)
    try:
        await server.start()
    except CompanionError as exc:
        if not any_port or wc.port == 0:
            raise
        log.warning("%s; serving the page on a free port instead", exc)
        server = WebServer(mission, dataclasses.replace(wc, port=0))
        await server.start()
    try:
        if on_web is not None:
            on_web(server)
        yield server
    finally:
        await server.close()


def run_mission(mission: Mission, on_web: OnWeb | None = None, *,
                web_any_port: bool = False) -> MissionResult:
    """``asyncio.run(mission.run())``, with SIGINT and SIGTERM (systemd stopping the service)
    turned into a stop request: the mission hands the vehicle back to a hover and returns its
    result, so that the report is written. A second signal cuts the hand-back short.

    The operator's page (``web.enabled``) is served on the same loop around the mission, started
    before it (a port it cannot have stops start-up) and closed after it, with the final state
    pushed to the open pages.
    """

    async def main() -> MissionResult:
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None

        def on_signal(signum: int, _frame: Any) -> None:
            mission.request_stop(signal.Signals(signum).name)
            loop.call_soon_threadsafe(task.cancel)

        try:
            previous = {sig: signal.signal(sig, on_signal) for sig in STOP_SIGNALS}
        except ValueError:  # not the main thread: no signal handling here
            previous = {}
        try:
            async with web_page(mission, on_web, any_port=web_any_port):
                return await mission.run()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)

    return asyncio.run(main())


def exit_code(report: dict[str, Any]) -> int:
    """0 localized, 1 not, 128 + signal number when stopped by a signal (130 SIGINT, 143 SIGTERM)."""
    stopped = report.get("stopped_by")
    if stopped in {sig.name for sig in STOP_SIGNALS}:
        return 128 + int(signal.Signals[stopped])
    return 0 if report["localized"] else 1


def _finish(res: MissionResult, cfg: Config, out: Path, truth: tuple[float, float] | None,
            mission: Mission, truths: list[tuple[float, float]] | None = None) -> dict[str, Any]:
    lat_lon: tuple[float | None, float | None] = (None, None)
    if res.estimate is not None:
        lat_lon = mission.latlon(res.estimate.north_m, res.estimate.east_m)
    report = build_report(res, cfg, truth_ne_m=truth, lat_lon=lat_lon, truths=truths)
    write_report(report, out / "report.json")
    if not plot_mission(res, cfg, out / "mission.png", truth_ne_m=truth, truths=truths):
        (out / "mission.png").unlink(missing_ok=True)  # an earlier run's, in the same --out
    write_exports(res, cfg, out)  # mission.geojson, mission.kml (WGS-84, needs the origin)
    return report


def _outputs(out: Path) -> str:
    geo = " and mission.geojson/.kml" if (out / "mission.geojson").exists() else ""
    plot = (f"plot {out / 'mission.png'}" if (out / "mission.png").exists()
            else "no plot (no path flown, no estimate)")
    return f"report        : {out / 'report.json'}, {plot}{geo}"


def print_page_url(prefix: str) -> OnWeb:
    def on_web(server: WebServer) -> None:
        print(f"{prefix}: the operator's page is at {server.url}", file=sys.stderr, flush=True)

    return on_web


# ------------------------------------------------------------------------------------ run


def cmd_run(args: argparse.Namespace, cfg: Config) -> int:
    if args.url:
        cfg = replace_path(cfg, "link.url", args.url)
    if args.flavour:
        cfg = replace_path(cfg, "link.flavour", args.flavour)
    if args.auto_takeoff:
        cfg = replace_path(cfg, "mission.auto_takeoff", True)
    cfg = apply_overrides(cfg, args.set or [])
    out = mission_dir(Path(args.log_dir or cfg.mission.log_dir))
    status = StatusLine(cfg.link.url)
    status.install()
    mission = Mission(cfg, log_dir=out, on_status=status)
    print(f"companion: config {args.config}, link {cfg.link.url}, logs in {out}", file=sys.stderr)
    try:
        res = run_mission(mission, print_page_url("companion"))
    finally:
        status.close()
    report = _finish(res, cfg, out, None, mission)
    print(summarize(report, cfg))
    print(_outputs(out))
    return exit_code(report)


# ------------------------------------------------------------------------------------ demo


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def mock_process(flavour: str, port: int, target: tuple[float, float], seed: int, sigma: float,
                 stats_path: Path, extra: list[str] | None = None,
                 more_targets: Sequence[tuple[float, float]] = ()) -> Iterator[subprocess.Popen[bytes]]:
    """``sitl-mock`` as a subprocess sending to our UDP port; stopped with SIGINT (stats written).

    The mock's log goes to ``mock_stderr.log`` beside ``stats_path``: a pipe that nobody reads
    fills up (64 KiB) and then blocks the mock mid-mission, e.g. when it warns once per rejected
    setpoint.
    """
    cmd = [sys.executable, "-m", "sitl_mock.cli", "--flavor", flavour,
           "--connect", f"udpout:127.0.0.1:{port}", f"--target={target[0]},{target[1]}",
           *(f"--target={n},{e}" for n, e in more_targets),
           "--seed", str(seed), "--sigma", str(sigma),
           "--stats-json", str(stats_path), "--log-level", "warning", *(extra or [])]
    with open(stats_path.with_name("mock_stderr.log"), "wb") as err:
        # a session of its own: a Ctrl-C at the terminal goes to the companion, which stops the
        # vehicle and then the mock; the mock must not die under it meanwhile
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True,
                                preexec_fn=_die_with_parent())  # noqa: PLW1509 - a libc call only
        try:
            yield proc
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


def _die_with_parent() -> Callable[[], None] | None:
    """Linux: the mock gets SIGTERM (and stops as on Ctrl-C) if the companion dies without
    stopping it (SIGKILL, a test runner's timeout): in its own session nothing else would reach it.
    The function runs in the child between fork and exec, so it only calls into libc."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig = 1

    def set_pdeathsig() -> None:
        prctl(pr_set_pdeathsig, int(signal.SIGTERM))

    return set_pdeathsig


MOCK_SAFETY_NOTE = "expected with the mock autopilot, which keeps the autopilot's defaults"


class _MockSafetyNote(logging.Filter):
    """Marks the mission's safety warnings (an autopilot parameter that a real vehicle should set
    otherwise) as expected when the autopilot is the bundled mock."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str) and record.msg.startswith("safety: ") \
                and MOCK_SAFETY_NOTE not in record.msg:
            record.msg = f"{record.msg} ({MOCK_SAFETY_NOTE})"
        return True


@contextmanager
def _mock_safety_note() -> Iterator[None]:
    logger = logging.getLogger("companion.app.mission")
    note = _MockSafetyNote()
    logger.addFilter(note)
    try:
        yield
    finally:
        logger.removeFilter(note)


def demo_config(cfg: Config, port: int, sigma: float) -> Config:
    cfg = replace_path(cfg, "link.url", f"udpin:127.0.0.1:{port}")
    cfg = replace_path(cfg, "mission.auto_takeoff", True)
    cfg = replace_path(cfg, "measurement.sigma_m", sigma)
    return replace_path(cfg, "link.connect_timeout_s", 20.0)


def run_demo_mission(cfg: Config, *, flavour: str, target: tuple[float, float], seed: int, sigma: float,
                     out: Path, status: StatusLine | None = None,
                     mock_extra: list[str] | None = None,
                     planner_factory: Callable[[Config], Planner] | None = None,
                     on_web: OnWeb | None = None,
                     more_targets: Sequence[tuple[float, float]] = (),
                     ) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """One mission against a mock subprocess; returns (report, mock stats).

    ``planner_factory`` builds the mission's planner from the final config (tests inject
    failing planners); by default the mission builds its own. With ``web.enabled`` the page is
    served (on a free port if the configured one is taken) and ``on_web`` called once it listens.
    ``more_targets``: beacons 1, 2, ... beside ``target`` (beacon 0); with any, ``beacon.ids``
    lists them all unless the config already names several.
    """
    out.mkdir(parents=True, exist_ok=True)
    port = free_udp_port()
    cfg = demo_config(cfg, port, sigma)
    if more_targets and cfg.beacon.ids == (0,):
        cfg = replace_path(cfg, "beacon.ids", list(range(1 + len(more_targets))))
    stats_path = out / "mock_stats.json"
    planner = None if planner_factory is None else planner_factory(cfg)
    mission = Mission(cfg, log_dir=mission_dir(out / "logs"), on_status=status, planner=planner)
    with mock_process(flavour, port, target, seed, sigma, stats_path, mock_extra, more_targets) as proc, \
            _mock_safety_note():
        res = run_mission(mission, on_web, web_any_port=True)
        if proc.poll() is not None and mission.stop_request is None:  # it failed on its own
            log_path = stats_path.with_name("mock_stderr.log")
            tail = log_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()[-3:]
            raise CompanionError(f"the mock autopilot exited with status {proc.returncode}: "
                                 + (" | ".join(tail) or "no output") + f" (log: {log_path})")
    report = _finish(res, cfg, out, target, mission, [target, *more_targets])
    stats = json.loads(stats_path.read_text()) if stats_path.exists() else None
    return report, stats


def cmd_demo(args: argparse.Namespace, cfg: Config) -> int:
    cfg = replace_path(cfg, "web.enabled", True)  # the demo shows its page; --set web.enabled=false: none
    cfg = apply_overrides(cfg, args.set or [])
    targets = args.target or [(-25.0, 15.0)]
    for t in targets:
        warn_target_outside(cfg, t)
    out = Path(args.out)
    status = StatusLine()
    status.install()
    where = ", ".join(f"({n:g}, {e:g})" for n, e in targets)
    plural = "s" if len(targets) > 1 else ""
    print(f"demo: mock {args.flavour} autopilot and beacon{plural} on loopback, target{plural} "
          f"at {where} m; output in {out}", file=sys.stderr)
    try:
        report, stats = run_demo_mission(cfg, flavour=args.flavour, target=targets[0], seed=args.seed,
                                         sigma=args.sigma, out=out, status=status,
                                         on_web=print_page_url("demo"), more_targets=targets[1:])
    finally:
        status.close()
    print(summarize(report, cfg))
    if stats is not None:
        gap = stats["setpoint_gap"]
        print(f"at the mock   : {stats['setpoints_received']} setpoints, {stats['setpoints_non_finite']} "
              f"non-finite, max commanded speed {stats['max_commanded_horizontal_speed_m_s']:.2f} m/s, "
              f"setpoint gap max {gap['max_s'] * 1e3:.0f} ms")
    print(_outputs(out))
    return exit_code(report)


# ------------------------------------------------------------------------------------ bench stream


def bench_stream(cfg: Config, *, seed: int, out: Path, status: StatusLine | None = None,
                 on_web: OnWeb | None = None) -> dict[str, Any] | None:
    """One PX4-flavour mock mission with replanning; the setpoint and heartbeat gaps measured at
    the mock (None if the mock wrote no statistics). ``on_web``: see :func:`run_demo_mission`
    (benchmarks/web_load.py opens browsers on the page with it)."""
    report, stats = run_demo_mission(cfg, flavour="px4", target=(-25.0, 15.0), seed=seed, sigma=0.3,
                                     out=out, status=status, on_web=on_web)
    if stats is None or stats["setpoint_gap"]["max_s"] is None:  # no stats, or no two setpoints
        return None
    period_ms = 1e3 / cfg.mission.setpoint_rate_hz
    gap = stats["setpoint_gap"]
    hb = stats["companion_heartbeat_gap"]
    return {
        "setpoint_gap_ms": {"median": gap["median_s"] * 1e3, "p99": gap["p99_s"] * 1e3,
                            "max": gap["max_s"] * 1e3},
        "heartbeat_gap_max_s": hb["max_s"],
        "heartbeat_gap_median_s": hb["median_s"],
        "setpoints": stats["setpoints_received"],
        "replans": report["counters"]["replans"],
        "solve_time_ms": report["solve_time_ms"],
        "nominal_period_ms": period_ms,
        "ratio_max_gap_over_period": gap["max_s"] * 1e3 / period_ms,
        "localized": report["localized"],
        "log_dir": report["log_dir"],
    }


def cmd_bench_stream(args: argparse.Namespace, cfg: Config) -> int:
    out = Path(args.out)
    print("bench stream: a PX4-flavour mock mission with replanning; gaps measured at the mock",
          file=sys.stderr)
    status = StatusLine()
    status.install()
    try:
        result = bench_stream(cfg, seed=args.seed, out=out, status=status)
    finally:
        status.close()
    if result is None:
        print("bench stream: the mock wrote no statistics, or received fewer than two setpoints",
              file=sys.stderr)
        return 1
    period_ms = result["nominal_period_ms"]
    g = result["setpoint_gap_ms"]
    print(f"setpoint gap: median {g['median']:.1f} ms, p99 {g['p99']:.1f} ms, max {g['max']:.1f} ms "
          f"(nominal {period_ms:.0f} ms; max/nominal {result['ratio_max_gap_over_period']:.2f}) "
          f"over {result['setpoints']} setpoints and {result['replans']} replans")
    print(f"heartbeat gap: median {result['heartbeat_gap_median_s']:.3f} s, "
          f"max {result['heartbeat_gap_max_s']:.3f} s")
    if args.json:  # its directory checked before the mission (companion.cli.paths.output_file)
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return 0
