"""Helpers for the sitl_mock tests: a sans-I/O client harness and free loopback ports."""

from __future__ import annotations

import contextlib
import math
import socket
from collections.abc import Iterator
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from timescale import wall_s

from sitl_mock import MockConfig, MockSitlThread, Simulation

M = mavlink2


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A loopback port free right now (bind 0, read it, release it)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def mavutil_over_tcp(config: MockConfig, *, source_system: int = 255, source_component: int = 190,
                     ready_sim_s: float | None = None) -> Iterator[tuple[MockSitlThread, Any]]:
    """The mock on a real TCP port and a mavutil client on it, as a ground station connects:
    the first HEARTBEAT seen and ``ready_sim_s`` of simulated time gone (default: at least 1 s,
    the EKF ready and home set, the pre-arm checks passed)."""
    if ready_sim_s is None:
        ready_sim_s = max(1.0, config.effective_ekf_delay_s, config.effective_ready_after_s)
    with MockSitlThread(config, "tcpin:127.0.0.1:0") as sitl:
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{sitl.local_address[1]}",
                                          source_system=source_system, source_component=source_component,
                                          dialect="ardupilotmega")
        try:
            assert conn.wait_heartbeat(timeout=wall_s(5)) is not None
            sitl.wait_sim_time(ready_sim_s)
            yield sitl, conn
        finally:
            conn.close()


class Harness:
    """Drives a Simulation in simulated time with frames from a fake companion (1, 191)."""

    def __init__(self, config: MockConfig, src_component: int = 191) -> None:
        self.sim = Simulation(config)
        self.ap = self.sim.autopilot
        self.tx = M.MAVLink(None, srcSystem=1, srcComponent=src_component)
        self.rx = M.MAVLink(None, srcSystem=255, srcComponent=0)
        self.rx.robust_parsing = True
        self.received: list[Any] = []

    @property
    def t(self) -> float:
        return self.sim.t_s

    def send(self, msg: Any) -> None:
        self.sim.receive_data(msg.pack(self.tx), self.sim.t_s)
        self._collect()

    def _collect(self) -> None:
        for frame in self.sim.data_to_send():
            for m in self.rx.parse_buffer(frame) or []:
                self.received.append(m)

    def run(self, duration_s: float, every_s: float | None = None,
            each: Any = None) -> None:
        """Advance by duration_s; optionally call each() every every_s (e.g. to stream)."""
        end = self.sim.t_s + duration_s
        next_call = self.sim.t_s
        while self.sim.t_s < end - 1e-9:
            if each is not None and every_s is not None and self.sim.t_s >= next_call - 1e-9:
                each()
                next_call += every_s
            self.sim.advance(self.sim.t_s + self.sim.dt_s)
            self._collect()

    def until_ready(self, timeout_s: float = 10.0) -> None:
        """Run until the mock's arming checks pass (pre-arm checks after --ready-after, a
        position): what a client waits for with SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK."""
        end = self.sim.t_s + timeout_s
        while not self.ap.ready_to_arm:
            assert self.sim.t_s < end, "the mock did not become ready to arm"
            self.run(self.sim.dt_s)

    def take(self, mtype: str | None = None) -> list[Any]:
        """Messages received so far (of one type), then forget all of them."""
        got = [m for m in self.received if mtype is None or m.get_type() == mtype]
        self.received = []
        return got

    def of(self, mtype: str) -> list[Any]:
        return [m for m in self.received if m.get_type() == mtype]

    def command(self, command: int, *params: float, target_component: int = 1) -> int:
        """COMMAND_LONG; returns the COMMAND_ACK result."""
        p = list(params) + [0.0] * (7 - len(params))
        self.received = []
        self.send(self.tx.command_long_encode(1, target_component, command, 0, *p))
        acks = [m for m in self.received if m.get_type() == "COMMAND_ACK"
                and m.command == command]
        assert len(acks) == 1, f"expected one ACK for {command}, got {acks}"
        return int(acks[0].result)

    def setpoint(self, type_mask: int, pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 vel: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 acc: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw: float = 0.0,
                 frame: int = M.MAV_FRAME_LOCAL_NED) -> None:
        self.send(self.tx.set_position_target_local_ned_encode(
            int(self.sim.t_s * 1000), 1, 1, frame, type_mask, *pos, *vel, *acc, yaw, 0.0))

    def set_mode_px4(self, main: int, sub: int = 0) -> int:
        return self.command(M.MAV_CMD_DO_SET_MODE, 1, main, sub)

    def set_mode_ap(self, mode: int) -> int:
        return self.command(M.MAV_CMD_DO_SET_MODE, 1, mode)

    def position(self) -> tuple[float, float, float]:
        return self.ap.state.pos_ned_m

    def horizontal_distance(self, n: float, e: float) -> float:
        p = self.position()
        return math.hypot(p[0] - n, p[1] - e)


# type masks (ignore bits) used by the companion
POS_ONLY = 0b110111111000  # 3576: position, yaw and yaw rate ignored
POS_VEL = 0b110111000000  # 3520
POS_VEL_ACC = 3072
