"""The RSS beacon of issue #14 as the estimator tests meet it (tests/test_rss_estimation.py,
tests/test_correlated_errors.py): its truth, the priors the companion is told, the area, and a
spiral track out from the start."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.maths.measurement import RssModel

FloatArray = NDArray[np.float64]

TARGET = np.array([9.0, -14.0])
ALT_M = 10.0
#: the beacon of the field: what the mock's RSS beacon does in issue #14
TRUTH = RssModel(p0_dbm=-46.0, path_loss_exponent=2.4, d0_m=1.0, sigma_db=3.0, max_range_m=300.0)
#: what the companion is told: configs/rss.yaml's priors
PRIORS = RssModel(p0_dbm=-40.0, path_loss_exponent=2.5, d0_m=1.0, sigma_db=3.0, max_range_m=300.0,
                  p0_spread_db=8.0, path_loss_exponent_spread=0.6)
AREA = (-45.0, 45.0, -45.0, 45.0)  # configs/rss.yaml: the area ±35 m plus the 10 m margin


def spiral(n: int, rate_hz: float = 2.0) -> FloatArray:
    """Sensor positions (n, 3): out from 3 m to 22 m around the origin at 0.06 rad/s, ALT_M up
    (0.5-1.3 m a reading at 2 Hz)."""
    t = np.arange(n) / rate_hz
    rad = np.minimum(3.0 + 0.25 * t, 22.0)
    return np.stack((rad * np.cos(0.06 * t), rad * np.sin(0.06 * t), np.full(n, -ALT_M)), axis=1)
