"""Build a target estimator by name (the configuration's ``estimator.kind``)."""

from __future__ import annotations

from typing import Any, Literal

from companion.estimation.ekf import EkfEstimator
from companion.estimation.least_squares import LeastSquaresEstimator
from companion.estimation.types import TargetEstimator
from companion.maths.measurement import MeasurementModel

__all__ = ["make_estimator"]


def make_estimator(
    kind: Literal["nls", "ekf"], model: MeasurementModel, **options: Any
) -> TargetEstimator:
    """Build an estimator by name: "nls" → LeastSquaresEstimator, "ekf" → EkfEstimator."""
    if kind == "nls":
        return LeastSquaresEstimator(model, **options)
    if kind == "ekf":
        return EkfEstimator(model, **options)
    raise ValueError(f"unknown estimator kind {kind!r} (expected 'nls' or 'ekf')")
