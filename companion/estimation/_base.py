"""What both estimators share: input validation, update results, option checks, the counters."""

from __future__ import annotations

import math

from companion.errors import InputError
from companion.estimation.types import Estimate, Innovation, Measurement, RejectReason, UpdateResult
from companion.maths.measurement import MeasurementModel

NAN = math.nan


def invalid_reason(model: MeasurementModel, m: Measurement) -> str | None:
    """Why ``m`` cannot be used (None: it can); :class:`InputError` if its kind is not the model's."""
    if m.kind != model.kind:
        raise InputError(f"measurement kind {m.kind!r} does not match the model ({model.kind!r})")
    if not (
        math.isfinite(m.sensor_north_m)
        and math.isfinite(m.sensor_east_m)
        and math.isfinite(m.sensor_down_m)
        and math.isfinite(m.time_s)
    ):
        return "sensor position or time is not finite"
    return model.reject_reason(m.value)


def rejected_result(reason: RejectReason, detail: str, inn: Innovation | None) -> UpdateResult:
    return UpdateResult(
        accepted=False,
        reason=reason,
        detail=detail,
        innovation=inn.nu if inn else NAN,
        innovation_var=inn.s if inn else NAN,
        mahalanobis=inn.mahalanobis if inn else NAN,
    )


def accepted_result(inn: Innovation | None, detail: str = "") -> UpdateResult:
    return UpdateResult(
        accepted=True,
        reason=None,
        detail=detail,
        innovation=inn.nu if inn else NAN,
        innovation_var=inn.s if inn else NAN,
        mahalanobis=inn.mahalanobis if inn else NAN,
    )


def check_positive_int(name: str, value: int, minimum: int = 1) -> None:
    if int(value) != value or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def check_positive(name: str, value: float) -> None:
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")


class Counted:
    """The counters and read-only views both estimators share (the TargetEstimator protocol)."""

    _model: MeasurementModel
    _accepted: int
    _rejected_invalid: int
    _rejected_gated: int
    _recoveries: int
    _last: UpdateResult | None
    _estimate: Estimate | None

    def estimate(self) -> Estimate | None:
        return self._estimate

    def update(self, measurement: Measurement) -> UpdateResult:
        """Validate, gate and apply one measurement; the result is also kept as ``last``."""
        result = self._update(measurement)
        self._last = result
        return result

    def _update(self, measurement: Measurement) -> UpdateResult:
        raise NotImplementedError

    @property
    def model(self) -> MeasurementModel:
        return self._model

    @property
    def accepted(self) -> int:
        return self._accepted

    @property
    def rejected_invalid(self) -> int:
        return self._rejected_invalid

    @property
    def rejected_gated(self) -> int:
        return self._rejected_gated

    @property
    def lockout_recoveries(self) -> int:
        """Times ``max_consecutive_gated`` gated measurements in a row forced a re-solve."""
        return self._recoveries

    @property
    def last_result(self) -> UpdateResult | None:
        return self._last
