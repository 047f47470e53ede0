"""The least-squares estimator's candidate fixes: multi-start, warm refinement, the mirror rival.

Range-only geometry has a mirror ambiguity: a target and its image across the principal axis
of the sensor positions explain a near-straight track almost equally well. The estimator keeps
the best candidate and, while there is one, a *distinct* runner-up. :class:`CandidateSearch`
holds the solve's settings and finds them; it keeps no state between calls (the estimator
passes the current best, runner-up and prior in and stores what comes back).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.estimation.gauss_newton import gauss_newton, total_cost
from companion.estimation.types import FloatArray
from companion.maths.measurement import MeasurementModel, horizontal_range_from_slant

__all__ = ["Candidate", "CandidateSearch", "Prior"]

#: The prior as :func:`gauss_newton` takes it: (Λ, η, c) of cost = xᵀΛx − 2ηᵀx + c.
Prior = tuple[FloatArray, FloatArray, float]


@dataclass(slots=True)
class Candidate:
    """A local minimum of the cost: position, cost, information Jᵀ W J + Λ, solver converged."""

    x: FloatArray
    cost: float
    info: FloatArray
    converged: bool


@dataclass(frozen=True, slots=True, kw_only=True)
class CandidateSearch:
    """Multi-start and warm Gauss–Newton over the working set (see LeastSquaresEstimator's options).

    A runner-up counts only if it is :meth:`distinct` from the best. Seeds of
    :meth:`multistart`: the current best and runner-up, their mirrors across the principal axis
    of the sensor positions, and the lowest local minima among ``circle_samples`` points on the
    horizontal range circle of the closest measurement; each is screened with a few iterations
    and the best three distinct ones are refined.
    """

    model: MeasurementModel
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
            self.model,
            sensors,
            z,
            x0,
            huber_k=self.huber_k,
            prior=prior,
            max_iter=self.max_iter if max_iter is None else max_iter,
        )
        return Candidate(x=r.x, cost=r.cost, info=r.info, converged=r.converged)

    def distinct(self, best: Candidate, other: FloatArray) -> bool:
        """``other`` is a different explanation, not a point of best's own basin.

        Farther than merge_distance_m, and outside best's local confidence region:
        dᵀ I_best d > ambiguity_chi2 (in a quadratic basin that is where Δcost would exceed the
        threshold; a rival with a lower cost there is a second basin, e.g. the mirror image).
        """
        d = other - best.x
        return bool(
            np.hypot(d[0], d[1]) > self.merge_distance_m
            and float(d @ best.info @ d) > self.ambiguity_chi2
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
        mirrored = centre + (2.0 * np.outer(axis, axis) - np.eye(2)) @ (best.x - centre)
        if self.distinct(best, mirrored) and (
            alt is None or not alt.cost - best.cost < self.ambiguity_chi2
        ):
            cost = total_cost(self.model, sensors, z, mirrored, huber_k=self.huber_k, prior=prior)
            if cost - best.cost < self.ambiguity_chi2:
                return Candidate(x=mirrored, cost=cost, info=best.info, converged=False)
        return alt

    def circle_points(self, sensors: FloatArray, z: FloatArray) -> FloatArray:
        """Seeds on the horizontal range circle of the closest measurement."""
        k = int(np.argmin(z)) if self.model.kind == "range" else int(np.argmax(z))
        radius = horizontal_range_from_slant(self.model.to_range(float(z[k])), sensors[k, 2])
        ang = 2.0 * math.pi * np.arange(self.circle_samples) / self.circle_samples
        pts = sensors[k, :2][None, :] + radius * np.stack((np.cos(ang), np.sin(ang)), axis=1)
        return np.asarray(pts, dtype=np.float64)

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

        def mirror(x: FloatArray) -> FloatArray:
            return np.asarray(centre + reflect @ (x - centre), dtype=np.float64)

        seeds: list[FloatArray] = []
        for cand in (best, alt):
            if cand is not None:
                seeds += [cand.x, mirror(cand.x)]
        circle = self.circle_points(sensors, z)
        costs = np.array(
            [total_cost(self.model, sensors, z, p, huber_k=self.huber_k, prior=prior) for p in circle]
        )
        # the best few circle seeds that are local minima along the circle
        n = len(circle)
        local = [i for i in range(n) if costs[i] <= costs[i - 1] and costs[i] <= costs[(i + 1) % n]]
        local.sort(key=lambda i: (costs[i], i))
        seeds += [circle[i] for i in local[:4]]
        if best is None:
            seeds.append(mirror(circle[local[0]]) if local else centre)

        # screen every seed with a few iterations, then finish the best three distinct ones
        screened = [self.refine(sensors, z, s, prior, max_iter=4) for s in seeds]
        screened.sort(key=lambda c: c.cost)  # stable: ties keep seed order (deterministic)
        finalists: list[Candidate] = []
        for c in screened:
            if all(np.hypot(*(c.x - f.x)) > self.merge_distance_m for f in finalists):
                finalists.append(c)
            if len(finalists) == 3:
                break
        refined = [c if c.converged else self.refine(sensors, z, c.x, prior) for c in finalists]
        refined.sort(key=lambda c: c.cost)
        new_best = refined[0]
        return new_best, next((c for c in refined[1:] if self.distinct(new_best, c.x)), None)
