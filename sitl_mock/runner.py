"""Run a Simulation against real sockets in simulated time (real time x speedup).

In-process, from async code:

    async with MockSitl(MockConfig(flavour=Flavour.PX4), "udpout:127.0.0.1:14540") as sitl:
        ...                         # sitl.stats(), sitl.autopilot, sitl.local_address

From sync code (e.g. a pymavlink test), the same in a background thread:

    with MockSitlThread(config, "tcpin:127.0.0.1:0") as sitl:
        port = sitl.local_address[1]
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import Hashable
from dataclasses import replace
from types import TracebackType

from sitl_mock.autopilot import MockAutopilot
from sitl_mock.config import MockConfig
from sitl_mock.sim import Simulation
from sitl_mock.stats import MockStats
from sitl_mock.transport import Transport, parse_url

log = logging.getLogger(__name__)

MIN_TICK_REAL_S = 0.002


class SimClock:
    """Simulated seconds since start = real monotonic seconds x speedup."""

    def __init__(self, speedup: float = 1.0) -> None:
        self.speedup = speedup
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup


class MockSitl:
    """The mock autopilot and beacon on one MAVLink link, as an async context manager."""

    def __init__(self, config: MockConfig, url: str) -> None:
        if config.signing is not None and config.signing.base_unix_s is None:
            # signing timestamps are wall-clock based: the one clock read of the sans-I/O core
            config = replace(config, signing=replace(config.signing, base_unix_s=time.time()))
        self.config = config
        self.sim = Simulation(config)
        self._transport = Transport(parse_url(url), self._on_data)
        self._clock = SimClock(config.speedup)
        self._task: asyncio.Task[None] | None = None
        self._lock = threading.Lock()  # stats() may be read from another thread

    @property
    def autopilot(self) -> MockAutopilot:
        return self.sim.autopilot

    @property
    def local_address(self) -> tuple[str, int]:
        return self._transport.local_address

    @property
    def sim_time_s(self) -> float:
        return self.sim.t_s

    def stats(self) -> MockStats:
        with self._lock:
            return self.sim.stats()

    def _on_data(self, data: bytes, channel: Hashable) -> None:
        try:
            with self._lock:
                self.sim.receive_data(data, self._clock.now(), channel)
                frames = self.sim.data_to_send()
        except Exception:  # the autopilot catches per message; this is the last line
            log.exception("sitl_mock: input from %r dropped", channel)
            return
        self._transport.send(frames)

    async def start(self) -> None:
        await self._transport.start()
        self._clock = SimClock(self.config.speedup)
        self._task = asyncio.create_task(self._run(), name="sitl-mock")
        log.info("sitl_mock %s on %s (local %s:%d), speedup %g", self.config.flavour.value,
                 self._transport.endpoint.kind, *self.local_address, self.config.speedup)

    async def _run(self) -> None:
        tick = max(MIN_TICK_REAL_S, 1.0 / (self.config.physics_hz * self.config.speedup))
        failed = False
        while True:
            try:
                with self._lock:
                    self.sim.advance(self._clock.now())
                    frames = self.sim.data_to_send()
            except Exception:  # keep simulating: a dead task would silence the vehicle
                log.log(logging.DEBUG if failed else logging.ERROR,
                        "sitl_mock: simulation step failed", exc_info=True)
                failed, frames = True, []
            self._transport.send(frames)
            await asyncio.sleep(tick)

    async def wait_sim_time(self, t_s: float) -> None:
        """Sleep until the simulation has reached t_s (simulated seconds)."""
        remaining_s = (t_s - self.sim.t_s) / self.config.speedup
        if remaining_s > 0:
            await asyncio.sleep(remaining_s)
        # the stepping task may lag a tick behind the clock
        while self.sim.t_s < t_s:  # noqa: ASYNC110
            await asyncio.sleep(MIN_TICK_REAL_S)

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            except Exception:  # the task died earlier: report it, still close the sockets
                log.exception("sitl_mock: simulation task had failed")
            self._task = None
        await self._transport.close()

    async def __aenter__(self) -> MockSitl:
        await self.start()
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None,
                        exc: BaseException | None, tb: TracebackType | None) -> None:
        await self.stop()


class MockSitlThread:
    """MockSitl on its own event loop in a daemon thread, for synchronous clients."""

    def __init__(self, config: MockConfig, url: str) -> None:
        self.config = config
        self.url = url
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._sitl: MockSitl | None = None
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None

    @property
    def sitl(self) -> MockSitl:
        if self._sitl is None:
            raise RuntimeError("MockSitlThread is not running")
        return self._sitl

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sitl.local_address

    def stats(self) -> MockStats:
        return self.sitl.stats()

    def _main(self) -> None:
        async def run() -> None:
            self._stop = asyncio.Event()
            try:
                async with MockSitl(self.config, self.url) as sitl:
                    self._sitl = sitl
                    self._loop = asyncio.get_running_loop()
                    self._ready.set()
                    await self._stop.wait()
            except BaseException as exc:  # reported to the starting thread
                self._error = exc
                self._ready.set()
                raise

        with contextlib.suppress(BaseException):
            asyncio.run(run())

    def start(self, timeout_s: float = 5.0) -> None:
        self._thread = threading.Thread(target=self._main, name="sitl-mock", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise TimeoutError("sitl_mock did not start")
        if self._error is not None:
            raise RuntimeError("sitl_mock failed to start") from self._error

    def wait_sim_time(self, t_s: float, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.sitl.sim_time_s < t_s:
            if time.monotonic() > deadline:
                raise TimeoutError(f"simulation did not reach t={t_s}")
            time.sleep(0.005)

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(5.0)

    def __enter__(self) -> MockSitlThread:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None,
                 exc: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()
