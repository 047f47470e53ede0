"""The frames the companion sends: heartbeat, commands, parameters, setpoints, STATUSTEXT. Mixed
into :class:`~companion.mavlink.endpoint.Endpoint`, whose codec packs (and signs) them."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mavlink.events import Direction, Setpoint
from companion.mavlink.signing import SigningSession
from companion.mavlink.wire import (
    STATUSTEXT_MAX,
    TYPE_MASK_IGNORE_YAW,
    TYPE_MASK_WITH_YAW,
    encode_param,
    utf8_chunks,
)

FrameHook = Callable[[Direction, bytes, float], None]
"""``on_frame(direction, raw_frame, time_s)``: every good received frame and every sent frame."""


class Encoders:
    """Frames to send, for :class:`~companion.mavlink.endpoint.Endpoint`."""

    target_system: int
    target_component: int
    on_frame: FrameHook | None
    _clock: Callable[[], float]
    _mav: Any
    _sent: int
    _signing: SigningSession | None
    _start_s: float
    _statustext_id: int

    @property
    def param_bytewise(self) -> bool:
        raise NotImplementedError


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
        mask = TYPE_MASK_IGNORE_YAW if sp.yaw_rad is None else TYPE_MASK_WITH_YAW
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
        chunks = utf8_chunks(text, STATUSTEXT_MAX)
        if len(chunks) == 1 and len(chunks[0]) < STATUSTEXT_MAX:
            return [self._pack(self._mav.statustext_encode(severity, chunks[0], 0, 0))]
        self._statustext_id = self._statustext_id % 0xFFFF + 1
        if len(chunks[-1]) == STATUSTEXT_MAX:
            chunks.append(b"")
        return [
            self._pack(self._mav.statustext_encode(severity, chunk, self._statustext_id, seq))
            for seq, chunk in enumerate(chunks)
        ]
