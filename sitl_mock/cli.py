"""`sitl-mock`: run the mock autopilot and beacon on a MAVLink link until interrupted."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import re
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from sitl_mock.config import BeaconConfig, BeaconKind, FaultConfig, Flavour, MockConfig, Window
from sitl_mock.flavours import mode_by_name
from sitl_mock.geo import GeoPoint, geodetic_to_ned
from sitl_mock.params import ARDUPILOT_PARAMS, PX4_PARAMS, value_error
from sitl_mock.runner import MockSitl
from sitl_mock.signing import SigningConfig, read_key_file
from sitl_mock.stats import MockStats

log = logging.getLogger("sitl_mock")


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be {n} comma-separated numbers") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{what} must be {n} comma-separated finite numbers")
    return vals


def _window(text: str) -> Window:
    a, b = _floats(text.replace(":", ","), 2, "window T0:T1")
    try:
        return Window(a, b)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _silent_after(text: str) -> tuple[int, float]:
    i, sep, t = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return int(i), float(t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ID:SECONDS (e.g. 1:30), got {text!r}") from None


def _mode_change(text: str) -> tuple[float, str]:
    t, sep, mode = text.partition(":")
    try:
        return float(t), mode.strip()
    except ValueError:
        raise argparse.ArgumentTypeError("--pilot-mode-change must be T:MODE") from None


def _param(text: str) -> tuple[str, str]:
    """NAME=VALUE -> (NAME, VALUE); the value is checked with the name (_check_params)."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError("--param must be NAME=VALUE")
    return name.strip().upper(), value.strip()


class ParamArgError(ValueError):
    """A --param that names an unknown parameter or a value it cannot hold."""


def _check_params(flavour: Flavour, params: list[tuple[str, str]]) -> dict[str, float]:
    specs = {s.name: s for s in (PX4_PARAMS if flavour is Flavour.PX4 else ARDUPILOT_PARAMS)}
    out: dict[str, float] = {}
    for name, text in params:
        spec = specs.get(name)
        if spec is None:
            raise ParamArgError(f"--param {name}: unknown {flavour.value} parameter")
        try:
            value = float(text)
        except ValueError:
            raise ParamArgError(f"--param {name}: {text!r} is not a number") from None
        why = value_error(spec, value)
        if why is not None:
            raise ParamArgError(f"--param {name}: {why}")
        out[name] = value
    return out


_NEGATIVE_VALUE = re.compile(r"-[0-9.]")


class _Parser(argparse.ArgumentParser):
    """argparse takes a value such as "-25,15" (``--target -25,15``) for an option string: it
    only knows bare negative numbers ("-25", "-2.5"). Before parsing, a token that starts with
    '-' and a digit or '.' and follows an option that takes one value is joined to it
    (``--target=-25,15``)."""

    def parse_known_args(  # type: ignore[override]
            self, args: Sequence[str] | None = None,
            namespace: argparse.Namespace | None = None) -> tuple[argparse.Namespace, list[str]]:
        argv = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(self._join_negative_values(argv), namespace)

    def _join_negative_values(self, argv: list[str]) -> list[str]:
        out: list[str] = []
        i = 0
        while i < len(argv):
            a = argv[i]
            if a == "--":
                out.extend(argv[i:])
                break
            action = self._option_string_actions.get(a)
            if (action is not None and action.nargs is None and i + 1 < len(argv)
                    and _NEGATIVE_VALUE.match(argv[i + 1])):
                out.append(f"{a}={argv[i + 1]}")
                i += 2
                continue
            out.append(a)
            i += 1
        return out


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="sitl-mock", description=__doc__)
    p.add_argument("--flavour", "--flavor", choices=[f.value for f in Flavour], default="px4",
                   help="autopilot behaviour (--flavor is the same option)")
    p.add_argument("--connect", required=True,
                   help="udpout:HOST:PORT | udpin:HOST:PORT | tcpin:HOST:PORT | tcp:HOST:PORT")
    p.add_argument("--home", default="46.55,7.98,2000",
                   help="LAT,LON,ALT_AMSL of the local NED origin (the EKF origin)")
    p.add_argument("--start", default="0,0",
                   help="where the vehicle boots, N,E (m, local NED from --home); its home is "
                        "set there")
    tg = p.add_mutually_exclusive_group()
    tg.add_argument("--target", action="append", default=[],
                    help="beacon position N,E (m, local NED from --home); repeat for several "
                         "beacons, ids 0, 1, 2 ... in order (BCN_RNG, BCN_RNG1, ...)")
    tg.add_argument("--target-latlon", help="beacon position LAT,LON")
    p.add_argument("--beacon", choices=[k.value for k in BeaconKind] + ["none"], default="range")
    p.add_argument("--sigma", type=float, default=None,
                   help="beacon noise: m (range/distance_sensor, default 0.3) or dB (rss, 4)")
    p.add_argument("--beacon-name", default="", help="NAMED_VALUE_FLOAT name override")
    p.add_argument("--beacon-compid", type=int, default=158)
    p.add_argument("--beacon-rate", type=float, default=2.0, help="Hz")
    p.add_argument("--beacon-heartbeat", action="store_true", help="beacon sends HEARTBEAT")
    p.add_argument("--rss-p0", type=float, default=-40.0, help="dBm at 1 m")
    p.add_argument("--rss-n", type=float, default=2.0, help="path-loss exponent")
    p.add_argument("--shadowing-db", type=float, default=0.0,
                   help="rss: 1-sigma of log-normal shadowing correlated over the position (dB, 0 = none)")
    p.add_argument("--shadowing-m", type=float, default=5.0,
                   help="rss: correlation distance of the shadowing (m; correlation 1/e at this lag)")
    p.add_argument("--distance-sensor-id", type=int, default=1)
    p.add_argument("--beacon-dropout", type=_window, action="append", default=[],
                   metavar="T0:T1")
    p.add_argument("--beacon-silent-after", type=_silent_after, action="append", default=[],
                   metavar="ID:T", help="beacon ID sends nothing from T s on (a dead battery)")
    p.add_argument("--beacon-outliers", type=float, default=0.0, metavar="P")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--speedup", type=float, default=1.0)
    p.add_argument("--ekf-delay", type=float, default=None,
                   help="s until position is valid (default px4 1, ardupilot 3)")
    p.add_argument("--ready-after", type=float, default=None, metavar="S",
                   help="s after boot until the pre-arm checks pass and arming is accepted "
                        "(default px4 3, ardupilot 2; 0: at boot); simulated time")
    p.add_argument("--max-speed", type=float, default=None, help="m/s horizontal")
    p.add_argument("--max-accel", type=float, default=None, help="m/s^2 horizontal")
    p.add_argument("--wind", default="0,0,0", help="N,E,D m/s")
    p.add_argument("--pos-noise", type=float, default=0.0, help="reported position sigma (m)")
    p.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--loss", type=float, default=0.0, metavar="P")
    p.add_argument("--latency-ms", type=float, default=0.0)
    p.add_argument("--duplicate", type=float, default=0.0, metavar="P")
    p.add_argument("--reorder", type=float, default=0.0, metavar="P",
                   help="hold back a frame (out) / datagram (in) with probability P")
    p.add_argument("--reorder-delay-ms", type=float, default=50.0,
                   help="how long a held-back frame waits (default 50 ms)")
    p.add_argument("--outage", type=_window, action="append", default=[], metavar="T0:T1")
    p.add_argument("--gps-loss", type=_window, action="append", default=[], metavar="T0:T1")
    p.add_argument("--pilot-mode-change", type=_mode_change, action="append", default=[],
                   metavar="T:MODE")
    p.add_argument("--reboot-at", type=float, action="append", default=[], metavar="T")
    p.add_argument("--signing-key-file", type=Path, default=None, metavar="FILE",
                   help="sign outgoing frames with this key (64 hex chars, or a passphrase "
                        "whose SHA-256 is the key) and check signed incoming ones")
    p.add_argument("--require-signing", action="store_true",
                   help="drop unsigned frames except HEARTBEAT and RADIO_STATUS "
                        "(needs --signing-key-file)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many sim s")
    p.add_argument("--stats-json", type=Path, default=None, help="write stats here at exit")
    p.add_argument("--log-level", default="WARNING")
    return p


def config_from_args(args: argparse.Namespace) -> MockConfig:
    flavour = Flavour(args.flavour)
    params = _check_params(flavour, args.param)
    lat, lon, alt = _floats(args.home, 3, "--home")
    home = GeoPoint(lat, lon, alt)
    start_n, start_e = _floats(args.start, 2, "--start")
    target: tuple[float, float] = (18.0, -12.0)
    more: list[tuple[float, float]] = []
    if args.target:
        if len(args.target) > 10:
            raise ValueError("--target: at most 10 beacons (ids 0..9)")
        pairs = [_floats(t, 2, "--target") for t in args.target]
        target = (pairs[0][0], pairs[0][1])
        more = [(n, e) for n, e in pairs[1:]]
    elif args.target_latlon:
        tlat, tlon = _floats(args.target_latlon, 2, "--target-latlon")
        n, e, _ = geodetic_to_ned(home, GeoPoint(tlat, tlon, alt))
        target = (n, e)
    for _, mode in args.pilot_mode_change:
        if mode_by_name(flavour, mode) is None:
            raise ValueError(f"--pilot-mode-change: unknown {flavour.value} mode {mode!r}")
    beacon = None
    if args.beacon != "none":
        kind = BeaconKind(args.beacon)
        sigma = args.sigma if args.sigma is not None else (4.0 if kind is BeaconKind.RSS else 0.3)
        beacon = BeaconConfig(kind=kind, component_id=args.beacon_compid, rate_hz=args.beacon_rate,
                              sigma=sigma, name=args.beacon_name, rss_p0_dbm=args.rss_p0,
                              rss_n=args.rss_n, distance_sensor_id=args.distance_sensor_id,
                              send_heartbeat=args.beacon_heartbeat,
                              dropouts=tuple(args.beacon_dropout),
                              silent_after_s=tuple(args.beacon_silent_after),
                              outlier_prob=args.beacon_outliers,
                              shadowing_db=args.shadowing_db, shadowing_m=args.shadowing_m)
    wn, we, wd = _floats(args.wind, 3, "--wind")
    signing = None
    if args.signing_key_file is not None:
        try:
            key = read_key_file(args.signing_key_file)
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"--signing-key-file: cannot read {args.signing_key_file}: {exc}") from None
        signing = SigningConfig(key=key, require=args.require_signing)
    elif args.require_signing:
        raise ValueError("--require-signing needs --signing-key-file")
    faults = FaultConfig(loss=args.loss, latency_s=args.latency_ms / 1000.0,
                         duplicate=args.duplicate, reorder=args.reorder,
                         reorder_delay_s=args.reorder_delay_ms / 1000.0, outages=tuple(args.outage),
                         gps_loss=tuple(args.gps_loss),
                         pilot_mode_changes=tuple(args.pilot_mode_change),
                         reboot_at_s=tuple(args.reboot_at))
    return MockConfig(flavour=flavour, home=home, target_ned_m=target,
                      more_targets_ned_m=tuple(more),
                      start_ned_m=(start_n, start_e), seed=args.seed,
                      speedup=args.speedup, ekf_delay_s=args.ekf_delay,
                      ready_after_s=args.ready_after,
                      max_speed_m_s=args.max_speed, max_accel_m_s2=args.max_accel,
                      wind_ned_m_s=(wn, we, wd), pos_noise_m=args.pos_noise,
                      params=params, beacon=beacon, faults=faults, signing=signing)


def write_stats(path: Path, stats: MockStats) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(stats.to_json_dict(), indent=2, allow_nan=False) + "\n")
    tmp.replace(path)


async def run(config: MockConfig, url: str, duration_s: float | None,
              stats_path: Path | None) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    sitl = MockSitl(config, url)
    await sitl.start()
    host, port = sitl.local_address
    print(f"sitl-mock {config.flavour.value} {url} local {host}:{port} "
          + " ".join(f"target N={n:.2f} E={e:.2f}" for n, e in config.targets_ned_m), flush=True)
    try:
        if duration_s is None:
            await stop.wait()
        else:
            waiter = asyncio.create_task(sitl.wait_sim_time(duration_s))
            stopper = asyncio.create_task(stop.wait())
            await asyncio.wait({waiter, stopper}, return_when=asyncio.FIRST_COMPLETED)
            for t in (waiter, stopper):
                t.cancel()
    finally:
        try:
            await sitl.stop()
        finally:  # the stats are what a failed run is debugged with
            if stats_path is not None:
                write_stats(stats_path, sitl.stats())
                print(f"stats written to {stats_path}", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        config = config_from_args(args)
    except ParamArgError as exc:
        print(f"sitl-mock: {exc}", file=sys.stderr)
        return 2
    except (ValueError, argparse.ArgumentTypeError) as exc:
        parser.error(str(exc))
    try:
        asyncio.run(run(config, args.connect, args.duration, args.stats_json))
    except ValueError as exc:  # bad URL
        print(f"sitl-mock: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"sitl-mock: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
