"""One search, as the mission, ``companion replay`` and ``companion sim`` all run it.

:class:`SearchPipeline` owns the vehicle track, the estimator, the density history and the
measurement counters of one beacon. Its callers feed it what they observe, with the times they
observe it at (mission time live, log time in a replay, simulated time in the simulator); it
reads no clock and does no I/O.

- :meth:`SearchPipeline.add_position`: a vehicle position report joins the track.
- :meth:`SearchPipeline.add_measurement`: a beacon reading stamped on arrival is paired with the
  track at that time (interpolated, or briefly extrapolated); a reading of the other kind than
  the model's, or one the track cannot place, is counted and goes no further. A paired reading
  goes to the estimator (which validates and gates it), and each estimate after an accepted
  reading joins the density history (a first fix excepted, see :class:`DensityHistory`).
- :meth:`SearchPipeline.add_paired`: the same from an already paired reading (the simulator
  knows exactly where its vehicle is).
- :meth:`SearchPipeline.plan_request`: the planning problem at a replan, from the current
  estimate and the density of the history.
- :meth:`SearchPipeline.is_localized`: the termination test on the current estimate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from companion.config import Config
from companion.estimation import Estimate, Measurement, TargetEstimator, UpdateResult
from companion.maths import density
from companion.maths.bernstein import FloatArray
from companion.maths.measurement import MeasurementModel
from companion.maths.trajectory import Trajectory
from companion.planning import PlanRequest, density_domain
from companion.search.history import DensityHistory
from companion.search.models import make_estimator_from_config, measurement_model
from companion.search.request import make_request
from companion.search.termination import is_localized
from companion.search.tracking import TrackPoint, VehicleTrack

__all__ = ["MeasurementOutcome", "OutcomeStatus", "SearchCounts", "SearchPipeline"]

TRACK_MAXLEN = 4000
"""Position reports kept for pairing (at 50 Hz, 80 s; a reading is paired at its arrival, so
only the newest few are ever used)."""

OutcomeStatus = Literal["accepted", "rejected", "unpaired", "wrong_kind"]


@dataclass(frozen=True, slots=True)
class MeasurementOutcome:
    """What became of one beacon reading.

    ``status``: ``"wrong_kind"`` (not the model's kind) and ``"unpaired"`` (no position at its
    time) never reached the estimator; ``"accepted"`` / ``"rejected"`` are the estimator's
    verdict, with its ``result``. ``measurement``: the reading paired with the sensor position
    (None when it never reached the estimator). ``estimate``: the estimate after an accepted
    reading (None otherwise).
    """

    status: OutcomeStatus
    measurement: Measurement | None = None
    result: UpdateResult | None = None
    estimate: Estimate | None = None

    @property
    def accepted(self) -> bool:
        return self.status == "accepted"


@dataclass(frozen=True, slots=True)
class SearchCounts:
    """The readings given to :meth:`SearchPipeline.add_measurement` / ``add_paired``.

    ``received`` = ``wrong_kind`` + ``unpaired`` + ``accepted`` + ``rejected``. ``accepted`` and
    ``rejected`` count each reading's verdict when it was given; the estimator's own counters
    (``pipeline.estimator.accepted``, ``rejected_gated``, ...) can later move readings between
    the two (a lockout recovery accepts previously gated ones).
    """

    received: int = 0
    wrong_kind: int = 0
    unpaired: int = 0
    accepted: int = 0
    rejected: int = 0


class SearchPipeline:
    """Track, estimator, density history and counters of one beacon's search. Pure: no clock."""

    def __init__(self, cfg: Config, *, track_maxlen: int = TRACK_MAXLEN,
                 track: VehicleTrack | None = None) -> None:
        self.cfg = cfg
        self.model: MeasurementModel = measurement_model(cfg)
        self.estimator: TargetEstimator = make_estimator_from_config(cfg, self.model)
        domain_n, domain_e = density_domain(cfg)
        self.history = DensityHistory(cfg, domain_n, domain_e)
        self.track = track if track is not None else VehicleTrack(maxlen=track_maxlen)
        """The vehicle track readings are paired with (shared by the beacons of a multi-beacon
        search: :class:`companion.search.multi.MultiSearch`)."""
        self.last_density: density.Density2D | None = None
        """The density of the last :meth:`plan_request` (for figures and logs)."""
        self._received = self._wrong_kind = self._unpaired = self._accepted = self._rejected = 0

    # ------------------------------------------------------------------ inputs

    def add_position(self, point: TrackPoint) -> bool:
        """A vehicle position report; False when the track drops it (out of order, not finite)."""
        return self.track.add(point)

    def add_measurement(self, time_s: float, value: float, kind: str) -> MeasurementOutcome:
        """A beacon reading that arrived at ``time_s``: pair it with the track there, then
        :meth:`add_paired`."""
        if kind != self.model.kind:
            self._received += 1
            self._wrong_kind += 1
            return MeasurementOutcome("wrong_kind")
        where = self.track.at(time_s)
        if where is None:
            self._received += 1
            self._unpaired += 1
            return MeasurementOutcome("unpaired")
        return self.add_paired(Measurement(
            time_s=time_s, sensor_north_m=where.north_m, sensor_east_m=where.east_m,
            sensor_down_m=where.down_m, value=float(value), kind=self.model.kind))

    def add_paired(self, measurement: Measurement) -> MeasurementOutcome:
        """A reading already paired with the sensor position: to the estimator, then the history.

        Raises :class:`companion.errors.InputError` (the estimator's) when its kind is not the
        model's, and counts nothing then: a caller that pairs its own readings chose the kind.
        """
        m = measurement
        res = self.estimator.update(m)
        self._received += 1
        if not res.accepted:
            self._rejected += 1
            return MeasurementOutcome("rejected", m, res)
        self._accepted += 1
        est = self.estimator.estimate()
        if est is not None:
            self.history.add(est)
        return MeasurementOutcome("accepted", m, res, est)

    # ------------------------------------------------------------------ outputs

    @property
    def estimate(self) -> Estimate | None:
        """The current estimate, or None before the first accepted reading."""
        return self.estimator.estimate()

    @property
    def counts(self) -> SearchCounts:
        return SearchCounts(received=self._received, wrong_kind=self._wrong_kind, unpaired=self._unpaired,
                            accepted=self._accepted, rejected=self._rejected)

    def plan_request(self, t_s: float, position_ne_m: FloatArray, velocity_ne_m_s: FloatArray,
                     altitude_m: float, previous: Trajectory | None) -> PlanRequest:
        """The planning problem for a plan starting at ``t_s`` from the given state (``altitude_m``
        the commanded altitude there): aim at the
        current estimate (or explore from a first fix), with the density of the history.
        ``previous``: the plan being flown (warm start, and the direction to explore in).

        Raises ``ValueError`` before the first estimate.
        """
        est = self.estimator.estimate()
        if est is None:
            raise ValueError("no estimate yet: nothing to plan for")
        dens = self.history.density()
        self.last_density = dens
        state_estimate = getattr(self.estimator, "state_estimate", None)
        state = state_estimate() if callable(state_estimate) else None
        return make_request(self.cfg, t_s, position_ne_m, velocity_ne_m_s, est, dens, altitude_m, previous,
                            state=state)

    def is_localized(self, position_ne_m: FloatArray) -> bool:
        """The termination test: ``position_ne_m`` is near the current estimate, and it is
        certain enough (``termination`` section)."""
        return is_localized(self.cfg, self.estimator.estimate(), position_ne_m)
