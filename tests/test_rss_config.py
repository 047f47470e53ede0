"""The RSS priors, the estimator's area and covariance options and the simulated beacon's truth
in the configuration: configs/rss.yaml, impossible values refused with their key path, and what
the search pipeline builds from them."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

from companion.config import Config
from companion.config.loader import load_config
from companion.config.schema import config_from_dict, replace_path
from companion.errors import ConfigError
from companion.estimation import EkfEstimator, LeastSquaresEstimator
from companion.maths.measurement import RangeModel, RssModel
from companion.search.models import estimator_area, make_estimator_from_config, measurement_model
from companion.study.sim import _truth_model

REPO = Path(__file__).resolve().parents[1]


def rss_config(**sections: Any) -> Config:
    data: dict[str, Any] = {"measurement": {"kind": "rss"}}
    data.update(sections)
    return config_from_dict(data)


def test_rss_yaml_is_the_field_beacon() -> None:
    cfg = load_config(REPO / "configs" / "rss.yaml")
    m, r = cfg.measurement, cfg.measurement.rss
    assert m.kind == "rss" and m.rate_hz == 2.0
    assert (r.p0_dbm, r.p0_spread_db) == (-40.0, 8.0)
    assert (r.path_loss_exponent, r.path_loss_exponent_spread) == (2.5, 0.6)
    assert r.sigma_db == 3.0 and cfg.termination.radius_m == 2.0
    assert cfg.beacon.rss_name == "BCN_RSS"
    # otherwise the mock demo config
    default = load_config(REPO / "configs" / "default.yaml")
    assert cfg.vehicle.altitude_bounds_m == (4.0, 15.0)  # the altitude is the planner's to choose
    assert dataclasses.replace(cfg.vehicle, min_altitude_m=None, max_altitude_m=None) == default.vehicle
    assert cfg.area == default.area and cfg.link == default.link
    assert cfg.mission == default.mission and cfg.planner == default.planner


def test_default_spreads_make_p0_and_n_unknowns() -> None:
    """A config that names kind rss and nothing else gets priors, not certainties."""
    model = measurement_model(rss_config())
    assert isinstance(model, RssModel)
    assert model.p0_spread_db == 6.0 and model.path_loss_exponent_spread == 0.5
    assert model.unknown_p0 and model.unknown_path_loss_exponent


@pytest.mark.parametrize(
    ("data", "path", "words"),
    [
        ({"measurement": {"rss": {"p0_spread_db": -1.0}}}, "measurement.rss.p0_spread_db", ">= 0"),
        ({"measurement": {"rss": {"path_loss_exponent_spread": -0.2}}},
         "measurement.rss.path_loss_exponent_spread", ">= 0"),
        ({"measurement": {"kind": "rss",
                          "rss": {"path_loss_exponent": 2.0, "path_loss_exponent_spread": 1.0}}},
         "measurement.rss.path_loss_exponent_spread", "exponent <= 0"),
        ({"measurement": {"rss": {"p0_spread_db": 60.0}}}, "measurement.rss.p0_spread_db", "<= 40"),
        ({"estimator": {"area_margin_m": -1.0}}, "estimator.area_margin_m", ">= 0"),
        ({"estimator": {"area_prior": True}}, "estimator.area_prior", "must be one of"),
        ({"estimator": {"inflate_covariance": "sometimes"}}, "estimator.inflate_covariance",
         "must be one of"),
        ({"sim": {"truth_p0_dbm": 50.0}}, "sim.truth_p0_dbm", "<= 30"),
        ({"sim": {"truth_path_loss_exponent": 0.0}}, "sim.truth_path_loss_exponent", "> 0.5"),
        ({"sim": {"truth_sigma_db": -3.0}}, "sim.truth_sigma_db", "> 0"),
    ],
)
def test_impossible_priors_refused_with_the_key_path(data: dict[str, Any], path: str, words: str) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_dict(data)
    assert info.value.path == path
    assert words in str(info.value)


def test_the_exponent_prior_is_checked_for_rss_input_only() -> None:
    """A range config with a leftover low exponent is not refused for the RSS prior it does not use."""
    data = {"measurement": {"rss": {"path_loss_exponent": 0.8}}}
    assert config_from_dict(data).measurement.rss.path_loss_exponent == 0.8
    with pytest.raises(ConfigError):
        config_from_dict({"measurement": {"kind": "rss", **data["measurement"]}})


def test_spread_zero_is_known_exactly() -> None:
    cfg = rss_config(measurement={"kind": "rss", "rss": {"p0_spread_db": 0.0,
                                                         "path_loss_exponent_spread": 0.0}})
    model = measurement_model(cfg)
    assert isinstance(model, RssModel) and not model.unknown_p0 and not model.unknown_path_loss_exponent
    est = make_estimator_from_config(cfg, model)
    assert isinstance(est, LeastSquaresEstimator) and est.state_model.dim == 2


def test_range_estimator_is_built_as_before() -> None:
    """Range input: no area box and no inflation by default (the paper results stay
    byte-identical); "always" turns both on."""
    cfg = Config()
    model = measurement_model(cfg)
    assert isinstance(model, RangeModel)
    est = make_estimator_from_config(cfg, model)
    assert isinstance(est, LeastSquaresEstimator)
    assert est.area is None and not est.inflate_covariance and est.state_model.lower is None
    cfg = replace_path(replace_path(cfg, "estimator.area_prior", "always"),
                       "estimator.inflate_covariance", "always")
    est = make_estimator_from_config(cfg, model)
    assert isinstance(est, LeastSquaresEstimator)
    assert est.area == (-45.0, 45.0, -45.0, 45.0) and est.inflate_covariance


@pytest.mark.parametrize("kind", ["nls", "ekf"])
def test_rss_estimator_gets_the_area_and_the_inflation(kind: str) -> None:
    cfg = rss_config(estimator={"kind": kind, "area_margin_m": 5.0})
    assert estimator_area(cfg) == (-40.0, 40.0, -40.0, 40.0)
    est = make_estimator_from_config(cfg, measurement_model(cfg))
    assert isinstance(est, LeastSquaresEstimator | EkfEstimator)
    assert est.inflate_covariance
    if isinstance(est, LeastSquaresEstimator):
        assert est.area == (-40.0, 40.0, -40.0, 40.0) and est.state_model.dim == 4
    never = replace_path(cfg, "estimator.area_prior", "never")
    assert estimator_area(never) is None


def test_sim_truth_is_the_configured_model_unless_given() -> None:
    cfg = rss_config()
    model = measurement_model(cfg)
    assert _truth_model(cfg, model) is model
    cfg = rss_config(sim={"truth_p0_dbm": -46.0, "truth_path_loss_exponent": 2.4})
    truth = _truth_model(cfg, measurement_model(cfg))
    assert isinstance(truth, RssModel)
    assert (truth.p0_dbm, truth.path_loss_exponent, truth.sigma_db) == (-46.0, 2.4, 2.0)
    # ignored for range input
    rng = config_from_dict({"sim": {"truth_p0_dbm": -46.0}})
    rmodel = measurement_model(rng)
    assert _truth_model(rng, rmodel) is rmodel
