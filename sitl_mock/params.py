"""Parameter tables per flavour and the PARAM_VALUE wire encodings.

MAVLink carries every parameter in a float field. Integer parameters are encoded in one of two
ways, and a client must know which (MAVSDK decides from the autopilot type and from the
AUTOPILOT_VERSION capability bits):

- PX4 ("bytewise", MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE): the four bytes of the int32
  are copied into the float field, so INT32 1 travels as the float 1.4e-45.
- ArduPilot ("C cast", MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST): the integer is converted to
  float, so INT8 1 travels as 1.0.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import Enum

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
INT32 = mavlink2.MAV_PARAM_TYPE_INT32
INT16 = mavlink2.MAV_PARAM_TYPE_INT16
INT8 = mavlink2.MAV_PARAM_TYPE_INT8

_INT_RANGES = {
    INT8: (-(2**7), 2**7 - 1),
    INT16: (-(2**15), 2**15 - 1),
    INT32: (-(2**31), 2**31 - 1),
}


class ParamEncoding(Enum):
    BYTEWISE = "bytewise"
    C_CAST = "c_cast"


@dataclass(frozen=True, slots=True)
class ParamSpec:
    name: str
    default: float
    param_type: int
    doc: str


# PX4 v1.16 names; defaults are PX4's except where the mock's limits are set on purpose
# (MPC_XY_VEL_MAX 5 m/s instead of 12, matching the mock's default speed limit). The companion
# reads COM_OF_LOSS_T, COM_OBL_RC_ACT and COM_RCL_EXCEPT at start-up (PX4's defaults).
PX4_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("COM_OF_LOSS_T", 1.0, REAL32, "offboard loss timeout (s)"),
    ParamSpec("COM_OBL_RC_ACT", 0, INT32,
              "offboard loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, "
              "5 Hold, 6 Terminate, 7 Disarm (with no RC 0-2 end in Descend)"),
    ParamSpec("COM_POS_FS_DELAY", 1.0, REAL32,
              "position loss: seconds without a position before the failsafe (Descend)"),
    ParamSpec("COM_RCL_EXCEPT", 0, INT32, "RC loss exceptions bitmask (stored only)"),
    ParamSpec("COM_DISARM_LAND", 2.0, REAL32, "auto-disarm after landing (s)"),
    ParamSpec("COM_DISARM_PRFLT", 10.0, REAL32, "auto-disarm if no takeoff after arming (s)"),
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, REAL32, "minimum takeoff altitude above home (m)"),
    ParamSpec("MPC_XY_VEL_MAX", 5.0, REAL32, "horizontal speed limit (m/s), drives dynamics"),
    ParamSpec("MPC_ACC_HOR_MAX", 3.0, REAL32, "horizontal acceleration limit (m/s^2)"),
    ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, REAL32, "climb speed limit (m/s)"),
    ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, REAL32, "descent speed limit (m/s)"),
    ParamSpec("MPC_TKO_SPEED", 1.5, REAL32, "takeoff climb speed (m/s)"),
    ParamSpec("MPC_LAND_SPEED", 0.7, REAL32, "final landing / Descend speed (m/s)"),
    ParamSpec("RTL_RETURN_ALT", 30.0, REAL32, "RTL return altitude above home (m)"),
    ParamSpec("GF_ACTION", 1, INT32, "geofence action (stored only)"),
    ParamSpec("GF_MAX_HOR_DIST", 0.0, REAL32, "geofence radius, 0 off (stored only)"),
    ParamSpec("GF_MAX_VER_DIST", 0.0, REAL32, "geofence height, 0 off (stored only)"),
    ParamSpec("MAV_SYS_ID", 1, INT32, "system id (stored only)"),
)

# ArduCopter 4.x names and types; speeds in cm/s as in ArduPilot. The companion reads
# GUID_TIMEOUT, FENCE_ENABLE, FENCE_ACTION and FENCE_RADIUS at start-up (ArduCopter's defaults).
ARDUPILOT_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("GUID_TIMEOUT", 3.0, REAL32,
              "guided setpoint timeout (s): velocity/acceleration zeroed, last position held"),
    ParamSpec("FENCE_ENABLE", 0, INT8, "fence on/off (stored only)"),
    ParamSpec("FENCE_ACTION", 1, INT8,
              "fence breach action: 0 report only, 1 RTL or Land, 2 always Land, 3 SmartRTL or "
              "RTL or Land, 4 Brake or Land, 5 SmartRTL or Land (stored only)"),
    ParamSpec("FENCE_RADIUS", 300.0, REAL32, "circular fence radius (m) (stored only)"),
    ParamSpec("FENCE_ALT_MAX", 100.0, REAL32, "fence ceiling (m) (stored only)"),
    ParamSpec("WPNAV_SPEED", 500.0, REAL32, "horizontal speed limit (cm/s), drives dynamics"),
    ParamSpec("WPNAV_ACCEL", 300.0, REAL32, "horizontal acceleration limit (cm/s^2)"),
    ParamSpec("WPNAV_SPEED_UP", 250.0, REAL32, "climb speed limit (cm/s)"),
    ParamSpec("WPNAV_SPEED_DN", 150.0, REAL32, "descent speed limit (cm/s)"),
    ParamSpec("LAND_SPEED", 50.0, REAL32, "final landing speed (cm/s)"),
    ParamSpec("RTL_ALT", 1500.0, REAL32, "RTL altitude (cm)"),
    ParamSpec("DISARM_DELAY", 10, INT8, "auto-disarm on ground after arming/landing (s)"),
    ParamSpec("FS_GCS_ENABLE", 0, INT8, "GCS failsafe (stored only)"),
    ParamSpec("SYSID_THISMAV", 1, INT16, "system id (stored only)"),
)


def encode_value(value: float, param_type: int, encoding: ParamEncoding) -> float:
    """The float that goes into PARAM_VALUE.param_value."""
    if param_type == REAL32 or encoding is ParamEncoding.C_CAST:
        return float(value)
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def decode_value(wire: float, param_type: int, encoding: ParamEncoding) -> float:
    """The parameter value carried by a PARAM_SET.param_value float."""
    if param_type == REAL32:
        return float(wire)
    if encoding is ParamEncoding.C_CAST:
        return float(round(wire)) if math.isfinite(wire) else math.nan
    return float(struct.unpack("<i", struct.pack("<f", wire))[0])


_TYPE_NAMES = {INT8: "INT8", INT16: "INT16", INT32: "INT32", REAL32: "REAL32"}


def value_error(spec: ParamSpec, value: float) -> str | None:
    """Why `value` cannot be stored in `spec`'s parameter, or None if it can."""
    if not math.isfinite(value):
        return f"value {value} is not a finite number"
    if spec.param_type in _INT_RANGES:
        lo, hi = _INT_RANGES[spec.param_type]
        if not lo <= value <= hi:
            return (f"value {value:g} is out of the {_TYPE_NAMES[spec.param_type]} range "
                    f"[{lo}, {hi}]")
    return None


class ParamTable:
    """Mutable store of one vehicle's parameters, in declaration order (that is the index)."""

    def __init__(self, specs: tuple[ParamSpec, ...], encoding: ParamEncoding,
                 overrides: dict[str, float] | None = None) -> None:
        self.specs = specs
        self.encoding = encoding
        self._index = {s.name: i for i, s in enumerate(specs)}
        self._values = [float(s.default) for s in specs]
        for name, value in (overrides or {}).items():
            i = self._index.get(name)
            why = "unknown parameter" if i is None else value_error(specs[i], value)
            if why is not None:
                raise ValueError(f"parameter {name}: {why}")
            self.set(name, value)

    def __len__(self) -> int:
        return len(self.specs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def get(self, name: str) -> float:
        return self._values[self._index[name]]

    def index_of(self, name: str) -> int:
        return self._index[name]

    def spec(self, index: int) -> ParamSpec:
        return self.specs[index]

    def value_at(self, index: int) -> float:
        return self._values[index]

    def set(self, name: str, value: float) -> bool:
        """Store a value; False (and no change) if it is unknown, non-finite or out of range."""
        i = self._index.get(name)
        if i is None or value_error(self.specs[i], value) is not None:
            return False
        if self.specs[i].param_type in _INT_RANGES:
            value = float(round(value))
        self._values[i] = float(value)
        return True
