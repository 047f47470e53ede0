"""Run a batch of independent tasks in this process or on a local process pool.

:func:`run_tasks` knows nothing of what a task is: it takes the tasks and a callable that runs
one, and returns the results in task order, whatever the number of workers and whatever order
they finish in. The callable is sent to each worker process once, when the worker starts, and
kept there for the worker's lifetime, so it may hold state that is costly to build and worth
reusing across tasks (a built NLP, say); it must then give the same result for a task whatever
it ran before, or the results would depend on how tasks were spread over workers.

Workers use the ``spawn`` start method by default: CasADi does not promise to survive ``fork``.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
from collections.abc import Callable, Sequence
from typing import Any, TypeVar, cast

T = TypeVar("T")
R = TypeVar("R")

_RUN_ONE: Callable[[Any], Any] | None = None
"""The callable of this worker process, set by :func:`_init_worker` (the pool's initializer)."""


def _init_worker(run_one: Callable[[Any], Any]) -> None:
    global _RUN_ONE  # noqa: PLW0603 - per-process state of a pool worker, set once by the initializer
    _RUN_ONE = run_one


def _run_in_worker(task: Any) -> Any:
    if _RUN_ONE is None:  # pragma: no cover - the initializer always runs first
        raise RuntimeError("worker not initialised")
    return _RUN_ONE(task)


def run_tasks(tasks: Sequence[T], run_one: Callable[[T], R], *, workers: int,
              mp_context: str = "spawn", start_order: Callable[[T], Any] | None = None,
              on_result: Callable[[R], None] | None = None) -> list[R]:
    """``[run_one(t) for t in tasks]``, on ``workers`` processes if more than one.

    ``run_one`` must be picklable when ``workers > 1`` (a module-level function, or an instance
    of a module-level class). ``start_order`` is a sort key for the order in which the pool
    starts tasks (e.g. longest first, so that no worker idles at the end); in this process
    tasks run in their given order. ``on_result`` is called in this process with each result
    as it arrives (in completion order), e.g. for a progress bar. The first task that raises
    cancels the tasks not yet started and its exception propagates.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    results: list[R | None] = [None] * len(tasks)
    if workers == 1:
        for i, task in enumerate(tasks):
            results[i] = r = run_one(task)
            if on_result is not None:
                on_result(r)
        return cast("list[R]", results)  # every slot is filled
    order = list(range(len(tasks)))
    if start_order is not None:
        order.sort(key=lambda i: start_order(tasks[i]))
    ctx = multiprocessing.get_context(mp_context)
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                initargs=(run_one,)) as pool:
        futures = {pool.submit(_run_in_worker, tasks[i]): i for i in order}
        try:
            for fut in cf.as_completed(futures):
                results[futures[fut]] = r = fut.result()
                if on_result is not None:
                    on_result(r)
        except BaseException:
            for f in futures:
                f.cancel()
            raise
    return cast("list[R]", results)  # every slot is filled
