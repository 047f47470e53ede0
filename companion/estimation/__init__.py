"""Target estimation: measurement and estimate values, least squares, the EKF.

Pure computation on numpy arrays: no I/O, no clock, no event loop.
"""

from companion.estimation.estimator import (
    EkfEstimator,
    EkfStep,
    Estimate,
    GaussNewtonResult,
    Innovation,
    LeastSquaresEstimator,
    Measurement,
    TargetEstimator,
    UpdateResult,
    ekf_predict,
    ekf_update,
    gauss_newton,
    huber_cost,
    huber_weights,
    innovation,
    make_estimator,
)

__all__ = [
    "EkfEstimator", "EkfStep", "Estimate", "GaussNewtonResult", "Innovation", "LeastSquaresEstimator",
    "Measurement", "TargetEstimator", "UpdateResult", "ekf_predict", "ekf_update", "gauss_newton",
    "huber_cost", "huber_weights", "innovation", "make_estimator",
]
