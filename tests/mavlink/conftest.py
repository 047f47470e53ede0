"""Fixtures for the MAVLink layer tests."""

from __future__ import annotations

from pathlib import Path

import pytest
from mavlink_support import ARDUPILOT_LOG, PX4_LOG, require


@pytest.fixture(scope="session")
def px4_log() -> Path:
    return require(PX4_LOG)


@pytest.fixture(scope="session")
def ardupilot_log() -> Path:
    return require(ARDUPILOT_LOG)
