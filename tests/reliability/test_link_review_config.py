"""Configurations that cannot work are refused at load time (review finding).

Before the fix each of these loaded: a link timeout below the 1 Hz HEARTBEAT period (the link
went LOST between every two heartbeats), an RSS model whose max range is inside its reference
distance (a ValueError traceback from measurement.py once running), DISTANCE_SENSOR ranges
with an RSS model (every measurement the wrong kind), DISTANCE_SENSOR from any component (the
autopilot's downward lidar taken as beacon ranges) and a search altitude above the max range
(every reading rejected). Each must now be one ``companion: config error: <key.path>: <reason>``
line from ``companion run`` / ``companion sim``, before anything starts (those command-line
cases run in test_reliability_config.py, from the REFUSED table here).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from companion.config import config_from_dict
from companion.config.loader import load_config
from companion.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]

# (id, config, key path, fragment of the reason)
REFUSED: list[tuple[str, dict[str, Any], str, str]] = [
    ("heartbeat-timeout-below-2s", {"link": {"heartbeat_timeout_s": 0.5}},
     "link.heartbeat_timeout_s", "must be >= 2 s"),
    ("heartbeat-timeout-1.99s", {"link": {"heartbeat_timeout_s": 1.99}},
     "link.heartbeat_timeout_s", "1 Hz"),
    ("rss-max-range-inside-d0", {"measurement": {"kind": "rss", "max_range_m": 1.0, "rss": {"d0_m": 2.0}}},
     "measurement.max_range_m", "greater than rss.d0_m (2)"),
    ("rss-max-range-equals-d0", {"measurement": {"kind": "rss", "max_range_m": 2.0, "rss": {"d0_m": 2.0}}},
     "measurement.max_range_m", "greater than rss.d0_m"),
    ("distance-sensor-with-rss",
     {"beacon": {"source": "distance_sensor", "component": 158}, "measurement": {"kind": "rss"}},
     "beacon.source", "ranges only"),
    ("distance-sensor-any-component", {"beacon": {"source": "distance_sensor"}},
     "beacon.component", "rangefinder"),
    ("distance-sensor-null-component", {"beacon": {"source": "distance_sensor", "component": None}},
     "beacon.component", "not null"),
    ("altitude-above-max-range",
     {"vehicle": {"search_altitude_m": 100.0}, "measurement": {"max_range_m": 50.0}},
     "vehicle.search_altitude_m", "beyond max range"),
    ("altitude-at-max-range",
     {"vehicle": {"search_altitude_m": 50.0}, "measurement": {"max_range_m": 50.0}},
     "vehicle.search_altitude_m", "must be below measurement.max_range_m (50)"),
]

ACCEPTED: list[tuple[str, dict[str, Any]]] = [
    ("heartbeat-timeout-2s", {"link": {"heartbeat_timeout_s": 2.0}}),
    ("rss-max-range-beyond-d0", {"measurement": {"kind": "rss", "max_range_m": 2.5, "rss": {"d0_m": 2.0}},
                                 "vehicle": {"search_altitude_m": 1.0}}),
    ("range-model-ignores-d0", {"measurement": {"kind": "range", "max_range_m": 1.0, "rss": {"d0_m": 2.0}},
                                "vehicle": {"search_altitude_m": 0.5}}),
    ("distance-sensor-pinned", {"beacon": {"source": "distance_sensor", "component": 158, "sensor_id": 1}}),
    ("rss-from-named-value-float", {"measurement": {"kind": "rss"}}),
    ("altitude-below-max-range",
     {"vehicle": {"search_altitude_m": 49.0}, "measurement": {"max_range_m": 50.0}}),
]


@pytest.mark.parametrize(("config", "key", "reason"), [pytest.param(*c[1:], id=c[0]) for c in REFUSED])
def test_loader_refuses_with_key_and_reason(config: dict[str, Any], key: str, reason: str) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_dict(config)
    assert info.value.path == key
    assert reason in info.value.reason


@pytest.mark.parametrize("config", [pytest.param(c[1], id=c[0]) for c in ACCEPTED])
def test_the_working_neighbours_are_accepted(config: dict[str, Any]) -> None:
    config_from_dict(config)


STUDY_SPECS = {"sweep_example.yaml"}  # a study spec (companion study), not a mission config
CONFIGS = sorted(p for p in (REPO / "configs").glob("*.yaml") if p.name not in STUDY_SPECS)


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_every_bundled_config_still_loads(path: Path) -> None:
    load_config(path)


def test_the_bundled_study_spec_loads_as_a_study() -> None:
    from companion.study.spec import load_study

    for name in STUDY_SPECS:
        load_study(REPO / "configs" / name)
