"""MAVLink 2 signing at the mock: sign what it sends, check what it receives. No I/O, no clock.

Written apart from the companion's (`sitl_mock` imports nothing from `companion`), from the
specification (https://mavlink.io/en/guide/message_signing.html): a signed frame has
incompat_flags bit 0 set and ends with link_id (1 byte), timestamp (6 bytes LE, 10 us units since
2015-01-01 UTC) and the first 6 bytes of SHA-256(key + the frame without those 6 bytes).

Key file (`--signing-key-file`): 64 hex characters (the 32-byte key), or any other text, a
passphrase whose SHA-256 is the key (MAVProxy's `signing setup`); surrounding whitespace ignored.

With `require` (`--require-signing`), only HEARTBEAT and RADIO_STATUS are accepted unsigned;
everything else that is unsigned (COMMAND_LONG/INT, SET_POSITION_TARGET_LOCAL_NED, SET_MODE,
PARAM_SET, PARAM_REQUEST_*, REQUEST_DATA_STREAM, MAVLink 1 frames, ...) is dropped without an
answer and counted (`unsigned_rejected`). ArduPilot itself is stricter on its telemetry ports
(RADIO_STATUS only); the mock lets an unsigned ground station's HEARTBEAT through because it only
feeds the heartbeat statistics. A signed frame whose signature is wrong, or whose timestamp does
not increase for its stream (link_id, system, component), or a new stream more than a minute
older than our own timestamp, is dropped and counted (`bad_signature_rejected`) whether or not
signing is required. A stream's timestamp is updated only after the signature has been checked.

Outgoing timestamps follow simulated time scaled back to real time:
`base_unix_s + now_s / speedup`, never decreasing (pymavlink adds one per frame).
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

EPOCH_2015_UNIX_S = 1_420_070_400
UNITS_PER_S = 100_000
NEW_STREAM_MAX_AGE = 60 * UNITS_PER_S
ALLOWED_UNSIGNED = frozenset({mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})


def read_key_file(path: str | Path) -> bytes:
    """The 32-byte key from a key file (ValueError/OSError on a bad or unreadable file)."""
    text = Path(path).read_bytes().decode("utf-8").strip()
    if not text:
        raise ValueError(f"signing key file {path} is empty")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode("utf-8")).digest()


def to_timestamp(unix_s: float) -> int:
    return max(0, int((unix_s - EPOCH_2015_UNIX_S) * UNITS_PER_S))


@dataclass(frozen=True, slots=True)
class SigningConfig:
    key: bytes = field(repr=False)
    require: bool = False
    link_id: int = 0
    base_unix_s: float | None = None  # None: the runner fills in the wall clock at start

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise ValueError("signing key must be 32 bytes")
        if not 0 <= self.link_id <= 255:
            raise ValueError("signing link_id must be in 0..255")


class Signer:
    """Signing state of the mock's system: outgoing codecs, incoming streams."""

    def __init__(self, config: SigningConfig, speedup: float = 1.0) -> None:
        self.config = config
        self.speedup = speedup
        self._codecs: list[Any] = []
        self._streams: dict[tuple[int, int, int], int] = {}
        self._local = 0

    def attach(self, mav: Any) -> None:
        """Sign everything `mav` packs from now on."""
        mav.signing.secret_key = self.config.key
        mav.signing.link_id = self.config.link_id
        mav.signing.sign_outgoing = True
        self._codecs.append(mav)

    def advance(self, now_s: float) -> None:
        base = self.config.base_unix_s or 0.0
        ts = to_timestamp(base + now_s / self.speedup)
        self._local = max(self._local, ts)
        for mav in self._codecs:
            mav.signing.timestamp = max(mav.signing.timestamp, self._local)

    def check(self, msg: Any) -> str | None:
        """None to accept `msg` (a decoded pymavlink message), else "unsigned" or "bad"."""
        buf = bytes(msg.get_msgbuf())
        signed = len(buf) > 25 and buf[0] == 0xFD and bool(buf[2] & 0x01)
        if not signed:
            if not self.config.require or msg.get_msgId() in ALLOWED_UNSIGNED:
                return None
            return "unsigned"
        expect = hashlib.sha256(self.config.key + buf[:-6]).digest()[:6]
        if not hmac.compare_digest(expect, buf[-6:]):
            return "bad"
        ts = int.from_bytes(buf[-12:-6], "little")
        stream = (buf[-13], buf[5], buf[6])
        last = self._streams.get(stream)
        if last is not None and ts <= last:
            return "bad"
        if last is None and ts + NEW_STREAM_MAX_AGE < self._local:
            return "bad"
        self._streams[stream] = ts
        self._local = max(self._local, ts)
        return None
