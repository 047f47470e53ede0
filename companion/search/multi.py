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
- :meth:`MultiSearch.plan_request` plans for one beacon at a time, the *focus*:
  ``planner.multi_beacon: joint`` takes at each replan the first beacon of the shortest tour
  from the vehicle through every unlocalized estimate (so the order is re-decided as estimates
  move); ``one_at_a_time`` (the baseline) the nearest unlocalized estimate, kept until it is
  localized; the others are only listened to. A beacon silent for ``beacon.silence_timeout_s``
  is planned for only when no beacon that is still heard is left.
"""

from __future__ import annotations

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
from companion.search.tracking import TrackPoint, VehicleTrack

__all__ = ["BeaconState", "MultiSearch"]

MAX_TOUR_PERMUTATIONS_K = 6
"""Up to this many unlocalized beacons the joint order is the exact shortest open tour; beyond,
nearest-neighbour."""
SWITCH_MARGIN_M = 2.0
"""The joint focus changes only when the new tour is shorter by this much (no dithering between
two near-equal orders)."""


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
        self._heard_any_other = False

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
        return out

    def add_paired(self, measurement: Measurement, beacon_id: int = 0) -> MeasurementOutcome | None:
        """A reading already paired with the sensor position (the simulator's)."""
        p = self._pipeline_of(beacon_id)
        if p is None:
            return None
        out = p.add_paired(measurement)
        self.last_heard[beacon_id] = measurement.time_s
        return out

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
        """The planning problem for the focus beacon (chosen here, see the module docstring)."""
        if not self.single:
            self._focus = self._choose_focus(position_ne_m, t_s)
        return self.focus.plan_request(t_s, position_ne_m, velocity_ne_m_s, altitude_m, previous)

    def _choose_focus(self, pos: FloatArray, now_s: float) -> int:
        left = [i for i in self.unlocalized() if self.beacons[i].estimate is not None]
        heard = [i for i in left if not self._silent(i, now_s)]
        left = heard or left  # a silent beacon is flown to only when no other is left
        if not left:
            with_est = [i for i in self.beacons if self.beacons[i].estimate is not None]
            return self._focus if self._focus in with_est or not with_est else with_est[0]
        pts = {i: _ne(self.beacons[i].estimate) for i in left}
        p0 = np.asarray(pos, dtype=float)[:2]
        if self.mode == "one_at_a_time":
            if self._focus in left:
                return self._focus
            return min(left, key=lambda i: float(np.hypot(*(pts[i] - p0))))
        best, best_len = _shortest_tour(p0, pts)
        if self._focus in left and best[0] != self._focus:
            keep = [self._focus] + [i for i in best if i != self._focus]
            if _tour_length(p0, pts, keep) <= best_len + SWITCH_MARGIN_M:
                return self._focus
        return best[0]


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
