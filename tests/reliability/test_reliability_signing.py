"""MAVLink 2 signing (issue #7 item 5): key files, the companion endpoint's checks, and the mock
refusing a spoofing client on its own UDP port while a correctly signed one flies it.

Every socket is on loopback; waits poll a condition with a deadline, nothing asserts a duration.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import math
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from timescale import mock_speedup, wall_s

from companion.errors import ConfigError, LinkLost
from companion.mavlink.endpoint import Endpoint
from companion.mavlink.events import Heartbeat, LocalPosition
from companion.mavlink.link import Link
from companion.mavlink.signing import SigningSpec, load_key, spec_from_config, timestamp_from_unix
from sitl_mock import Flavour, MockConfig, MockSitl, MockSitlThread
from sitl_mock.signing import SigningConfig, read_key_file

KEY = hashlib.sha256(b"beacon-search test key").digest()
WRONG = hashlib.sha256(b"not the key").digest()
NOW = 1_750_000_000.0


def codec(key: bytes | None, src: tuple[int, int] = (1, 1), unix_s: float | None = None) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = timestamp_from_unix(time.time() if unix_s is None else unix_s)
    return mav


def autopilot_frames(mav: Any) -> bytes:
    hb = mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)
    lp = mav.local_position_ned_encode(1000, 1.0, 2.0, -10.0, 0.0, 0.0, 0.0)
    return bytes(hb.pack(mav)) + bytes(lp.pack(mav))


# ------------------------------------------------------------------ key files


@pytest.mark.parametrize(("text", "key"), [
    (KEY.hex() + "\n", KEY),
    ("  " + KEY.hex().upper() + "  \r\n", KEY),
    ("correct horse battery staple\n", hashlib.sha256(b"correct horse battery staple").digest()),
    ("z" * 64, hashlib.sha256(b"z" * 64).digest()),  # 64 characters but not hex: a passphrase
])
def test_key_file_hex_or_passphrase_same_in_companion_and_mock(
    tmp_path: Path, text: str, key: bytes
) -> None:
    p = tmp_path / "key"
    p.write_text(text)
    assert load_key(p) == key
    assert read_key_file(p) == key  # the mock's own implementation agrees


@pytest.mark.parametrize("content", [b"", b"  \n", b"\xff\xfe\x00"])
def test_bad_key_file_is_a_config_error_naming_the_key(tmp_path: Path, content: bytes) -> None:
    p = tmp_path / "key"
    p.write_bytes(content)
    with pytest.raises(ConfigError) as exc:
        load_key(p)
    assert exc.value.path == "link.signing.key_file"
    with pytest.raises(ConfigError, match="cannot read"):
        load_key(tmp_path / "missing")


def test_spec_from_config(tmp_path: Path) -> None:
    from companion.config import config_from_dict

    p = tmp_path / "key"
    p.write_text(KEY.hex())
    cfg = config_from_dict({"link": {"signing": {"key_file": str(p), "link_id": 7}}})
    spec = spec_from_config(cfg.link.signing)
    assert spec is not None and spec.key == KEY and spec.link_id == 7 and spec.require_signed
    assert spec_from_config(config_from_dict({}).link.signing) is None


# ------------------------------------------------------------------ companion endpoint


def signed_endpoint(**kw: Any) -> Endpoint:
    return Endpoint(clock=lambda: NOW, signing=SigningSpec(key=KEY, **kw))


def test_endpoint_signs_outgoing_frames_that_pymavlink_verifies() -> None:
    ep = signed_endpoint(link_id=3)
    frames = [ep.heartbeat(), ep.command_long(400, 1.0), ep.heartbeat()]
    checker = mavlink.MAVLink(None)
    checker.signing.secret_key = KEY
    stamps = []
    for f in frames:
        assert f[2] & 0x01 and f[-13] == 3
        stamps.append(int.from_bytes(f[-12:-6], "little"))
        assert checker.decode(bytearray(f)).get_signed()  # raises on a bad signature
    assert stamps == sorted(set(stamps)) and stamps[0] >= timestamp_from_unix(NOW)


def test_companion_requiring_signatures_ignores_a_spoofed_autopilot() -> None:
    ep = signed_endpoint()
    unsigned = autopilot_frames(codec(None))
    wrong = autopilot_frames(codec(WRONG, unix_s=NOW))
    assert ep.receive_data(unsigned + wrong, 1.0) == []
    st = ep.signing_stats
    assert st is not None and st.unsigned_rejected == 2 and st.bad_signature_rejected == 2
    assert ep.stats.frames == 0
    genuine = codec(KEY, unix_s=NOW)
    good = autopilot_frames(genuine)
    events = ep.receive_data(good, 2.0)
    assert [type(e) for e in events] == [Heartbeat, LocalPosition]
    # the same frames again are a replay
    assert ep.receive_data(good, 3.0) == []
    st = ep.signing_stats
    assert st is not None and st.replay_rejected == 2 and st.signed_ok == 2


def test_forged_future_timestamp_does_not_lock_out_the_genuine_autopilot() -> None:
    """pymavlink's check stores the timestamp before comparing the signature; ours does not."""
    ep = signed_endpoint()
    forger = codec(WRONG, unix_s=NOW + 10 * 365 * 86400)  # ten years ahead
    assert ep.receive_data(autopilot_frames(forger), 1.0) == []
    events = ep.receive_data(autopilot_frames(codec(KEY, unix_s=NOW)), 2.0)
    assert len(events) == 2


def test_stale_new_stream_rejected_and_unsigned_radio_status_allowed() -> None:
    ep = signed_endpoint()
    stale = codec(KEY, unix_s=NOW - 120.0)  # a new stream two minutes old: a recording
    assert ep.receive_data(autopilot_frames(stale), 1.0) == []
    radio = codec(None, src=(51, 68))
    ep.receive_data(bytes(radio.radio_status_encode(200, 190, 100, 2, 3, 0, 0).pack(radio)), 2.0)
    st = ep.signing_stats
    assert st is not None and st.replay_rejected == 2 and st.unsigned_accepted == 1
    assert ep.stats.by_message == {"RADIO_STATUS": 1}


def test_signing_not_required_accepts_unsigned_but_drops_bad_signatures() -> None:
    ep = signed_endpoint(require_signed=False)
    assert len(ep.receive_data(autopilot_frames(codec(None)), 1.0)) == 2
    assert ep.receive_data(autopilot_frames(codec(WRONG, unix_s=NOW)), 2.0) == []
    st = ep.signing_stats
    assert st is not None and st.unsigned_accepted == 2 and st.bad_signature_rejected == 2


def test_bad_signature_does_not_swallow_the_next_frame() -> None:
    """A signed frame cut inside its signature takes the next frame's first bytes as its
    signature (the signature is outside the CRC); the endpoint resynchronises after it."""
    ep = signed_endpoint()
    mav = codec(KEY, unix_s=NOW)
    first = autopilot_frames(mav)
    cut = first[: len(first) - 5]  # the LOCAL_POSITION_NED loses 5 signature bytes
    events = ep.receive_data(cut + autopilot_frames(mav), 1.0)
    assert [type(e) for e in events] == [Heartbeat, Heartbeat, LocalPosition]


# ------------------------------------------------------------------ the mock over UDP


def wait_until(cond: Callable[[], bool], timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + wall_s(timeout_s)
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


class Client:
    """A pymavlink codec on a UDP socket: a ground station or a spoofer."""

    def __init__(self, port: int, key: bytes | None, src: tuple[int, int]) -> None:
        self.mav = codec(key, src)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = ("127.0.0.1", port)

    def send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)

    def attack(self) -> None:
        """Everything that would change the vehicle's state."""
        m, cmd = self.mav, self.mav.command_long_encode
        self.send(m.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 20.0, mavlink.MAV_PARAM_TYPE_REAL32))
        self.send(cmd(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 21196, 0, 0, 0, 0, 0))
        self.send(cmd(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, *[math.nan] * 7))
        self.send(m.command_int_encode(1, 1, 0, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, *[0.0] * 4,
                                       0, 0, math.nan))
        self.send(m.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6 << 16))
        self.send(m.set_position_target_local_ned_encode(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 3576, 30.0, 0.0, -10.0, *[0.0] * 8))

    def close(self) -> None:
        self.sock.close()


def test_spoofing_clients_cannot_move_the_mock_a_signed_one_can() -> None:
    cfg = MockConfig(flavour=Flavour.PX4, ekf_delay_s=0.2, beacon=None, speedup=mock_speedup(4.0),
                     signing=SigningConfig(key=KEY, require=True))
    with MockSitlThread(cfg, "udpin:127.0.0.1:0") as sitl:
        port = sitl.local_address[1]
        sitl.wait_sim_time(0.5)
        spoofers = [Client(port, None, (255, 190)), Client(port, WRONG, (255, 190)),
                    Client(port, None, (1, 191)), Client(port, WRONG, (1, 191))]
        try:
            for _ in range(20):
                for s in spoofers:
                    s.attack()
                time.sleep(0.01)
            assert wait_until(lambda: sitl.stats().bad_signature_rejected >= 20 * 2 * 6)
            assert wait_until(lambda: sitl.stats().unsigned_rejected >= 20 * 2 * 6)
            t = sitl.sitl.sim_time_s
            sitl.wait_sim_time(t + 2.0)  # time enough to arm and climb, had anything been taken
            st = sitl.stats()
            assert st.commands_received == 0 and st.setpoints_received == 0
            assert not sitl.sitl.autopilot.armed
            assert sitl.sitl.autopilot.params.get("MIS_TAKEOFF_ALT") != 20.0
            assert max(abs(x) for x in st.final_position_ned_m) < 1e-6
        finally:
            for s in spoofers:
                s.close()
        gcs = Client(port, KEY, (255, 190))
        try:
            gcs.attack()
            assert wait_until(lambda: sitl.sitl.autopilot.armed)
            assert wait_until(lambda: sitl.sitl.autopilot.state.pos_ned_m[2] < -2.0)
            assert sitl.stats().commands_received >= 2
        finally:
            gcs.close()


def test_mock_cli_signing_flags_and_stats_json(tmp_path: Path) -> None:
    key_file = tmp_path / "key"
    key_file.write_text("a passphrase\n")
    stats = tmp_path / "stats.json"
    cmd = [sys.executable, "-m", "sitl_mock.cli", "--connect", "udpin:127.0.0.1:0", "--beacon", "none",
           "--signing-key-file", str(key_file), "--require-signing", "--stats-json", str(stats),
           "--speedup", str(mock_speedup(4.0)), "--log-level", "error"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        port = int(line.split(" local ")[1].split()[0].rsplit(":", 1)[1])
        spoofers = [Client(port, None, (255, 190)), Client(port, WRONG, (255, 190))]
        for _ in range(5):
            for s in spoofers:
                s.attack()
        for s in spoofers:
            s.close()
        time.sleep(wall_s(0.3))  # let the datagrams arrive before asking it to stop
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=wall_s(10))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    d = json.loads(stats.read_text())
    assert d["unsigned_rejected"] == 30 and d["bad_signature_rejected"] == 30
    assert d["commands_received"] == 0 and d["setpoints_received"] == 0
    bad = subprocess.run([sys.executable, "-m", "sitl_mock.cli", "--connect", "udpin:127.0.0.1:0",
                          "--require-signing"], check=False, capture_output=True, text=True,
                         timeout=wall_s(30))
    assert bad.returncode == 2 and "--require-signing needs --signing-key-file" in bad.stderr


# ------------------------------------------------------------------ companion Link vs the mock


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize(("mock_key", "link_up"), [(None, False), (WRONG, False), (KEY, True)],
                         ids=["unsigned", "wrong-key", "right-key"])
def test_companion_link_comes_up_only_for_a_correctly_signed_autopilot(
    mock_key: bytes | None, link_up: bool
) -> None:
    async def main() -> tuple[bool, Any]:
        port = free_udp_port()
        signing = None if mock_key is None else SigningConfig(key=mock_key)
        cfg = MockConfig(flavour=Flavour.PX4, beacon=None, ekf_delay_s=0.2, signing=signing)
        ep = Endpoint(signing=SigningSpec(key=KEY))
        async with Link(ep, f"udpin:127.0.0.1:{port}", link_timeout_s=1.0) as link, \
                MockSitl(cfg, f"udpout:127.0.0.1:{port}") as sitl:
            try:
                await link.wait_link_up(wall_s(3.0))
                up = True
                async with asyncio.timeout(wall_s(5.0)):  # our next 1 Hz heartbeat reaches the mock
                    while sitl.stats().companion_heartbeats == 0:  # noqa: ASYNC110
                        await asyncio.sleep(0.02)
            except LinkLost:
                up = False
            return up, (ep.signing_stats, sitl.stats())

    up, (st, mock_stats) = asyncio.run(main())
    assert up is link_up
    assert st is not None
    if link_up:
        assert st.signed_ok > 0 and st.unsigned_rejected == 0 and st.bad_signature_rejected == 0
        assert mock_stats.companion_heartbeats > 0
    elif mock_key is None:
        assert st.unsigned_rejected > 0 and st.signed_ok == 0
    else:
        assert st.bad_signature_rejected > 0 and st.signed_ok == 0
