"""Typed config loader: defaults, a table of rejected configs (each names the dotted key path
and a reason), replace_path, round trips and the YAML file front end."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any

import pytest

from companion.config import (
    AreaConfig,
    Config,
    Obstacle,
    PlannerConfig,
    VehicleConfig,
    as_dict,
    config_from_dict,
    replace_path,
)
from companion.config.loader import load_config
from companion.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------------------
# Defaults and valid input
# ------------------------------------------------------------------------------------------


def test_empty_mapping_gives_defaults() -> None:
    cfg = config_from_dict({})
    assert cfg == Config()
    assert cfg.planner.order == 7 and cfg.planner.elevated_order == 30
    assert cfg.planner.replan_period_s == 5.0 and cfg.planner.min_horizon_s == 5.0
    assert cfg.measurement.kind == "range" and cfg.measurement.rss.path_loss_exponent == 2.0
    assert cfg.area.obstacles == () and cfg.area.north_min_m == -35.0
    assert cfg.density.max_order == 48 and cfg.termination.max_time_s == 400.0


def test_partial_section_keeps_other_defaults() -> None:
    cfg = config_from_dict({"planner": {"order": 8, "weights": {"fim": 2}}})
    assert cfg.planner.order == 8
    assert cfg.planner.elevated_order == PlannerConfig().elevated_order
    assert cfg.planner.weights.fim == 2.0 and isinstance(cfg.planner.weights.fim, float)
    assert cfg.planner.weights.time == 1.0
    assert cfg.vehicle == VehicleConfig()


def test_obstacles_are_a_tuple_of_values() -> None:
    cfg = config_from_dict({"area": {"obstacles": [
        {"north_m": 5, "east_m": -3.5, "radius_m": 2},
        {"north_m": 0, "east_m": 0, "radius_m": 0.5},
    ]}})
    assert cfg.area.obstacles == (Obstacle(north_m=5.0, east_m=-3.5, radius_m=2.0),
                                  Obstacle(north_m=0.0, east_m=0.0, radius_m=0.5))
    assert isinstance(cfg.area.obstacles, tuple)
    assert all(isinstance(o.north_m, float) for o in cfg.area.obstacles)


def test_values_are_frozen_and_keyword_only() -> None:
    cfg = Config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.planner = PlannerConfig()  # type: ignore[misc]
    with pytest.raises(TypeError):
        VehicleConfig(2.0)  # type: ignore[call-arg]


def test_as_dict_round_trip() -> None:
    cfg = config_from_dict({"area": {"obstacles": [{"north_m": 1.0, "east_m": 0.0, "radius_m": 3.0}]},
                            "measurement": {"kind": "rss", "rss": {"sigma_db": 3.0}}})
    d = as_dict(cfg)
    assert d["area"]["obstacles"] == [{"north_m": 1.0, "east_m": 0.0, "radius_m": 3.0}]
    assert config_from_dict(d) == cfg


def test_area_contains() -> None:
    area = AreaConfig()
    assert area.contains(0.0, 35.0) and not area.contains(0.0, 35.5)
    assert area.contains(0.0, 35.5, margin_m=1.0)


# ------------------------------------------------------------------------------------------
# Rejected configs: each names the dotted path and says why
# ------------------------------------------------------------------------------------------

NAN = float("nan")
INF = float("inf")

BAD: list[tuple[str, dict[str, Any], str, str]] = [
    # (id, config, expected path, fragment of the reason)
    ("unknown top-level", {"bogus": 1}, "bogus", "unknown key"),
    ("unknown in section", {"vehicle": {"max_speed": 1.0}}, "vehicle.max_speed", "unknown key"),
    ("unknown in weights", {"planner": {"weights": {"jerk": 1.0}}}, "planner.weights.jerk",
     "unknown key"),
    ("unknown in solver", {"planner": {"solver": {"linear_solver": "ma27"}}},
     "planner.solver.linear_solver", "unknown key"),
    ("unknown in rss", {"measurement": {"rss": {"p0": -40}}}, "measurement.rss.p0", "unknown key"),
    ("unknown in obstacle", {"area": {"obstacles": [{"north_m": 1.0, "east_m": 0.0, "r": 2.0}]}},
     "area.obstacles[0].r", "unknown key"),
    ("bad second obstacle", {"area": {"obstacles": [{"north_m": 1, "east_m": 2, "radius_m": 3},
                                                    {"north_m": 1, "east_m": 2, "radius_m": 0.0}]}},
     "area.obstacles[1].radius_m", "> 0"),
    ("obstacle not a mapping", {"area": {"obstacles": [5]}}, "area.obstacles[0]", "mapping"),
    ("obstacles not a list", {"area": {"obstacles": {"north_m": 1.0}}}, "area.obstacles", "list"),
    ("section not a mapping", {"vehicle": [1, 2]}, "vehicle", "mapping"),
    ("empty section", {"planner": None}, "planner", "mapping"),
    ("string for number", {"vehicle": {"max_speed_m_s": "fast"}}, "vehicle.max_speed_m_s",
     "number"),
    ("bool for number", {"vehicle": {"max_speed_m_s": True}}, "vehicle.max_speed_m_s", "number"),
    ("float for int", {"planner": {"order": 7.5}}, "planner.order", "integer"),
    ("bool for int", {"planner": {"order": True}}, "planner.order", "integer"),
    ("int for bool", {"planner": {"fim": 1}}, "planner.fim", "true or false"),
    ("bad literal", {"measurement": {"kind": "lidar"}}, "measurement.kind", "must be one of"),
    ("bad estimator", {"estimator": {"kind": "ukf"}}, "estimator.kind", "must be one of"),
    ("zero speed", {"vehicle": {"max_speed_m_s": 0.0}}, "vehicle.max_speed_m_s", "> 0"),
    ("too fast", {"vehicle": {"max_speed_m_s": 31.0}}, "vehicle.max_speed_m_s", "<= 30"),
    ("order too low", {"planner": {"order": 2}}, "planner.order", ">= 3"),
    ("tol too big", {"planner": {"solver": {"tol": 1.0}}}, "planner.solver.tol", "< 1"),
    ("max order too big", {"density": {"max_order": 201}}, "density.max_order", "<= 200"),
    ("negative weight", {"planner": {"weights": {"time": -1.0}}}, "planner.weights.time", ">= 0"),
    ("negative safe distance", {"area": {"safe_distance_m": -0.1}}, "area.safe_distance_m", ">= 0"),
    ("nan unbounded", {"vehicle": {"start_north_m": NAN}}, "vehicle.start_north_m", "finite"),
    ("inf unbounded", {"vehicle": {"start_east_m": INF}}, "vehicle.start_east_m", "finite"),
    ("-inf unbounded", {"area": {"north_min_m": -INF}}, "area.north_min_m", "finite"),
    ("nan bounded", {"measurement": {"sigma_m": NAN}}, "measurement.sigma_m", "finite"),
    ("inf obstacle", {"area": {"obstacles": [{"north_m": 1, "east_m": INF, "radius_m": 1}]}},
     "area.obstacles[0].east_m",
     "finite"),
    ("elevated < 2 order", {"planner": {"order": 16, "elevated_order": 30}},
     "planner.elevated_order", "2 * order"),
    ("horizon < period", {"planner": {"replan_period_s": 6.0, "min_horizon_s": 5.0}},
     "planner.min_horizon_s", "replan_period_s"),
    ("max horizon <= min", {"planner": {"min_horizon_s": 10.0, "max_horizon_s": 10.0}},
     "planner.max_horizon_s", "min_horizon_s"),
    ("empty north range", {"area": {"north_min_m": 5.0, "north_max_m": 5.0}}, "area.north_max_m",
     "north_min_m"),
    ("reversed east range", {"area": {"east_min_m": 5.0, "east_max_m": -5.0}}, "area.east_max_m",
     "east_min_m"),
]


@pytest.mark.parametrize(("data", "path", "reason"), [pytest.param(d, p, r, id=i) for i, d, p, r in BAD])
def test_bad_config_names_path_and_reason(data: dict[str, Any], path: str, reason: str) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_dict(data)
    err = info.value
    assert err.path == path
    assert reason in err.reason
    assert str(err).startswith(f"{path}: ")
    assert reason in str(err)
    assert isinstance(err, ValueError)  # callers may catch ValueError


def test_unknown_key_lists_known_keys() -> None:
    with pytest.raises(ConfigError, match="known keys: .*max_speed_m_s"):
        config_from_dict({"vehicle": {"max_sped_m_s": 1.0}})


@pytest.mark.parametrize("data", [[], "planner", 3])
def test_top_level_must_be_a_mapping(data: Any) -> None:
    with pytest.raises(ConfigError, match="must be a mapping"):
        config_from_dict(data)


def test_boundary_values_are_accepted() -> None:
    cfg = config_from_dict({"vehicle": {"max_speed_m_s": 30.0}, "area": {"safe_distance_m": 0.0},
                            "planner": {"order": 15, "elevated_order": 30, "replan_period_s": 5.0,
                                        "min_horizon_s": 5.0}})
    assert cfg.vehicle.max_speed_m_s == 30.0 and cfg.planner.elevated_order == 2 * 15


# ------------------------------------------------------------------------------------------
# replace_path
# ------------------------------------------------------------------------------------------


def test_replace_path_returns_a_validated_copy() -> None:
    cfg = Config()
    new = replace_path(cfg, "planner.weights.fim", 3)
    assert new.planner.weights.fim == 3.0
    assert cfg.planner.weights.fim == 1.0  # the original is untouched
    assert new.planner.order == cfg.planner.order
    assert replace_path(cfg, "measurement.kind", "rss").measurement.kind == "rss"
    obst = replace_path(cfg, "area.obstacles", [{"north_m": 2.0, "east_m": 0.0, "radius_m": 1.5}])
    assert obst.area.obstacles == (Obstacle(north_m=2.0, east_m=0.0, radius_m=1.5),)


def test_replace_path_validates_like_a_load() -> None:
    with pytest.raises(ConfigError) as info:
        replace_path(Config(), "planner.order", 1)
    assert info.value.path == "planner.order"
    # a cross-field rule broken by the replacement names the field that carries the rule
    with pytest.raises(ConfigError) as info:
        replace_path(Config(), "planner.order", 20)
    assert info.value.path == "planner.elevated_order"
    with pytest.raises(ConfigError) as info:
        replace_path(Config(), "bogus", 1)
    assert info.value.path == "bogus"


# ------------------------------------------------------------------------------------------
# YAML files
# ------------------------------------------------------------------------------------------


def test_load_config_from_yaml(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text(
        "# a comment\n"
        "planner:\n"
        "  order: 8\n"
        "  weights: {fim: 0.5}\n"
        "area:\n"
        "  obstacles:\n"
        "    - {north_m: 10, east_m: 0, radius_m: 3}\n"
        "measurement:\n"
        "  kind: rss\n",
        encoding="utf-8",
    )
    cfg = load_config(f)
    assert cfg.planner.order == 8 and cfg.planner.weights.fim == 0.5
    assert cfg.area.obstacles == (Obstacle(north_m=10.0, east_m=0.0, radius_m=3.0),)
    assert cfg.measurement.kind == "rss"
    assert load_config(str(f)) == cfg  # str paths too


def test_load_empty_file_gives_defaults(tmp_path: Path) -> None:
    f = tmp_path / "empty.yaml"
    f.write_text("# nothing here\n", encoding="utf-8")
    assert load_config(f) == Config()


def test_load_bad_value_names_path(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("planner:\n  solver:\n    max_iter: 0\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(f)
    assert info.value.path == "planner.solver.max_iter" and ">= 1" in info.value.reason


def test_load_invalid_yaml(tmp_path: Path) -> None:
    f = tmp_path / "broken.yaml"
    f.write_text("planner:\n  order: [7\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(f)
    assert "not valid YAML" in str(info.value)
    assert str(f) in str(info.value)


def test_load_yaml_that_is_not_a_mapping(tmp_path: Path) -> None:
    f = tmp_path / "list.yaml"
    f.write_text("- 1\n- 2\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="must be a mapping"):
        load_config(f)


@pytest.mark.parametrize("make", ["missing", "directory"])
def test_load_unreadable_file(tmp_path: Path, make: str) -> None:
    f = tmp_path / "nope.yaml"
    if make == "directory":
        f.mkdir()
    with pytest.raises(ConfigError) as info:
        load_config(f)
    assert "cannot read config file" in str(info.value)
    assert str(f) in str(info.value)


@pytest.mark.parametrize("name", ["default.yaml", "paper.yaml"])
def test_bundled_configs_load(name: str) -> None:
    path = REPO / "configs" / name
    if not path.exists():
        pytest.skip(f"{path} not present")
    cfg = load_config(path)
    assert isinstance(cfg, Config)
    assert math.isfinite(cfg.planner.max_horizon_s)


# ------------------------------------------------------------------------------------------
# Bugs in companion/config/schema.py found by this suite (left red on purpose until fixed there)
# ------------------------------------------------------------------------------------------


def test_bug_replace_path_unknown_nested_key_names_full_path() -> None:
    # _set_in raises with the remaining keys only: "bogus" instead of "planner.bogus"
    with pytest.raises(ConfigError) as info:
        replace_path(Config(), "planner.bogus", 1)
    assert info.value.path == "planner.bogus"


def test_bug_replace_path_through_a_scalar_is_a_config_error() -> None:
    # _set_in does `keys[0] in d` on an int: TypeError instead of ConfigError
    with pytest.raises(ConfigError) as info:
        replace_path(Config(), "planner.order.x", 1)
    assert info.value.path.startswith("planner.order")


def test_bug_non_utf8_file_is_a_config_error(tmp_path: Path) -> None:
    # read_text raises UnicodeDecodeError (not OSError), which escapes load_config
    f = tmp_path / "latin1.yaml"
    f.write_bytes("# r\xe9glage\nplanner: {order: 8}\n".encode("latin-1"))
    with pytest.raises(ConfigError) as info:
        load_config(f)
    assert str(f) in str(info.value)


def test_bug_duplicate_yaml_key_is_rejected(tmp_path: Path) -> None:
    # PyYAML keeps the last duplicate silently: the first planner section is dropped whole
    f = tmp_path / "dup.yaml"
    f.write_text("planner:\n  order: 9\n  elevated_order: 40\nplanner:\n  fim: false\n",
                 encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(f)
    assert "planner" in str(info.value)


def test_altitude_bounds_default_to_the_search_altitude_and_are_checked() -> None:
    from companion.config.schema import config_from_dict

    assert config_from_dict({}).vehicle.altitude_bounds_m == (10.0, 10.0)
    v = config_from_dict({"vehicle": {"search_altitude_m": 8.0, "min_altitude_m": 4.0,
                                      "max_altitude_m": 15.0}}).vehicle
    assert v.altitude_bounds_m == (4.0, 15.0)
    for data, words in (({"min_altitude_m": 16.0, "max_altitude_m": 15.0},
                         "vehicle.min_altitude_m: must be <="),
                        ({"min_altitude_m": 0.0}, "vehicle.min_altitude_m: must be > 0"),
                        ({"max_altitude_m": -1.0}, "vehicle.max_altitude_m: must be > 0"),
                        ({"min_altitude_m": 12.0}, "vehicle.min_altitude_m: must be <= max_altitude_m (10)")):
        with pytest.raises(ConfigError, match=re.escape(words)):
            config_from_dict({"vehicle": data})
