"""Helpers for the mission tests against the fake autopilot: a planner that is never asked,
and a way to write a test as a coroutine run in its own event loop."""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Callable, Coroutine
from typing import Any

from timescale import wall_s

from companion.config import Config
from companion.planning import PlanRequest, PlanResult


class NoPlanner:
    """Stands in for the CasADi planner where a test never plans (the domain is all it needs)."""

    def __init__(self, cfg: Config) -> None:
        a, m = cfg.area, cfg.density.margin_m
        self.domain_n = (a.north_min_m - m, a.north_max_m + m)
        self.domain_e = (a.east_min_m - m, a.east_max_m + m)

    def plan(self, req: PlanRequest) -> PlanResult:
        raise RuntimeError("no plan in these tests")


def in_loop(test: Callable[..., Coroutine[Any, Any, None]]) -> Callable[..., None]:
    """``@in_loop async def test_...``: run in a fresh event loop, ``wall_s(30)`` at most."""

    @functools.wraps(test)
    def run(*args: Any, **kwargs: Any) -> None:
        asyncio.run(asyncio.wait_for(test(*args, **kwargs), timeout=wall_s(30)))

    return run
