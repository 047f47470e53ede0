"""The least-squares estimator's candidate fixes: multi-start, warm refinement, the mirror rival.

Range-only geometry has a mirror ambiguity: a target and its image across the principal axis
of the sensor positions explain a near-straight track almost equally well. The estimator keeps
the best candidate and, while there is one, a *distinct* runner-up. :class:`CandidateSearch`
holds the solve's settings and finds them; it keeps no state between calls (the estimator
passes the current best, runner-up and prior in and stores what comes back).

A candidate is a state θ (:mod:`companion.estimation.state`): the position, and for RSS with an
unknown path loss the estimated P0 / n. Distances, the mirror and "distinct" are about the
position; the parameters of a position seed are the ones that explain the data best there
(:func:`companion.estimation.state.profile_params`), and with an unknown path loss the seeds also
include the lowest local minima of that profiled cost on a grid over the search box: the range
circle of the strongest reading is only as good as the nominal P0 and n it is drawn with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.estimation.gauss_newton import gauss_newton, total_cost
from companion.estimation.state import Prior, StateModel, position_information, profiled_costs
from companion.estimation.types import FloatArray

__all__ = ["GRID_SEEDS_PER_AXIS", "Candidate", "CandidateSearch", "Prior"]

#: With an unknown path loss, the profiled cost is evaluated on this many points per axis of the
#: search box (16 × 16: 6 m apart over the default 70 m area plus 10 m margins).
GRID_SEEDS_PER_AXIS = 16


@dataclass(slots=True)
class Candidate:
    """A local minimum of the cost: state θ, cost, information Jᵀ W J + Λ, solver converged.

    ``at_bound``: the position sits on the search box's edge, pulled outwards by the data.
    """

    x: FloatArray
    cost: float
    info: FloatArray
    converged: bool
    at_bound: bool = False

    @property
    def position(self) -> FloatArray:
        return self.x[:2]

    @property
    def position_info(self) -> FloatArray:
        """The position's information with the path-loss parameters marginalised."""
        return position_information(self.info)


@dataclass(frozen=True, slots=True, kw_only=True)
class CandidateSearch:
    """Multi-start and warm Gauss–Newton over the working set (see LeastSquaresEstimator's options).

    A runner-up counts only if it is :meth:`distinct` from the best. Seeds of
    :meth:`multistart`: the current best and runner-up, their mirrors across the principal axis
    of the sensor positions, and the lowest local minima among ``circle_samples`` points on the
    horizontal range circle of the closest measurement; each is screened with a few iterations
    and the best three distinct ones are refined.
    """

    state: StateModel
    huber_k: float
    ambiguity_chi2: float
    merge_distance_m: float
    circle_samples: int
    max_iter: int

    def refine(
        self, sensors: FloatArray, z: FloatArray, x0: FloatArray, prior: Prior, max_iter: int | None = None
    ) -> Candidate:
        """Gauss–Newton from ``x0`` (``max_iter`` iterations, default the estimator's)."""
        r = gauss_newton(
            self.state,
            sensors,
            z,
            x0,
            huber_k=self.huber_k,
            prior=prior,
            max_iter=self.max_iter if max_iter is None else max_iter,
        )
        return Candidate(x=r.x, cost=r.cost, info=r.info, converged=r.converged, at_bound=r.at_bound)

    def distinct(self, best: Candidate, other: FloatArray) -> bool:
        """``other`` (a state or a position) is a different explanation, not of best's own basin.

        Farther than merge_distance_m, and outside best's local confidence region:
        dᵀ I_best d > ambiguity_chi2 (in a quadratic basin that is where Δcost would exceed the
        threshold; a rival with a lower cost there is a second basin, e.g. the mirror image).
        d and I_best are the position's (its information with the parameters marginalised).
        """
        d = other[:2] - best.x[:2]
        return bool(
            np.hypot(d[0], d[1]) > self.merge_distance_m
            and float(d @ best.position_info @ d) > self.ambiguity_chi2
        )

    def warm(
        self, sensors: FloatArray, z: FloatArray, prior: Prior, best: Candidate, alt: Candidate | None
    ) -> tuple[Candidate, Candidate | None]:
        """Refine the best and the runner-up in place of a multi-start; swap them if the order changed.

        The runner-up is dropped once it is no longer distinct from the best.
        """
        best = self.refine(sensors, z, best.x, prior)
        alt = None if alt is None else self.refine(sensors, z, alt.x, prior)
        if alt is not None and alt.cost < best.cost:
            best, alt = alt, best
        if alt is not None and not self.distinct(best, alt.x):
            alt = None
        return best, alt

    def with_mirror(
        self,
        sensors: FloatArray,
        z: FloatArray,
        centre: FloatArray,
        axis: FloatArray,
        prior: Prior,
        best: Candidate,
        alt: Candidate | None,
    ) -> Candidate | None:
        """The runner-up, or the best's raw mirror image if that is a close rival and alt is not.

        The mirror image of the best fix across the principal axis of the sensor positions is
        always a contender, even where it is not a local minimum of its own (a flat valley).
        """
        mirrored = centre + (2.0 * np.outer(axis, axis) - np.eye(2)) @ (best.x[:2] - centre)
        if self.distinct(best, mirrored) and (
            alt is None or not alt.cost - best.cost < self.ambiguity_chi2
        ):
            # the mirror keeps the best's path loss: it sees the same ranges
            mirrored = self.state.clip(self.state.with_position(best.x, mirrored))
            cost = total_cost(self.state, sensors, z, mirrored, huber_k=self.huber_k, prior=prior)
            if cost - best.cost < self.ambiguity_chi2:
                return Candidate(x=mirrored, cost=cost, info=best.info, converged=False)
        return alt

    def circle_points(
        self, sensors: FloatArray, z: FloatArray, theta: FloatArray | None = None
    ) -> FloatArray:
        """Seeds on the horizontal range circle of the closest measurement (positions, (K, 2)).

        The range is the one the reading implies with the path loss of θ (nominal if None).
        """
        k = int(np.argmin(z)) if self.state.kind == "range" else int(np.argmax(z))
        radius = self.state.horizontal_radius(sensors[k], float(z[k]), theta)
        ang = 2.0 * math.pi * np.arange(self.circle_samples) / self.circle_samples
        pts = sensors[k, :2][None, :] + radius * np.stack((np.cos(ang), np.sin(ang)), axis=1)
        return np.asarray(pts, dtype=np.float64)

    def grid_seeds(
        self, sensors: FloatArray, z: FloatArray, centre: FloatArray, prior: Prior, count: int = 4
    ) -> list[FloatArray]:
        """The lowest local minima (8-neighbourhood) of the profiled cost on a grid over the box.

        The box is the state's position bounds, or (unbounded) the sensors' centre ± twice the
        horizontal range the median reading implies with the nominal path loss (at most
        max_range).
        """
        n = GRID_SEEDS_PER_AXIS
        lo, hi = self.state.lower, self.state.upper
        if lo is not None and hi is not None and np.all(np.isfinite(lo[:2])) and np.all(np.isfinite(hi[:2])):
            box_lo, box_hi = lo[:2], hi[:2]
        else:
            k = int(np.argmin(np.abs(z - np.median(z))))  # the median reading
            reach = min(self.state.horizontal_radius(sensors[k], float(z[k]), None) * 2.0 + 1.0,
                        self.state.max_range_m)
            box_lo, box_hi = centre - reach, centre + reach
        gn = np.linspace(box_lo[0], box_hi[0], n)
        ge = np.linspace(box_lo[1], box_hi[1], n)
        pts = np.stack(np.meshgrid(gn, ge, indexing="ij"), axis=-1).reshape(-1, 2)
        thetas, cost = profiled_costs(self.state, sensors, z, pts, prior, self.huber_k)
        grid = cost.reshape(n, n)
        padded = np.pad(grid, 1, constant_values=np.inf)
        neighbours = np.stack([padded[1 + di : 1 + di + n, 1 + dj : 1 + dj + n]
                               for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)])
        local = np.flatnonzero((grid <= neighbours.min(axis=0)).reshape(-1))
        order = sorted(local.tolist(), key=lambda i: (cost[i], i))
        return [thetas[i] for i in order[:count]]

    def multistart(
        self,
        sensors: FloatArray,
        z: FloatArray,
        centre: FloatArray,
        axis: FloatArray,
        prior: Prior,
        best: Candidate | None,
        alt: Candidate | None,
    ) -> tuple[Candidate, Candidate | None]:
        """The best candidate and the best distinct runner-up (or None) from all seeds."""
        reflect = 2.0 * np.outer(axis, axis) - np.eye(2)  # mirror across the principal axis
        state = self.state

        def mirror(x: FloatArray) -> FloatArray:
            pos = np.asarray(centre + reflect @ (x[:2] - centre), dtype=np.float64)
            return state.clip(state.with_position(x, pos))

        seeds: list[FloatArray] = []
        for cand in (best, alt):
            if cand is not None:
                seeds += [cand.x, mirror(cand.x)]
        circle = self.circle_points(sensors, z, None if best is None else best.x)
        if state.free:
            circle_states, costs = profiled_costs(state, sensors, z, circle, prior, self.huber_k)
        else:
            circle_states = circle
            costs = np.array(
                [total_cost(state, sensors, z, p, huber_k=self.huber_k, prior=prior) for p in circle]
            )
        # the best few circle seeds that are local minima along the circle
        n = len(circle)
        local = [i for i in range(n) if costs[i] <= costs[i - 1] and costs[i] <= costs[(i + 1) % n]]
        local.sort(key=lambda i: (costs[i], i))
        seeds += [circle_states[i] for i in local[:4]]
        if best is None:
            seeds.append(mirror(circle_states[local[0]]) if local else state.initial(centre)[: state.dim])
        if state.free:  # an unknown path loss: the circle may be far off, add the grid's minima
            seeds += self.grid_seeds(sensors, z, centre, prior)

        # screen every seed with a few iterations, then finish the best three distinct ones
        screened = [self.refine(sensors, z, s, prior, max_iter=4) for s in seeds]
        screened.sort(key=lambda c: c.cost)  # stable: ties keep seed order (deterministic)
        finalists: list[Candidate] = []
        for c in screened:
            if all(np.hypot(*(c.x[:2] - f.x[:2])) > self.merge_distance_m for f in finalists):
                finalists.append(c)
            if len(finalists) == 3:
                break
        refined = [c if c.converged else self.refine(sensors, z, c.x, prior) for c in finalists]
        refined.sort(key=lambda c: c.cost)
        new_best = refined[0]
        return new_best, next((c for c in refined[1:] if self.distinct(new_best, c.x)), None)
