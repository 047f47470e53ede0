"""Target estimation: measurement and estimate values, least squares, the EKF.

Pure math (numpy, filterpy): no I/O, no clock, no event loop, no MAVLink. The unknown is the
beacon's horizontal position x = [north_m, east_m] on the ground (down = 0); the sensor's
altitude comes with every measurement, so predictions use the slant range (see
:mod:`companion.maths.measurement`). Residuals live in the measurement's own domain: metres for
range input, dB for RSS input.

Two forms, as in filterpy (STYLE 9): pure functions that take and return arrays
(:mod:`.kalman`: ``innovation``, ``ekf_predict``, ``ekf_update``; :mod:`.gauss_newton`:
``gauss_newton``, the Huber loss) and thin classes that keep state, counters and the last
innovation / its variance / the Mahalanobis distance for gating and logs
(:mod:`.least_squares`: ``LeastSquaresEstimator``, whose module docstring states the policies;
:mod:`.ekf`: ``EkfEstimator``). :mod:`.types` holds the values and the ``TargetEstimator``
protocol, :mod:`.factory` builds an estimator by name.
"""

from companion.estimation.ekf import EkfEstimator
from companion.estimation.factory import make_estimator
from companion.estimation.gauss_newton import GaussNewtonResult, gauss_newton, huber_cost, huber_weights
from companion.estimation.kalman import EkfStep, ekf_predict, ekf_update, innovation
from companion.estimation.least_squares import LeastSquaresEstimator
from companion.estimation.types import Estimate, Innovation, Measurement, TargetEstimator, UpdateResult

__all__ = [
    "EkfEstimator", "EkfStep", "Estimate", "GaussNewtonResult", "Innovation", "LeastSquaresEstimator",
    "Measurement", "TargetEstimator", "UpdateResult", "ekf_predict", "ekf_update", "gauss_newton",
    "huber_cost", "huber_weights", "innovation", "make_estimator",
]
