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
import math
import re
import struct
import time
from collections import Counter
from collections.abc import Callable, Iterable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavlink.events import (
    BatteryStatus,
    BeaconInputSpec,
    BeaconKind,
    BeaconMeasurement,
    CommandAck,
    Direction,
    EkfStatus,
    Event,
    ExtendedSysState,
    GlobalPosition,
    GpsGlobalOrigin,
    Heartbeat,
    HomePosition,
    LandedState,
    LocalPosition,
    ParamValue,
    Setpoint,
    Stats,
    StatusText,
)
from companion.mavlink.signing import SigningSession, SigningSpec, SigningStats, Verdict

log = logging.getLogger(__name__)

FrameHook = Callable[[Direction, bytes, float], None]
"""``on_frame(direction, raw_frame, time_s)``: every good received frame and every sent frame."""

_STX_V1 = 0xFE
_STX_V2 = 0xFD
_STX_RE = re.compile(b"[\xfd\xfe]")
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_UINT16_MAX = 0xFFFF
_TYPE_MASK_IGNORE_YAW = 3072  # POSITION_TARGET_TYPEMASK_YAW_IGNORE | YAW_RATE_IGNORE
_TYPE_MASK_WITH_YAW = 2048  # POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
STATUSTEXT_MAX = 50
_NOT_AUTOPILOT_TYPES = {mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER}

# MAV_PARAM_TYPE -> struct format of the integer carried in PARAM_VALUE.param_value.
_PARAM_INT_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}


def command_name(command: int) -> str:
    """MAV_CMD name of ``command`` (``"MAV_CMD_<id>"`` if the dialect does not know it)."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD_{command}"


def result_name(result: int) -> str:
    """MAV_RESULT name of ``result``."""
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT_{result}"


def message_id(name: str) -> int:
    """Message id of a message name such as ``"LOCAL_POSITION_NED"`` (ValueError if unknown)."""
    value = getattr(mavlink, f"MAVLINK_MSG_ID_{name.upper()}", None)
    if not isinstance(value, int):
        raise ValueError(f"unknown MAVLink message name {name!r}")
    return value


def decode_param(raw: float, param_type: int, *, bytewise: bool) -> float | int:
    """PARAM_VALUE.param_value -> value (MAVLink parameter protocol, "parameter encoding").

    PX4 sends integers bytewise (the integer's bytes in the float's storage,
    MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot C-casts them to float.
    """
    fmt = _PARAM_INT_FORMATS.get(param_type)
    if fmt is None:
        return raw
    if bytewise:
        packed = struct.pack("<f", raw)
        return int(struct.unpack(fmt, packed[: struct.calcsize(fmt)])[0])
    return int(raw) if math.isfinite(raw) else 0


def encode_param(value: float, param_type: int, *, bytewise: bool) -> float:
    """value -> PARAM_SET.param_value, the inverse of :func:`decode_param`."""
    fmt = _PARAM_INT_FORMATS.get(param_type)
    if fmt is None:
        return float(value)
    if not math.isfinite(value) or value != int(value):
        raise ValueError(f"integer parameter type {param_type} needs an integer, got {value!r}")
    if bytewise:
        packed = struct.pack(fmt, int(value)).ljust(4, b"\x00")
        return float(struct.unpack("<f", packed)[0])
    return float(int(value))


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class Endpoint:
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
        self._statustext_id = 0
        self._frames = 0
        self._bad = 0
        self._unknown = 0
        self._invalid = 0
        self._sent = 0
        self._duplicates = 0
        # (system, component, kind) -> (time_boot_ms, raw value) of the last beacon measurement
        self._last_beacon: dict[tuple[int, int, str], tuple[int, float]] = {}
        self._by_message: Counter[str] = Counter()
        self._decoders: dict[int, Callable[[Any, float], Event | None]] = {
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
            by_message=dict(self._by_message),
        )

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
            hb.vehicle_type not in _NOT_AUTOPILOT_TYPES and hb.autopilot != mavlink.MAV_AUTOPILOT_INVALID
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
            if self.on_frame is not None:
                self.on_frame(Direction.IN, bytes(frame), now_s)
            decoder = self._decoders.get(msg.get_msgId())
            if decoder is None:
                continue
            event = decoder(msg, now_s)
            if event is not None:
                events.append(event)
        del buf[:pos]
        return events

    def _mark_bad(self) -> None:
        """Count one bad region: consecutive junk/bad starts count once, whatever the chunking."""
        if not self._in_junk:
            self._bad += 1
            self._in_junk = True

    def _drop(self, msg: Any, why: str) -> None:
        self._invalid += 1
        log.debug("dropped %s from %d/%d: %s", msg.get_type(), msg.get_srcSystem(),
                  msg.get_srcComponent(), why)

    @staticmethod
    def _src(msg: Any, now_s: float) -> dict[str, Any]:
        return {"system": msg.get_srcSystem(), "component": msg.get_srcComponent(), "received_s": now_s}

    def _heartbeat(self, msg: Any, now_s: float) -> Heartbeat:
        hb = Heartbeat(
            **self._src(msg, now_s),
            autopilot=msg.autopilot,
            vehicle_type=msg.type,
            base_mode=msg.base_mode,
            custom_mode=msg.custom_mode,
            system_status=msg.system_status,
            armed=bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
        )
        if self._identify_autopilot(hb) and hb.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            self._bytewise_auto = hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
        return hb

    def _sys_status(self, msg: Any, now_s: float) -> BatteryStatus:
        return BatteryStatus(
            **self._src(msg, now_s),
            source="SYS_STATUS",
            voltage_v=None if msg.voltage_battery == _UINT16_MAX else msg.voltage_battery / 1000.0,
            current_a=None if msg.current_battery < 0 else msg.current_battery / 100.0,
            remaining_frac=None if msg.battery_remaining < 0 else msg.battery_remaining / 100.0,
        )

    def _battery_status(self, msg: Any, now_s: float) -> BatteryStatus:
        # Cells at UINT16_MAX are unused; cell 0 alone may hold the pack voltage (BATTERY_STATUS).
        cells = [v for v in list(msg.voltages) + list(msg.voltages_ext or []) if 0 < v < _UINT16_MAX]
        return BatteryStatus(
            **self._src(msg, now_s),
            source="BATTERY_STATUS",
            voltage_v=sum(cells) / 1000.0 if cells else None,
            current_a=None if msg.current_battery < 0 else msg.current_battery / 100.0,
            remaining_frac=None if msg.battery_remaining < 0 else msg.battery_remaining / 100.0,
        )

    def _local_position(self, msg: Any, now_s: float) -> LocalPosition | None:
        if not _finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz):
            self._drop(msg, "non-finite position or velocity")
            return None
        return LocalPosition(
            **self._src(msg, now_s),
            time_boot_s=msg.time_boot_ms / 1000.0,
            north_m=msg.x, east_m=msg.y, down_m=msg.z,
            vn_m_s=msg.vx, ve_m_s=msg.vy, vd_m_s=msg.vz,
        )  # fmt: skip

    def _global_position(self, msg: Any, now_s: float) -> GlobalPosition | None:
        lat, lon = msg.lat / 1e7, msg.lon / 1e7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self._drop(msg, f"latitude/longitude out of range: {lat}, {lon}")
            return None
        return GlobalPosition(
            **self._src(msg, now_s),
            time_boot_s=msg.time_boot_ms / 1000.0,
            lat_deg=lat,
            lon_deg=lon,
            alt_m=msg.alt / 1000.0,
            relative_alt_m=msg.relative_alt / 1000.0,
            vn_m_s=msg.vx / 100.0,
            ve_m_s=msg.vy / 100.0,
            vd_m_s=msg.vz / 100.0,
            heading_deg=None if msg.hdg == _UINT16_MAX else msg.hdg / 100.0,
        )

    def _home_position(self, msg: Any, now_s: float) -> HomePosition | None:
        lat, lon = msg.latitude / 1e7, msg.longitude / 1e7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0) or not _finite(msg.x, msg.y, msg.z):
            self._drop(msg, "home position out of range or non-finite")
            return None
        return HomePosition(
            **self._src(msg, now_s),
            lat_deg=lat, lon_deg=lon, alt_m=msg.altitude / 1000.0,
            north_m=msg.x, east_m=msg.y, down_m=msg.z,
        )  # fmt: skip

    def _gps_global_origin(self, msg: Any, now_s: float) -> GpsGlobalOrigin | None:
        lat, lon = msg.latitude / 1e7, msg.longitude / 1e7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self._drop(msg, "global origin out of range")
            return None
        return GpsGlobalOrigin(**self._src(msg, now_s), lat_deg=lat, lon_deg=lon, alt_m=msg.altitude / 1000.0)

    def _extended_sys_state(self, msg: Any, now_s: float) -> ExtendedSysState | None:
        try:
            landed = LandedState(msg.landed_state)
        except ValueError:
            self._drop(msg, f"unknown landed_state {msg.landed_state}")
            return None
        return ExtendedSysState(**self._src(msg, now_s), landed_state=landed, vtol_state=msg.vtol_state)

    def _ekf_status_report(self, msg: Any, now_s: float) -> EkfStatus:
        f = msg.flags
        return EkfStatus(
            **self._src(msg, now_s),
            source="EKF_STATUS_REPORT",
            flags=f,
            attitude_ok=bool(f & mavlink.EKF_ATTITUDE),
            vel_horiz_ok=bool(f & mavlink.EKF_VELOCITY_HORIZ),
            pos_horiz_rel_ok=bool(f & mavlink.EKF_POS_HORIZ_REL),
            pos_horiz_abs_ok=bool(f & mavlink.EKF_POS_HORIZ_ABS),
            pos_vert_abs_ok=bool(f & mavlink.EKF_POS_VERT_ABS),
            pred_pos_horiz_abs_ok=bool(f & mavlink.EKF_PRED_POS_HORIZ_ABS),
            const_pos_mode=bool(f & mavlink.EKF_CONST_POS_MODE),
            uninitialized=bool(f & mavlink.EKF_UNINITIALIZED),
            gps_glitch=bool(f & mavlink.EKF_GPS_GLITCHING),
        )

    def _estimator_status(self, msg: Any, now_s: float) -> EkfStatus:
        f = msg.flags
        return EkfStatus(
            **self._src(msg, now_s),
            source="ESTIMATOR_STATUS",
            flags=f,
            attitude_ok=bool(f & mavlink.ESTIMATOR_ATTITUDE),
            vel_horiz_ok=bool(f & mavlink.ESTIMATOR_VELOCITY_HORIZ),
            pos_horiz_rel_ok=bool(f & mavlink.ESTIMATOR_POS_HORIZ_REL),
            pos_horiz_abs_ok=bool(f & mavlink.ESTIMATOR_POS_HORIZ_ABS),
            pos_vert_abs_ok=bool(f & mavlink.ESTIMATOR_POS_VERT_ABS),
            pred_pos_horiz_abs_ok=bool(f & mavlink.ESTIMATOR_PRED_POS_HORIZ_ABS),
            const_pos_mode=bool(f & mavlink.ESTIMATOR_CONST_POS_MODE),
            uninitialized=f == 0,
            gps_glitch=bool(f & mavlink.ESTIMATOR_GPS_GLITCH),
        )

    def _command_ack(self, msg: Any, now_s: float) -> CommandAck:
        return CommandAck(
            **self._src(msg, now_s),
            command=msg.command,
            result=msg.result,
            progress=msg.progress or 0,
            result_param2=msg.result_param2 or 0,
            target_system=msg.target_system or 0,
            target_component=msg.target_component or 0,
        )

    def _param_value(self, msg: Any, now_s: float) -> ParamValue:
        return ParamValue(
            **self._src(msg, now_s),
            name=msg.param_id,
            value=decode_param(msg.param_value, msg.param_type, bytewise=self.param_bytewise),
            raw_value=msg.param_value,
            type=msg.param_type,
            index=msg.param_index,
            count=msg.param_count,
        )

    def _statustext(self, msg: Any, now_s: float) -> StatusText:
        text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
        return StatusText(
            **self._src(msg, now_s),
            severity=msg.severity,
            text=text,
            chunk_id=msg.id or 0,
            chunk_seq=msg.chunk_seq or 0,
        )

    def _named_value_float(self, msg: Any, now_s: float) -> BeaconMeasurement | None:
        spec = self.beacon
        if spec.source != "named_value_float":
            return None
        if spec.component is not None and msg.get_srcComponent() != spec.component:
            return None
        name = msg.name if isinstance(msg.name, str) else bytes(msg.name).decode("ascii", "replace")
        kind: BeaconKind
        if name == spec.range_name:
            kind = "range"
        elif name == spec.rss_name:
            kind = "rss"
        else:
            return None
        if not math.isfinite(msg.value):
            self._drop(msg, f"non-finite {name}")
            return None
        if self._repeated(msg, kind, float(msg.value)):
            return None
        return BeaconMeasurement(
            **self._src(msg, now_s), kind=kind, value=float(msg.value),
            time_boot_s=msg.time_boot_ms / 1000.0,
        )  # fmt: skip

    def _distance_sensor(self, msg: Any, now_s: float) -> BeaconMeasurement | None:
        spec = self.beacon
        if spec.source != "distance_sensor" or msg.id != spec.sensor_id:
            return None
        if spec.component is not None and msg.get_srcComponent() != spec.component:
            return None
        if msg.current_distance == _UINT16_MAX:
            self._drop(msg, "current_distance unknown (UINT16_MAX)")
            return None
        if self._repeated(msg, "range", float(msg.current_distance)):
            return None
        return BeaconMeasurement(
            **self._src(msg, now_s), kind="range", value=msg.current_distance / 100.0,
            time_boot_s=msg.time_boot_ms / 1000.0,
        )  # fmt: skip

    def _repeated(self, msg: Any, kind: BeaconKind, raw: float) -> bool:
        """Whether this beacon frame repeats the previous one of ``kind`` from its source."""
        source = (msg.get_srcSystem(), msg.get_srcComponent(), kind)
        stamp = (msg.time_boot_ms, raw)
        if msg.time_boot_ms == 0 or self._last_beacon.get(source) != stamp:
            self._last_beacon[source] = stamp
            return False
        self._duplicates += 1
        level = logging.WARNING if self._duplicates == 1 else logging.DEBUG
        log.log(level, "dropped a duplicate %s from %d/%d (time_boot_ms %d, value %g): the frame "
                "arrived twice (router loop or two routes?); counted in stats.duplicate_measurements",
                kind, source[0], source[1], msg.time_boot_ms, raw)
        return True

    # ----------------------------------------------------------------- outbound

    def _pack(self, msg: Any) -> bytes:
        if self._signing is not None and self._mav.signing.sign_outgoing:
            self._mav.signing.timestamp = self._signing.next_timestamp(self._clock())
        raw = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self._sent += 1
        if self.on_frame is not None:
            self.on_frame(Direction.OUT, raw, self._clock())
        return bytes(raw)

    def time_boot_ms(self) -> int:
        """Milliseconds since this endpoint was created (our 'boot'), wrapped to uint32."""
        return int((self._clock() - self._start_s) * 1000.0) & 0xFFFFFFFF

    def heartbeat(self, system_status: int = mavlink.MAV_STATE_ACTIVE) -> bytes:
        """HEARTBEAT as an onboard controller: MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID."""
        return self._pack(self._mav.heartbeat_encode(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, system_status,
        ))  # fmt: skip

    def command_long(self, command: int, *params: float, confirmation: int = 0) -> bytes:
        """COMMAND_LONG to the target with up to seven params (missing ones are 0)."""
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        return self._pack(self._mav.command_long_encode(
            self.target_system, self.target_component, command, confirmation & 0xFF, *p,
        ))  # fmt: skip

    def command_int(
        self,
        command: int,
        *,
        frame: int,
        params: Iterable[float] = (),
        x: int = 0,
        y: int = 0,
        z: float = 0.0,
        current: int = 0,
        autocontinue: int = 0,
    ) -> bytes:
        """COMMAND_INT to the target: params 1..4, x/y as degE7 (or local *1e4), z as float."""
        p = [float(v) for v in params]
        if len(p) > 4:
            raise ValueError(f"COMMAND_INT takes at most 4 params, got {len(p)}")
        p += [0.0] * (4 - len(p))
        return self._pack(self._mav.command_int_encode(
            self.target_system, self.target_component, frame, command, current, autocontinue,
            *p, x, y, z,
        ))  # fmt: skip

    @staticmethod
    def interval_us(interval_s: float | None) -> float:
        """MAV_CMD_SET_MESSAGE_INTERVAL param2: µs, -1 disables, 0 (``None``) = default rate."""
        if interval_s is None:
            return 0.0
        if interval_s < 0:
            return -1.0
        if interval_s == 0 or not math.isfinite(interval_s):
            raise ValueError(f"interval_s must be > 0, < 0 (disable) or None, got {interval_s!r}")
        return float(round(interval_s * 1e6))

    def set_message_interval(self, msg_id: int, interval_s: float | None) -> bytes:
        """COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL(msg_id, interval µs)."""
        return self.command_long(
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, self.interval_us(interval_s)
        )

    def request_data_stream(self, stream_id: int, rate_hz: int, start: bool = True) -> bytes:
        """REQUEST_DATA_STREAM (deprecated, still honoured by ArduPilot)."""
        return self._pack(self._mav.request_data_stream_encode(
            self.target_system, self.target_component, stream_id, rate_hz, int(start),
        ))  # fmt: skip

    @staticmethod
    def _param_id(name: str) -> bytes:
        raw = name.encode("ascii")
        if not raw or len(raw) > 16:
            raise ValueError(f"parameter name must be 1 to 16 ASCII characters, got {name!r}")
        return raw

    def param_request_read(self, name: str) -> bytes:
        """PARAM_REQUEST_READ by name (param_index -1)."""
        return self._pack(self._mav.param_request_read_encode(
            self.target_system, self.target_component, self._param_id(name), -1,
        ))  # fmt: skip

    def param_request_list(self) -> bytes:
        """PARAM_REQUEST_LIST."""
        return self._pack(
            self._mav.param_request_list_encode(self.target_system, self.target_component)
        )

    def param_set(self, name: str, value: float, param_type: int) -> bytes:
        """PARAM_SET, with the value encoded for the link's parameter encoding."""
        wire = encode_param(value, param_type, bytewise=self.param_bytewise)
        return self._pack(self._mav.param_set_encode(
            self.target_system, self.target_component, self._param_id(name), wire, param_type,
        ))  # fmt: skip

    def setpoint_local_ned(self, sp: Setpoint) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_LOCAL_NED, position + velocity + acceleration.

        type_mask 3072 (ignore yaw and yaw rate) or 2048 (ignore yaw rate) when ``sp.yaw_rad`` is
        set; all three axes always (ArduPilot needs whole vectors). x = north, y = east, z = down.
        """
        mask = _TYPE_MASK_IGNORE_YAW if sp.yaw_rad is None else _TYPE_MASK_WITH_YAW
        return self._pack(self._mav.set_position_target_local_ned_encode(
            self.time_boot_ms(), self.target_system, self.target_component,
            mavlink.MAV_FRAME_LOCAL_NED, mask,
            sp.north_m, sp.east_m, sp.down_m, sp.vn_m_s, sp.ve_m_s, sp.vd_m_s,
            sp.an_m_s2, sp.ae_m_s2, sp.ad_m_s2,
            0.0 if sp.yaw_rad is None else sp.yaw_rad, 0.0,
        ))  # fmt: skip

    def set_mode(self, base_mode: int, custom_mode: int) -> bytes:
        """SET_MODE (deprecated in favour of MAV_CMD_DO_SET_MODE, still honoured by ArduPilot)."""
        return self._pack(self._mav.set_mode_encode(self.target_system, base_mode, custom_mode))

    def statustext(self, severity: int, text: str) -> list[bytes]:
        """STATUSTEXT frames for ``text``: one if it fits in 50 bytes, else chunks sharing a
        non-zero ``id`` with ``chunk_seq`` 0, 1, ...; an empty chunk ends a text whose length is a
        multiple of 50 (MAVLink STATUSTEXT chunking)."""
        if not 0 <= severity <= 7:
            raise ValueError(f"severity must be a MAV_SEVERITY in 0..7, got {severity}")
        chunks = _utf8_chunks(text, STATUSTEXT_MAX)
        if len(chunks) == 1 and len(chunks[0]) < STATUSTEXT_MAX:
            return [self._pack(self._mav.statustext_encode(severity, chunks[0], 0, 0))]
        self._statustext_id = self._statustext_id % 0xFFFF + 1
        if len(chunks[-1]) == STATUSTEXT_MAX:
            chunks.append(b"")
        return [
            self._pack(self._mav.statustext_encode(severity, chunk, self._statustext_id, seq))
            for seq, chunk in enumerate(chunks)
        ]


def _utf8_chunks(text: str, limit: int) -> list[bytes]:
    """Split ``text`` into UTF-8 pieces of at most ``limit`` bytes without cutting a character."""
    chunks: list[bytes] = []
    current = b""
    for ch in text:
        enc = ch.encode("utf-8")
        if len(current) + len(enc) > limit:
            chunks.append(current)
            current = b""
        current += enc
    chunks.append(current)
    return chunks
