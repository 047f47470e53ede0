"""The measurement model and the estimator that the configuration names."""

from __future__ import annotations

from typing import Any

from companion.config import Config
from companion.estimation import TargetEstimator, make_estimator
from companion.maths.measurement import MeasurementModel, RangeModel, RssModel


def measurement_model(cfg: Config) -> MeasurementModel:
    """The measurement model named by the configuration (RSS: with the priors' spreads)."""
    mc = cfg.measurement
    if mc.kind == "rss":
        r = mc.rss
        return RssModel(p0_dbm=r.p0_dbm, path_loss_exponent=r.path_loss_exponent, d0_m=r.d0_m,
                        sigma_db=r.sigma_db, max_range_m=mc.max_range_m, p0_spread_db=r.p0_spread_db,
                        path_loss_exponent_spread=r.path_loss_exponent_spread)
    return RangeModel(sigma_m=mc.sigma_m, max_range_m=mc.max_range_m)


def _applies(setting: str, kind: str) -> bool:
    """An estimator option "rss" | "always" | "never" for a measurement of ``kind``."""
    return setting == "always" or (setting == "rss" and kind == "rss")


def estimator_area(cfg: Config) -> tuple[float, float, float, float] | None:
    """The box the estimate must stay in: the search area widened by ``estimator.area_margin_m``
    (None when ``estimator.area_prior`` does not apply to the measurement kind)."""
    ec, a = cfg.estimator, cfg.area
    if not _applies(ec.area_prior, cfg.measurement.kind):
        return None
    m = ec.area_margin_m
    return (a.north_min_m - m, a.north_max_m + m, a.east_min_m - m, a.east_max_m + m)


def make_estimator_from_config(cfg: Config, model: MeasurementModel) -> TargetEstimator:
    """The estimator named by the configuration."""
    ec = cfg.estimator
    inflate = _applies(ec.inflate_covariance, model.kind)
    options: dict[str, Any] = {"gate_k": ec.gate_sigma, "area": estimator_area(cfg),
                               "inflate_covariance": inflate}
    if inflate and model.kind == "rss":
        r = cfg.measurement.rss
        options.update(shadowing_m=r.shadowing_m, shadowing_db=r.shadowing_db)
    if ec.kind == "nls":
        return make_estimator("nls", model, window_size=ec.window, **options)
    return make_estimator("ekf", model, **options)
