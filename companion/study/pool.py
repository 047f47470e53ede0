"""Where a batch runs: this process, a local process pool, or a Dask cluster, behind one interface.

Each is a :class:`concurrent.futures.Executor` (:func:`open_executor`): this process
(:class:`InlineExecutor`, one worker), a :class:`~concurrent.futures.ProcessPoolExecutor` of
``workers`` processes, or the executor of a ``distributed.Client`` (``Client.get_executor()``),
connected to a scheduler (``tcp://HOST:8786``) or to a ``LocalCluster`` of N worker processes
that it starts (``local:N``). The batch engine submits to it and collects with
:func:`completed`, the same code whatever runs the tasks.

dask is imported only when a scheduler is asked for; without it, :class:`ClusterUnavailable`
says how to install it. Local workers use the ``spawn`` start method: CasADi does not promise
to survive ``fork``.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import multiprocessing
import re
import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar

from companion.errors import CompanionError

log = logging.getLogger(__name__)

T = TypeVar("T")

CLUSTER_EXTRA = "pip install 'beacon-search[cluster]'"
_LOCAL = re.compile(r"local:(\d+)")
_ADDRESS = re.compile(r"[a-z][a-z0-9+.-]*://\S+")


class ClusterUnavailable(CompanionError):
    """A Dask scheduler was asked for but ``distributed`` is not installed, or it cannot be reached."""


@dataclass(frozen=True, slots=True)
class Where:
    """Where a batch runs: ``workers`` local processes (1: this process), or a Dask ``scheduler``."""

    workers: int = 1
    scheduler: str | None = None  # "local:N" or a scheduler address (tcp://HOST:8786)

    @property
    def local_cluster(self) -> int | None:
        """N of ``local:N``, else None."""
        m = _LOCAL.fullmatch(self.scheduler or "")
        return int(m.group(1)) if m else None

    def describe(self) -> str:
        if self.scheduler is not None:
            n = self.local_cluster
            if n is not None:
                return f"a Dask LocalCluster of {n} worker(s)"
            return f"the Dask scheduler {self.scheduler}"
        return "this process" if self.workers == 1 else f"a pool of {self.workers} local processes"


def parse_where(workers: int | None, scheduler: str | None, default_workers: int) -> Where:
    """``--workers`` and ``--scheduler`` as a :class:`Where`; :class:`ValueError` saying what is wrong."""
    if scheduler is None:
        w = default_workers if workers is None else workers
        if w < 1:
            raise ValueError(f"--workers must be >= 1, got {w}")
        return Where(workers=w)
    if workers is not None:
        raise ValueError("--workers is for the local pool; with --scheduler the cluster's workers run "
                         "the batch (local:N starts N)")
    m = _LOCAL.fullmatch(scheduler)
    if m is not None:
        if int(m.group(1)) < 1:
            raise ValueError(f"--scheduler local:N needs N >= 1, got {scheduler!r}")
        return Where(workers=int(m.group(1)), scheduler=scheduler)
    if _ADDRESS.fullmatch(scheduler) is None:
        raise ValueError(f"--scheduler must be local:N or a scheduler address such as tcp://HOST:8786, "
                         f"got {scheduler!r}")
    return Where(workers=0, scheduler=scheduler)


class InlineExecutor(cf.Executor):
    """Runs each task in this process when it is submitted: the executor of one worker."""

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> cf.Future[T]:
        fut: cf.Future[T] = cf.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except Exception as exc:  # the task's error belongs to its future, as on a pool
            fut.set_exception(exc)
        return fut


@dataclass(frozen=True, slots=True)
class Opened:
    """An open executor, how many tasks it runs at once, and how many to keep submitted."""

    executor: cf.Executor
    slots: int
    window: int | None  # None: submit everything at once


def _ignore_sigint() -> None:
    """In a local worker: Ctrl-C is the batch's to handle. A terminal sends SIGINT to the whole
    process group; this process stops the workers itself, without a traceback from each."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored while local worker processes start, so that they inherit ignoring it
    (see :func:`_ignore_sigint`); a Ctrl-C in that second is lost, the next one is not."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError as exc:
        raise ClusterUnavailable("--scheduler needs dask.distributed, which is not installed: "
                                 f"{CLUSTER_EXTRA}") from exc
    return distributed


@contextlib.contextmanager
def _quiet_dask() -> Iterator[None]:
    """distributed's own logging kept out of a batch's stderr unless this process logs at INFO or
    below: a LocalCluster's scheduler runs in this process and logs its every step at INFO, and a
    client logs tracebacks as it closes or loses its scheduler. What the batch needs to say (a
    lost scheduler, a task given up on) it says itself, in one line."""
    if logging.getLogger().getEffectiveLevel() < logging.WARNING:
        yield
        return
    names = ["distributed", *(n for n in logging.root.manager.loggerDict if n.startswith("distributed."))]
    loggers = [logging.getLogger(n) for n in names]  # distributed's config sets some levels of its own
    before = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for lg, level in zip(loggers, before, strict=True):
            lg.setLevel(level)


@contextlib.contextmanager
def open_executor(where: Where, *, mp_context: str = "spawn") -> Iterator[Opened]:
    """An executor for ``where``, shut down on exit (pending tasks cancelled if the exit is an error)."""
    if where.scheduler is None:
        if where.workers == 1:
            yield Opened(InlineExecutor(), 1, 1)  # one at a time: each result is handled as it comes
            return
        pool = cf.ProcessPoolExecutor(max_workers=where.workers, initializer=_ignore_sigint,
                                      mp_context=multiprocessing.get_context(mp_context))
        try:
            yield Opened(pool, where.workers, None)
        except BaseException:
            # Interrupted or stopped: the runs in flight are lost anyway, so the workers (which
            # ignore SIGINT) are ended now rather than waited for.
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
        return
    distributed = _import_distributed()
    import dask.config as dask_config  # present wherever distributed is
    with contextlib.ExitStack() as stack:
        stack.enter_context(_quiet_dask())
        n_local = where.local_cluster
        if n_local is not None:
            # The workers' statistical profiler (a thread taking the GIL every 10 ms to walk the
            # stack, for the dashboard's profile page) slowed each mission by about a fifth on
            # this 2-core machine; a batch has no use for it, so the clusters started here run
            # without it. A cluster of the user's own keeps its own configuration.
            stack.enter_context(dask_config.set({"distributed.worker.profile.enabled": False}))
            with _sigint_ignored():  # the nannies and their workers inherit it
                cluster = stack.enter_context(distributed.LocalCluster(
                    n_workers=n_local, threads_per_worker=1, processes=True, dashboard_address=":0",
                    silence_logs=logging.ERROR))  # ":0": any free port, never one another cluster holds
            client = stack.enter_context(distributed.Client(cluster))
        else:
            try:
                client = stack.enter_context(distributed.Client(where.scheduler, timeout="20s"))
            except OSError as exc:
                raise ClusterUnavailable(f"cannot reach the Dask scheduler {where.scheduler}: {exc}") from exc
        slots = sum(client.nthreads().values())
        log.info("Dask: scheduler %s, %d worker thread(s)", client.scheduler.address, slots)
        executor = client.get_executor(pure=False)  # tasks start in the order they are submitted
        try:
            yield Opened(executor, slots, None)
        except BaseException:
            executor.shutdown(wait=False)
            raise
        executor.shutdown(wait=True)


def completed(executor: cf.Executor, fn: Callable[..., Any], items: Iterable[T],
              args: Callable[[T], tuple[Any, ...]], *,
              window: int | None) -> Iterator[tuple[T, cf.Future[Any]]]:
    """Submit ``fn(*args(item))`` for each item, at most ``window`` pending at once (None: all), and
    yield ``(item, future)`` as each finishes. Closing the generator cancels what has not started."""
    it = iter(items)
    pending: dict[cf.Future[Any], T] = {}

    def fill() -> None:
        while window is None or len(pending) < window:
            item = next(it, _END)
            if item is _END:
                return
            pending[executor.submit(fn, *args(item))] = item

    try:
        fill()
        while pending:
            done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            for fut in done:
                yield pending.pop(fut), fut
            fill()
    finally:
        for fut in pending:
            fut.cancel()


_END: Any = object()
