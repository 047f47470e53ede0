"""Typed values at the MAVLink edge: inbound events, the outbound setpoint, the beacon input spec.

Nothing past ``companion/mavlink/`` sees a pymavlink object: the endpoint turns each frame into one
of these frozen values, in SI units and local NED (x = north, y = east, z = down), with the unit in
every name (``_m``, ``_m_s``, ``_s``, ``_dbm``). Every event carries the MAVLink source
``system``/``component`` (a router's stream mixes components) and ``received_s``, the caller's clock
at arrival (wall-clock seconds in a live link; the tlog stamp in a replay).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Literal

BeaconKind = Literal["range", "rss"]


class Direction(enum.StrEnum):
    """Direction of a raw frame handed to the recording hook."""

    IN = "in"
    OUT = "out"


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE (EXTENDED_SYS_STATE.landed_state)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """HEARTBEAT (#0). ``armed`` is MAV_MODE_FLAG_SAFETY_ARMED (128) in ``base_mode``."""

    system: int
    component: int
    received_s: float
    autopilot: int
    vehicle_type: int
    base_mode: int
    custom_mode: int
    system_status: int
    armed: bool


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED (#32), MAV_FRAME_LOCAL_NED (ArduPilot: origin = EKF origin)."""

    system: int
    component: int
    received_s: float
    time_boot_s: float
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT (#33): WGS84 degrees, AMSL and relative-to-home altitude in metres."""

    system: int
    component: int
    received_s: float
    time_boot_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    heading_deg: float | None


@dataclass(frozen=True, slots=True)
class GpsGlobalOrigin:
    """GPS_GLOBAL_ORIGIN (#49): the geodetic point of the local NED frame's origin (the EKF
    origin). ArduPilot's HOME_POSITION carries x = y = z = 0, so this is its only statement of
    where LOCAL_POSITION_NED's origin is."""

    system: int
    component: int
    received_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True, slots=True)
class HomePosition:
    """HOME_POSITION (#242): geodetic home and its position in the local NED frame."""

    system: int
    component: int
    received_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    north_m: float
    east_m: float
    down_m: float


@dataclass(frozen=True, slots=True)
class BatteryStatus:
    """SYS_STATUS (#1) or BATTERY_STATUS (#147); ``None`` where the autopilot reports 'unknown'."""

    system: int
    component: int
    received_s: float
    source: Literal["SYS_STATUS", "BATTERY_STATUS"]
    voltage_v: float | None
    current_a: float | None
    remaining_frac: float | None


PREARM_CHECK = 0x10000000
"""MAV_SYS_STATUS_PREARM_CHECK: in SYS_STATUS's health when the autopilot's pre-arm checks pass."""


@dataclass(frozen=True, slots=True)
class SensorStatus:
    """SYS_STATUS (#1) sensor bits (MAV_SYS_STATUS_SENSOR): present, enabled, healthy.

    ``prearm_ok``: MAV_SYS_STATUS_PREARM_CHECK in the health bits. Both autopilots set it when
    their pre-arm checks pass (recorded: PX4 SITL 3.1 s after boot, with the bit clear in present
    and enabled; ArduCopter SITL 22.5 s after boot, with it set in present and enabled)."""

    system: int
    component: int
    received_s: float
    present: int
    enabled: int
    health: int

    @property
    def prearm_ok(self) -> bool:
        return bool(self.health & PREARM_CHECK)


@dataclass(frozen=True, slots=True)
class ExtendedSysState:
    """EXTENDED_SYS_STATE (#245)."""

    system: int
    component: int
    received_s: float
    landed_state: LandedState
    vtol_state: int


@dataclass(frozen=True, slots=True)
class EkfStatus:
    """Estimator health: EKF_STATUS_REPORT (#193, ArduPilot) or ESTIMATOR_STATUS (#230, PX4).

    The booleans are normalised across both flag sets (EKF_STATUS_FLAGS / ESTIMATOR_STATUS_FLAGS
    share bits 1..512 but differ above: EKF_UNINITIALIZED 1024 and EKF_GPS_GLITCHING 32768 vs
    ESTIMATOR_GPS_GLITCH 1024). ``flags`` is the raw field.
    """

    system: int
    component: int
    received_s: float
    source: Literal["EKF_STATUS_REPORT", "ESTIMATOR_STATUS"]
    flags: int
    attitude_ok: bool
    vel_horiz_ok: bool
    pos_horiz_rel_ok: bool
    pos_horiz_abs_ok: bool
    pos_vert_abs_ok: bool
    pred_pos_horiz_abs_ok: bool
    const_pos_mode: bool
    uninitialized: bool
    gps_glitch: bool


@dataclass(frozen=True, slots=True)
class CommandAck:
    """COMMAND_ACK (#77). ``result`` is MAV_RESULT; ``progress`` is set with IN_PROGRESS (5)."""

    system: int
    component: int
    received_s: float
    command: int
    result: int
    progress: int
    result_param2: int
    target_system: int
    target_component: int


@dataclass(frozen=True, slots=True)
class ParamValue:
    """PARAM_VALUE (#22). ``value`` is decoded per ``type`` (MAV_PARAM_TYPE) and the autopilot's
    encoding (PX4 bytewise, ArduPilot C cast); ``raw_value`` is the float on the wire."""

    system: int
    component: int
    received_s: float
    name: str
    value: float | int
    raw_value: float
    type: int
    index: int
    count: int


@dataclass(frozen=True, slots=True)
class StatusText:
    """STATUSTEXT (#253), one chunk; ``chunk_id`` 0 means unchunked."""

    system: int
    component: int
    received_s: float
    severity: int
    text: str
    chunk_id: int
    chunk_seq: int


@dataclass(frozen=True, slots=True)
class BeaconMeasurement:
    """A beacon reading: NAMED_VALUE_FLOAT (#251) by configured name, or DISTANCE_SENSOR (#132).

    ``value`` is the range in metres (``kind == "range"``) or the RSS in dBm (``kind == "rss"``);
    it is finite (NaN/inf are dropped and counted), otherwise unfiltered: gating is the
    estimator's job. ``time_boot_s`` is the sender's clock, ``received_s`` ours. ``beacon_id``:
    which beacon (0 for ``BCN_RNG`` / ``BCN_RSS``, k for ``BCN_RNGk`` / ``BCN_RSSk``, the
    DISTANCE_SENSOR ``id`` when several beacons are configured; :class:`BeaconInputSpec`).
    """

    system: int
    component: int
    received_s: float
    kind: BeaconKind
    value: float
    time_boot_s: float
    beacon_id: int = 0


MAX_BEACON_ID = 9
"""Beacon ids are 0..9: NAMED_VALUE_FLOAT names carry one digit (``BCN_RNG1`` .. ``BCN_RNG9``)."""


Event = (
    Heartbeat
    | LocalPosition
    | GlobalPosition
    | HomePosition
    | GpsGlobalOrigin
    | BatteryStatus
    | SensorStatus
    | ExtendedSysState
    | EkfStatus
    | CommandAck
    | ParamValue
    | StatusText
    | BeaconMeasurement
)


@dataclass(frozen=True, slots=True)
class BeaconInputSpec:
    """Where beacon measurements come from (DESIGN "MAVLink conventions").

    ``source="named_value_float"``: NAMED_VALUE_FLOAT named ``range_name`` (metres) or
    ``rss_name`` (dBm), names of at most 10 characters. ``source="distance_sensor"``:
    DISTANCE_SENSOR with ``id == sensor_id`` (current_distance in cm). ``component`` restricts the
    sender's component id (None = any).

    Several beacons: ``range_name`` / ``rss_name`` is beacon 0 and the name followed by one digit
    k (``BCN_RNG1`` .. ``BCN_RNG9``) beacon k. ``ids``: the beacons listened to; ``None``: every
    id heard. A frame of another id is counted (``Stats.unknown_beacon_ids``) and dropped. With
    only beacon 0 (the default, one beacon) a DISTANCE_SENSOR with ``id == sensor_id`` is beacon
    0; with several, the DISTANCE_SENSOR ``id`` is the beacon id and ``sensor_id`` is not used.
    """

    source: Literal["named_value_float", "distance_sensor"] = "named_value_float"
    range_name: str = "BCN_RNG"
    rss_name: str = "BCN_RSS"
    component: int | None = None
    sensor_id: int = 0
    ids: tuple[int, ...] | None = (0,)

    @property
    def single(self) -> bool:
        """One beacon, id 0: the DISTANCE_SENSOR ``sensor_id`` names it."""
        return self.ids == (0,)

    def beacon_listened(self, beacon_id: int) -> bool:
        return 0 <= beacon_id <= MAX_BEACON_ID and (self.ids is None or beacon_id in self.ids)

    def __post_init__(self) -> None:
        if self.ids is not None and (not self.ids or len(set(self.ids)) != len(self.ids)
                                     or not all(0 <= i <= MAX_BEACON_ID for i in self.ids)):
            raise ValueError(f"ids must be distinct beacon ids 0..{MAX_BEACON_ID} or None, got {self.ids}")
        if self.source not in ("named_value_float", "distance_sensor"):
            raise ValueError(
                f"source must be 'named_value_float' or 'distance_sensor', not {self.source!r}"
            )
        for label, name in (("range_name", self.range_name), ("rss_name", self.rss_name)):
            if not name or len(name.encode("ascii", errors="replace")) > 10:
                raise ValueError(f"{label} must be 1 to 10 ASCII characters, got {name!r}")
        if self.component is not None and not 0 <= self.component <= 255:
            raise ValueError(f"component must be in 0..255 or None, got {self.component}")
        if not 0 <= self.sensor_id <= 255:
            raise ValueError(f"sensor_id must be in 0..255, got {self.sensor_id}")


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A local-NED position + velocity + acceleration target (SET_POSITION_TARGET_LOCAL_NED).

    All nine components are required (ArduPilot needs all three axes of each vector) and must be
    finite: a setpoint is never NaN. ``yaw_rad`` None means "ignore yaw" (type_mask 3072).
    """

    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0
    an_m_s2: float = 0.0
    ae_m_s2: float = 0.0
    ad_m_s2: float = 0.0
    yaw_rad: float | None = None

    def __post_init__(self) -> None:
        for name in (
            "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s",
            "an_m_s2", "ae_m_s2", "ad_m_s2",
        ):  # fmt: skip
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"Setpoint.{name} must be finite, got {value!r}")
        if self.yaw_rad is not None and not math.isfinite(self.yaw_rad):
            raise ValueError(f"Setpoint.yaw_rad must be finite or None, got {self.yaw_rad!r}")


@dataclass(frozen=True, slots=True)
class Stats:
    """A snapshot of the endpoint's counters.

    ``frames``: good frames (known or not); ``bad_frames``: CRC/format errors and runs of junk
    bytes; ``unknown_frames``: well-formed frames whose id the dialect does not know (PX4 EVENT
    410, CURRENT_EVENT_SEQUENCE 411, LINK_NODE_STATUS 8); ``invalid_values``: decoded messages
    dropped for non-finite or out-of-range fields; ``by_message``: good frames per message name
    (``UNKNOWN_<id>`` for unknown ids); ``sent_frames``: frames packed for sending;
    ``duplicate_measurements``: beacon measurements dropped as a repeat of the previous one from
    the same source (same time_boot_ms and value: one frame that arrived twice);
    ``unknown_beacon_ids``: beacon measurements of a beacon id not listened to (dropped).
    """

    frames: int = 0
    bad_frames: int = 0
    unknown_frames: int = 0
    invalid_values: int = 0
    sent_frames: int = 0
    duplicate_measurements: int = 0
    unknown_beacon_ids: int = 0
    by_message: dict[str, int] = field(default_factory=dict)
