"""The connection-string grammar of ``link.url`` (pymavlink's forms), as a pure value parser.

``udpin:HOST:PORT`` (``udp:`` too), ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``,
``serial:DEVICE:BAUD``, ``DEVICE,BAUD`` or ``DEVICE`` (57600 baud). IPv6 hosts go in brackets:
``udpin:[::]:14540``. MAVSDK's forms are accepted as the same: ``udpin://HOST:PORT``,
``udpout://``, ``tcpout://`` (= ``tcp:``), ``tcpin://``, ``serial:///dev/ttyACM0:57600``.
What each kind does on the wire is :mod:`companion.mavlink.transport`'s.
It lives with the configuration so that the config can be validated without the I/O layer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from companion.errors import InputError

Kind = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]
DEFAULT_BAUD = 57600
_SCHEMES: dict[str, Kind] = {
    "udp": "udpin", "udpin": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpout": "tcp", "tcpin": "tcpin",
    "serial": "serial",
}  # fmt: skip


@dataclass(frozen=True, slots=True)
class TransportSpec:
    """A parsed connection string: ``host``/``port`` for sockets, ``device``/``baudrate`` for serial."""

    kind: Kind
    host: str = ""
    port: int = 0
    device: str = ""
    baudrate: int = 0


def _host_port(rest: str, url: str, *, listening: bool) -> tuple[str, int]:
    if rest.startswith("["):
        host, sep, port_text = rest[1:].partition("]:")
        if not sep:
            raise InputError(f"{url!r}: an IPv6 host needs the form [ADDR]:PORT")
    else:
        host, sep, port_text = rest.rpartition(":")
        if not sep:
            raise InputError(f"{url!r}: expected HOST:PORT after the scheme")
    if not host:
        raise InputError(f"{url!r}: missing host")
    if not port_text.isdigit():
        raise InputError(f"{url!r}: port must be a number, got {port_text!r}")
    port = int(port_text)
    low = 0 if listening else 1  # port 0 = pick a free port, only meaningful when listening
    if not low <= port <= 65535:
        raise InputError(f"{url!r}: port must be in {low}..65535, got {port}")
    return host, port


def _baud(text: str, url: str) -> int:
    if not text.isdigit() or int(text) <= 0:
        raise InputError(f"{url!r}: baud rate must be a positive integer, got {text!r}")
    return int(text)


def parse_url(url: str) -> TransportSpec:
    """Parse a pymavlink-style connection string (see module docstring); InputError if invalid."""
    url = url.strip()
    if not url:
        raise InputError("empty connection string")
    scheme, sep, rest = url.partition(":")
    kind = _SCHEMES.get(scheme.lower()) if sep else None
    if kind is not None and rest.startswith("//"):
        rest = rest[2:]  # MAVSDK's scheme://address
    if kind == "serial":
        device, sep2, baud = rest.rpartition(":")
        if not sep2:
            device, baud = rest, str(DEFAULT_BAUD)
        if not device:
            raise InputError(f"{url!r}: missing serial device")
        return TransportSpec(kind="serial", device=device, baudrate=_baud(baud, url))
    if kind is not None:
        host, port = _host_port(rest, url, listening=kind in ("udpin", "tcpin"))
        return TransportSpec(kind=kind, host=host, port=port)
    if url.startswith(("/", "COM", "com")):
        device, sep2, baud = url.partition(",")
        return TransportSpec(
            kind="serial", device=device, baudrate=_baud(baud, url) if sep2 else DEFAULT_BAUD
        )
    raise InputError(
        f"{url!r}: unknown connection string; expected udpin:, udpout:, tcp:, tcpin:, serial: "
        "or a device path such as /dev/ttyAMA0,921600"
    )
