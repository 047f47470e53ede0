"""What one replan takes and gives: :class:`PlanRequest` in, :class:`PlanResult` out."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from companion.maths.bernstein import FloatArray
from companion.maths.trajectory import Trajectory

__all__ = ["PlanRequest", "PlanResult"]


@dataclass(frozen=True, slots=True)
class PlanRequest:
    """Everything one replan depends on, in local NED metres and seconds."""

    t_start_s: float
    position_ne_m: FloatArray
    velocity_ne_m_s: FloatArray
    estimate_ne_m: FloatArray
    information: FloatArray  # 2x2 information matrix of the current estimate (inverse cov)
    sigma_est_m: float
    density_params: FloatArray  # (2, max_order) elevated PDF control points
    altitude_m: float  # the commanded altitude at t_start_s (the plan starts there)
    previous: Trajectory | None = None
    # fly to ``estimate_ne_m`` only (no FIM/density terms): the first leg, the finish (the
    # estimate is precise enough, only arriving is missing) and the final move
    explore: bool = False
    measurement_sigma: float | None = None  # noise of the measurements (m or dB); None: config
    alternative_ne: FloatArray | None = None  # mirror candidate of an ambiguous estimate
    # first leg only: two points the leg should tell apart (rows), e.g. the two abeam points of
    # the range circle, which a straight leg cannot; None: a leg that only flies on
    explore_pair_ne: FloatArray | None = None
    # with the path loss estimated (RSS, P0 and/or n unknown): the estimate's full information
    # over [north, east, P0?, n?] and its path-loss exponent; None: the position's only and the
    # configured exponent
    full_information: FloatArray | None = None
    path_loss_exponent: float | None = None
    # several beacons, joint planning (the joint NLP; all None: the one-beacon problem): the
    # beacon after this plan's (the next of the tour), and the other unlocalized beacons'
    # estimates (N, 2), information matrices (N, 2, 2) and weights (N,) of their information term
    next_ne_m: FloatArray | None = None
    others_ne_m: FloatArray | None = None
    others_information: FloatArray | None = None
    others_weight: FloatArray | None = None

    @property
    def joint(self) -> bool:
        """The request is for the joint NLP: a next beacon, or another beacon's information, to plan for."""
        w = self.others_weight
        return self.next_ne_m is not None or (w is not None and bool(np.any(np.asarray(w) > 0.0)))


@dataclass(frozen=True, slots=True)
class PlanResult:
    """One replan's outcome: the trajectory to fly (the solution, or a fallback when ``ok`` is
    False), Ipopt's status, wall time and iterations, the cost and each cost term's value."""

    trajectory: Trajectory
    ok: bool
    status: str
    solve_time_s: float
    iterations: int
    cost: float
    fallback: str = ""  # "", "previous" or "brake"
    terms: dict[str, float] = field(default_factory=dict)

