"""Helpers for the MAVLink layer tests: where the recorded SITL logs are, and a peer codec."""

from __future__ import annotations

import functools
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.app.recorder import tlog_frames

DATA_DIR = Path(__file__).resolve().parents[1] / "data"
PX4_LOG = DATA_DIR / "px4_sitl_beacon.tlog"
ARDUPILOT_LOG = DATA_DIR / "ardupilot_sitl_beacon.tlog"


def require(path: Path) -> Path:
    """The log at ``path``; a missing one fails the test (the logs are committed in tests/data)."""
    if not path.is_file():
        pytest.fail(f"recorded SITL log missing: {path} (committed in tests/data, see its README)")
    return path


def peer(system: int = 1, component: int = 1) -> mavlink.MAVLink:
    """A pymavlink codec standing for another component (the autopilot by default)."""
    return mavlink.MAVLink(None, srcSystem=system, srcComponent=component)


def decode_all(data: bytes) -> list[mavlink.MAVLink_message]:
    """Decode bytes with pymavlink's own parser: an independent oracle for what we send."""
    parser = mavlink.MAVLink(None)
    return parser.parse_buffer(data) or []


@functools.cache
def log_frames(path: Path) -> tuple[tuple[float, bytes], ...]:
    """The ``(timestamp_s, raw)`` records of a tlog, read once per session."""
    return tuple(tlog_frames(path))
