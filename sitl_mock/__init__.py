"""sitl_mock: a pure-Python mock autopilot (PX4 and ArduPilot flavours) with a simulated beacon.

Independent of `companion` by design: it must not import it.
"""

from sitl_mock.autopilot import MockAutopilot, Setpoint
from sitl_mock.beacon import Beacon, BeaconSample
from sitl_mock.config import BeaconConfig, BeaconKind, FaultConfig, Flavour, MockConfig, Window
from sitl_mock.geo import GeoPoint
from sitl_mock.runner import MockSitl, MockSitlThread
from sitl_mock.sim import Simulation
from sitl_mock.stats import GapStats, MockStats

__all__ = [
    "Beacon",
    "BeaconConfig",
    "BeaconKind",
    "BeaconSample",
    "FaultConfig",
    "Flavour",
    "GapStats",
    "GeoPoint",
    "MockAutopilot",
    "MockConfig",
    "MockSitl",
    "MockSitlThread",
    "MockStats",
    "Setpoint",
    "Simulation",
    "Window",
]
