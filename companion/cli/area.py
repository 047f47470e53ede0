"""Where the search may fly: a true target or an estimate outside the configured area is said to be."""

from __future__ import annotations

import sys

from companion.config import Config

__all__ = ["outside_area", "warn_target_outside"]


def outside_area(cfg: Config, north_m: float, east_m: float) -> str | None:
    """Why (north_m, east_m) is outside the configured search area, or None if it is inside."""
    a = cfg.area
    if a.north_min_m <= north_m <= a.north_max_m and a.east_min_m <= east_m <= a.east_max_m:
        return None
    return (f"outside the search area (north {a.north_min_m:g} to {a.north_max_m:g} m, "
            f"east {a.east_min_m:g} to {a.east_max_m:g} m: area in the config)")


def warn_target_outside(cfg: Config, target: tuple[float, float]) -> None:
    """A warning line before the run when the true target is where the vehicle may not fly."""
    why = outside_area(cfg, *target)
    if why is not None:
        print(f"companion: warning: the target ({target[0]:g}, {target[1]:g}) m is {why}; the vehicle "
              "stays inside it, so expect the search to run to t_max", file=sys.stderr)
