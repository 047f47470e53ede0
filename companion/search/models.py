"""The measurement model and the estimator that the configuration names."""

from __future__ import annotations

from companion.config import Config
from companion.estimation import TargetEstimator, make_estimator
from companion.maths.measurement import MeasurementModel, RangeModel, RssModel


def measurement_model(cfg: Config) -> MeasurementModel:
    """The measurement model named by the configuration."""
    mc = cfg.measurement
    if mc.kind == "rss":
        r = mc.rss
        return RssModel(p0_dbm=r.p0_dbm, path_loss_exponent=r.path_loss_exponent, d0_m=r.d0_m,
                        sigma_db=r.sigma_db, max_range_m=mc.max_range_m)
    return RangeModel(sigma_m=mc.sigma_m, max_range_m=mc.max_range_m)


def make_estimator_from_config(cfg: Config, model: MeasurementModel) -> TargetEstimator:
    """The estimator named by the configuration."""
    ec = cfg.estimator
    if ec.kind == "nls":
        return make_estimator("nls", model, gate_k=ec.gate_sigma, window_size=ec.window)
    return make_estimator("ekf", model, gate_k=ec.gate_sigma)
