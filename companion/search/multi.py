"""Several beacons in one search: one :class:`SearchPipeline` per beacon on one shared vehicle track.

:class:`MultiSearch` has the interface of :class:`SearchPipeline` that the mission and the
simulator use (``add_position``, ``add_measurement``, ``estimate``, ``plan_request``,
``is_localized``, ``counts``, ``history``), plus the beacons by id. With one beacon (the default
``beacon.ids: [0]``) every call goes to that beacon's pipeline unchanged, so one beacon behaves
exactly as before. Pure: no clock, no I/O; times are the callers'.

- Each reading carries a beacon id; a listed beacon's pipeline pairs it with the shared track and
  estimates (its own ambiguity handling, covariance, density history and termination test). An
  id not listed is counted (``unknown_id``) and ignored; with ``auto`` every id heard gets its
  own pipeline.
- :meth:`MultiSearch.is_localized` runs every unlocalized beacon's termination test at the
  vehicle's position; a beacon that passes is marked localized at the time of the newest track
  point and handed to ``on_localized`` (the mission reports it at once), and its estimator keeps
  listening. The search is over when every beacon heard is localized, or the others are and the
  rest have been silent for ``beacon.silence_timeout_s`` (silent for good: reported not
  localized with their last estimate).
- :meth:`MultiSearch.plan_request` plans for a *focus* beacon:
  ``planner.multi_beacon: joint`` takes at each replan the first beacon of the shortest tour
  from the vehicle through every unlocalized estimate (so the order is re-decided as estimates
  move); ``one_at_a_time`` (the baseline) the nearest unlocalized estimate, kept until it is
  localized, with the others only listened to (the one-beacon problem of the focus). While the
  estimates are still range circles (the start: every circle centred on the vehicle) "nearest"
  is by the circle's radius, i.e. the range heard (:func:`_expected_distance`); before it was by
  the centres, which tie, so the baseline flew first to beacon 0 wherever it was (mean t_f
  112.1 s on the study's seed 1, 109.2 s with the nearest by range). A beacon
  silent for ``beacon.silence_timeout_s`` is planned for only when no beacon that is still heard
  is left.
- ``joint`` plans for the tour, not only its first beacon (:meth:`MultiSearch._joint_request`):
  the request carries the next beacon of the tour (the joint NLP's ``next`` term: arrive heading
  on to it) and every other unlocalized beacon's estimate and information, weighted by
  ``planner.others_information_weight`` times how far it is from its termination rule's precision
  (:func:`precision_deficit`), and the density term's density is the mixture of the focus's and
  the others' (``planner.others_density_weight`` times the same deficit; per axis, as the NLP's
  density is). Once the focus meets the precision only arriving is missing: a
  transit leg at full speed towards it, a replan period's flight (plus
  :data:`TRANSIT_MARGIN_S`) at a time, and within that reach a leg through it to as far beyond,
  not a plan that slows down to end on it; the next plan starts as soon as it is localized. With
  a beacon after it the leg aims :data:`CORNER_FRACTION` r_t inside the corner
  (:func:`corner_point`): the beacon is found within r_t of it, so the corner is cut. An
  estimate that changes kind (a range circle becomes a mirror pair, a pair one point) asks for a
  replan at once (``on_replan_wanted``): the plan being flown was made for what is no longer
  known. Measured (``companion study multi``, 3 beacons, 50 runs, seed 1): mean t_f 105.1 s
  before, 99.4 s with these (added in turn: transit legs 3 s, replanning on a change of kind 2 s,
  legs through 1.2 s; the ``next`` term alone 0.1 s; the others' information at weight 1 cost
  6 s, at 0.25 0.7 s, hence weight 0). Then, on the honest baseline above: cutting the corner
  0.4 s (99.4 → 99.0 s); the density mixture +0.1 s, within the noise. Where the rest goes: the
  order flown is within 0.2 m of the omniscient shortest tour on average, and flying the true
  best order from the start gives 98.8 s; the first beacon is localized 10.6 s later than a
  straight flight to it would take (the range circles give no bearing, and its precision needs
  bearings from a bent path), which both modes pay.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.config import Config
from companion.estimation import Estimate, Measurement
from companion.maths import density
from companion.maths.bernstein import FloatArray
from companion.maths.trajectory import Trajectory
from companion.planning import PlanRequest
from companion.search.history import DensityHistory
from companion.search.pipeline import TRACK_MAXLEN, MeasurementOutcome, SearchCounts, SearchPipeline
from companion.search.request import information_of
from companion.search.termination import is_first_fix, meets_precision
from companion.search.tracking import TrackPoint, VehicleTrack

__all__ = ["BeaconState", "MultiSearch"]

MAX_TOUR_PERMUTATIONS_K = 6
"""Up to this many unlocalized beacons the joint order is the exact shortest open tour; beyond,
nearest-neighbour."""
SWITCH_MARGIN_M = 2.0
"""The joint focus changes only when the new tour is shorter by this much (no dithering between
two near-equal orders)."""
TRANSIT_MARGIN_S = 1.0
"""A transit leg aims this many seconds of flight beyond one replan period's."""
CORNER_FRACTION = 0.5
"""A transit leg to a beacon with another after it aims this fraction of r_t inside the corner
(:func:`corner_point`)."""
THROUGH_MIN_FRACTION = 0.5
"""Closer to the focus than this fraction of r_t the plan is the focus's own (the line through it
is not defined well enough)."""


@dataclass(frozen=True, slots=True)
class BeaconState:
    """One beacon's outcome: ``localized_at_s`` (None: not localized), its current estimate,
    when it was last heard (an accepted or rejected reading), and whether it is given up as
    silent."""

    beacon_id: int
    localized_at_s: float | None
    estimate: Estimate | None
    last_heard_s: float | None
    silent: bool


class MultiSearch:
    """Per-beacon pipelines on one track, the localization bookkeeping and the focus of planning."""

    def __init__(self, cfg: Config, *, track_maxlen: int = TRACK_MAXLEN,
                 on_localized: Callable[[int, Estimate, float], None] | None = None) -> None:
        self.cfg = cfg
        self.track = VehicleTrack(maxlen=track_maxlen)
        self.ids = cfg.beacon.id_list  # None: auto
        self.mode = cfg.planner.multi_beacon
        self.on_localized = on_localized
        self.beacons: dict[int, SearchPipeline] = {}
        for i in self.ids if self.ids is not None else (0,):
            self._add_beacon(i)
        self.localized_at: dict[int, float] = {}
        self.last_heard: dict[int, float] = {}
        self.unknown_id = 0
        self.warnings: list[str] = []
        self._focus = next(iter(self.beacons))
        self.on_replan_wanted: Callable[[], None] | None = None
        self._kind: dict[int, tuple[bool, bool]] = {}

    def _add_beacon(self, beacon_id: int) -> SearchPipeline:
        p = SearchPipeline(self.cfg, track=self.track)
        self.beacons[beacon_id] = p
        return p

    @property
    def single(self) -> bool:
        """One beacon only (the default): everything as :class:`SearchPipeline` alone."""
        return self.ids is not None and len(self.ids) == 1

    # ------------------------------------------------------------------ inputs

    def _pipeline_of(self, beacon_id: int) -> SearchPipeline | None:
        """The pipeline of ``beacon_id``, started on its first reading under ``auto``; None (counted)
        for an id not searched for."""
        p = self.beacons.get(beacon_id)
        if p is None:
            if self.ids is not None or not 0 <= beacon_id <= 9:
                self.unknown_id += 1
                return None
            p = self._add_beacon(beacon_id)
        return p

    def add_position(self, point: TrackPoint) -> bool:
        return self.track.add(point)

    def add_measurement(self, time_s: float, value: float, kind: str,
                        beacon_id: int = 0) -> MeasurementOutcome | None:
        """A reading of ``beacon_id`` at ``time_s``; None for an id not searched for (counted)."""
        p = self._pipeline_of(beacon_id)
        if p is None:
            return None
        out = p.add_measurement(time_s, value, kind)
        if out.status in ("accepted", "rejected"):
            self.last_heard[beacon_id] = time_s
        self._check_kind(beacon_id)
        return out

    def add_paired(self, measurement: Measurement, beacon_id: int = 0) -> MeasurementOutcome | None:
        """A reading already paired with the sensor position (the simulator's)."""
        p = self._pipeline_of(beacon_id)
        if p is None:
            return None
        out = p.add_paired(measurement)
        self.last_heard[beacon_id] = measurement.time_s
        self._check_kind(beacon_id)
        return out

    def _check_kind(self, beacon_id: int) -> None:
        """``joint``: ask for a replan (``on_replan_wanted``) when an unlocalized beacon's estimate
        changes kind (a range circle becomes a mirror pair, a pair becomes one point, or back):
        the plan being flown was made for what is no longer known."""
        if self.single or self.mode != "joint" or beacon_id in self.localized_at:
            return
        est = self.beacons[beacon_id].estimate
        if est is None:
            return
        kind = (is_first_fix(est), bool(getattr(est, "ambiguous", False)))
        before = self._kind.get(beacon_id)
        self._kind[beacon_id] = kind
        if before is not None and before != kind and self.on_replan_wanted is not None:
            self.on_replan_wanted()

    # ------------------------------------------------------------------ outputs

    @property
    def focus_id(self) -> int:
        """The beacon the last plan was made for (the final action's too)."""
        return self._focus

    @property
    def primary_id(self) -> int:
        """The lowest beacon id: the one report.json's one-beacon fields describe."""
        return min(self.beacons)

    @property
    def focus(self) -> SearchPipeline:
        return self.beacons[self._focus]

    @property
    def estimate(self) -> Estimate | None:
        """The focus beacon's estimate (with one beacon: its estimate)."""
        return self.focus.estimate

    @property
    def history(self) -> DensityHistory:
        return self.focus.history

    @property
    def last_density(self) -> density.Density2D | None:
        return self.focus.last_density

    @property
    def counts(self) -> SearchCounts:
        """Summed over the beacons; an unknown id counts as received and as of the wrong kind."""
        c = [p.counts for p in self.beacons.values()]
        return SearchCounts(received=sum(x.received for x in c) + self.unknown_id,
                            wrong_kind=sum(x.wrong_kind for x in c) + self.unknown_id,
                            unpaired=sum(x.unpaired for x in c), accepted=sum(x.accepted for x in c),
                            rejected=sum(x.rejected for x in c))

    def states(self, now_s: float | None = None) -> list[BeaconState]:
        """Every beacon's outcome, by id."""
        return [BeaconState(i, self.localized_at.get(i), p.estimate, self.last_heard.get(i),
                            now_s is not None and self._silent(i, now_s))
                for i, p in sorted(self.beacons.items())]

    def _silent(self, beacon_id: int, now_s: float) -> bool:
        heard = self.last_heard.get(beacon_id)
        return heard is None or now_s - heard > self.cfg.beacon.silence_timeout_s

    def unlocalized(self) -> list[int]:
        return [i for i in self.beacons if i not in self.localized_at]

    # ------------------------------------------------------------------ termination

    def is_localized(self, position_ne_m: FloatArray, now_s: float | None = None) -> bool:
        """Every beacon's termination test at ``position_ne_m``; True when the search is over
        (one beacon: its test). ``now_s``: the time (default: the newest track point's)."""
        if self.single:
            return self.focus.is_localized(position_ne_m)
        last = self.track.last
        now = now_s if now_s is not None else (last.time_s if last is not None else 0.0)
        for i in self.unlocalized():
            p = self.beacons[i]
            if p.is_localized(position_ne_m):
                self._mark(i, p.estimate, now)
        left = self.unlocalized()
        if not self.localized_at:
            return False
        return all(self._silent(i, now) for i in left)

    def _mark(self, beacon_id: int, est: Estimate | None, now_s: float) -> None:
        if est is None:
            return
        self.localized_at[beacon_id] = now_s
        r_t = self.cfg.termination.radius_m
        for j, q in self.beacons.items():
            other = q.estimate
            if j == beacon_id or other is None:
                continue
            d = math.hypot(other.north_m - est.north_m, other.east_m - est.east_m)
            if d < r_t:
                w = (f"beacons {min(j, beacon_id)} and {max(j, beacon_id)} are estimated {d:.2f} m "
                     f"apart, within r_t ({r_t:g} m): the search cannot tell them apart by position")
                if w not in self.warnings:
                    self.warnings.append(w)  # the mission logs and reports them
        if self.on_localized is not None:
            self.on_localized(beacon_id, est, now_s)

    # ------------------------------------------------------------------ planning

    def plan_request(self, t_s: float, position_ne_m: FloatArray, velocity_ne_m_s: FloatArray,
                     altitude_m: float, previous: Trajectory | None) -> PlanRequest:
        """The planning problem for the focus beacon (chosen here, see the module docstring);
        ``joint``: with the next beacon of the tour and the others' information."""
        if self.single:
            return self.focus.plan_request(t_s, position_ne_m, velocity_ne_m_s, altitude_m, previous)
        order = self._choose_order(position_ne_m, t_s)
        self._focus = order[0]
        req = self.focus.plan_request(t_s, position_ne_m, velocity_ne_m_s, altitude_m, previous)
        if self.mode != "joint" or is_first_fix(self.focus.estimate):  # type: ignore[arg-type]
            return req
        return self._joint_request(req, order)

    def _joint_request(self, req: PlanRequest, order: list[int]) -> PlanRequest:
        """``req`` (the focus's) with the next beacon of the tour, when its estimate is more than
        a range circle, and every other unlocalized beacon's information, weighted by how far it
        is from its termination rule's precision (:func:`precision_deficit`)."""
        nxt = next((i for i in order[1:] if _located(self.beacons[i].estimate)), None)
        est = self.focus.estimate
        if est is not None and meets_precision(self.cfg, est):
            # only arriving is missing: a transit leg towards the focus, a replan period's flight
            # (and a margin) at a time, arriving heading on to it; within that reach, through it
            # to the point as far beyond (a plan ending on it would have to slow down: a plan
            # lasts at least planner.min_horizon_s), and the next plan starts once it is localized
            p0 = np.asarray(req.position_ne_m, dtype=float)[:2]
            goal = _ne(est)
            if nxt is not None:
                goal = corner_point(p0, goal, _ne(self.beacons[nxt].estimate),
                                    CORNER_FRACTION * self.cfg.termination.radius_m)
            d = float(np.hypot(*(goal - p0)))
            reach = self.cfg.vehicle.max_speed_m_s * (self.cfg.planner.replan_period_s + TRANSIT_MARGIN_S)
            if d > THROUGH_MIN_FRACTION * self.cfg.termination.radius_m:
                return dataclasses.replace(req, estimate_ne_m=p0 + (goal - p0) * (reach / d), explore=True,
                                           previous=None, sigma_est_m=0.0, alternative_ne=None,
                                           explore_pair_ne=None, next_ne_m=goal if d > reach else None)
        others = [i for i in self.unlocalized() if i != self._focus and _located(self.beacons[i].estimate)]
        ests = [e for i in others if (e := self.beacons[i].estimate) is not None]
        deficit = np.array([precision_deficit(self.cfg, e) for e in ests])
        pc = self.cfg.planner
        fim_w = pc.others_information_weight * (pc.weights.fim if pc.fim else 0.0)
        mix = pc.others_density_weight * deficit
        dens = req.density_params
        if mix.sum() > 0.0:
            # the density term's mixture: the focus's density (weight 1) and the others', each
            # weighted by how far it is from precision; the NLP's density is per axis (marginals)
            mo = self.cfg.density.max_order
            parts = [dens] + [self.beacons[i].history.density().fixed_size_parameters(mo) for i in others]
            wts = np.concatenate(([1.0], mix))
            dens = np.tensordot(wts / wts.sum(), np.stack(parts), axes=1)
        return dataclasses.replace(
            req,
            density_params=dens,
            next_ne_m=None if nxt is None else _ne(self.beacons[nxt].estimate),
            others_ne_m=np.array([_ne(e) for e in ests]).reshape(-1, 2),
            others_information=np.array([information_of(e) for e in ests]).reshape(-1, 2, 2),
            others_weight=fim_w * deficit)

    def _choose_order(self, pos: FloatArray, now_s: float) -> list[int]:
        """The focus first, then (joint) the rest of the tour planned through the unlocalized estimates."""
        left = [i for i in self.unlocalized() if self.beacons[i].estimate is not None]
        heard = [i for i in left if not self._silent(i, now_s)]
        left = heard or left  # a silent beacon is flown to only when no other is left
        if not left:
            with_est = [i for i in self.beacons if self.beacons[i].estimate is not None]
            return [self._focus if self._focus in with_est or not with_est else with_est[0]]
        pts = {i: _ne(self.beacons[i].estimate) for i in left}
        p0 = np.asarray(pos, dtype=float)[:2]
        if self.mode == "one_at_a_time":
            if self._focus in left and not is_first_fix(self.beacons[self._focus].estimate):  # type: ignore[arg-type]
                return [self._focus]
            return [min(left, key=lambda i: _expected_distance(self.beacons[i].estimate, p0))]
        best, best_len = _shortest_tour(p0, pts)
        if self._focus in left and best[0] != self._focus:
            rest = {i: q for i, q in pts.items() if i != self._focus}
            keep = [self._focus] + (_shortest_tour(pts[self._focus], rest)[0] if rest else [])
            if _tour_length(p0, pts, keep) <= best_len + SWITCH_MARGIN_M:
                return keep
        return best


def _located(est: Estimate | None) -> bool:
    """The estimate is a point (not a first fix's range circle nor an ambiguous pair)."""
    return est is not None and not getattr(est, "ambiguous", False)


def precision_deficit(cfg: Config, est: Estimate) -> float:
    """How far ``est`` is from its termination rule's precision, in [0, 1]: 1 - λ_min(I) max_sigma²
    (0 once the major 1-sigma axis is at most ``termination.max_sigma_m``)."""
    info = information_of(est)
    lam = float(np.linalg.eigvalsh(0.5 * (info + info.T))[0])
    return float(np.clip(1.0 - lam * cfg.termination.max_sigma_m ** 2, 0.0, 1.0))


def corner_point(p0: FloatArray, focus: FloatArray, nxt: FloatArray, inset_m: float) -> FloatArray:
    """The point a transit leg from ``p0`` aims at on its way to ``focus`` and on to ``nxt``:
    ``focus`` moved by up to ``inset_m`` into the corner, focus + inset (u_in + u_out) / 2, u_in and
    u_out the unit vectors from ``focus`` to ``p0`` and to ``nxt``. The beacon is found when the
    vehicle is within r_t of it, not on it: passing inside the corner shortens the path through the
    disc and the turn after it. The inset is ``inset_m`` cos(α/2), α the angle at the focus: the
    whole inset for a U-turn, none when ``nxt`` is straight on."""
    def unit(v: FloatArray) -> FloatArray:
        n = float(np.hypot(*v))
        return v / n if n > 1e-9 else np.zeros(2)
    return focus + inset_m * 0.5 * (unit(p0 - focus) + unit(nxt - focus))


def _expected_distance(est: Estimate | None, p0: FloatArray) -> float:
    """How far the beacon of ``est`` is from ``p0``: to the estimate, or for a first fix (a range
    circle of radius R around its centre c, the target anywhere on it) the RMS distance to the
    circle, sqrt(|c - p0|² + R²). Every first fix is centred where the vehicle first heard it, so
    at the start the centres tie and only the radii tell the beacons apart."""
    q = _ne(est)
    d2 = float(np.sum((q - p0) ** 2))
    if est is not None and is_first_fix(est):
        d2 += est.sigma_m ** 2
    return math.sqrt(d2)


def _ne(est: Estimate | None) -> FloatArray:
    if est is None:
        raise ValueError("no estimate")
    return np.array([est.north_m, est.east_m])


def _tour_length(p0: FloatArray, pts: dict[int, FloatArray], order: list[int] | tuple[int, ...]) -> float:
    total, here = 0.0, p0
    for i in order:
        total += float(np.hypot(*(pts[i] - here)))
        here = pts[i]
    return total


def _shortest_tour(p0: FloatArray, pts: dict[int, FloatArray]) -> tuple[list[int], float]:
    """The shortest open tour from ``p0`` through ``pts`` (exact up to
    :data:`MAX_TOUR_PERMUTATIONS_K` points, nearest-neighbour beyond) and its length."""
    ids = sorted(pts)
    if len(ids) <= MAX_TOUR_PERMUTATIONS_K:
        best = min(itertools.permutations(ids), key=lambda o: _tour_length(p0, pts, o))
        return list(best), _tour_length(p0, pts, best)
    order: list[int] = []
    here, rest = p0, set(ids)
    while rest:
        nxt = min(sorted(rest), key=lambda i: float(np.hypot(*(pts[i] - here))))
        order.append(nxt)
        rest.discard(nxt)
        here = pts[nxt]
    return order, _tour_length(p0, pts, order)
