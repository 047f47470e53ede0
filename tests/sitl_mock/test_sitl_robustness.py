"""A bad message costs one answer, never the link, the rest of the datagram or the simulation."""

from __future__ import annotations

import asyncio
import math
import socket
import time
from typing import Any

import pytest
from sitl_support import Harness, M, free_port
from timescale import mock_speedup, wall_s

from sitl_mock import FaultConfig, Flavour, MockConfig, MockSitl, MockSitlThread

pytestmark = pytest.mark.timeout(60)
NAN = math.nan


def _tx() -> Any:
    return M.MAVLink(None, srcSystem=255, srcComponent=190)


def _collect(recv: Any, secs: float) -> tuple[list[Any], bool]:
    """Messages received for ``wall_s(secs)`` real seconds, and whether the peer hung up."""
    rx = M.MAVLink(None)
    rx.robust_parsing = True
    out: list[Any] = []
    deadline = time.monotonic() + wall_s(secs)
    while time.monotonic() < deadline:
        try:
            data = recv()
        except TimeoutError:
            continue
        if not data:
            return out, True
        out += rx.parse_buffer(data) or []
    return out, False


def _acks(msgs: list[Any]) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in msgs if m.get_type() == "COMMAND_ACK"]


def _bad_then_good(tx: Any) -> bytes:
    bad = tx.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, NAN, 0, 0, 0, 0, 0, 0)
    good = tx.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                  M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    return bytes(bad.pack(tx)) + bytes(good.pack(tx))


@pytest.mark.parametrize("latency_s", [0.0, 0.02])  # with latency the sim task handles it
def test_nan_param_over_tcp_is_denied_and_the_link_and_sim_live_on(latency_s: float) -> None:
    config = MockConfig(flavour=Flavour.PX4, speedup=mock_speedup(2.0),
                        faults=FaultConfig(latency_s=latency_s))
    with MockSitlThread(config, "tcpin:127.0.0.1:0") as sitl, socket.create_connection(
            ("127.0.0.1", sitl.local_address[1])) as s:
        s.settimeout(0.1)
        _collect(lambda: s.recv(65536), 0.5)
        s.sendall(_bad_then_good(_tx()))
        got, eof = _collect(lambda: s.recv(65536), 1.5)
        assert not eof, "the mock hung up on the client"
        assert _acks(got) == [(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_DENIED),
                              (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_ACCEPTED)]
        assert any(m.get_type() == "AUTOPILOT_VERSION" for m in got)
        t0 = sitl.sitl.sim_time_s
        later, eof = _collect(lambda: s.recv(65536), 1.2)
        assert not eof and sitl.sitl.sim_time_s > t0 + 1.0  # the sim task still runs
        assert any(m.get_type() == "HEARTBEAT" for m in later)


def test_nan_param_in_one_udp_datagram_does_not_lose_the_next_message() -> None:
    port = free_port()
    with MockSitlThread(MockConfig(flavour=Flavour.ARDUPILOT, speedup=mock_speedup(2.0)),
                        f"udpin:127.0.0.1:{port}"), socket.socket(socket.AF_INET,
                                                                   socket.SOCK_DGRAM) as s:
        s.settimeout(0.1)
        tx = _tx()
        s.sendto(tx.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(tx), ("127.0.0.1", port))
        _collect(lambda: s.recvfrom(65536)[0], 0.3)
        s.sendto(_bad_then_good(tx), ("127.0.0.1", port))
        got, _ = _collect(lambda: s.recvfrom(65536)[0], 1.0)
        assert _acks(got) == [(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_DENIED),
                              (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_ACCEPTED)]


@pytest.mark.parametrize("flavour", [Flavour.PX4, Flavour.ARDUPILOT])
@pytest.mark.parametrize(("command", "params"), [
    (M.MAV_CMD_SET_MESSAGE_INTERVAL, (NAN, 100000.0)),
    (M.MAV_CMD_SET_MESSAGE_INTERVAL, (math.inf, 100000.0)),
    (M.MAV_CMD_GET_MESSAGE_INTERVAL, (NAN,)),
    (M.MAV_CMD_REQUEST_MESSAGE, (math.inf,)),
    (M.MAV_CMD_REQUEST_MESSAGE, (-math.inf,)),
    (M.MAV_CMD_DO_SET_MODE, (NAN, 4.0)),
    (M.MAV_CMD_DO_SET_MODE, (1.0, NAN, 0.0)),
    (M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, (NAN,)),
])
def test_non_finite_int_param_is_denied_with_one_ack(flavour: Flavour, command: int,
                                                      params: tuple[float, ...]) -> None:
    h = Harness(MockConfig(flavour=flavour))
    h.run(0.1)
    assert h.command(command, *params) == M.MAV_RESULT_DENIED  # asserts exactly one ACK
    assert h.ap.stats().handler_errors == 0


def test_px4_sub_mode_nan_is_denied() -> None:
    h = Harness(MockConfig(flavour=Flavour.PX4))
    assert h.command(M.MAV_CMD_DO_SET_MODE, 1.0, 4.0, NAN) == M.MAV_RESULT_DENIED


def test_set_message_interval_nan_interval_is_denied_and_keeps_the_stream() -> None:
    h = Harness(MockConfig(flavour=Flavour.PX4))
    h.run(1.2)  # position valid
    gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert h.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, NAN) == M.MAV_RESULT_DENIED
    h.take()
    h.run(2.0)
    assert len(h.take("GLOBAL_POSITION_INT")) >= 15  # still 10 Hz


def test_a_raising_command_handler_answers_failed_once_and_is_logged_once(
        caplog: pytest.LogCaptureFixture) -> None:
    h = Harness(MockConfig(flavour=Flavour.PX4))

    def boom(cmd: Any) -> int:
        raise RuntimeError("handler bug")

    h.ap._commands.handlers[M.MAV_CMD_NAV_LAND] = boom
    with caplog.at_level("WARNING", logger="sitl_mock.autopilot"):
        assert h.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_FAILED
        assert h.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_FAILED
    warnings = [r for r in caplog.records if "handling command" in r.getMessage()]
    assert len(warnings) == 1 and warnings[0].exc_info is not None
    assert h.ap.stats().handler_errors == 2
    assert h.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0


def test_a_raising_message_handler_does_not_stop_the_rest_of_the_datagram() -> None:
    h = Harness(MockConfig(flavour=Flavour.PX4))

    def boom(msg: Any, now_s: float) -> None:
        raise RuntimeError("handler bug")

    h.ap._message_handlers["PARAM_REQUEST_LIST"] = boom
    frames = (bytes(h.tx.param_request_list_encode(1, 1).pack(h.tx))
              + bytes(h.tx.command_long_encode(1, 1, M.MAV_CMD_NAV_LAND, 0,
                                               0, 0, 0, 0, 0, 0, 0).pack(h.tx)))
    h.sim.receive_data(frames, h.t)
    h._collect()
    assert [a.command for a in h.take("COMMAND_ACK")] == [M.MAV_CMD_NAV_LAND]
    assert h.ap.stats().handler_errors == 1


def test_a_failing_sim_step_does_not_end_the_simulation() -> None:
    async def go() -> None:
        port = free_port()
        async with MockSitl(MockConfig(speedup=mock_speedup(5.0)), f"udpin:127.0.0.1:{port}") as sitl:
            real = sitl.sim.advance
            calls = {"n": 0}

            def flaky(now_s: float) -> None:
                calls["n"] += 1
                if calls["n"] == 3:
                    raise RuntimeError("step bug")
                real(now_s)

            sitl.sim.advance = flaky  # type: ignore[method-assign]
            await asyncio.sleep(wall_s(0.3))
            t0 = sitl.sim_time_s
            await asyncio.sleep(wall_s(0.3))
            assert calls["n"] > 3 and sitl.sim_time_s > t0 + 1.0
        # leaving the context (stop()) did not raise

    asyncio.run(go())
