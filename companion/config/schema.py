"""The configuration's schema: a tree of frozen dataclasses, validated on construction.

:func:`companion.config.loader.load_config` reads a YAML file (and :func:`config_from_dict` a
mapping), rejects unknown keys and out-of-range values with the
dotted path of the key and the reason (``ConfigError("planner.order", "must be >= 3, got 2")``),
and fills in defaults for keys that are absent. Nothing else in the package reads files or
environment variables for configuration.

Ranges are declared next to each field with :func:`num`; cross-field rules live in each
section's ``_check`` method, and rules across sections in :meth:`Config._check`.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Union, get_args, get_origin

from companion.config.connection import parse_url
from companion.errors import ConfigError


def num(default: float | int | None, *, ge: float | None = None, gt: float | None = None,
        le: float | None = None, lt: float | None = None, doc: str = "", required: bool = False) -> Any:
    """A numeric field with bounds, checked at load time; ``required``: the YAML must give it."""
    return field(default=default, metadata={"ge": ge, "gt": gt, "le": le, "lt": lt, "doc": doc,
                                            "required": required})


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class VehicleConfig:
    """Dynamic limits handed to the planner (paper eq. asmautopilot) and the search altitude."""

    max_speed_m_s: float = num(1.0, gt=0.0, le=30.0)
    max_accel_m_s2: float = num(1.0, gt=0.0, le=20.0)
    search_altitude_m: float = num(10.0, gt=0.0, le=500.0, doc="height above the target plane")
    start_north_m: float = num(0.0, doc="start position of the simulated vehicle")
    start_east_m: float = num(0.0)
    min_altitude_m: float | None = num(None, gt=0.0, le=500.0,
                                       doc="lowest altitude the planner may fly at; None: search_altitude_m")
    max_altitude_m: float | None = num(None, gt=0.0, le=500.0,
                                       doc="highest altitude the planner may fly at; None: search_altitude_m")
    max_vertical_speed_m_s: float = num(1.0, gt=0.0, le=10.0,
                                        doc="climb and descent rate of an altitude change")

    @property
    def altitude_bounds_m(self) -> tuple[float, float]:
        """The operator's clearance (min, max); both are search_altitude_m when not given."""
        lo = self.search_altitude_m if self.min_altitude_m is None else self.min_altitude_m
        hi = self.search_altitude_m if self.max_altitude_m is None else self.max_altitude_m
        return lo, hi

    def _check(self) -> list[tuple[str, str]]:
        lo, hi = self.altitude_bounds_m
        if self.min_altitude_m is not None and self.max_altitude_m is not None and lo > hi:
            return [("min_altitude_m", f"must be <= max_altitude_m ({hi:g}), got {lo:g}")]
        if not lo <= self.search_altitude_m <= hi:
            return [("search_altitude_m", f"must be within [min_altitude_m, max_altitude_m] = "
                                          f"[{lo:g}, {hi:g}] (an unset bound is search_altitude_m), "
                                          f"got {self.search_altitude_m:g}")]
        return []


@dataclass(frozen=True, slots=True, kw_only=True)
class Obstacle:
    """A no-fly disc; every field must be given (a default would put it on the start point)."""

    north_m: float = num(0.0, required=True)
    east_m: float = num(0.0, required=True)
    radius_m: float = num(1.0, gt=0.0, required=True)


@dataclass(frozen=True, slots=True, kw_only=True)
class AreaConfig:
    """The search area: a box in local NED that is also the geofence for setpoints."""

    north_min_m: float = num(-35.0)
    north_max_m: float = num(35.0)
    east_min_m: float = num(-35.0)
    east_max_m: float = num(35.0)
    safe_distance_m: float = num(1.0, ge=0.0, doc="clearance kept from obstacle circles")
    obstacles: tuple[Obstacle, ...] = ()

    def _check(self) -> list[tuple[str, str]]:
        out = []
        if not self.north_max_m > self.north_min_m:
            out.append(("north_max_m", f"must be greater than north_min_m ({self.north_min_m})"))
        if not self.east_max_m > self.east_min_m:
            out.append(("east_max_m", f"must be greater than east_min_m ({self.east_min_m})"))
        return out

    def contains(self, north_m: float, east_m: float, margin_m: float = 0.0) -> bool:
        return (self.north_min_m - margin_m <= north_m <= self.north_max_m + margin_m
                and self.east_min_m - margin_m <= east_m <= self.east_max_m + margin_m)


@dataclass(frozen=True, slots=True, kw_only=True)
class RssConfig:
    """Log-distance path loss: RSS = p0_dbm - 10 n log10(d / d0_m) + N(0, sigma_db^2).

    ``p0_dbm`` and ``path_loss_exponent`` are the nominal values of Gaussian priors whose 1-sigma
    spreads are ``p0_spread_db`` and ``path_loss_exponent_spread``; the estimator estimates P0
    and n with the position (docs/rss.md). ``shadowing_m``: the correlation distance of the
    log-normal shadowing that ``estimator.inflate_covariance`` admits (the covariance counts
    readings within it of each other as correlated, their shared share estimated from the
    residuals); ``shadowing_db``: a floor on that shadowing's 1-sigma, for a user who knows the
    environment (0: the residuals alone). A spread of 0 means known exactly (the estimator of
    before: position only). The defaults say what a configured P0 and n usually are in the
    field: a datasheet's transmit power and a textbook exponent, good to a few dB and a few
    tenths.
    """

    p0_dbm: float = num(-40.0, ge=-150.0, le=30.0, doc="nominal received power at d0_m")
    path_loss_exponent: float = num(2.0, gt=0.5, le=6.0, doc="nominal path-loss exponent n")
    d0_m: float = num(1.0, gt=0.0)
    sigma_db: float = num(2.0, gt=0.0, le=20.0)
    p0_spread_db: float = num(6.0, ge=0.0, le=40.0, doc="1-sigma of P0's prior; 0 = known")
    path_loss_exponent_spread: float = num(0.5, ge=0.0, le=3.0, doc="1-sigma of n's prior; 0 = known")
    shadowing_m: float = num(5.0, gt=0.0, le=1000.0,
                             doc="correlation distance of the shadowing the covariance admits")
    shadowing_db: float = num(0.0, ge=0.0, le=20.0,
                              doc="floor on the shadowing's 1-sigma (0: from the residuals alone)")


@dataclass(frozen=True, slots=True, kw_only=True)
class MeasurementConfig:
    kind: Literal["range", "rss"] = "range"
    sigma_m: float = num(0.1, gt=0.0, le=50.0, doc="range noise std dev")
    max_range_m: float = num(300.0, gt=0.0)
    rate_hz: float = num(2.0, gt=0.0, le=100.0, doc="beacon measurement rate")
    rss: RssConfig = field(default_factory=RssConfig)

    def _check(self) -> list[tuple[str, str]]:
        if self.kind != "rss":
            return []
        r = self.rss
        if self.max_range_m <= r.d0_m:
            return [("max_range_m", f"must be greater than rss.d0_m ({r.d0_m:g}) for the "
                                    "RSS model: the path loss is referenced to d0_m")]
        if r.path_loss_exponent - 2.0 * r.path_loss_exponent_spread <= 0.0:
            return [("rss.path_loss_exponent_spread",
                     f"must be below rss.path_loss_exponent / 2 ({r.path_loss_exponent / 2:g}), got "
                     f"{r.path_loss_exponent_spread:g}: the prior would give an exponent <= 0 (a "
                     "signal that does not fall off with distance) a 2-sigma chance")]
        return []


@dataclass(frozen=True, slots=True, kw_only=True)
class EstimatorConfig:
    """The target estimator (companion/estimation/).

    ``area_prior``: the beacon is in the search area; no estimate leaves the area widened by
    ``area_margin_m``, and data that keep pulling it out are reported ("beacon outside the
    search area?"). ``inflate_covariance``: widen the covariance by the residuals' scale
    (chi^2/dof when > 1) and their correlation over the receiver's position
    (``measurement.rss.shadowing_m``; companion/estimation/correlated.py). Each for ``rss`` input only
    (the default: the range estimator of the paper results stays as it was, bit for bit), for
    every input, or never.
    """

    kind: Literal["nls", "ekf"] = "nls"
    gate_sigma: float = num(4.0, gt=1.0, le=100.0, doc="outlier gate on normalised residuals")
    window: int = num(400, ge=10, le=100000, doc="measurements solved exactly; older ones summarised")
    area_prior: Literal["rss", "always", "never"] = "rss"
    area_margin_m: float = num(10.0, ge=0.0, le=1000.0, doc="estimates stay in the area widened by this")
    inflate_covariance: Literal["rss", "always", "never"] = "rss"


@dataclass(frozen=True, slots=True, kw_only=True)
class DensityConfig:
    max_order: int = num(48, ge=4, le=200, doc="cap on ceil(n^(3/4)+2); NLP parameter size")
    margin_m: float = num(10.0, ge=0.0, doc="density domain = search area widened by this")
    window: int = num(600, ge=0, doc="most recent estimates used (0 = all, as the paper; unbounded)")


@dataclass(frozen=True, slots=True, kw_only=True)
class WeightsConfig:
    time: float = num(1.0, ge=0.0)
    accel: float = num(1.0, ge=0.0)
    density: float = num(1.0, ge=0.0)
    fim: float = num(1.0, ge=0.0)


@dataclass(frozen=True, slots=True, kw_only=True)
class SolverConfig:
    max_iter: int = num(200, ge=1, le=100000)
    tol: float = num(1e-6, gt=0.0, lt=1.0)
    max_wall_time_s: float = num(1.0, gt=0.0, doc="a solve slower than this is a failure")
    print_level: int = num(0, ge=0, le=12)
    ipopt: dict[str, str | float | int] = field(default_factory=dict)
    """Extra Ipopt options passed through as ``ipopt.<name>`` (e.g. ``mu_strategy: monotone``)."""


@dataclass(frozen=True, slots=True, kw_only=True)
class PlannerConfig:
    replan_period_s: float = num(5.0, gt=0.0, le=120.0, doc="Delta T of the paper")
    order: int = num(7, ge=3, le=20, doc="order m of the trajectory")
    elevated_order: int = num(30, ge=6, le=200, doc="m_el for the limit/obstacle coefficients")
    min_horizon_s: float = num(5.0, gt=0.0, doc="lower bound on t_f - t_i (>= replan period)")
    max_horizon_s: float = num(120.0, gt=0.0)
    fim_samples: int = num(12, ge=2, le=200, doc="points of the plan where the FIM is summed")
    fim: bool = True
    faithful: bool = False
    finish: Literal["rss", "always", "never"] = "rss"
    """Once the estimate meets the termination rule's precision, fly straight to it (no more
    information bought): for RSS input only by default (``rss``), so that the range results of
    before stay exactly as they were."""
    weights: WeightsConfig = field(default_factory=WeightsConfig)
    faithful_weights: WeightsConfig = field(
        default_factory=lambda: WeightsConfig(time=1.0, accel=1.0, density=100.0, fim=1.0e-4))
    """Weights of the paper's cost as written (``faithful``): its raw det FIM (~1/sigma^4) and
    density norm (~1/m) need their own; the paper does not give its weights."""
    solver: SolverConfig = field(default_factory=SolverConfig)
    multi_beacon: Literal["joint", "one_at_a_time"] = "joint"
    """Several beacons: ``joint`` re-decides at each replan which beacon to fly to (the first of
    the shortest tour through the unlocalized estimates); ``one_at_a_time`` flies to the nearest
    unlocalized estimate until it is localized (the baseline; nearest by the range while the
    estimates are still range circles). Both listen to every beacon."""
    others_information_weight: float = num(0.0, ge=0.0, le=100.0,
                                            doc="joint: weight of the other beacons' information")
    """``joint``: the weight (times ``weights.fim`` and each beacon's precision deficit) of the
    information about the beacons other than the one flown to. 0 by default: on the multi study
    (seed 1, 50 runs) 1 made the mean t_f 6 s longer and 0.25 0.7 s longer, the tour itself bringing
    the others to precision long before they are reached."""
    others_density_weight: float = num(1.0, ge=0.0, le=100.0,
                                       doc="joint: weight of the other beacons' density in the mixture")
    """``joint``: the density term's target density is the mixture of the focus's (weight 1) and
    each other unlocalized beacon's (this weight times its precision deficit), per axis (the NLP's
    density is a product of per-axis marginals). On the multi study (seed 1, 50 runs) 1 and 0.25
    changed the mean t_f by +0.1 s, within its noise: the end point is pulled by the estimate term
    far more than by the density."""

    def _check(self) -> list[tuple[str, str]]:
        out = []
        if self.elevated_order < 2 * self.order:
            out.append(("elevated_order", f"must be >= 2 * order ({2 * self.order})"))
        if self.min_horizon_s < self.replan_period_s:
            out.append(("min_horizon_s",
                        f"must be >= replan_period_s ({self.replan_period_s}); a shorter plan collapses"))
        if self.max_horizon_s <= self.min_horizon_s:
            out.append(("max_horizon_s", f"must be greater than min_horizon_s ({self.min_horizon_s})"))
        return out


@dataclass(frozen=True, slots=True, kw_only=True)
class TerminationConfig:
    radius_m: float = num(1.0, gt=0.0, doc="r_t: localized when within this of the estimate")
    max_sigma_m: float = num(0.5, gt=0.0, doc="... and the estimate's 1-sigma radius below this")
    max_time_s: float = num(400.0, gt=0.0, doc="t_max: give up after this")
    min_measurements: int = num(10, ge=1)


@dataclass(frozen=True, slots=True, kw_only=True)
class SimConfig:
    """The closed-loop simulation (``companion sim``).

    The simulated RSS beacon is the configured model unless a ``truth_*`` value is given: the
    beacon of the field whose P0, n or noise the configuration only has priors for, and with
    ``truth_shadowing_db`` > 0 log-normal shadowing correlated over ``truth_shadowing_m`` metres of
    the vehicle's position (companion/study/shadowing.py). Ignored for range input.
    """

    dt_s: float = num(0.05, gt=0.0, le=1.0, doc="integration step of the closed-loop simulation")
    tracking: Literal["ideal"] = "ideal"
    truth_p0_dbm: float | None = num(None, ge=-150.0, le=30.0, doc="simulated beacon's P0 (RSS)")
    truth_path_loss_exponent: float | None = num(None, gt=0.5, le=6.0, doc="simulated beacon's n (RSS)")
    truth_sigma_db: float | None = num(None, gt=0.0, le=20.0, doc="simulated beacon's noise (RSS)")
    truth_shadowing_db: float = num(0.0, ge=0.0, le=20.0,
                                    doc="simulated beacon's log-normal shadowing, 1-sigma (RSS; 0 = none)")
    truth_shadowing_m: float = num(5.0, gt=0.0, le=1000.0, doc="correlation distance of the shadowing")


@dataclass(frozen=True, slots=True, kw_only=True)
class SigningConfig:
    """MAVLink 2 message signing. The 32-byte secret key is read from ``key_file`` (never from
    the YAML itself): 64 hex characters, or a passphrase whose SHA-256 is the key (as MAVProxy's
    ``signing setup`` does)."""

    key_file: str | None = None
    require_signed: bool = True
    link_id: int = num(0, ge=0, le=255)


MIN_HEARTBEAT_TIMEOUT_S = 2.0
"""Two periods of the 1 Hz HEARTBEAT: one late or lost HEARTBEAT does not lose the link."""


@dataclass(frozen=True, slots=True, kw_only=True)
class LinkConfig:
    """How the companion reaches the autopilot (pymavlink's connection forms)."""

    url: str = "udpin:0.0.0.0:14540"
    flavour: Literal["auto", "px4", "ardupilot"] = "auto"
    system_id: int = num(1, ge=1, le=255, doc="our system id (the vehicle's)")
    component_id: int = num(191, ge=1, le=255, doc="MAV_COMP_ID_ONBOARD_COMPUTER")
    target_system: int = num(1, ge=1, le=255)
    target_component: int = num(1, ge=0, le=255)
    heartbeat_timeout_s: float = num(3.0, gt=0.0, le=60.0,
                                     doc="nothing from the autopilot this long -> link lost; >= 2 s")
    command_timeout_s: float = num(1.0, gt=0.0, le=30.0)
    command_retries: int = num(6, ge=0, le=20, doc="resends of an unanswered command: 7 attempts fail "
                                                   "0.08 % of the time at 20 % loss each way")
    connect_timeout_s: float = num(60.0, gt=0.0, doc="give up if no autopilot within this")
    signing: SigningConfig = field(default_factory=SigningConfig)

    def _check(self) -> list[tuple[str, str]]:
        try:
            parse_url(self.url)
        except ValueError as exc:
            return [("url", str(exc))]
        if self.heartbeat_timeout_s < MIN_HEARTBEAT_TIMEOUT_S:
            return [("heartbeat_timeout_s",
                     f"must be >= {MIN_HEARTBEAT_TIMEOUT_S:g} s, got {self.heartbeat_timeout_s:g}: the "
                     "autopilot's HEARTBEAT comes at 1 Hz, so a shorter timeout loses the link between "
                     "two of them")]
        return []


@dataclass(frozen=True, slots=True, kw_only=True)
class BeaconConfig:
    """Where beacon measurements come from (DESIGN.md, MAVLink conventions)."""

    source: Literal["named_value_float", "distance_sensor"] = "named_value_float"
    range_name: str = "BCN_RNG"
    rss_name: str = "BCN_RSS"
    component: int | None = None
    sensor_id: int = num(0, ge=0, le=255)
    silence_timeout_s: float = num(10.0, gt=0.0, doc="no measurement for this long -> hold")
    ids: tuple[int, ...] | Literal["auto"] = (0,)
    """The beacons searched for: ids 0..9 (``BCN_RNG`` is 0, ``BCN_RNG1`` .. ``BCN_RNG9`` the
    others; DISTANCE_SENSOR ``id`` = beacon id when more than beacon 0 is listed), or ``auto``:
    every id heard. The default, ``[0]``, is one beacon; a reading of another id is counted and
    ignored."""

    @property
    def id_list(self) -> tuple[int, ...] | None:
        """The configured ids, or None for ``auto``."""
        return None if self.ids == "auto" else tuple(self.ids)

    def _check(self) -> list[tuple[str, str]]:
        out = []
        for key in ("range_name", "rss_name"):
            v = getattr(self, key)
            if not 0 < len(v) <= 10:
                out.append((key, f"must be 1 to 10 characters (NAMED_VALUE_FLOAT.name), got {v!r}"))
        if self.component is not None and not 1 <= self.component <= 255:
            out.append(("component", f"must be a component id 1..255 or null, got {self.component}"))
        if self.ids != "auto":
            if not self.ids:
                out.append(("ids", "must list at least one beacon id, or be auto"))
            elif len(set(self.ids)) != len(self.ids):
                out.append(("ids", f"must not repeat an id, got {list(self.ids)}"))
            elif not all(0 <= i <= 9 for i in self.ids):
                out.append(("ids", f"must be beacon ids 0..9 (BCN_RNG, BCN_RNG1 .. BCN_RNG9), got "
                                   f"{list(self.ids)}"))
        if self.source == "distance_sensor" and self.component is None:
            out.append(("component", "must be the beacon receiver's component id when source is "
                                     "distance_sensor, not null (any): the autopilot sends its own "
                                     "rangefinder (e.g. a downward lidar) as DISTANCE_SENSOR too"))
        return out


@dataclass(frozen=True, slots=True, kw_only=True)
class MissionConfig:
    """What the companion does with the vehicle."""

    auto_takeoff: bool = False
    on_localized: Literal["hover", "land", "rtl"] = "hover"
    on_timeout: Literal["hover", "land", "rtl"] = "rtl"
    reengage: bool = False
    setpoint_rate_hz: float = num(20.0, ge=10.0, le=100.0, doc="PX4 needs > 2 Hz; >= 10 Hz here")
    prestream_s: float = num(1.5, ge=1.0, le=10.0, doc="setpoints streamed before OFFBOARD")
    plan_lead_s: float = num(0.3, gt=0.0, le=5.0, doc="a plan takes over this long after its solve starts")
    late_solve_s: float = num(1.0, gt=0.0, le=10.0, doc="a solve longer than this is a failure")
    max_planner_failures: int = num(3, ge=1, le=100, doc="consecutive failures -> hold")
    max_tracking_error_m: float = num(3.0, gt=0.0, doc="plan from the measured state beyond this")
    geofence_margin_m: float = num(2.0, ge=0.0, doc="hold when farther than this outside the area")
    battery_rtl_fraction: float = num(0.2, ge=0.0, le=1.0, doc="RTL below this remaining charge")
    position_timeout_s: float = num(120.0, gt=0.0, doc="wait this long for a trusted position")
    handover_timeout_s: float = num(600.0, gt=0.0, doc="wait this long for the pilot")
    fix_safety_params: bool = False
    log_dir: str = "logs"
    action_timeout_s: float = num(60.0, gt=0.0, doc="time allowed for the final action")
    arm_timeout_s: float = num(60.0, gt=0.0, doc="keep trying to arm this long (pre-arm checks)")


@dataclass(frozen=True, slots=True, kw_only=True)
class WebConfig:
    """The operator's page (:mod:`companion.app.web`): a read-only live view served by the companion.

    Off by default: on a vehicle it is one more listening socket, so it is asked for (``run``);
    ``companion demo`` turns it on. ``bind`` 127.0.0.1 keeps it to the companion board itself
    (reach it through an SSH tunnel); 0.0.0.0 serves every interface (the ground station's network).
    """

    enabled: bool = False
    bind: str = "127.0.0.1"
    port: int = num(8080, ge=0, le=65535, doc="TCP port; 0: any free port (the URL is printed)")
    rate_hz: float = num(2.0, ge=0.5, le=10.0, doc="snapshots pushed to the page per second")
    max_clients: int = num(8, ge=1, le=64, doc="pages open at once; more are refused (503)")

    def _check(self) -> list[tuple[str, str]]:
        if self.bind == "localhost":
            return []
        try:
            ipaddress.ip_address(self.bind)
        except ValueError:
            return [("bind", f"must be an IP address (127.0.0.1: this machine only, 0.0.0.0: every "
                             f"interface, ::1, ::) or localhost, got {self.bind!r}")]
        return []


@dataclass(frozen=True, slots=True, kw_only=True)
class Config:
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    area: AreaConfig = field(default_factory=AreaConfig)
    measurement: MeasurementConfig = field(default_factory=MeasurementConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    density: DensityConfig = field(default_factory=DensityConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    termination: TerminationConfig = field(default_factory=TerminationConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    beacon: BeaconConfig = field(default_factory=BeaconConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    web: WebConfig = field(default_factory=WebConfig)

    def _check(self) -> list[tuple[str, str]]:
        """Rules across sections (paths from the root)."""
        out = []
        if self.beacon.source == "distance_sensor" and self.measurement.kind == "rss":
            out.append(("beacon.source", "distance_sensor gives ranges only, but measurement.kind is "
                                         "'rss'; use named_value_float (BCN_RSS) or measurement.kind: range"))
        if self.vehicle.search_altitude_m >= self.measurement.max_range_m:
            out.append(("vehicle.search_altitude_m",
                        f"must be below measurement.max_range_m ({self.measurement.max_range_m:g}), "
                        f"got {self.vehicle.search_altitude_m:g}: every slant range from that "
                        "altitude is at least the altitude, so every reading would be rejected as "
                        "beyond max range"))
        return out


def config_from_dict(data: Any) -> Config:
    """Build a :class:`Config` from a mapping (as parsed from YAML)."""
    return _build(Config, data, "")


def replace_path(cfg: Config, dotted: str, value: Any) -> Config:
    """A copy of ``cfg`` with one dotted key replaced, validated like a loaded value."""
    return config_from_dict(_set_in(as_dict(cfg), dotted.split("."), value, ""))


def as_dict(obj: Any) -> Any:
    """The configuration as plain dicts/lists (e.g. to write it beside a report)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: as_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [as_dict(x) for x in obj]
    return obj


def _set_in(d: Any, keys: list[str], value: Any, prefix: str) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise ConfigError(prefix, f"is not a section, cannot set {'.'.join(keys)} in it")
    path = _join(prefix, keys[0])
    if keys[0] not in d:
        raise ConfigError(path, f"unknown key (known keys: {', '.join(sorted(d))})")
    out = dict(d)
    out[keys[0]] = value if len(keys) == 1 else _set_in(out[keys[0]], keys[1:], value, path)
    return out


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _build(cls: type, data: Any, path: str) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(path, f"must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(_join(path, str(key)), f"unknown key (known keys: {known})")
    kwargs = {}
    for name, f in fields.items():
        if f.metadata.get("required") and name not in data:
            raise ConfigError(_join(path, name), "missing (required)")
        if name in data:
            kwargs[name] = _coerce(hints[name], data[name], _join(path, name), f.metadata)
    obj = cls(**kwargs)
    check = getattr(obj, "_check", None)
    if check is not None:
        problems = check()
        if problems:
            key, reason = problems[0]
            raise ConfigError(_join(path, key), reason)
    return obj


def _coerce(tp: Any, value: Any, path: str, meta: Mapping[str, Any]) -> Any:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            if len(args) < len(get_args(tp)):
                return None
            raise ConfigError(path, "must not be empty")
        literals = [a for a in args if get_origin(a) is Literal]
        if literals and isinstance(value, str) and len(args) > len(literals):  # e.g. a list or "auto"
            return _coerce(literals[0], value, path, meta)
        return _coerce(args[0], value, path, meta)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(path, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value
    if origin is tuple:
        (item_tp, _) = get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(path, f"must be a list, got {type(value).__name__}")
        return tuple(_coerce(item_tp, v, f"{path}[{i}]", {}) for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(path, f"must be a mapping, got {type(value).__name__}")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str) or isinstance(v, bool) or not isinstance(v, str | int | float):
                raise ConfigError(f"{path}.{k}", f"must be a string or a number, got {v!r}")
            out[k] = v
        return out
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _build(tp, value, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, f"must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, f"must be an integer, got {value!r}")
        _check_range(float(value), path, meta)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(path, f"must be a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise ConfigError(path, f"must be finite, got {value!r}")
        _check_range(v, path, meta)
        return v
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(path, f"must be a string, got {value!r}")
        return value
    raise ConfigError(path, f"unsupported type {tp!r}")  # pragma: no cover - programming error


def _check_range(v: float, path: str, meta: Mapping[str, Any]) -> None:
    ge, gt, le, lt = meta.get("ge"), meta.get("gt"), meta.get("le"), meta.get("lt")
    if ge is not None and not v >= ge:
        raise ConfigError(path, f"must be >= {ge:g}, got {v:g}")
    if gt is not None and not v > gt:
        raise ConfigError(path, f"must be > {gt:g}, got {v:g}")
    if le is not None and not v <= le:
        raise ConfigError(path, f"must be <= {le:g}, got {v:g}")
    if lt is not None and not v < lt:
        raise ConfigError(path, f"must be < {lt:g}, got {v:g}")
