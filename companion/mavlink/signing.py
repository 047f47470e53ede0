"""MAVLink 2 message signing, sans-I/O (https://mavlink.io/en/guide/message_signing.html).

A signed frame has ``incompat_flags & 0x01`` and ends with a 13-byte block: ``link_id`` (1 byte),
``timestamp`` (6 bytes little-endian, units of 10 µs since 2015-01-01 00:00:00 UTC) and
``signature`` = the first 6 bytes of SHA-256(secret_key ‖ header ‖ payload ‖ CRC ‖ link_id ‖
timestamp), i.e. of the key and every byte of the frame but the last six.

The key file (``link.signing.key_file``; the key is never in the YAML) holds either exactly 64
hexadecimal characters, which are the 32-byte key itself, or any other non-empty text, a
passphrase whose SHA-256 is the key (what MAVProxy's ``signing setup PASSPHRASE`` does).
Surrounding whitespace and the final newline are ignored. A passphrase that happens to be 64
hex characters is read as hex: use a longer one.

Incoming frames (:meth:`SigningSession.verify`) are checked in this order, and a frame changes
the session's state only once it has passed every check:

1. the signature (constant-time comparison);
2. the timestamp strictly increases per stream ``(link_id, system, component)`` (replay);
3. a stream seen for the first time may not be more than one minute older than our own
   timestamp (the specification's rule for new streams).

pymavlink's own check updates the stream's timestamp *before* comparing the signature, so one
forged frame with a timestamp far in the future makes it drop every genuine frame afterwards;
that is why the endpoint checks signatures here rather than through ``MAVLink.signing``.
Outgoing frames are signed by pymavlink's packer with the timestamp :meth:`next_timestamp`
gives: ``max(previous + 1, wall clock)``, and never behind a timestamp accepted from a peer.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import logging
import math
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from companion.errors import ConfigError

log = logging.getLogger(__name__)

KEY_LEN = 32
SIGNATURE_BLOCK_LEN = 13
IFLAG_SIGNED = 0x01
MAVLINK_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z
TIMESTAMP_UNITS_PER_S = 100_000  # 10 µs
NEW_STREAM_MAX_AGE = 60 * TIMESTAMP_UNITS_PER_S  # one minute, as the specification says
MSG_ID_HEARTBEAT = 0
MSG_ID_RADIO_STATUS = 109
_KEY_PATH = "link.signing.key_file"


def timestamp_from_unix(unix_s: float) -> int:
    """Signing timestamp (10 µs units since 2015-01-01 UTC) of a wall-clock time; 0 before that."""
    if not math.isfinite(unix_s):
        return 0
    return max(0, int((unix_s - MAVLINK_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S))


def key_from_text(text: str) -> bytes:
    """The 32-byte key from a key file's text: 64 hex characters, or a passphrase (SHA-256)."""
    s = text.strip()
    if not s:
        raise ValueError("is empty (expected 64 hex characters or a passphrase)")
    if len(s) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(s)
        except ValueError:
            pass  # not hex: a 64-character passphrase
    return hashlib.sha256(s.encode("utf-8")).digest()


def load_key(path: str | Path) -> bytes:
    """Read a key file (see the module docstring); ConfigError naming ``link.signing.key_file``."""
    p = Path(path)
    try:
        raw = p.read_bytes()
        text = raw.decode("utf-8")
        key = key_from_text(text)
    except OSError as exc:
        raise ConfigError(_KEY_PATH, f"cannot read {p}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(_KEY_PATH, f"{p} is not UTF-8 text") from exc
    except ValueError as exc:
        raise ConfigError(_KEY_PATH, f"{p} {exc}") from exc
    try:
        if p.stat().st_mode & (stat.S_IRWXG | stat.S_IRWXO):
            log.warning("signing key file %s is readable by group/others (chmod 600 it)", p)
    except OSError:  # pragma: no cover - it was readable a moment ago
        pass
    return key


def signature(key: bytes, signed_part: bytes) -> bytes:
    """The 6-byte signature of ``signed_part`` (the frame without its last 6 bytes)."""
    return hashlib.sha256(key + signed_part).digest()[:6]


@dataclass(frozen=True, slots=True, kw_only=True)
class SigningSpec:
    """How one endpoint signs and checks.

    ``require_signed``: drop every frame that is unsigned or wrongly signed, except message ids
    in ``allow_unsigned`` (default: RADIO_STATUS only, from SiK radios, as ArduPilot allows).
    Without it, signed frames are still checked and counted, and bad ones dropped; unsigned
    frames are accepted and counted.
    """

    key: bytes = field(repr=False)
    link_id: int = 0
    sign_outgoing: bool = True
    require_signed: bool = True
    allow_unsigned: frozenset[int] = frozenset({MSG_ID_RADIO_STATUS})

    def __post_init__(self) -> None:
        if len(self.key) != KEY_LEN:
            raise ValueError(f"signing key must be {KEY_LEN} bytes, got {len(self.key)}")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"link_id must be in 0..255, got {self.link_id}")


class _SigningConfigLike(Protocol):
    @property
    def key_file(self) -> str | None: ...
    @property
    def require_signed(self) -> bool: ...
    @property
    def link_id(self) -> int: ...


def spec_from_config(cfg: _SigningConfigLike) -> SigningSpec | None:
    """``cfg.link.signing`` -> SigningSpec (None when no ``key_file``: signing off)."""
    if cfg.key_file is None:
        return None
    return SigningSpec(key=load_key(cfg.key_file), link_id=cfg.link_id,
                       require_signed=cfg.require_signed)


@dataclass(frozen=True, slots=True)
class SigningStats:
    """``signed_ok``: signed frames accepted; ``unsigned_accepted``: unsigned frames let through
    (signing not required, or an allowed id); ``unsigned_rejected``; ``bad_signature_rejected``
    (wrong key or corrupted); ``replay_rejected`` (timestamp not increasing, or a new stream
    more than a minute old)."""

    signed_ok: int = 0
    unsigned_accepted: int = 0
    unsigned_rejected: int = 0
    bad_signature_rejected: int = 0
    replay_rejected: int = 0


class Verdict(enum.Enum):
    OK = "ok"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad signature"  # wrong key, corrupted, or a truncated signature block
    REPLAY = "replay"  # good signature, timestamp not new


class SigningSession:
    """Signing state of one endpoint: our timestamp, the peers' streams, the counters."""

    def __init__(self, spec: SigningSpec) -> None:
        self.spec = spec
        self.timestamp = 0
        self._streams: dict[tuple[int, int, int], int] = {}
        self._ok = 0
        self._unsigned_ok = 0
        self._unsigned_rejected = 0
        self._bad = 0
        self._replay = 0

    @property
    def stats(self) -> SigningStats:
        return SigningStats(self._ok, self._unsigned_ok, self._unsigned_rejected, self._bad,
                            self._replay)

    def next_timestamp(self, unix_s: float) -> int:
        """The timestamp for the next outgoing frame (strictly increasing)."""
        self.timestamp = max(self.timestamp + 1, timestamp_from_unix(unix_s))
        return self.timestamp

    def verify(self, frame: bytes | bytearray, msg_id: int, unix_s: float) -> Verdict:
        """Whether to accept one well-formed frame (CRC already checked); counts the outcome."""
        signed = len(frame) > 2 and frame[0] == 0xFD and bool(frame[2] & IFLAG_SIGNED)
        if not signed:
            if not self.spec.require_signed or msg_id in self.spec.allow_unsigned:
                self._unsigned_ok += 1
                return Verdict.OK
            self._unsigned_rejected += 1
            return Verdict.UNSIGNED
        if len(frame) < 12 + SIGNATURE_BLOCK_LEN or not hmac.compare_digest(
            signature(self.spec.key, bytes(frame[:-6])), bytes(frame[-6:])
        ):
            self._bad += 1
            return Verdict.BAD_SIGNATURE
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[5], frame[6])
        last = self._streams.get(stream)
        local = max(self.timestamp, timestamp_from_unix(unix_s))
        if (last is not None and ts <= last) or (last is None and ts + NEW_STREAM_MAX_AGE < local):
            self._replay += 1
            return Verdict.REPLAY
        self._streams[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        self._ok += 1
        return Verdict.OK
