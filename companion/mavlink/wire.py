"""The wire's vocabulary, pure: MAV_CMD / MAV_RESULT names, message ids, the parameter encoding,
the type masks and limits the endpoint's encoders and decoders share."""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink

UINT16_MAX = 0xFFFF
TYPE_MASK_IGNORE_YAW = 3072  # POSITION_TARGET_TYPEMASK_YAW_IGNORE | YAW_RATE_IGNORE
TYPE_MASK_WITH_YAW = 2048  # POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
STATUSTEXT_MAX = 50
NOT_AUTOPILOT_TYPES = {mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER}

# MAV_PARAM_TYPE -> struct format of the integer carried in PARAM_VALUE.param_value.
_PARAM_INT_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


def command_name(command: int) -> str:
    """MAV_CMD name of ``command`` (``"MAV_CMD_<id>"`` if the dialect does not know it)."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD_{command}"


def result_name(result: int) -> str:
    """MAV_RESULT name of ``result``."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT_{result}"


def message_id(name: str) -> int:
    """Message id of a message name such as ``"LOCAL_POSITION_NED"`` (ValueError if unknown)."""
    value = getattr(mavlink, f"MAVLINK_MSG_ID_{name.upper()}", None)
    if not isinstance(value, int):
        raise ValueError(f"unknown MAVLink message name {name!r}")
    return value


def decode_param(raw: float, param_type: int, *, bytewise: bool) -> float | int:
    """PARAM_VALUE.param_value -> value (MAVLink parameter protocol, "parameter encoding").

    PX4 sends integers bytewise (the integer's bytes in the float's storage,
    MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot C-casts them to float.
    """
    fmt = _PARAM_INT_FORMATS.get(param_type)
    if fmt is None:
        return raw
    if bytewise:
        packed = struct.pack("<f", raw)
        return int(struct.unpack(fmt, packed[: struct.calcsize(fmt)])[0])
    return int(raw) if math.isfinite(raw) else 0


def encode_param(value: float, param_type: int, *, bytewise: bool) -> float:
    """value -> PARAM_SET.param_value, the inverse of :func:`decode_param`."""
    fmt = _PARAM_INT_FORMATS.get(param_type)
    if fmt is None:
        return float(value)
    if not math.isfinite(value) or value != int(value):
        raise ValueError(f"integer parameter type {param_type} needs an integer, got {value!r}")
    if bytewise:
        packed = struct.pack(fmt, int(value)).ljust(4, b"\x00")
        return float(struct.unpack("<f", packed)[0])
    return float(int(value))


def finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def utf8_chunks(text: str, limit: int) -> list[bytes]:
    """Split ``text`` into UTF-8 pieces of at most ``limit`` bytes without cutting a character."""
    chunks: list[bytes] = []
    current = b""
    for ch in text:
        enc = ch.encode("utf-8")
        if len(current) + len(enc) > limit:
            chunks.append(current)
            current = b""
        current += enc
    chunks.append(current)
    return chunks
