"""The estimates the target density is built from."""

from __future__ import annotations

from collections import deque

import numpy as np

from companion.config import Config
from companion.estimation import Estimate
from companion.maths import density
from companion.search.termination import is_first_fix


class DensityHistory:
    """The estimates the density is built from (all of them, or a recent window)."""

    def __init__(self, cfg: Config, domain_n: tuple[float, float], domain_e: tuple[float, float]) -> None:
        self.cfg = cfg
        self.domain_n = domain_n
        self.domain_e = domain_e
        w = cfg.density.window
        # bounded when a window is configured (a long flight keeps only what the density uses)
        self._est: deque[tuple[float, float]] = deque(maxlen=w if w > 0 else None)

    def add(self, est: Estimate) -> None:
        """Add an estimate; a first fix (the centre of a range circle, not a position of the
        target) is skipped, so that hovering or climbing in place leaves no bump at the vehicle."""
        if is_first_fix(est):
            return
        self._est.append((est.north_m, est.east_m))

    def __len__(self) -> int:
        return len(self._est)

    def density(self) -> density.Density2D:
        if not self._est:
            return density.uniform_density(self.domain_n, self.domain_e)
        arr = np.array(self._est)
        return density.estimate_density(arr, self.domain_n, self.domain_e, self.cfg.density.max_order)
