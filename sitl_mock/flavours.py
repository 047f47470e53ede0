"""Flight-mode tables per flavour: wire encoding (HEARTBEAT.custom_mode) and behaviour.

PX4: custom_mode = (sub_mode << 24) | (main_mode << 16) (px4_custom_mode.h: a union of
uint16 reserved, uint8 main_mode, uint8 sub_mode, little-endian). ArduCopter: custom_mode is the
Copter mode number.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, auto

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock.config import Flavour


class Behaviour(Enum):
    """What the mock's flight controller does in a mode."""

    ALT_HOLD = auto()  # hold altitude, no horizontal control (no RC: no stick input)
    HOLD = auto()  # hold the position captured at entry
    TAKEOFF = auto()  # climb to the takeoff altitude, then hold
    LAND = auto()  # descend with horizontal hold, land, disarm
    DESCEND = auto()  # descend without horizontal hold (PX4 failsafe "Descend")
    RTL = auto()  # climb to the return altitude, fly home, land
    EXTERNAL = auto()  # follow SET_POSITION_TARGET_LOCAL_NED (PX4 OFFBOARD, ArduPilot GUIDED)


@dataclass(frozen=True, slots=True)
class ModeSpec:
    name: str
    custom_mode: int
    behaviour: Behaviour
    needs_position: bool
    # MAV_MODE_FLAG bits other than SAFETY_ARMED / CUSTOM_MODE_ENABLED.
    base_flags: int


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return (sub_mode << 24) | (main_mode << 16)


def px4_split(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


_MAN = mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
_STAB = mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
_GUID = mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
_AUTO = mavlink2.MAV_MODE_FLAG_AUTO_ENABLED

# PX4 main modes: MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6, STABILIZED 7;
# AUTO sub modes: READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6.
# Flags as PX4 v1.16 reports them (recorded: AUTO.LOITER 29 = 16|8|4|1, OFFBOARD armed 145).
PX4_MODES: tuple[ModeSpec, ...] = (
    ModeSpec("MANUAL", px4_custom_mode(1), Behaviour.ALT_HOLD, False, _MAN),
    ModeSpec("ALTCTL", px4_custom_mode(2), Behaviour.ALT_HOLD, False, _MAN | _STAB),
    ModeSpec("POSCTL", px4_custom_mode(3), Behaviour.HOLD, True, _MAN | _STAB | _GUID),
    ModeSpec("AUTO.TAKEOFF", px4_custom_mode(4, 2), Behaviour.TAKEOFF, True, _STAB | _GUID | _AUTO),
    ModeSpec("AUTO.LOITER", px4_custom_mode(4, 3), Behaviour.HOLD, True, _STAB | _GUID | _AUTO),
    ModeSpec("AUTO.RTL", px4_custom_mode(4, 5), Behaviour.RTL, True, _STAB | _GUID | _AUTO),
    ModeSpec("AUTO.LAND", px4_custom_mode(4, 6), Behaviour.LAND, False, _STAB | _GUID | _AUTO),
    ModeSpec("OFFBOARD", px4_custom_mode(6), Behaviour.EXTERNAL, True, _STAB),
    ModeSpec("STABILIZED", px4_custom_mode(7), Behaviour.ALT_HOLD, False, _MAN | _STAB),
)
# PX4 reports its Descend failsafe state as AUTO.LAND on MAVLink; the mock flies it differently.
PX4_DESCEND = ModeSpec("AUTO.LAND", px4_custom_mode(4, 6), Behaviour.DESCEND, False,
                       _STAB | _GUID | _AUTO)

# ArduCopter mode numbers; base_mode flags as recorded from ArduCopter 4.7 SITL
# (STABILIZE disarmed 81 = 64|16|1, GUIDED disarmed 89 = 64|16|8|1).
ARDUPILOT_MODES: tuple[ModeSpec, ...] = (
    ModeSpec("STABILIZE", 0, Behaviour.ALT_HOLD, False, _MAN | _STAB),
    ModeSpec("ALT_HOLD", 2, Behaviour.ALT_HOLD, False, _MAN | _STAB),
    ModeSpec("GUIDED", 4, Behaviour.EXTERNAL, True, _MAN | _STAB | _GUID),
    ModeSpec("LOITER", 5, Behaviour.HOLD, True, _MAN | _STAB),
    ModeSpec("RTL", 6, Behaviour.RTL, True, _MAN | _STAB | _AUTO),
    ModeSpec("LAND", 9, Behaviour.LAND, False, _MAN | _STAB | _AUTO),
    ModeSpec("POSHOLD", 16, Behaviour.HOLD, True, _MAN | _STAB),
    ModeSpec("BRAKE", 17, Behaviour.HOLD, True, _MAN | _STAB),
)

MODES: dict[Flavour, tuple[ModeSpec, ...]] = {
    Flavour.PX4: PX4_MODES,
    Flavour.ARDUPILOT: ARDUPILOT_MODES,
}


def mode_by_name(flavour: Flavour, name: str) -> ModeSpec | None:
    """A mode by name (case-insensitive; PX4 also accepts LOITER/LAND/RTL/TAKEOFF unprefixed)."""
    key = name.strip().upper()
    for spec in MODES[flavour]:
        if spec.name == key or (flavour is Flavour.PX4 and spec.name == f"AUTO.{key}"):
            return spec
    return None


def mode_named(flavour: Flavour, name: str) -> ModeSpec:
    """A mode the mock's own code names; KeyError if the table lacks it (a bug, not input)."""
    spec = mode_by_name(flavour, name)
    if spec is None:  # pragma: no cover - table constant
        raise KeyError(name)
    return spec


def mode_by_custom(flavour: Flavour, custom_mode: int) -> ModeSpec | None:
    if flavour is Flavour.PX4:
        main, sub = px4_split(custom_mode)
        if main != 4:
            sub = 0
        custom_mode = px4_custom_mode(main, sub)
    for spec in MODES[flavour]:
        if spec.custom_mode == custom_mode:
            return spec
    return None
