"""The mock's configuration: one frozen value, built by the CLI or directly by tests."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from sitl_mock.geo import GeoPoint
from sitl_mock.signing import SigningConfig


class Flavour(Enum):
    PX4 = "px4"
    ARDUPILOT = "ardupilot"


class BeaconKind(Enum):
    RANGE = "range"
    RSS = "rss"
    DISTANCE_SENSOR = "distance_sensor"


@dataclass(frozen=True, slots=True)
class Window:
    """A closed interval of simulated time [start_s, end_s]."""

    start_s: float
    end_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_s) and math.isfinite(self.end_s)):
            raise ValueError("window bounds must be finite")
        if self.end_s < self.start_s:
            raise ValueError(f"window end {self.end_s} must be >= start {self.start_s}")

    def contains(self, t_s: float) -> bool:
        return self.start_s <= t_s <= self.end_s


@dataclass(frozen=True, slots=True)
class BeaconConfig:
    kind: BeaconKind = BeaconKind.RANGE
    component_id: int = 158
    rate_hz: float = 2.0
    sigma: float = 0.3  # metres for range / distance_sensor, dB for rss
    name: str = ""  # NAMED_VALUE_FLOAT name; "" = BCN_RNG / BCN_RSS by kind
    rss_p0_dbm: float = -40.0  # RSS at d0
    rss_d0_m: float = 1.0
    rss_n: float = 2.0  # path-loss exponent
    distance_sensor_id: int = 1
    send_heartbeat: bool = False  # the recorded beacon sends none
    dropouts: tuple[Window, ...] = ()  # every beacon silent in these windows
    silent_after_s: tuple[tuple[int, float], ...] = ()  # (beacon id, T): that beacon silent from T on
    outlier_prob: float = 0.0
    outlier_min: float = 10.0  # range: metres added; rss: dB removed
    outlier_max: float = 50.0
    shadowing_db: float = 0.0  # rss: 1-sigma of the log-normal shadowing field (0 = none)
    shadowing_m: float = 5.0  # rss: the field's correlation distance

    def __post_init__(self) -> None:
        if len(self.effective_name) > 10:
            raise ValueError("NAMED_VALUE_FLOAT name must be at most 10 characters")
        if self.rate_hz <= 0:
            raise ValueError("beacon rate_hz must be > 0")
        if self.sigma < 0:
            raise ValueError("beacon sigma must be >= 0")
        if not 0.0 <= self.outlier_prob <= 1.0:
            raise ValueError("outlier_prob must be in [0, 1]")
        if not self.shadowing_db >= 0.0:
            raise ValueError("beacon shadowing_db must be >= 0")
        if not self.shadowing_m > 0.0:
            raise ValueError("beacon shadowing_m must be > 0")
        for i, t in self.silent_after_s:
            if not 0 <= i <= 9 or not math.isfinite(t) or t < 0.0:
                raise ValueError(f"silent after: beacon id 0..9 and a time >= 0 s, got {i}:{t}")

    @property
    def effective_name(self) -> str:
        if self.name:
            return self.name
        return "BCN_RSS" if self.kind is BeaconKind.RSS else "BCN_RNG"


@dataclass(frozen=True, slots=True)
class FaultConfig:
    """Fault injection. Times are simulated seconds since start."""

    loss: float = 0.0  # probability each frame (either direction) is dropped
    latency_s: float = 0.0  # added one-way delay, both directions
    duplicate: float = 0.0  # probability an outgoing frame is sent twice
    reorder: float = 0.0  # probability a frame (out) / datagram (in) is held back reorder_delay_s
    reorder_delay_s: float = 0.05  # so that the frames behind it overtake it
    outages: tuple[Window, ...] = ()  # link down both ways
    gps_loss: tuple[Window, ...] = ()
    pilot_mode_changes: tuple[tuple[float, str], ...] = ()  # (t, mode name)
    reboot_at_s: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {p}")
        if self.latency_s < 0:
            raise ValueError("latency must be >= 0")
        if not (math.isfinite(self.reorder_delay_s) and self.reorder_delay_s > 0):
            raise ValueError(f"reorder_delay_s must be > 0, got {self.reorder_delay_s}")


@dataclass(frozen=True, slots=True)
class MockConfig:
    flavour: Flavour = Flavour.PX4
    home: GeoPoint = GeoPoint(46.55, 7.98, 2000.0)  # the local NED origin (= the EKF origin)
    target_ned_m: tuple[float, float] = (18.0, -12.0)  # from the origin; beacon 0
    # beacons 1, 2, ... (N, E) beside beacon 0, each with its own noise stream; with any, the
    # DISTANCE_SENSOR id of beacon k is k
    more_targets_ned_m: tuple[tuple[float, float], ...] = ()
    start_ned_m: tuple[float, float] = (0.0, 0.0)  # where the vehicle stands at boot (N, E)
    seed: int = 0
    speedup: float = 1.0
    physics_hz: float = 50.0
    ekf_delay_s: float | None = None  # None: flavour default (PX4 1 s, ArduPilot 3 s)
    # s after boot until the autopilot's pre-arm checks pass; None: flavour default (see
    # `effective_ready_after_s`); 0: ready at boot (arming then only waits for the position)
    ready_after_s: float | None = None
    max_speed_m_s: float | None = None  # None: the parameter table's default
    max_accel_m_s2: float | None = None
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pos_noise_m: float = 0.0  # sigma of reported position noise
    params: dict[str, float] = field(default_factory=dict)  # initial parameter overrides
    beacon: BeaconConfig | None = BeaconConfig()
    faults: FaultConfig = FaultConfig()
    system_id: int = 1
    component_id: int = 1
    signing: SigningConfig | None = None  # MAVLink 2 signing (see signing.py)

    def __post_init__(self) -> None:
        if self.speedup <= 0 or not math.isfinite(self.speedup):
            raise ValueError("speedup must be a positive number")
        if self.physics_hz <= 0:
            raise ValueError("physics_hz must be > 0")
        if self.pos_noise_m < 0:
            raise ValueError("pos_noise_m must be >= 0")
        if len(self.more_targets_ned_m) > 9:
            raise ValueError("at most 10 beacons (ids 0..9)")
        if not all(math.isfinite(x) for t in self.more_targets_ned_m for x in t):
            raise ValueError("more_targets_ned_m must be finite")
        if not all(math.isfinite(x) for x in self.start_ned_m):
            raise ValueError("start_ned_m must be finite")
        if self.ready_after_s is not None and not (
                math.isfinite(self.ready_after_s) and self.ready_after_s >= 0):
            raise ValueError(f"ready_after_s must be a number >= 0, got {self.ready_after_s}")

    @property
    def targets_ned_m(self) -> tuple[tuple[float, float], ...]:
        """Every beacon's position, by id."""
        return (self.target_ned_m, *self.more_targets_ned_m)

    @property
    def effective_ekf_delay_s(self) -> float:
        if self.ekf_delay_s is not None:
            return self.ekf_delay_s
        return 1.0 if self.flavour is Flavour.PX4 else 3.0

    @property
    def effective_ready_after_s(self) -> float:
        """When the pre-arm checks pass, s of simulated time after (re)boot.

        PX4 3 s: in both recorded PX4 SITL flights (/work/shared/data) SYS_STATUS sets
        MAV_SYS_STATUS_PREARM_CHECK 4.3 s and 4.6 s after boot (time_boot_ms), well after
        HOME_POSITION and the local position (1.2-2.2 s); an ARM at 3.3 s was TEMPORARILY_REJECTED.
        The mock keeps that order (position at --ekf-delay, 1 s; ready at 3 s), shortened so that
        tests do not wait long. ArduPilot 2 s: in the recorded ArduCopter SITL boot the pre-arm
        checks passed (AHRS healthy) at 23.5 s, after the EKF had aligned (5.9 s) and before it
        used GPS (41.6 s); the mock compresses the same order into its 3 s --ekf-delay: EKF
        aligning at 1.5 s, pre-arm checks at 2 s, position at 3 s."""
        if self.ready_after_s is not None:
            return self.ready_after_s
        return 3.0 if self.flavour is Flavour.PX4 else 2.0
