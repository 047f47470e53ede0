"""A real :class:`Mission` that never runs, for the operator page's tests (tests/test_web.py,
tests/test_web_browser.py): a stub planner and a fake clock; the tests put a track and beacon
readings into it the way its tasks would."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from companion.app.mission import Mission
from companion.config import Config, replace_path
from companion.config.loader import load_config
from companion.mavlink.events import BeaconMeasurement
from companion.search.tracking import TrackPoint

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TARGET = (-12.0, 7.0)
ALT = 10.0


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def make_mission(tmp_path: Path, cfg: Config | None = None) -> tuple[Mission, Clock]:
    """A mission of ``cfg`` (default: configs/default.yaml with one obstacle) on a fake clock."""
    cfg = cfg or replace_path(load_config(CONFIGS / "default.yaml"), "area.obstacles",
                              [{"north_m": 5.0, "east_m": -5.0, "radius_m": 2.0}])
    a, m = cfg.area, cfg.density.margin_m
    planner = SimpleNamespace(domain_n=(a.north_min_m - m, a.north_max_m + m),
                              domain_e=(a.east_min_m - m, a.east_max_m + m))
    clock = Clock()
    mission = Mission(cfg, log_dir=tmp_path / "logs", clock=clock, planner=planner)  # type: ignore[arg-type]
    return mission, clock


def fly_a_circle(mission: Mission, clock: Clock, n: int = 60, seed: int = 3,
                 targets: tuple[tuple[float, float], ...] = (TARGET,)) -> None:
    """What the position and beacon tasks would do: a circle of radius 15 m at 2 Hz, each step a
    range (noise 0.3 m) from every target (beacon ids 0, 1, ...)."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        clock.t += 0.5
        t = mission.now()
        a = 2 * math.pi * k / 40
        pn, pe = 15 * math.cos(a), 15 * math.sin(a)
        mission.search.add_position(TrackPoint(t, pn, pe, -ALT, -math.sin(a), math.cos(a), 0.0))
        mission.path.append((t, pn, pe))
        for i, (tn, te) in enumerate(targets):
            r = math.sqrt((pn - tn) ** 2 + (pe - te) ** 2 + ALT**2) + rng.normal(0, 0.3)
            mission._on_measurement(BeaconMeasurement(system=1, component=158, received_s=clock.t,
                                                      kind="range", value=float(r), time_boot_s=t,
                                                      beacon_id=i))
