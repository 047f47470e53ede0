"""The asyncio MAVLink client: endpoint + transport, latest values, subscriptions, commands.

- Receive dispatch is synchronous in the transport's callback: bytes -> ``Endpoint`` events ->
  latest-value table, subscriptions. Nothing awaits on the receive path.
- Subscriptions are bounded ``asyncio.Queue`` s with one policy: **drop-oldest** when full, counted
  in ``Subscription.dropped``; ``maxsize=1`` is "newest wins".
- Background tasks (companion HEARTBEAT at 1 Hz while ``healthy()``, link watchdog) run in a
  TaskGroup owned by ``async with Link(...)``; every wait has an ``asyncio.timeout``.
- The autopilot is the one the endpoint identifies (:attr:`Endpoint.autopilot_id`): the HEARTBEAT
  source of ``target_system`` with component ``target_component`` or, failing that, the first of
  that system whose MAV_TYPE is neither GCS nor ONBOARD_CONTROLLER and whose autopilot is not
  MAV_AUTOPILOT_INVALID; the parameter encoding follows the same HEARTBEAT. The first autopilot
  HEARTBEAT makes the link UP; from then on any frame of the autopilot (its system and component,
  any message: LOCAL_POSITION_NED at 20-50 Hz says more than the 1 Hz HEARTBEAT on a lossy radio)
  is a sign of life, and ``link_timeout_s`` (default 3 s) without one makes the link LOST; the
  next HEARTBEAT makes it UP again; each change is published as a :class:`LinkStatus` event.
  Each autopilot HEARTBEAT also tells the transport where the autopilot is (``udpin`` then sends
  only there, following it if its address changes).
- Commands (MAVLink command protocol): COMMAND_LONG resent with an incremented ``confirmation``
  (each resend waiting a little longer) until a matching COMMAND_ACK; MAV_RESULT_IN_PROGRESS
  stops the resending and waits for the final ACK; anything but ACCEPTED raises
  :class:`CommandRejected`, silence :class:`CommandTimeout`.
- Parameters (MAVLink parameter protocol): PARAM_REQUEST_READ / PARAM_SET answered by PARAM_VALUE.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import math
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Generic, TypeVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.errors import CommandRejected, CommandTimeout, LinkLost
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import (
    BeaconMeasurement,
    CommandAck,
    Event,
    Heartbeat,
    ParamValue,
    Setpoint,
)
from companion.mavlink.transport import Transport, TransportSpec, open_transport
from companion.mavlink.wire import command_name, message_id, result_name

log = logging.getLogger(__name__)

E = TypeVar("E")
COMMAND_BACKOFF_MAX = 2.0
"""A command's k-th resend waits timeout_s * min(1 + k / 4, 2) for its ACK."""


class LinkState(enum.StrEnum):
    WAITING = "waiting"  # no autopilot heartbeat yet
    UP = "up"
    LOST = "lost"


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """Published on every link state change; ``time_s`` is the event loop's clock."""

    state: LinkState
    time_s: float
    autopilot_system: int
    autopilot_component: int


class Subscription(Generic[E]):
    """A bounded queue of events, drop-oldest when full (``dropped`` counts the losses)."""

    def __init__(
        self,
        link: Link,
        types: tuple[type[Any], ...],
        maxsize: int,
        predicate: Callable[[Any], bool] | None,
    ) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self._link = link
        self.types = types
        self.predicate = predicate
        self.queue: asyncio.Queue[E] = asyncio.Queue(maxsize)
        self.dropped = 0

    def offer(self, event: E) -> None:
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(event)

    async def get(self, timeout_s: float | None = None) -> E:
        """Next event; TimeoutError after ``timeout_s`` (None = wait forever)."""
        async with asyncio.timeout(timeout_s):
            return await self.queue.get()

    def close(self) -> None:
        self._link._unsubscribe(self)

    def __enter__(self) -> Subscription[E]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __aiter__(self) -> AsyncIterator[E]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[E]:
        while True:
            yield await self.queue.get()


def _always_healthy() -> bool:
    return True


class Link:
    """A MAVLink client. Use as ``async with Link(endpoint, "udpin:0.0.0.0:14540") as link:``."""

    def __init__(
        self,
        endpoint: Endpoint,
        transport: TransportSpec | str,
        *,
        healthy: Callable[[], bool] = _always_healthy,
        heartbeat_period_s: float = 1.0,
        link_timeout_s: float = 3.0,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if heartbeat_period_s <= 0 or link_timeout_s <= 0:
            raise ValueError("heartbeat_period_s and link_timeout_s must be > 0")
        self.endpoint = endpoint
        self._transport_spec = transport
        self._healthy = healthy
        self.heartbeat_period_s = heartbeat_period_s
        self.link_timeout_s = link_timeout_s
        self._clock = clock
        self._transport: Transport | None = None
        self._stack: contextlib.AsyncExitStack | None = None
        self._subs: list[Subscription[Any]] = []
        self._latest: dict[type[Any], Any] = {}
        self._latest_at: dict[type[Any], float] = {}
        self._param_types: dict[str, int] = {}
        self._state = LinkState.WAITING
        self._up = asyncio.Event()
        self.last_heartbeat_s: float | None = None  # event-loop time of the last autopilot HEARTBEAT
        self.last_heard_s: float | None = None  # event-loop time of the last frame from the autopilot
        self.heartbeats_sent = 0

    # ------------------------------------------------------------------ lifecycle

    async def __aenter__(self) -> Link:
        stack = contextlib.AsyncExitStack()
        await stack.__aenter__()
        try:
            self._transport = await open_transport(self._transport_spec, self._on_bytes)
            stack.push_async_callback(self._transport.close)
            group = await stack.enter_async_context(asyncio.TaskGroup())
            tasks = [group.create_task(self._heartbeat_loop()), group.create_task(self._watchdog())]

            def cancel_tasks() -> None:
                for task in tasks:
                    task.cancel()

            stack.callback(cancel_tasks)  # runs first: the group then exits without waiting forever
        except BaseException:
            await stack.aclose()
            raise
        self._stack = stack
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> bool | None:
        stack, self._stack = self._stack, None
        self._transport = None
        if stack is None:
            return None
        return await stack.__aexit__(exc_type, exc, tb)

    @property
    def transport(self) -> Transport:
        if self._transport is None:
            raise RuntimeError("Link is not open: use 'async with Link(...)'")
        return self._transport

    # ------------------------------------------------------------------ state

    @property
    def state(self) -> LinkState:
        return self._state

    @property
    def autopilot(self) -> Heartbeat | None:
        """The last autopilot HEARTBEAT."""
        hb: Heartbeat | None = self._latest.get(Heartbeat)
        return hb

    @property
    def autopilot_id(self) -> tuple[int, int] | None:
        """(system, component) of the autopilot, once its first HEARTBEAT has been seen."""
        return self.endpoint.autopilot_id

    def latest(self, cls: type[E]) -> E | None:
        """The latest event of type ``cls`` from the target system (beacon: from any system)."""
        value: E | None = self._latest.get(cls)
        return value

    def age_s(self, cls: type[Any]) -> float:
        """Seconds (event-loop clock) since the latest ``cls`` event; inf if none yet."""
        at = self._latest_at.get(cls)
        return math.inf if at is None else asyncio.get_running_loop().time() - at

    async def wait_link_up(self, timeout_s: float) -> Heartbeat:
        """Wait for the autopilot's heartbeat; :class:`LinkLost` if none within ``timeout_s``."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._up.wait()
        except TimeoutError:
            raise LinkLost(f"no autopilot HEARTBEAT within {timeout_s:g} s") from None
        hb = self.autopilot
        assert hb is not None  # set together with _up
        return hb

    def subscribe(
        self,
        *types: type[E],
        maxsize: int = 64,
        predicate: Callable[[E], bool] | None = None,
    ) -> Subscription[E]:
        """Queue of events of ``types`` (any source; filter with ``predicate``), drop-oldest."""
        sub: Subscription[E] = Subscription(self, tuple(types), maxsize, predicate)
        self._subs.append(sub)
        return sub

    def _unsubscribe(self, sub: Subscription[Any]) -> None:
        with contextlib.suppress(ValueError):
            self._subs.remove(sub)

    # ------------------------------------------------------------------ receive path

    def _on_bytes(self, data: bytes) -> None:
        heard = self.endpoint.autopilot_frames
        for event in self.endpoint.receive_data(data, self._clock()):
            self._dispatch(event)
        if self.endpoint.autopilot_frames != heard and self._state is LinkState.UP:
            self.last_heard_s = asyncio.get_running_loop().time()

    def quiet_s(self) -> float:
        """Seconds (event-loop clock) since the last frame of the autopilot; inf before any."""
        last = self.last_heard_s
        return math.inf if last is None else asyncio.get_running_loop().time() - last

    def _dispatch(self, event: Event | LinkStatus) -> None:
        now = asyncio.get_running_loop().time()
        if isinstance(event, Heartbeat):
            if self.endpoint.is_autopilot(event):
                if self._transport is not None:
                    self._transport.follow_sender()  # udpin: reply to the autopilot, not to the last sender
                self._store(event, now)
                self.last_heartbeat_s = self.last_heard_s = now
                if self._state is not LinkState.UP:
                    self._set_state(LinkState.UP, now)
        elif isinstance(event, BeaconMeasurement) or (
            not isinstance(event, LinkStatus) and event.system == self.endpoint.target_system
        ):
            self._store(event, now)
        if isinstance(event, ParamValue):
            self._param_types[event.name] = event.type
        for sub in list(self._subs):
            if isinstance(event, sub.types) and (sub.predicate is None or sub.predicate(event)):
                sub.offer(event)

    def _store(self, event: Any, now: float) -> None:
        self._latest[type(event)] = event
        self._latest_at[type(event)] = now

    def _set_state(self, state: LinkState, now: float) -> None:
        log.log(logging.INFO if state is LinkState.UP else logging.WARNING, "link %s", state.value)
        self._state = state
        if state is LinkState.UP:
            self._up.set()
        else:
            self._up.clear()
        system, component = self.endpoint.autopilot_id or (0, 0)
        self._dispatch(LinkStatus(state, now, system, component))

    # ------------------------------------------------------------------ background tasks

    async def _heartbeat_loop(self) -> None:
        """Companion HEARTBEAT every ``heartbeat_period_s`` while the app says it is healthy."""
        while True:
            try:
                healthy = self._healthy()
            except Exception:
                log.exception("healthy() raised; treating the app as unhealthy")
                healthy = False
            if healthy:
                self.send(self.endpoint.heartbeat())
                self.heartbeats_sent += 1
            await asyncio.sleep(self.heartbeat_period_s)

    async def _watchdog(self) -> None:
        """LOST when nothing of the autopilot arrived for ``link_timeout_s``."""
        loop = asyncio.get_running_loop()
        period = min(0.1, self.link_timeout_s / 10)
        while True:
            await asyncio.sleep(period)
            last = self.last_heard_s
            if self._state is LinkState.UP and last is not None and loop.time() - last > self.link_timeout_s:
                self._set_state(LinkState.LOST, loop.time())

    # ------------------------------------------------------------------ sending

    def send(self, data: bytes) -> None:
        """Send already-packed frames."""
        self.transport.send(data)

    def send_setpoint(self, setpoint: Setpoint) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED; the caller's streamer calls this at a fixed rate."""
        self.send(self.endpoint.setpoint_local_ned(setpoint))

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT to the ground station (chunked beyond 50 characters)."""
        for frame in self.endpoint.statustext(severity, text):
            self.send(frame)

    def _ack_matches(self, command: int) -> Callable[[CommandAck], bool]:
        ep = self.endpoint

        def match(ack: CommandAck) -> bool:
            return (
                ack.command == command
                and ack.system == ep.target_system
                and ack.target_system in (0, ep.system_id)
                and ack.target_component in (0, ep.component_id)
            )

        return match

    async def _command_exchange(
        self,
        command: int,
        frame: Callable[[int], bytes],
        timeout_s: float,
        retries: int,
        progress_timeout_s: float,
    ) -> CommandAck:
        name = command_name(command)
        attempts = 1 + retries
        with self.subscribe(CommandAck, maxsize=8, predicate=self._ack_matches(command)) as acks:
            for attempt in range(attempts):
                self.send(frame(attempt))
                try:  # each resend waits a little longer: a slow link's ACK is not outrun by a resend
                    ack = await acks.get(timeout_s * min(1.0 + 0.25 * attempt, COMMAND_BACKOFF_MAX))
                except TimeoutError:
                    log.debug("%s: no ACK (attempt %d/%d)", name, attempt + 1, attempts)
                    continue
                while ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    try:
                        ack = await acks.get(progress_timeout_s)
                    except TimeoutError:
                        raise CommandTimeout(name, attempt + 1, progress_timeout_s) from None
                if ack.result == mavlink.MAV_RESULT_ACCEPTED:
                    return ack
                raise CommandRejected(name, result_name(ack.result))
        raise CommandTimeout(name, attempts, timeout_s)

    async def command(
        self,
        command: int,
        *params: float,
        timeout_s: float = 1.0,
        retries: int = 3,
        progress_timeout_s: float = 10.0,
    ) -> CommandAck:
        """COMMAND_LONG ``command`` with ``params``; sent at most ``1 + retries`` times.

        Returns the ACCEPTED COMMAND_ACK; raises CommandRejected(name, result name) or
        CommandTimeout(name, attempts, timeout_s).
        """
        return await self._command_exchange(
            command,
            lambda attempt: self.endpoint.command_long(command, *params, confirmation=attempt),
            timeout_s, retries, progress_timeout_s,
        )  # fmt: skip

    async def command_int(
        self,
        command: int,
        *,
        frame: int,
        params: tuple[float, ...] = (),
        x: int = 0,
        y: int = 0,
        z: float = 0.0,
        timeout_s: float = 1.0,
        retries: int = 3,
        progress_timeout_s: float = 10.0,
    ) -> CommandAck:
        """COMMAND_INT (no confirmation field: resent unchanged); same results as :meth:`command`."""
        return await self._command_exchange(
            command,
            lambda _attempt: self.endpoint.command_int(command, frame=frame, params=params, x=x, y=y, z=z),
            timeout_s, retries, progress_timeout_s,
        )  # fmt: skip

    async def request_message_interval(
        self, message: int | str, rate_hz: float, *, timeout_s: float = 1.0, retries: int = 3
    ) -> CommandAck:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``rate_hz`` > 0 sets the rate, 0 disables the message."""
        msg_id = message_id(message) if isinstance(message, str) else message
        if not rate_hz >= 0 or math.isinf(rate_hz):
            raise ValueError(f"rate_hz must be finite and >= 0, got {rate_hz!r}")
        interval = self.endpoint.interval_us(1.0 / rate_hz if rate_hz > 0 else -1.0)
        return await self.command(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval, timeout_s=timeout_s, retries=retries
        )

    async def request_message(
        self, message: int | str, *, timeout_s: float = 1.0, retries: int = 3
    ) -> CommandAck:
        """MAV_CMD_REQUEST_MESSAGE: ask for one instance of ``message`` (e.g. HOME_POSITION)."""
        msg_id = message_id(message) if isinstance(message, str) else message
        return await self.command(
            mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id, timeout_s=timeout_s, retries=retries
        )

    # ------------------------------------------------------------------ parameters

    def _param_from_target(self, name: str) -> Callable[[ParamValue], bool]:
        target = self.endpoint.target_system
        return lambda pv: pv.name == name and pv.system == target

    async def get_param(self, name: str, *, timeout_s: float = 1.0, retries: int = 3) -> ParamValue:
        """Read one parameter (PARAM_REQUEST_READ -> PARAM_VALUE); CommandTimeout if unanswered."""
        attempts = 1 + retries
        with self.subscribe(ParamValue, maxsize=4, predicate=self._param_from_target(name)) as values:
            for _ in range(attempts):
                self.send(self.endpoint.param_request_read(name))
                try:
                    return await values.get(timeout_s)
                except TimeoutError:
                    continue
        raise CommandTimeout(f"PARAM_REQUEST_READ {name}", attempts, timeout_s)

    async def set_param(
        self,
        name: str,
        value: float,
        param_type: int | None = None,
        *,
        timeout_s: float = 1.0,
        retries: int = 3,
    ) -> ParamValue:
        """Write one parameter (PARAM_SET -> PARAM_VALUE echo) and check the echoed value.

        ``param_type`` (MAV_PARAM_TYPE) defaults to the type the vehicle last reported for
        ``name`` (read first if unknown). CommandRejected if the vehicle echoes another value.
        """
        if param_type is None:
            param_type = self._param_types.get(name)
            if param_type is None:
                param_type = (await self.get_param(name, timeout_s=timeout_s, retries=retries)).type
        frame = self.endpoint.param_set(name, value, param_type)  # validates before sending
        attempts = 1 + retries
        with self.subscribe(ParamValue, maxsize=4, predicate=self._param_from_target(name)) as values:
            for attempt in range(attempts):
                self.send(frame if attempt == 0 else self.endpoint.param_set(name, value, param_type))
                try:
                    echo = await values.get(timeout_s)
                except TimeoutError:
                    continue
                if not math.isclose(float(echo.value), float(value), rel_tol=1e-6, abs_tol=1e-9):
                    raise CommandRejected(f"PARAM_SET {name}", f"value is {echo.value}", f"wanted {value}")
                return echo
        raise CommandTimeout(f"PARAM_SET {name}", attempts, timeout_s)
