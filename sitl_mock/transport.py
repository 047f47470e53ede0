"""Thin asyncio adapters that move bytes between sockets and the sans-I/O simulation.

URL forms follow pymavlink: `udpout:HOST:PORT` (send to a listener, as PX4 SITL does to 14540),
`udpin:HOST:PORT` (listen; reply to every peer heard), `tcpin:HOST:PORT` (TCP server, as
ArduPilot SITL on 5760; every client gets every frame), `tcp:HOST:PORT` (connect out).
Port 0 binds an ephemeral port; `local_address` tells which.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import cast

log = logging.getLogger(__name__)

OnData = Callable[[bytes, Hashable], None]
KINDS = ("udpout", "udpin", "tcpin", "tcp")


@dataclass(frozen=True, slots=True)
class Endpoint:
    kind: str
    host: str
    port: int


def parse_url(url: str) -> Endpoint:
    """Parse `kind:host:port` (also accepts `kind://host:port`)."""
    text = url.strip().replace("://", ":")
    parts = text.split(":")
    if len(parts) != 3 or parts[0] not in KINDS:
        raise ValueError(f"connection URL {url!r} must be one of "
                         f"{', '.join(k + ':HOST:PORT' for k in KINDS)}")
    try:
        port = int(parts[2])
    except ValueError:
        raise ValueError(f"connection URL {url!r}: port must be an integer") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"connection URL {url!r}: port out of range")
    host = parts[1] or "0.0.0.0"
    return Endpoint(parts[0], host, port)


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, on_data: OnData) -> None:
        self.on_data = on_data
        self.peers: dict[tuple[str, int], None] = {}
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.peers.setdefault(addr, None)
        try:
            self.on_data(data, addr)
        except Exception:
            log.exception("udp datagram from %s dropped", addr)

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        log.debug("udp error: %s", exc)


class Transport:
    """Owns the socket(s); `send` never blocks (frames to a slow TCP peer are buffered)."""

    def __init__(self, endpoint: Endpoint, on_data: OnData) -> None:
        self.endpoint = endpoint
        self._on_data = on_data
        self._udp: _Udp | None = None
        self._server: asyncio.Server | None = None
        self._writers: dict[int, asyncio.StreamWriter] = {}
        self._tasks: set[asyncio.Task[None]] = set()
        self.local_address: tuple[str, int] = (endpoint.host, endpoint.port)

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        if ep.kind == "udpout":
            _, proto = await loop.create_datagram_endpoint(
                lambda: _Udp(self._on_data), remote_addr=(ep.host, ep.port))
            self._udp = proto
        elif ep.kind == "udpin":
            _, proto = await loop.create_datagram_endpoint(
                lambda: _Udp(self._on_data), local_addr=(ep.host, ep.port))
            self._udp = proto
        elif ep.kind == "tcpin":
            self._server = await asyncio.start_server(self._serve, ep.host, ep.port)
            sock = self._server.sockets[0]
            self.local_address = sock.getsockname()[:2]
            return
        else:
            task = asyncio.create_task(self._connect_loop())
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)
            return
        assert self._udp is not None and self._udp.transport is not None
        self.local_address = self._udp.transport.get_extra_info("sockname")[:2]

    def send(self, frames: list[bytes]) -> None:
        if not frames:
            return
        if self._udp is not None and self._udp.transport is not None:
            tr = self._udp.transport
            if self.endpoint.kind == "udpout":
                for f in frames:
                    tr.sendto(f)
            else:
                for addr in list(self._udp.peers):
                    for f in frames:
                        tr.sendto(f, addr)
            return
        data = b"".join(frames)
        for w in list(self._writers.values()):
            if not w.is_closing():
                w.write(data)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        key = id(writer)
        self._writers[key] = writer
        log.info("tcp client %s connected", writer.get_extra_info("peername"))
        try:
            while data := await reader.read(65536):
                try:
                    self._on_data(data, key)
                except Exception:  # a bad chunk must not hang up on the client
                    log.exception("tcp input dropped")
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            self._writers.pop(key, None)
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()

    async def _connect_loop(self) -> None:
        ep = self.endpoint
        while True:
            try:
                reader, writer = await asyncio.open_connection(ep.host, ep.port)
            except OSError:
                await asyncio.sleep(0.5)
                continue
            await self._serve(reader, writer)
            await asyncio.sleep(0.5)

    async def close(self) -> None:
        for t in list(self._tasks):
            t.cancel()
        for t in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError):
                await t
        if self._udp is not None and self._udp.transport is not None:
            self._udp.transport.close()
        for w in list(self._writers.values()):
            w.close()
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 1.0)
