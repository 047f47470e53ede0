"""A tiny fake autopilot on a real UDP socket, written with pymavlink only (not our endpoint).

It sends HEARTBEAT every ``period_s`` while ``heartbeat_on``; answers COMMAND_LONG from a script
(``replies[command]``: one entry per attempt, ``None`` = stay silent, or a list of MAV_RESULTs sent
in order, e.g. ``[IN_PROGRESS, ACCEPTED]``); serves PARAM_REQUEST_READ / PARAM_SET from
``params``; applies DO_SET_MODE / ARM so HEARTBEAT reflects them. It records what it received.
``connected()`` opens a Link to it.
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any, cast

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from timescale import wall_s

from companion.mavlink.endpoint import Endpoint
from companion.mavlink.link import Link

Reply = list[int] | int | None


@dataclass
class FakeParam:
    value: float
    type: int = mavlink.MAV_PARAM_TYPE_REAL32


@dataclass
class FakeAutopilot(asyncio.DatagramProtocol):
    autopilot: int = mavlink.MAV_AUTOPILOT_PX4
    period_s: float = 0.05
    heartbeat_on: bool = True
    custom_mode: int = 0
    armed: bool = False
    params: dict[str, FakeParam] = field(default_factory=dict)
    replies: dict[int, list[Reply]] = field(default_factory=dict)
    accept_unscripted: bool = True
    mode_switch_delay_beats: int = 0
    reject_param_values: dict[str, float] = field(default_factory=dict)
    received: list[Any] = field(default_factory=list)
    ack_lost: set[int] = field(default_factory=set)  # commands carried out whose ACKs never come

    def __post_init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.transport: asyncio.DatagramTransport | None = None
        self.peer: Any = None
        self._pending_mode: tuple[int, int] | None = None
        self._task: asyncio.Task[None] | None = None
        self.extra_outgoing: list[mavlink.MAVLink_message] = []
        self._arrived = asyncio.Event()

    # -- plumbing
    async def start(self) -> int:
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", 0))
        self._task = loop.create_task(self._beat())
        assert self.transport is not None
        return int(self.transport.get_extra_info("sockname")[1])

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self.transport is not None:
            self.transport.close()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def send(self, msg: mavlink.MAVLink_message) -> None:
        raw = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.transport is not None and self.peer is not None:
            self.transport.sendto(raw, self.peer)

    async def _beat(self) -> None:
        while True:
            if self.heartbeat_on:
                if self._pending_mode is not None:
                    beats, mode = self._pending_mode
                    self._pending_mode = (beats - 1, mode) if beats > 0 else None
                    if beats <= 0:
                        self.custom_mode = mode
                base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
                )
                self.send(self.mav.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR, self.autopilot, base, self.custom_mode, 4
                ))  # fmt: skip
                for msg in self.extra_outgoing:
                    self.send(msg)
            await asyncio.sleep(self.period_s)

    # -- behaviour
    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.peer = addr
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                continue
            self.received.append(msg)
            self._arrived.set()
            handler = getattr(self, f"_on_{msg.get_type().lower()}", None)
            if handler is not None:
                handler(msg)

    def received_of(self, type_name: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == type_name]

    async def wait_received(self, type_name: str, count: int = 1, timeout_s: float = 5.0) -> None:
        """Wait (woken by each arrival) until ``count`` messages of ``type_name`` were received."""
        async with asyncio.timeout(timeout_s):
            while len(self.received_of(type_name)) < count:
                self._arrived.clear()
                await self._arrived.wait()

    def _ack(self, command: int, result: int) -> None:
        self.send(self.mav.command_ack_encode(command, result, 0, 0, 1, 191))

    def _on_command_long(self, msg: Any) -> None:
        script = self.replies.get(msg.command)
        if script:
            reply = script.pop(0)
        else:
            reply = mavlink.MAV_RESULT_ACCEPTED if self.accept_unscripted else None
        if reply is None:
            return
        results = reply if isinstance(reply, list) else [reply]
        if results[-1] == mavlink.MAV_RESULT_ACCEPTED:
            self._apply(msg)
        if msg.command in self.ack_lost:
            return
        for result in results:
            self._ack(msg.command, result)

    def _apply(self, msg: Any) -> None:
        if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            if self.autopilot == mavlink.MAV_AUTOPILOT_PX4:
                mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
            else:
                mode = int(msg.param2)
            self._pending_mode = (self.mode_switch_delay_beats, mode)
        elif msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1.0

    def _on_set_mode(self, msg: Any) -> None:
        self.custom_mode = msg.custom_mode

    def _wire(self, name: str) -> tuple[float, int]:
        p = self.params[name]
        value = p.value
        if p.type != mavlink.MAV_PARAM_TYPE_REAL32 and self.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            value = struct.unpack("<f", struct.pack("<i", int(p.value)))[0]  # PX4: bytewise
        return value, p.type

    def _send_param(self, name: str) -> None:
        value, ptype = self._wire(name)
        index = sorted(self.params).index(name)
        self.send(self.mav.param_value_encode(name.encode(), value, ptype, len(self.params), index))

    def _on_param_request_read(self, msg: Any) -> None:
        if msg.param_id in self.params:
            self._send_param(msg.param_id)

    def _on_param_set(self, msg: Any) -> None:
        name = msg.param_id
        if name not in self.params:
            return
        p = self.params[name]
        value = msg.param_value
        if p.type != mavlink.MAV_PARAM_TYPE_REAL32 and self.autopilot == mavlink.MAV_AUTOPILOT_PX4:
            value = struct.unpack("<i", struct.pack("<f", value))[0]
        if name not in self.reject_param_values:
            p.value = value
        else:
            p.value = self.reject_param_values[name]
        self._send_param(name)


T = wall_s(0.05)  # the one time unit of these tests (tests/timescale.py scales it)
WAIT_S = 100 * T  # generous bound on anything that should happen "soon"


@contextlib.asynccontextmanager
async def connected(fake: FakeAutopilot, **kwargs: Any) -> AsyncIterator[Link]:
    port = await fake.start()
    try:
        opts: dict[str, Any] = {"heartbeat_period_s": T, "link_timeout_s": 6 * T, **kwargs}
        async with Link(Endpoint(), f"udpout:127.0.0.1:{port}", **opts) as link:
            await link.wait_link_up(WAIT_S)
            yield link
    finally:
        await fake.stop()
