"""Connection-string parsing (table-driven) and byte moving over real loopback sockets."""

from __future__ import annotations

import asyncio
import contextlib

import pytest
from timescale import wall_s

from companion.errors import InputError
from companion.mavlink.transport import TransportSpec, open_transport, parse_url

TIMEOUT_S = wall_s(5.0)


@pytest.mark.parametrize(
    ("url", "spec"),
    [
        ("udpin:0.0.0.0:14540", TransportSpec("udpin", host="0.0.0.0", port=14540)),
        ("udp:127.0.0.1:14550", TransportSpec("udpin", host="127.0.0.1", port=14550)),
        ("udpout:192.168.1.10:14550", TransportSpec("udpout", host="192.168.1.10", port=14550)),
        ("tcp:localhost:5760", TransportSpec("tcp", host="localhost", port=5760)),
        ("tcpin:0.0.0.0:0", TransportSpec("tcpin", host="0.0.0.0", port=0)),
        ("udpin:[::]:14540", TransportSpec("udpin", host="::", port=14540)),
        ("/dev/ttyAMA0,921600", TransportSpec("serial", device="/dev/ttyAMA0", baudrate=921600)),
        ("/dev/ttyACM0", TransportSpec("serial", device="/dev/ttyACM0", baudrate=57600)),
        ("serial:/dev/ttyUSB0:57600", TransportSpec("serial", device="/dev/ttyUSB0", baudrate=57600)),
        ("serial:/dev/serial/by-id/usb-Cube:115200",
         TransportSpec("serial", device="/dev/serial/by-id/usb-Cube", baudrate=115200)),
        (" UDPIN:127.0.0.1:1 ", TransportSpec("udpin", host="127.0.0.1", port=1)),
        # MAVSDK's forms
        ("udpin://0.0.0.0:14540", TransportSpec("udpin", host="0.0.0.0", port=14540)),
        ("udpout://10.0.0.2:14550", TransportSpec("udpout", host="10.0.0.2", port=14550)),
        ("tcpout://127.0.0.1:5760", TransportSpec("tcp", host="127.0.0.1", port=5760)),
        ("tcpin://[::]:5760", TransportSpec("tcpin", host="::", port=5760)),
        ("serial:///dev/ttyACM0:921600", TransportSpec("serial", device="/dev/ttyACM0", baudrate=921600)),
    ],
)  # fmt: skip
def test_parse_url(url: str, spec: TransportSpec) -> None:
    assert parse_url(url) == spec


@pytest.mark.parametrize(
    ("url", "reason"),
    [
        ("", "empty"),
        ("udpin:14540", "HOST:PORT"),
        ("udpin::14540", "missing host"),
        ("udpin://:14540", "missing host"),
        ("udpout:127.0.0.1:0", "port must be in 1..65535"),
        ("tcp:host:70000", "port must be in"),
        ("tcp:host:abc", "port must be a number"),
        ("udpin:[::1]14540", "IPv6"),
        ("/dev/ttyAMA0,fast", "baud rate"),
        ("serial::57600", "missing serial device"),
        ("http://example.com", "unknown connection string"),
        ("ttyS0", "unknown connection string"),
    ],
)
def test_parse_url_rejects_with_reason(url: str, reason: str) -> None:
    with pytest.raises(InputError, match=reason):
        parse_url(url)


class Inbox:
    """Collects received bytes; ``wait_for`` wakes on each arrival (no polling)."""

    def __init__(self) -> None:
        self.data = b""
        self._arrived = asyncio.Event()

    def __call__(self, data: bytes) -> None:
        self.data += data
        self._arrived.set()

    async def wait_for(self, needle: bytes, timeout_s: float = TIMEOUT_S) -> None:
        try:
            async with asyncio.timeout(timeout_s):
                while needle not in self.data:
                    self._arrived.clear()
                    await self._arrived.wait()
        except TimeoutError:
            pytest.fail(f"timed out waiting for {needle!r}; got {self.data!r}")


def test_udpin_replies_to_last_peer_and_udpout_receives() -> None:
    asyncio.run(_udp_round_trip())


async def _udp_round_trip() -> None:
    server_rx, client_rx = Inbox(), Inbox()
    server = await open_transport("udpin:127.0.0.1:0", server_rx)
    try:
        server.send(b"nobody yet")
        assert server.dropped == 1
        addr = server.local_address
        assert addr is not None
        client = await open_transport(f"udpout:127.0.0.1:{addr[1]}", client_rx)
        try:
            client.send(b"ping")
            await server_rx.wait_for(b"ping")
            server.send(b"pong")
            await client_rx.wait_for(b"pong")
            assert server_rx.data == b"ping" and client_rx.data == b"pong"
        finally:
            await client.close()
    finally:
        await server.close()


def test_tcp_client_reconnects_to_tcpin_server() -> None:
    asyncio.run(_tcp_reconnect())


async def _tcp_reconnect() -> None:
    server_rx, client_rx = Inbox(), Inbox()
    server = await open_transport("tcpin:127.0.0.1:0", server_rx)
    addr = server.local_address
    assert addr is not None
    client = await open_transport(f"tcp:127.0.0.1:{addr[1]}", client_rx, retry_s=0.05)
    try:
        async def exchange(tag: bytes) -> None:
            # The client may still be (re)connecting: sends meanwhile are dropped, so repeat.
            for _ in range(int(TIMEOUT_S / 0.05)):
                client.send(tag)
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(0.05):
                        await server_rx.wait_for(tag, timeout_s=1.0)
                if tag in server_rx.data:
                    break
            assert tag in server_rx.data, "client never (re)connected"
            server.send(b"ack" + tag)
            await client_rx.wait_for(b"ack" + tag)

        await exchange(b"one")
        await server.close()  # drop the client and stop listening, then listen again
        server_rx = Inbox()
        server = await open_transport(f"tcpin:127.0.0.1:{addr[1]}", server_rx)
        await exchange(b"two")
    finally:
        await client.close()
        await server.close()
