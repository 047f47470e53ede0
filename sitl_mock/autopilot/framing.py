"""Framing of the bytes one peer sends into decoded MAVLink messages.

The mock frames its input itself instead of using pymavlink's parser, so that a bad frame costs
one byte rather than its whole claimed length (see `Framer`).
"""

from __future__ import annotations

from typing import Any


class Framer:
    """One peer's byte stream -> decoded messages. A bad frame (CRC, length, unknown id, bad
    flags) costs one byte: the scan resumes at the next byte, so a good frame right after
    garbage is not lost (pymavlink's parser skips a bad frame's whole claimed length). A run of
    junk counts as one bad frame."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.in_junk = False

    def feed(self, data: bytes, codec: Any) -> tuple[list[Any], int]:
        buf = self.buf
        buf += data
        out: list[Any] = []
        bad = 0
        pos, n = 0, len(buf)
        while pos < n:
            if buf[pos] not in (0xFD, 0xFE):
                nxt = [i for i in (buf.find(0xFD, pos), buf.find(0xFE, pos)) if i >= 0]
                pos = min(nxt) if nxt else n
                bad, self.in_junk = bad + (not self.in_junk), True
                continue
            if n - pos < 3:
                break
            if buf[pos] == 0xFD:
                if buf[pos + 2] & ~0x01:
                    bad, self.in_junk = bad + (not self.in_junk), True
                    pos += 1
                    continue
                length = buf[pos + 1] + 12 + (13 if buf[pos + 2] & 0x01 else 0)
            else:
                length = buf[pos + 1] + 8
            if n - pos < length:
                break
            try:
                msg = codec.decode(bytearray(buf[pos:pos + length]))
            except Exception:  # generated code: any failure is one bad frame
                msg = None
            if msg is None or msg.get_type().startswith("UNKNOWN"):
                bad, self.in_junk = bad + (not self.in_junk), True
                pos += 1
                continue
            out.append(msg)
            self.in_junk = False
            pos += length
        del buf[:pos]
        return out, bad
