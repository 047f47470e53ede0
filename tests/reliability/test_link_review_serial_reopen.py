"""A serial link that goes away is reopened (review finding: ``_Serial`` had no reconnect).

PX4 on USB (``/dev/ttyACM0``) re-enumerates on every autopilot reboot; a USB-serial adapter can
brown out. Simulated with a pseudo-terminal behind a symlink: the "device" disappears (the pty
is closed, the path removed) and comes back at the same path as a new pty. Real pymavlink
HEARTBEAT bytes go through the pty; the companion's own HEARTBEATs must come back out of the
new device.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import tty
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from timescale import wall_s

from companion.mavlink.endpoint import Endpoint
from companion.mavlink.link import Link, LinkState
from companion.mavlink.transport import open_transport

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")

TIMEOUT_S = wall_s(5.0)


class FakeDevice:
    """A pty whose slave side is reachable at ``path`` (a symlink), like /dev/ttyACM0."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.master = -1
        self.slave = -1
        self._mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def plug(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.path.symlink_to(os.ttyname(self.slave))

    def unplug(self) -> None:
        self.path.unlink()
        os.close(self.master)
        os.close(self.slave)
        self.master = self.slave = -1

    def heartbeat(self) -> None:
        msg = self._mav.heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, mavlink.MAV_STATE_ACTIVE
        )
        os.write(self.master, msg.pack(self._mav))

    def read_messages(self) -> list[str]:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        out: list[str] = []
        while True:
            try:
                data = os.read(self.master, 4096)
            except (BlockingIOError, OSError):
                return out
            if not data:
                return out
            out += [m.get_type() for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


@pytest.fixture
def device(tmp_path: Path) -> Iterator[FakeDevice]:
    dev = FakeDevice(tmp_path / "ttyACM0")
    dev.plug()
    yield dev
    if dev.master >= 0:
        dev.unplug()


async def _until(
    cond: Callable[[], bool], timeout_s: float, tick: Callable[[], object] | None = None
) -> None:
    """Wait (calling ``tick`` every 0.1 s) until ``cond()``; TimeoutError after ``timeout_s``."""
    async with asyncio.timeout(timeout_s):
        while True:
            if tick is not None:
                tick()
            if cond():
                return
            await asyncio.sleep(0.1)


def test_link_comes_back_up_after_the_serial_device_reappears(device: FakeDevice) -> None:
    async def run() -> None:
        async with Link(Endpoint(), f"{device.path},57600", link_timeout_s=0.5) as link:
            await _until(lambda: link.state is LinkState.UP, TIMEOUT_S, device.heartbeat)
            device.unplug()  # the autopilot reboots: the USB device goes away
            await _until(lambda: link.state is LinkState.LOST, TIMEOUT_S)
            await asyncio.sleep(1.5)  # gone for more than one retry interval (1 s)
            device.plug()  # and re-enumerates at the same path
            await _until(lambda: link.state is LinkState.UP, TIMEOUT_S, device.heartbeat)
            assert getattr(link.transport, "reconnects", None) == 1
            # and what the companion sends reaches the new device
            seen: list[str] = []
            await _until(lambda: "HEARTBEAT" in seen, TIMEOUT_S, lambda: seen.extend(device.read_messages()))

    asyncio.run(run())


def test_serial_outage_is_logged_once_however_many_attempts_fail(
    device: FakeDevice, caplog: pytest.LogCaptureFixture
) -> None:
    async def run() -> None:
        received = bytearray()
        transport = await open_transport(f"{device.path},57600", received.extend, retry_s=0.02)
        try:
            device.heartbeat()
            await _until(lambda: len(received) > 0, TIMEOUT_S)
            with caplog.at_level(logging.DEBUG, logger="companion.mavlink.transport"):
                device.unplug()
                await asyncio.sleep(0.5)  # ~25 failed attempts to reopen
                device.plug()
                await _until(lambda: getattr(transport, "reconnects", 0) == 1, TIMEOUT_S)
            transport.send(b"\xfdhello")
            data = b""
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(TIMEOUT_S):
                    while b"hello" not in data:
                        await asyncio.sleep(0.02)
                        with contextlib.suppress(BlockingIOError):
                            data += os.read(device.master, 4096)
            assert b"hello" in data
        finally:
            await transport.close()
        records = [r for r in caplog.records if r.name == "companion.mavlink.transport"]
        failed = [r for r in records if r.levelno == logging.DEBUG and "open failed" in r.getMessage()]
        loud = [r for r in records if r.levelno >= logging.INFO]
        assert len(failed) >= 5, "the port was not retried while it was gone"
        assert [r.levelno for r in loud] == [logging.WARNING, logging.INFO], [r.getMessage() for r in loud]

    asyncio.run(run())
