"""Thin asyncio byte movers between a socket (or serial port) and the endpoint.

After websockets' ``asyncio/connection.py``: a transport calls ``on_bytes(data)`` for what arrives
and ``send(data)`` writes; it knows nothing of MAVLink. The connection strings are parsed by
:mod:`companion.config.connection`; how each kind behaves:

- ``udpin:HOST:PORT`` (``udp:`` too): listen; reply to the address of the last datagram received
  until the link says a datagram carried the autopilot's HEARTBEAT (:meth:`Transport.follow_sender`);
  from then on reply only to the address of the latest such datagram, so that a beacon, a ground
  station or any other sender on the same port does not take the setpoints away from the autopilot.
- ``udpout:HOST:PORT``: send to HOST:PORT, receive its replies.
- ``tcp:HOST:PORT``: connect, and reconnect (with a delay) whenever the connection drops.
- ``tcpin:HOST:PORT``: listen; one client at a time (a new client replaces the current one).
- ``serial:DEVICE:BAUD`` or ``DEVICE,BAUD`` or ``DEVICE`` (57600 baud), e.g. ``/dev/ttyAMA0,921600``;
  reopened (with a delay) whenever the port goes away, e.g. a USB autopilot that rebooted.

IPv6 hosts go in brackets: ``udpin:[::]:14540``. Sending before a peer is known (udpin before the
first datagram, tcp while disconnected) drops the data and counts it in ``dropped``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from collections.abc import Callable
from typing import Any, Protocol, cast

from companion.config.connection import TransportSpec, parse_url
from companion.errors import InputError

log = logging.getLogger(__name__)

BytesHandler = Callable[[bytes], None]


class Transport(Protocol):
    """What the link needs from a transport."""

    dropped: int

    def send(self, data: bytes) -> None: ...

    def follow_sender(self) -> None:
        """The bytes being delivered now (inside ``on_bytes``) are the autopilot's: send to their
        source from now on. Only ``udpin`` has a choice to make; the others ignore it."""

    async def close(self) -> None: ...

    @property
    def local_address(self) -> tuple[str, int] | None: ...


class _Udp(asyncio.DatagramProtocol):
    """UDP both ways; ``peer`` fixed (udpout) or learnt (udpin): from the last datagram until
    :meth:`follow_sender` is first called, then from the datagrams it is called for."""

    def __init__(self, on_bytes: BytesHandler, peer: tuple[str, int] | None) -> None:
        self._on_bytes = on_bytes
        self._peer: Any = peer
        self._learn = peer is None
        self._following = False  # udpin: peer set by follow_sender, no longer by any datagram
        self._sender: Any = None  # source of the datagram being delivered
        self._transport: asyncio.DatagramTransport | None = None
        self.dropped = 0

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: Any) -> None:
        if self._learn and not self._following:
            self._peer = addr
        self._sender = addr
        try:
            self._on_bytes(data)
        finally:
            self._sender = None

    def follow_sender(self) -> None:
        if not self._learn or self._sender is None:
            return
        if not self._following or self._sender != self._peer:
            log.info("udpin: sending to the autopilot at %s", self._sender)
        self._peer = self._sender
        self._following = True

    def error_received(self, exc: Exception) -> None:
        log.debug("UDP error (peer gone?): %s", exc)

    def send(self, data: bytes) -> None:
        if self._transport is None or self._peer is None or self._transport.is_closing():
            self.dropped += 1
            return
        self._transport.sendto(data, self._peer)

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._transport is None:
            return None
        name = self._transport.get_extra_info("sockname")
        return (name[0], name[1]) if name else None


class _Stream(asyncio.Protocol):
    """One byte stream (TCP connection or serial port)."""

    def __init__(self, on_bytes: BytesHandler, on_lost: Callable[[_Stream], None]) -> None:
        self._on_bytes = on_bytes
        self._on_lost = on_lost
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.Transport, transport)

    def data_received(self, data: bytes) -> None:
        self._on_bytes(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.transport = None
        self._on_lost(self)


class _StreamTransport:
    """Sends on the current stream, if any; subclasses decide how streams come and go."""

    def __init__(self) -> None:
        self._stream: _Stream | None = None
        self.dropped = 0
        self._local: tuple[str, int] | None = None

    def send(self, data: bytes) -> None:
        stream = self._stream
        if stream is None or stream.transport is None or stream.transport.is_closing():
            self.dropped += 1
            return
        stream.transport.write(data)

    def follow_sender(self) -> None:
        pass  # one stream, one peer

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self._local

    def _lost(self, stream: _Stream) -> None:
        if self._stream is stream:
            self._stream = None

    async def close(self) -> None:
        if self._stream is not None and self._stream.transport is not None:
            self._stream.transport.close()
        self._stream = None


class _Reconnecting(_StreamTransport):
    """A stream that is reopened ``retry_s`` after it is lost (or after a failed attempt).

    One warning when a working stream is lost and one info line when it is back, whatever the
    number of failed attempts in between (those are logged at debug); ``reconnects`` counts the
    streams reopened after a loss. ``_open`` is the subclass's way of getting a stream.
    """

    _what = "stream"

    def __init__(self, on_bytes: BytesHandler, retry_s: float) -> None:
        super().__init__()
        self._on_bytes, self._retry_s = on_bytes, retry_s
        self._closed = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self.reconnects = 0
        self.last_error: str | None = None  # why the last attempt to open failed, until one works

    async def _open(self, make: Callable[[], _Stream]) -> _Stream:
        raise NotImplementedError

    def _make(self, lost: asyncio.Event) -> Callable[[], _Stream]:
        def make() -> _Stream:
            def on_lost(stream: _Stream) -> None:
                self._lost(stream)
                lost.set()

            return _Stream(self._on_bytes, on_lost)

        return make

    async def _open_first(self) -> None:
        """Open now and raise if that fails; reopen in the background after every loss."""
        lost = asyncio.Event()
        self._stream = await self._open(self._make(lost))
        log.info("%s: open", self._what)
        self._task = asyncio.get_running_loop().create_task(self._run(lost))

    def _start(self) -> None:
        """Open in the background, retrying until it succeeds, and after every loss."""
        self._task = asyncio.get_running_loop().create_task(self._run(None))

    async def _run(self, lost: asyncio.Event | None) -> None:
        was_up = lost is not None
        while not self._closed.is_set():
            if lost is not None:
                await lost.wait()
                log.warning("%s: lost; reopening every %g s", self._what, self._retry_s)
                lost = None
            else:
                attempt = asyncio.Event()
                try:
                    self._stream = await self._open(self._make(attempt))
                except OSError as exc:
                    self.last_error = exc.strerror or str(exc)
                    log.debug("%s: open failed: %s", self._what, exc)
                except Exception as exc:  # keep trying: a dead reconnect task would never reopen
                    self.last_error = f"{type(exc).__name__}: {exc}"
                    log.warning("%s: open failed", self._what, exc_info=True)
                else:
                    self.last_error = None
                    if was_up:
                        self.reconnects += 1
                    log.info("%s: %s", self._what, "reopened" if was_up else "open")
                    was_up, lost = True, attempt
                    continue
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self._retry_s):
                    await self._closed.wait()

    async def close(self) -> None:
        self._closed.set()
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        await super().close()


class _TcpClient(_Reconnecting):
    """``tcp:``: connect, reconnect after ``retry_s`` whenever the connection is lost or refused."""

    def __init__(self, host: str, port: int, on_bytes: BytesHandler, retry_s: float) -> None:
        super().__init__(on_bytes, retry_s)
        self._host, self._port = host, port
        self._what = f"tcp {host}:{port}"
        self._start()

    async def _open(self, make: Callable[[], _Stream]) -> _Stream:
        _, proto = await asyncio.get_running_loop().create_connection(make, self._host, self._port)
        return proto


class _TcpServer(_StreamTransport):
    """``tcpin:``: one client at a time; a newly accepted client replaces the current one."""

    def __init__(self, on_bytes: BytesHandler) -> None:
        super().__init__()
        self._on_bytes = on_bytes
        self._server: asyncio.Server | None = None

    def _accept(self) -> _Stream:
        old = self._stream
        if old is not None and old.transport is not None:
            log.info("tcpin: new client replaces the current one")
            old.transport.close()
        self._stream = _Stream(self._on_bytes, self._lost)
        return self._stream

    async def start(self, host: str, port: int) -> None:
        self._server = await asyncio.get_running_loop().create_server(self._accept, host, port)
        name = self._server.sockets[0].getsockname()
        self._local = (name[0], name[1])

    async def close(self) -> None:
        await super().close()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()


class _Serial(_Reconnecting):
    """A serial port through pyserial-asyncio-fast (imported only when used).

    The first open must succeed (a wrong device path stops start-up); after that the port is
    reopened every ``retry_s`` whenever it goes away (USB CDC ``/dev/ttyACM0`` re-enumerates on
    every autopilot reboot; a USB-serial adapter browns out).
    """

    def __init__(self, device: str, baudrate: int, on_bytes: BytesHandler, retry_s: float) -> None:
        super().__init__(on_bytes, retry_s)
        self._device, self._baudrate = device, baudrate
        self._what = f"serial {device}"

    async def start(self) -> None:
        await self._open_first()

    async def _open(self, make: Callable[[], _Stream]) -> _Stream:
        try:
            import serial_asyncio_fast
        except ImportError as exc:  # pragma: no cover - a declared dependency
            raise InputError("serial connections need the pyserial-asyncio-fast package") from exc
        _, proto = await serial_asyncio_fast.create_serial_connection(
            asyncio.get_running_loop(), make, self._device, baudrate=self._baudrate
        )
        return cast(_Stream, proto)


async def open_transport(
    spec: TransportSpec | str, on_bytes: BytesHandler, *, retry_s: float = 1.0
) -> Transport:
    """Open the transport described by ``spec`` (or a connection string); ``on_bytes`` gets data.

    ``retry_s``: delay between attempts to reopen a lost ``tcp:`` connection or serial port.
    """
    if isinstance(spec, str):
        spec = parse_url(spec)
    loop = asyncio.get_running_loop()
    if spec.kind in ("udpin", "udpout"):
        if spec.kind == "udpin":
            _, udp = await loop.create_datagram_endpoint(
                lambda: _Udp(on_bytes, None), local_addr=(spec.host, spec.port)
            )
        else:
            infos = await loop.getaddrinfo(spec.host, spec.port, type=socket.SOCK_DGRAM)
            family, *_, addr = infos[0]
            _, udp = await loop.create_datagram_endpoint(
                lambda: _Udp(on_bytes, (str(addr[0]), int(addr[1]))), family=family
            )
        return udp
    if spec.kind == "tcp":
        return _TcpClient(spec.host, spec.port, on_bytes, retry_s)
    if spec.kind == "tcpin":
        server = _TcpServer(on_bytes)
        await server.start(spec.host, spec.port)
        return server
    serial = _Serial(spec.device, spec.baudrate, on_bytes, retry_s)
    await serial.start()
    return serial
