"""Sans-I/O MAVLink endpoint: bytes in -> typed events; typed commands -> bytes out.

After websockets' ``protocol.py`` and h11: no asyncio, no sockets, no clocks it did not get from
the caller. It uses pymavlink's generated codec (``dialects.v20.ardupilotmega``, a superset of
``common``) for packing and for decoding one frame at a time, but does its own framing so that:

- one bad frame never loses the good ones after it: on a CRC/format error the scan restarts one
  byte after the bad start-of-frame marker (pymavlink's own parser skips the whole claimed length);
- frames whose id the dialect does not know (PX4's EVENT 410, CURRENT_EVENT_SEQUENCE 411,
  LINK_NODE_STATUS 8) are skipped and counted. Their CRC cannot be checked (the CRC_EXTRA is
  unknown), so such a frame is accepted only if a start-of-frame marker follows it; otherwise it is
  treated as a bad frame and the scan resynchronises;
- the result does not depend on how the byte stream was split into chunks.

Decoded messages with non-finite or out-of-range values are dropped and counted
(``Stats.invalid_values``), never raised. A beacon measurement equal to the previous one of its
kind from the same source (system, component, time_boot_ms and value) is one frame delivered
twice (a router loop, two routes to the companion) and is dropped and counted
(``Stats.duplicate_measurements``). A sender that leaves time_boot_ms at 0 has no timestamp to
tell a repeat from a new reading of the same value, so its measurements are never dropped (nor
is its sequence number a guide: a beacon packing frames by hand may never advance it).

Signing (``signing=SigningSpec(...)``, see :mod:`.signing`): outgoing frames are signed; each
incoming frame that passed the framing and CRC checks is then checked by
:meth:`SigningSession.verify` before it counts as a good frame. A rejected frame yields no event,
is not passed to ``on_frame`` and is counted in :attr:`Endpoint.signing_stats`, not in
``Stats.frames``. An unsigned or replayed frame is skipped whole; after a wrong signature the
scan resumes one byte on, as after a bad CRC, because the signature block is outside the CRC
(a truncated frame may have taken the next frame's first bytes as its signature).
"""

from __future__ import annotations

import logging
import re
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavlink.decode import Decoders
from companion.mavlink.encode import Encoders, FrameHook
from companion.mavlink.events import (
    BeaconInputSpec,
    Direction,
    Event,
    Heartbeat,
    Stats,
)
from companion.mavlink.signing import SigningSession, SigningSpec, SigningStats, Verdict
from companion.mavlink.wire import (
    NOT_AUTOPILOT_TYPES,
)

log = logging.getLogger(__name__)


_STX_V1 = 0xFE
_STX_V2 = 0xFD
_STX_RE = re.compile(b"[\xfd\xfe]")
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
class Endpoint(Decoders, Encoders):
    """One MAVLink component's view of the link (ours: ``system_id``/``component_id``).

    ``receive_data(data, now_s)`` returns the events decoded from ``data``; the ``heartbeat()``,
    ``command_long()``, ... methods return the bytes to send. ``clock`` (wall-clock seconds) stamps
    sent frames for ``on_frame`` and gives SET_POSITION_TARGET_LOCAL_NED.time_boot_ms (time since
    this endpoint was created). ``param_encoding`` None follows the autopilot's HEARTBEAT.autopilot
    (PX4: bytewise, others: C cast); no other component's HEARTBEAT changes it.

    The autopilot (:attr:`autopilot_id`) is the HEARTBEAT source of ``target_system`` with
    component ``target_component`` or, failing that, the first of that system whose MAV_TYPE is
    neither GCS nor ONBOARD_CONTROLLER and whose autopilot is not MAV_AUTOPILOT_INVALID; it is
    fixed by the first such HEARTBEAT.
    """

    def __init__(
        self,
        system_id: int = 1,
        component_id: int = 191,
        target_system: int = 1,
        target_component: int = 1,
        beacon: BeaconInputSpec | None = None,
        *,
        on_frame: FrameHook | None = None,
        clock: Callable[[], float] = time.time,
        param_encoding: str | None = None,
        signing: SigningSpec | None = None,
    ) -> None:
        for label, v in (
            ("system_id", system_id), ("component_id", component_id),
            ("target_system", target_system), ("target_component", target_component),
        ):  # fmt: skip
            if not 0 <= v <= 255:
                raise ValueError(f"{label} must be in 0..255, got {v}")
        if param_encoding not in (None, "bytewise", "c_cast"):
            raise ValueError(f"param_encoding must be 'bytewise', 'c_cast' or None: {param_encoding!r}")
        self.system_id = system_id
        self.component_id = component_id
        self.target_system = target_system
        self.target_component = target_component
        self.beacon = beacon if beacon is not None else BeaconInputSpec()
        self.on_frame = on_frame
        self._clock = clock
        self._start_s = clock()
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        # decode with a codec that has no key: pymavlink's own signature check is not used
        self._rx = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._signing = SigningSession(signing) if signing is not None else None
        if signing is not None and signing.sign_outgoing:
            self._mav.signing.secret_key = signing.key
            self._mav.signing.link_id = signing.link_id
            self._mav.signing.sign_outgoing = True
        self._buf = bytearray()
        self._in_junk = False
        self._param_encoding = param_encoding
        self._bytewise_auto = False
        self._autopilot_id: tuple[int, int] | None = None
        self.autopilot_frames = 0  # frames of any message from the autopilot: its signs of life
        self._statustext_id = 0
        self._frames = 0
        self._bad = 0
        self._unknown = 0
        self._invalid = 0
        self._sent = 0
        self._duplicates = 0
        self._unknown_ids = 0
        # (system, component, kind, beacon id) -> (time_boot_ms, raw value) of the last measurement
        self._last_beacon: dict[tuple[int, int, str, int], tuple[int, float]] = {}
        self._by_message: Counter[str] = Counter()
        self._decoders: dict[int, Callable[[Any, float], Event | tuple[Event, ...] | None]] = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            mavlink.MAVLINK_MSG_ID_PARAM_VALUE: self._param_value,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            mavlink.MAVLINK_MSG_ID_COMMAND_ACK: self._command_ack,
            mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: self._distance_sensor,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: self._ekf_status_report,
            mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS: self._estimator_status,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._gps_global_origin,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: self._named_value_float,
            mavlink.MAVLINK_MSG_ID_STATUSTEXT: self._statustext,
        }

    # ------------------------------------------------------------------ inbound

    @property
    def stats(self) -> Stats:
        """A frozen snapshot of the counters."""
        return Stats(
            frames=self._frames,
            bad_frames=self._bad,
            unknown_frames=self._unknown,
            invalid_values=self._invalid,
            sent_frames=self._sent,
            duplicate_measurements=self._duplicates,
            unknown_beacon_ids=self._unknown_ids,
            by_message=dict(self._by_message),
        )

    def message_count(self, type_name: str) -> int:
        """Frames of ``type_name`` (e.g. ``"LOCAL_POSITION_NED"``) received so far."""
        return self._by_message[type_name]

    @property
    def signing_stats(self) -> SigningStats | None:
        """Signing counters (None when signing is off)."""
        return None if self._signing is None else self._signing.stats

    @property
    def param_bytewise(self) -> bool:
        """Whether integer parameters are bytewise-encoded on this link (see :func:`decode_param`)."""
        if self._param_encoding is not None:
            return self._param_encoding == "bytewise"
        return self._bytewise_auto

    @property
    def autopilot_id(self) -> tuple[int, int] | None:
        """(system, component) of the autopilot, once its first HEARTBEAT has been seen."""
        return self._autopilot_id

    def is_autopilot(self, hb: Heartbeat) -> bool:
        """Whether ``hb`` is the autopilot's HEARTBEAT (see the class docstring)."""
        return self._autopilot_id is not None and (hb.system, hb.component) == self._autopilot_id

    def _identify_autopilot(self, hb: Heartbeat) -> bool:
        if self._autopilot_id is not None:
            return (hb.system, hb.component) == self._autopilot_id
        if hb.system != self.target_system:
            return False
        if hb.component == self.target_component or (
            hb.vehicle_type not in NOT_AUTOPILOT_TYPES and hb.autopilot != mavlink.MAV_AUTOPILOT_INVALID
        ):
            self._autopilot_id = (hb.system, hb.component)
            log.info("autopilot is %d/%d (MAV_AUTOPILOT %d)", hb.system, hb.component, hb.autopilot)
            return True
        return False

    def receive_data(self, data: bytes, now_s: float) -> list[Event]:
        """Feed received bytes (any chunking); return the events of the frames they complete."""
        buf = self._buf
        buf += data
        events: list[Event] = []
        pos = 0
        n = len(buf)
        while pos < n:
            stx = buf[pos]
            if stx not in (_STX_V1, _STX_V2):
                match = _STX_RE.search(buf, pos)
                self._mark_bad()
                pos = match.start() if match else n
                continue
            if stx == _STX_V2:
                if n - pos < 3:
                    break
                incompat = buf[pos + 2]
                if incompat & ~_SIGNED:
                    self._mark_bad()
                    pos += 1
                    continue
                length = buf[pos + 1] + 12 + (mavlink.MAVLINK_SIGNATURE_BLOCK_LEN if incompat else 0)
            else:
                if n - pos < 2:
                    break
                length = buf[pos + 1] + 8
            if n - pos < length:
                break
            frame = buf[pos : pos + length]
            try:
                msg = self._rx.decode(frame)
            except Exception as exc:  # generated third-party code: any failure is one bad frame
                log.debug("bad frame at offset %d: %s", pos, exc)
                self._mark_bad()
                pos += 1
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):
                if n - pos == length:
                    break  # wait for the next byte: is this frame followed by a marker?
                if buf[pos + length] not in (_STX_V1, _STX_V2):
                    self._mark_bad()
                    pos += 1
                    continue
                msg_id = frame[7] | frame[8] << 8 | frame[9] << 16 if stx == _STX_V2 else frame[5]
                type_name = f"UNKNOWN_{msg_id}"
            else:
                msg_id = msg.get_msgId()
                type_name = msg.get_type()
            if self._signing is not None:
                verdict = self._signing.verify(frame, msg_id, self._clock())
                if verdict is Verdict.BAD_SIGNATURE:
                    # The signature is outside the CRC: this may be a truncated frame that took
                    # the next frame's first bytes as its signature. Resynchronise as after a bad
                    # CRC, but count it here, not as a bad frame.
                    self._in_junk = True
                    pos += 1
                    continue
                if verdict is not Verdict.OK:
                    pos += length  # a genuine frame, just not acceptable: skip it whole
                    self._in_junk = False
                    continue
            pos += length
            self._in_junk = False
            if isinstance(msg, mavlink.MAVLink_unknown):
                self._unknown += 1
            self._frames += 1
            self._by_message[type_name] += 1
            if self._autopilot_id is not None and _source(frame) == self._autopilot_id:
                self.autopilot_frames += 1
            if self.on_frame is not None:
                self.on_frame(Direction.IN, bytes(frame), now_s)
            decoder = self._decoders.get(msg.get_msgId())
            if decoder is None:
                continue
            event = decoder(msg, now_s)
            if isinstance(event, tuple):
                events.extend(event)
            elif event is not None:
                events.append(event)
        del buf[:pos]
        return events

    def _mark_bad(self) -> None:
        """Count one bad region: consecutive junk/bad starts count once, whatever the chunking."""
        if not self._in_junk:
            self._bad += 1
            self._in_junk = True

def _source(frame: bytes | bytearray) -> tuple[int, int]:
    """(system, component) from a MAVLink 1 or 2 frame's header."""
    return (frame[5], frame[6]) if frame[0] == _STX_V2 else (frame[3], frame[4])
