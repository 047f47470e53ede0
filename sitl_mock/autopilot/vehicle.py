"""The state the parts of the mock autopilot share, and the one way out.

`Vehicle` holds what the parts read from one another: the configuration and flavour, the
parameters and the speed limits derived from them, the simulated clock, the physical state,
arming, the flight mode, home and the landed state. It also holds the outgoing side: the frames
queued for the wire (`send`, `statustext`) and the follow-ups of the COMMAND_ACK being answered.
Each part (guidance, commands, modes, telemetry, microservices) owns the rest of its state.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock.config import Flavour, MockConfig
from sitl_mock.dynamics import Limits, State, Vec3
from sitl_mock.flavours import ARDUPILOT_MODES, ModeSpec, mode_named
from sitl_mock.geo import GeoPoint, ned_to_geodetic
from sitl_mock.params import ARDUPILOT_PARAMS, PX4_PARAMS, ParamEncoding, ParamTable
from sitl_mock.signing import Signer
from sitl_mock.stats import StatsRecorder

log = logging.getLogger(__name__)

M = mavlink2


STATUSTEXT_LEN = 50  # bytes of STATUSTEXT.text


def statustext_chunks(text: str) -> list[bytes]:
    """`text` (UTF-8) as STATUSTEXT.text pieces, as the MAVLink 2 STATUSTEXT extension fields
    (`id`, `chunk_seq`, message_definitions common.xml) allow: up to 50 bytes is one message
    (id 0: "the only chunk ... emitted immediately"); a longer text is cut into 50-byte chunks
    sent with one non-zero id and chunk_seq 0, 1, ..., never inside a UTF-8 character; "any
    null character in the text field is taken to mean this was the last chunk", so a text whose
    length is a multiple of 50 ends with an empty chunk. (PX4's MavlinkStreamStatustext,
    src/modules/mavlink/streams/STATUSTEXT.hpp, chunks the same way but sends no empty chunk
    after an exact multiple of 50.)"""
    data = text.encode("utf-8")
    if len(data) <= STATUSTEXT_LEN:
        return [data]
    chunks: list[bytes] = []
    while data:
        cut = min(STATUSTEXT_LEN, len(data))
        while cut < len(data) and (data[cut] & 0xC0) == 0x80:  # a UTF-8 continuation byte
            cut -= 1
        chunks.append(data[:cut])
        data = data[cut:]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")
    return chunks


def param_table(config: MockConfig) -> ParamTable:
    """The flavour's parameter table with the configured overrides: `params`, and
    `max_speed_m_s` / `max_accel_m_s2` for the speed and acceleration parameters unless
    `params` names them; ValueError on a name the flavour does not have."""
    is_px4 = config.flavour is Flavour.PX4
    encoding = ParamEncoding.BYTEWISE if is_px4 else ParamEncoding.C_CAST
    overrides = dict(config.params)
    if config.max_speed_m_s is not None:
        overrides.setdefault(*(("MPC_XY_VEL_MAX", config.max_speed_m_s) if is_px4
                               else ("WPNAV_SPEED", config.max_speed_m_s * 100.0)))
    if config.max_accel_m_s2 is not None:
        overrides.setdefault(*(("MPC_ACC_HOR_MAX", config.max_accel_m_s2) if is_px4
                               else ("WPNAV_ACCEL", config.max_accel_m_s2 * 100.0)))
    specs = PX4_PARAMS if is_px4 else ARDUPILOT_PARAMS
    unknown = sorted(set(overrides) - {s.name for s in specs})
    if unknown:
        raise ValueError(f"unknown {config.flavour.value} parameter(s): {', '.join(unknown)}")
    return ParamTable(specs, encoding, overrides)


class Vehicle:
    """Shared state of one autopilot; `boot()` resets what a reboot resets."""

    def __init__(self, config: MockConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.flavour = config.flavour
        self.is_px4 = config.flavour is Flavour.PX4
        self.rng = rng
        self.mav = M.MAVLink(None, srcSystem=config.system_id, srcComponent=config.component_id)
        self.mav.robust_parsing = True
        self.signer = Signer(config.signing, config.speedup) if config.signing is not None else None
        if self.signer is not None:
            self.signer.attach(self.mav)
            self.signer.advance(0.0)
        self.recorder = StatsRecorder()
        self.params = param_table(config)
        self.state = State(pos_ned_m=(config.start_ned_m[0], config.start_ned_m[1], 0.0))
        self.t_s = 0.0
        self.statustexts: list[str] = []
        self.out: list[bytes] = []
        # run in order once the COMMAND_ACK being answered is queued (see Commands.dispatch)
        self.after_ack: list[Callable[[], None]] = []
        self._failed_kinds: set[str] = set()  # message types / commands whose handler raised
        self._statustext_id = 0  # the id of the last chunked STATUSTEXT
        self.boot(0.0)

    def boot(self, t_s: float) -> None:
        self.boot_t = t_s
        self.armed = False
        self.arm_t = 0.0
        self.mode: ModeSpec = (mode_named(self.flavour, "AUTO.LOITER") if self.is_px4
                               else ARDUPILOT_MODES[0])
        self.mode_t = t_s
        self.home_ned: Vec3 | None = None
        self.landed_state = M.MAV_LANDED_STATE_ON_GROUND
        self.limits = self.limits_from_params()

    @property
    def time_boot_ms(self) -> int:
        return int((self.t_s - self.boot_t) * 1000.0) & 0xFFFFFFFF

    # ------------------------------------------------------------------ out

    def send(self, msg: Any) -> None:
        self.out.append(msg.pack(self.mav))
        self.recorder.frames_sent += 1

    def statustext(self, severity: int, text: str) -> None:
        """Send `text` as STATUSTEXT, chunked as MAVLink 2 allows (see `statustext_chunks`)."""
        log.info("STATUSTEXT %s", text)
        self.statustexts.append(text)
        chunks = statustext_chunks(text)
        text_id = 0
        if len(chunks) > 1:
            self._statustext_id = self._statustext_id % 0xFFFF + 1  # 1..65535, never 0
            text_id = self._statustext_id
        for seq, chunk in enumerate(chunks):
            self.send(self.mav.statustext_encode(severity, chunk, text_id, seq))

    def deny(self, text: str) -> int:
        """Refuse a command with a reason: PX4 answers TEMPORARILY_REJECTED, ArduPilot FAILED."""
        self.statustext(M.MAV_SEVERITY_CRITICAL, text)
        return M.MAV_RESULT_TEMPORARILY_REJECTED if self.is_px4 else M.MAV_RESULT_FAILED

    def take_frames(self) -> list[bytes]:
        out, self.out = self.out, []
        return out

    def handler_failed(self, kind: str) -> None:
        """Log a handler's exception: the first per kind as a WARNING with traceback, the rest
        at DEBUG (a client repeating a bad message at 20 Hz must not flood the log)."""
        self.recorder.handler_errors += 1
        first = kind not in self._failed_kinds
        self._failed_kinds.add(kind)
        log.log(logging.WARNING if first else logging.DEBUG,
                "handling %s failed%s", kind,
                "" if first else " again", exc_info=True)

    # ------------------------------------------------------------------ queries

    def for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.config.system_id):
            return False
        return target_component is None or target_component in (0, self.config.component_id)

    def gps_lost(self, t_s: float) -> bool:
        return any(w.contains(t_s) for w in self.config.faults.gps_loss)

    def prearm_ready(self, t_s: float) -> bool:
        """The checks that only wait for the boot to finish have passed (--ready-after)."""
        return (t_s - self.boot_t) >= self.config.effective_ready_after_s

    def position_valid(self, t_s: float) -> bool:
        return (t_s - self.boot_t) >= self.config.effective_ekf_delay_s and not self.gps_lost(t_s)

    def limits_from_params(self) -> Limits:
        p = self.params.get
        if self.is_px4:
            return Limits(max_speed_h_m_s=p("MPC_XY_VEL_MAX"), max_speed_up_m_s=p("MPC_Z_VEL_MAX_UP"),
                          max_speed_down_m_s=p("MPC_Z_VEL_MAX_DN"),
                          max_accel_h_m_s2=p("MPC_ACC_HOR_MAX"))
        return Limits(max_speed_h_m_s=p("WPNAV_SPEED") / 100.0,
                      max_speed_up_m_s=p("WPNAV_SPEED_UP") / 100.0,
                      max_speed_down_m_s=p("WPNAV_SPEED_DN") / 100.0,
                      max_accel_h_m_s2=p("WPNAV_ACCEL") / 100.0)

    def reported_pos(self) -> Vec3:
        """The position as reported: the true one plus --pos-noise (one draw per call)."""
        p = self.state.pos_ned_m
        s = self.config.pos_noise_m
        if s <= 0.0:
            return p
        n = self.rng.normal(0.0, s, 3)
        return (p[0] + float(n[0]), p[1] + float(n[1]), p[2] + float(n[2]))

    def geo(self, pos: Vec3) -> GeoPoint:
        return ned_to_geodetic(self.config.home, pos[0], pos[1], pos[2])

    def home_geo(self) -> GeoPoint | None:
        return None if self.home_ned is None else self.geo(self.home_ned)
