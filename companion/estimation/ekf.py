"""Extended Kalman filter on the static target [north, east], seeded by least squares.

The thin class over :func:`companion.estimation.kalman.ekf_predict` and
:func:`companion.estimation.kalman.ekf_update`: it keeps x, P, the counters and the last
innovation, and delegates the first fix (and any re-bootstrap) to a
:class:`companion.estimation.least_squares.LeastSquaresEstimator`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace
from typing import Any

import numpy as np

from companion.estimation._base import (
    NAN,
    Counted,
    accepted_result,
    check_positive_int,
    invalid_reason,
    rejected_result,
)
from companion.estimation.kalman import ekf_predict, ekf_update, innovation
from companion.estimation.least_squares import LeastSquaresEstimator
from companion.estimation.types import Estimate, FloatArray, Measurement, UpdateResult
from companion.maths.measurement import MeasurementModel

__all__ = ["EkfEstimator"]


class EkfEstimator(Counted):
    """Extended Kalman filter on the static target [north, east], seeded by least squares.

    An EKF cannot resolve the mirror ambiguity (it linearises around one side), so until the
    internal :class:`LeastSquaresEstimator` (same options) reports an established fix from at
    least ``init_measurements`` accepted measurements, updates go to it and :meth:`estimate`
    returns its estimate. Then the filter starts from that fix (x, P) and runs
    predict (P += q·Δt·I) / update (Joseph form, see :func:`ekf_update`), with the same
    Mahalanobis gate. After ``max_consecutive_gated`` consecutive gated measurements it goes
    back to bootstrapping, seeded with those measurements.
    """

    def __init__(
        self,
        model: MeasurementModel,
        *,
        process_noise_m2_s: float = 1e-6,
        init_measurements: int = 10,
        **nls_options: Any,
    ) -> None:
        if not math.isfinite(process_noise_m2_s) or process_noise_m2_s < 0:
            raise ValueError(f"process_noise_m2_s must be finite and >= 0, got {process_noise_m2_s!r}")
        check_positive_int("init_measurements", init_measurements)
        self._model = model
        self.process_noise_m2_s = float(process_noise_m2_s)
        self.init_measurements = int(init_measurements)
        self._nls_options = dict(nls_options)
        self._boot_template = LeastSquaresEstimator(model, **nls_options)  # validates options
        self.gate_k = self._boot_template.gate_k
        self.max_consecutive_gated = self._boot_template.max_consecutive_gated
        self.reset()

    def reset(self) -> None:
        self._boot: LeastSquaresEstimator | None = LeastSquaresEstimator(
            self._model, **self._nls_options
        )
        self._x: FloatArray | None = None
        self._p: FloatArray | None = None
        self._t_last = NAN
        self._gated_recent: deque[Measurement] = deque(maxlen=self.max_consecutive_gated)
        self._recoveries = 0
        self._accepted = 0
        self._rejected_invalid = 0
        self._rejected_gated = 0
        self._last: UpdateResult | None = None
        self._estimate: Estimate | None = None

    @property
    def initialised(self) -> bool:
        """True once the filter runs on its own (after the least-squares bootstrap)."""
        return self._x is not None

    def _count(self, result: UpdateResult) -> UpdateResult:
        if result.accepted:
            self._accepted += 1
        elif result.reason == "invalid":
            self._rejected_invalid += 1
        else:
            self._rejected_gated += 1
        return result

    def _update(self, m: Measurement) -> UpdateResult:
        if self._boot is not None:
            return self._boot_update(m)
        reason = invalid_reason(self._model, m)
        if reason is not None:
            res = self._count(rejected_result("invalid", reason, None))
            self._publish()
            return res
        if self._x is None or self._p is None:  # pragma: no cover - boot is None => initialised
            raise RuntimeError("EKF not initialised")
        dt = max(float(m.time_s) - self._t_last, 0.0)
        # predict: static target, x⁻ = x, P⁻ = P + q Δt I
        x_pred, p_pred = ekf_predict(self._x, self._p, self.process_noise_m2_s * dt * np.eye(2))
        sensor = m.sensor_ned
        z_pred = self._model.predict(sensor, x_pred)
        h = self._model.jacobian(sensor, x_pred)
        r_var = self._model.sigma**2
        inn = innovation(float(m.value), z_pred, h, p_pred, r_var)
        if inn.mahalanobis > self.gate_k:
            self._gated_recent.append(m)
            if len(self._gated_recent) >= self.max_consecutive_gated:
                return self._rebootstrap()
            res = self._count(
                rejected_result(
                    "gated", f"normalised innovation {inn.mahalanobis:.2f} > {self.gate_k:g}", inn
                )
            )
            self._publish()
            return res
        self._gated_recent.clear()
        # update: ν, S, K = P Hᵀ/S, x⁺ = x⁻ + Kν, Joseph-form P⁺
        step = ekf_update(x_pred, p_pred, float(m.value), z_pred=z_pred, h=h, r_var=r_var)
        self._x, self._p = step.x, step.p
        self._t_last = float(m.time_s)
        res = self._count(accepted_result(inn))
        self._publish()
        return res

    def _boot_update(self, m: Measurement) -> UpdateResult:
        boot = self._boot
        if boot is None:  # pragma: no cover - callers check
            raise RuntimeError("not bootstrapping")
        res = self._count(boot.update(m))
        est = boot.estimate()
        if est is None:
            return res
        self._estimate = replace(
            est,
            n_measurements=self._accepted,
            rejected=self._rejected_invalid + self._rejected_gated,
        )
        if boot.established and boot.accepted >= self.init_measurements and not est.ambiguous:
            self._x = est.position_ne
            self._p = np.array(est.cov)
            self._t_last = est.time_s
            self._boot = None
        return res

    def _rebootstrap(self) -> UpdateResult:
        """Too many consecutive gated measurements: restart from least squares on them."""
        replay = list(self._gated_recent)
        self._gated_recent.clear()
        self._recoveries += 1
        self._rejected_gated -= len(replay) - 1  # they are re-counted by the bootstrap below
        self._x = None
        self._p = None
        self._boot = LeastSquaresEstimator(self._model, **self._nls_options)
        res: UpdateResult | None = None
        for past in replay:
            res = self._boot_update(past)
        if res is None:  # pragma: no cover - replay holds at least the current measurement
            raise RuntimeError("empty replay")
        return replace(
            res,
            detail=f"{len(replay)} consecutive gated measurements; back to the least-squares "
            "bootstrap",
        )

    def _publish(self) -> None:
        if self._x is None or self._p is None:
            return
        self._estimate = Estimate(
            north_m=float(self._x[0]),
            east_m=float(self._x[1]),
            cov=self._p,
            n_measurements=self._accepted,
            time_s=self._t_last,
            converged=True,
            rejected=self._rejected_invalid + self._rejected_gated,
            ambiguous=False,
            alternative_ne=None,
        )
