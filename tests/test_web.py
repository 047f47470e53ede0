"""The operator's page without a browser: its config, the mission snapshot, and the server.

The mission here is a real :class:`Mission` that never runs (a stub planner, a fake clock): the
test puts a track, measurements and a trajectory into it the way its tasks would, and reads it
back through :class:`Snapshotter` and over HTTP/WebSocket from an aiohttp server on a free port.
tests/test_web_browser.py drives the page itself in Chromium against ``companion demo``.
"""

from __future__ import annotations

import asyncio
import json
import math
import re
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import aiohttp
import numpy as np
import pytest
from fake_mission import ALT, CONFIGS, TARGET, Clock, fly_a_circle, make_mission

from companion.app.snapshot import Snapshotter, ellipse_axes, sigma_ellipse_ne
from companion.app.web import WebServer, _Client, serve
from companion.config import config_from_dict, replace_path
from companion.config.loader import load_config
from companion.config.schema import WebConfig
from companion.errors import CompanionError, ConfigError
from companion.maths.trajectory import Trajectory
from companion.mavlink.events import Heartbeat, Stats
from companion.mavlink.link import LinkState

# ------------------------------------------------------------------------------ config


def test_web_config_defaults_off_on_loopback() -> None:
    wc = config_from_dict({}).web
    assert (wc.enabled, wc.bind, wc.port) == (False, "127.0.0.1", 8080)


@pytest.mark.parametrize(("section", "path", "reason"), [
    ({"port": 65536}, "web.port", "must be <= 65535"),
    ({"port": -1}, "web.port", "must be >= 0"),
    ({"port": 80.5}, "web.port", "must be an integer"),
    ({"bind": "not an address"}, "web.bind", "must be an IP address"),
    ({"bind": "300.1.1.1"}, "web.bind", "must be an IP address"),
    ({"rate_hz": 50}, "web.rate_hz", "must be <= 10"),
    ({"enabled": "yes"}, "web.enabled", "must be true or false"),
    ({"colour": "red"}, "web.colour", "unknown key"),
])
def test_web_config_rejects_bad_values_with_the_key_path(section: dict[str, Any], path: str,
                                                         reason: str) -> None:
    with pytest.raises(ConfigError) as exc:
        config_from_dict({"web": section})
    assert exc.value.path == path
    assert reason in str(exc.value)


@pytest.mark.parametrize("bind", ["127.0.0.1", "0.0.0.0", "::1", "::", "localhost", "192.168.1.20"])
def test_web_config_accepts_addresses(bind: str) -> None:
    assert config_from_dict({"web": {"bind": bind, "port": 0}}).web.bind == bind


@pytest.mark.parametrize("name", ["default.yaml", "px4.yaml", "ardupilot.yaml", "paper.yaml"])
def test_configs_have_a_web_section_that_is_off(name: str) -> None:
    assert "\nweb:" in (CONFIGS / name).read_text(encoding="utf-8")
    assert load_config(CONFIGS / name).web.enabled is False


# ------------------------------------------------------------------------------ a mission that never runs


def straight(t0: float, start: tuple[float, float], end: tuple[float, float],
             duration_s: float) -> Trajectory:
    cp = np.linspace(start, end, 8)
    return Trajectory(control_points=cp, t0_s=t0, tf_s=t0 + duration_s, down_m=-ALT)


def fake_link(clock: Clock, frames: int) -> Any:
    hb = Heartbeat(system=1, component=1, received_s=clock.t - 0.4, autopilot=12, vehicle_type=2,
                   base_mode=128, custom_mode=6 << 16, system_status=4, armed=True)
    return SimpleNamespace(endpoint=SimpleNamespace(stats=Stats(frames=frames, sent_frames=frames // 2)),
                           autopilot=hb, state=LinkState.UP)


def assert_strict_json(snap: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = json.loads(json.dumps(snap, allow_nan=False))  # raises on NaN/inf
    return out


# ------------------------------------------------------------------------------ the 1-sigma ellipse


@pytest.mark.parametrize("cov", [np.diag([4.0, 1.0]), np.array([[2.0, 1.2], [1.2, 1.0]]),
                                 np.array([[0.01, 0.0], [0.0, 9.0]])])
def test_sigma_ellipse_is_the_mahalanobis_unit_contour_counter_clockwise_and_closed(cov: np.ndarray) -> None:
    ring = sigma_ellipse_ne(3.0, -2.0, cov, 48)
    assert ring.shape == (49, 2)
    assert np.array_equal(ring[0], ring[-1])
    d = ring - np.array([3.0, -2.0])
    maha = np.einsum("ij,jk,ik->i", d, np.linalg.inv(cov), d)
    np.testing.assert_allclose(maha, 1.0, rtol=1e-9)
    x, y = ring[:, 1], ring[:, 0]  # east right, north up
    assert np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]) > 0  # counter-clockwise (RFC 7946)
    ax = ellipse_axes(cov)
    lam = np.linalg.eigvalsh(cov)
    assert ax["major_m"] == pytest.approx(math.sqrt(lam[1]))
    assert ax["minor_m"] == pytest.approx(math.sqrt(lam[0]))


def test_sigma_ellipse_of_a_degenerate_covariance_is_finite() -> None:
    ring = sigma_ellipse_ne(0.0, 0.0, np.array([[1.0, 1.0], [1.0, 1.0 - 1e-17]]))
    assert np.all(np.isfinite(ring))


def test_ellipse_bearing_is_from_north_towards_east() -> None:
    # variance along north-east (45 deg): the major axis points NE
    c = np.array([[2.0, 1.9], [1.9, 2.0]])
    assert ellipse_axes(c)["major_bearing_deg"] == pytest.approx(45.0)


# ------------------------------------------------------------------------------ the snapshot


def test_snapshot_before_anything_happened_is_plain_json(tmp_path: Path) -> None:
    mission, _clock = make_mission(tmp_path)
    snap = assert_strict_json(Snapshotter(mission).take())
    assert snap["state"] == "CONNECTING"
    assert snap["beacons"] == [] and snap["path"] == [] and snap["vehicle"] is None
    assert snap["setpoint"] is None and snap["link"] is None
    assert snap["area"]["obstacles"] == [{"north_m": 5.0, "east_m": -5.0, "radius_m": 2.0}]
    assert snap["area"]["north_min_m"] == -35.0


def test_snapshot_shows_the_path_estimate_ellipse_density_setpoint_and_link(tmp_path: Path) -> None:
    mission, clock = make_mission(tmp_path)
    fly_a_circle(mission, clock)
    t = mission.now()
    mission.commanded.set(straight(t - 1.0, (15.0, 0.0), (0.0, 10.0), 10.0))
    mission.link = fake_link(clock, 1000)  # type: ignore[assignment]
    mission.origin = (46.55, 7.98, 2000.0)
    snaps = Snapshotter(mission)
    snaps.take()
    clock.t += 1.0
    mission.link = fake_link(clock, 1080)  # type: ignore[assignment]
    snap = assert_strict_json(snaps.take())

    assert len(snap["path"]) == len(mission.path)
    assert snap["path"][-1] == pytest.approx(list(mission.path[-1][1:]), abs=0.01)
    est = mission.search.estimate
    assert est is not None
    (b,) = snap["beacons"]
    assert (b["north_m"], b["east_m"], b["sigma_m"]) == (est.north_m, est.east_m, est.sigma_m)
    assert math.hypot(b["north_m"] - TARGET[0], b["east_m"] - TARGET[1]) < 1.0
    assert (b["lat"], b["lon"]) == mission.latlon(est.north_m, est.east_m)
    ring = np.array(b["ellipse"])
    radii = np.hypot(ring[:, 0] - est.north_m, ring[:, 1] - est.east_m)
    assert radii.max() == pytest.approx(est.sigma_m, rel=1e-3)  # the major semi-axis is the 1-sigma radius
    # the density comes from the estimates and peaks near the target
    d = snap["density"]
    assert d["n_estimates"] == len(mission.search.history) > 0
    gn = np.linspace(*d["north_m"], len(d["f_north"]))
    ge = np.linspace(*d["east_m"], len(d["f_east"]))
    assert abs(gn[int(np.argmax(d["f_north"]))] - TARGET[0]) < 5.0
    assert abs(ge[int(np.argmax(d["f_east"]))] - TARGET[1]) < 5.0
    # the setpoint is the active trajectory at "now"; the plan is that trajectory, start to end
    traj = mission.commanded.current
    assert traj is not None
    s = traj.sample(mission.now())
    shown = [snap["setpoint"]["north_m"], snap["setpoint"]["east_m"]]
    assert shown == pytest.approx(list(s.position_ne_m), abs=1e-3)
    assert snap["plan"][0] == pytest.approx(list(traj.sample(traj.t0_s).position_ne_m), abs=0.01)
    assert snap["plan"][-1] == pytest.approx([0.0, 10.0], abs=0.01)
    # link health: 80 frames in the 1 s between the two snapshots; the heartbeat's age
    link = snap["link"]
    assert link["frames_per_s"] == pytest.approx(80.0)
    assert link["heartbeat_age_s"] == pytest.approx(0.4)
    assert link["state"] == "up" and link["autopilot"]["armed"] is True


TARGETS_2 = ((-12.0, 7.0), (9.0, -10.0))


def test_snapshot_shows_every_beacon_with_its_own_estimate_and_where_its_search_stands(
        tmp_path: Path) -> None:
    cfg = replace_path(load_config(CONFIGS / "default.yaml"), "beacon.ids", [0, 1, 2])
    mission, clock = make_mission(tmp_path, cfg)
    fly_a_circle(mission, clock, seed=5, targets=TARGETS_2)  # beacon 2 is never heard
    snaps = Snapshotter(mission)
    snap = assert_strict_json(snaps.take())
    assert [b["id"] for b in snap["beacons"]] == [0, 1]  # no estimate of beacon 2, nothing to draw
    for b, target in zip(snap["beacons"], TARGETS_2, strict=True):
        est = mission.search.beacons[b["id"]].estimate
        assert est is not None
        assert (b["north_m"], b["east_m"], b["sigma_m"]) == (est.north_m, est.east_m, est.sigma_m)
        assert math.hypot(b["north_m"] - target[0], b["east_m"] - target[1]) < 1.0
        assert len(b["ellipse"]) > 3 and b["localized"] is False and b["silent"] is False
    assert [b["focus"] for b in snap["beacons"]] == [b["id"] == mission.search.focus_id
                                                     for b in snap["beacons"]]
    # the vehicle over beacon 1's estimate: beacon 1 is localized, the search goes on for 0
    e1 = mission.search.beacons[1].estimate
    assert e1 is not None
    assert mission.search.is_localized(np.array([e1.north_m, e1.east_m])) is False
    snap = assert_strict_json(snaps.take())
    b0, b1 = snap["beacons"]
    assert b1["localized"] is True and b1["localized_at_s"] == pytest.approx(mission.now(), abs=0.01)
    assert b0["localized"] is False and b0["localized_at_s"] is None
    # silent for longer than beacon.silence_timeout_s: beacon 0 is given up as silent
    clock.t += cfg.beacon.silence_timeout_s + 1.0
    b0, b1 = assert_strict_json(snaps.take())["beacons"]
    assert b0["silent"] is True and b1["silent"] is False  # a localized beacon is not "silent"


def test_snapshot_reads_and_never_advances_the_commanded_trajectory(tmp_path: Path) -> None:
    mission, clock = make_mission(tmp_path)
    fly_a_circle(mission, clock, n=20)
    t = mission.now()
    first = straight(t - 1.0, (0.0, 0.0), (10.0, 0.0), 10.0)
    nxt = straight(t + 0.5, (5.0, 0.0), (5.0, 10.0), 10.0)
    mission.commanded.set(first)
    mission.commanded.queue(nxt)
    snaps = Snapshotter(mission)
    snaps.take()
    clock.t += 1.0  # the pending plan's start has come: the streamer would switch to it
    snap = snaps.take()
    assert mission.commanded.current is first and mission.commanded.pending is nxt  # untouched
    assert [snap["setpoint"]["north_m"], snap["setpoint"]["east_m"]] == pytest.approx(
        list(nxt.sample(mission.now()).position_ne_m), abs=1e-3)  # but it shows what is streamed
    assert snap["plan"][0] == pytest.approx([5.0, 0.0], abs=0.01)  # and the plan it streams, whole
    assert snap["plan"][-1] == pytest.approx([5.0, 10.0], abs=0.01)
    assert mission.counters.setpoints_sent == 0


def test_snapshot_keeps_the_density_for_a_second(tmp_path: Path) -> None:
    mission, clock = make_mission(tmp_path)
    fly_a_circle(mission, clock, n=30)
    snaps = Snapshotter(mission, density_period_s=1.0)
    d1 = snaps.take()["density"]
    fly_a_circle(mission, clock, n=1, seed=9)  # one more estimate, 0.5 s later
    assert snaps.take()["density"] is d1
    clock.t += 1.0
    assert snaps.take()["density"]["n_estimates"] == len(mission.search.history)


def test_snapshot_thins_a_long_path_and_keeps_the_newest_point(tmp_path: Path) -> None:
    mission, _clock = make_mission(tmp_path)
    mission.path.extend((0.5 * k, math.sin(k / 50), k / 100) for k in range(5001))
    path = Snapshotter(mission).take()["path"]
    assert len(path) <= 2001
    assert path[-1] == [round(math.sin(5000 / 50), 2), 50.0]


# ------------------------------------------------------------------------------ the server


def run(coro: Any) -> Any:
    return asyncio.run(coro)


def web_cfg(**kw: Any) -> WebConfig:
    return WebConfig(**{"enabled": True, "port": 0, **kw})


def test_server_serves_the_page_with_nothing_from_outside(tmp_path: Path) -> None:
    mission, _clock = make_mission(tmp_path)

    async def go() -> str:
        async with serve(mission, web_cfg()) as server, aiohttp.ClientSession() as http, \
                http.get(server.url) as r:
            assert r.status == 200
            assert r.content_type == "text/html"
            return await r.text()

    html = run(go())
    assert '<svg id="map"' in html
    # no map tiles, CDN scripts, fonts or styles from elsewhere: every src/href is local or data:
    refs = re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)["']""", html)
    assert all(not re.match(r"^(https?:)?//", ref) for ref in refs), refs
    assert "<script src" not in html and "@import" not in html and "url(http" not in html


def test_snapshot_json_and_the_websocket_carry_the_same_snapshot(tmp_path: Path) -> None:
    mission, clock = make_mission(tmp_path)
    fly_a_circle(mission, clock)

    async def go() -> tuple[dict[str, Any], dict[str, Any]]:
        async with serve(mission, web_cfg(rate_hz=10.0)) as server, aiohttp.ClientSession() as http:
            async with http.get(server.url + "snapshot.json") as r:
                assert r.status == 200
                plain = await r.json()
            async with http.ws_connect(server.url + "ws") as ws:
                first = json.loads((await ws.receive(timeout=5)).data)
                second = json.loads((await ws.receive(timeout=5)).data)
                assert second["seq"] > first["seq"]  # it keeps coming
                return plain, second

    plain, pushed = run(go())
    for snap in (plain, pushed):
        assert snap["beacons"][0]["north_m"] == mission.search.estimate.north_m  # type: ignore[union-attr]
        assert snap["final"] is False
        assert snap["server"]["rate_hz"] == 10.0


def test_the_server_is_read_only(tmp_path: Path) -> None:
    """Nothing takes input: other methods are refused and what a page sends is dropped."""
    mission, clock = make_mission(tmp_path)
    fly_a_circle(mission, clock, n=20)
    before = (dict(vars(mission.counters)), mission.sup.state, mission.commanded.current)

    async def go() -> None:
        async with serve(mission, web_cfg()) as server, aiohttp.ClientSession() as http:
            for method in ("POST", "PUT", "DELETE", "PATCH"):
                for route in ("", "ws", "snapshot.json"):
                    async with http.request(method, server.url + route, data=b"{}") as r:
                        assert r.status == 405, (method, route)
            async with http.ws_connect(server.url + "ws") as ws:
                await ws.send_str('{"command": "land"}')
                await ws.send_bytes(b"\x00" * 100)
                await ws.receive(timeout=5)
                assert not ws.closed

    run(go())
    assert (dict(vars(mission.counters)), mission.sup.state, mission.commanded.current) == before


def test_more_pages_than_max_clients_are_refused(tmp_path: Path) -> None:
    mission, _clock = make_mission(tmp_path)

    async def go() -> int:
        async with serve(mission, web_cfg(max_clients=2)) as server, aiohttp.ClientSession() as http:
            a = await http.ws_connect(server.url + "ws")
            b = await http.ws_connect(server.url + "ws")
            with pytest.raises(aiohttp.WSServerHandshakeError) as exc:
                await http.ws_connect(server.url + "ws")
            await a.close()
            await b.close()
            assert server.refused == 1
            return exc.value.status

    assert run(go()) == 503


def test_no_page_open_no_snapshot_taken(tmp_path: Path) -> None:
    mission, _clock = make_mission(tmp_path)

    async def go() -> int:
        async with serve(mission, web_cfg(rate_hz=10.0)) as server:
            await asyncio.sleep(0.5)
            return len(server.snapshot_ms)

    assert run(go()) == 0


def test_client_queue_holds_one_message_newest_wins() -> None:
    c = _Client(SimpleNamespace(closed=False), "peer")  # type: ignore[arg-type]
    assert c.offer("1") is False
    assert c.offer("2") is True
    assert c.offer("3") is True
    assert c.queue.qsize() == 1 and c.queue.get_nowait() == "3"
    assert c.dropped == 2


class StuckSocket:
    """A page whose socket never drains: every send waits until the test lets it go."""

    closed = False

    def __init__(self) -> None:
        self.release = asyncio.Event()
        self.sent: list[str] = []

    async def send_str(self, text: str) -> None:
        await self.release.wait()
        self.sent.append(text)

    async def close(self, **_kw: Any) -> None:
        self.closed = True


def test_a_stuck_page_drops_snapshots_and_holds_up_no_one(tmp_path: Path) -> None:
    """The ticker never waits on a page: a stuck page's queue stays at one message (the newest)
    and counts the rest as dropped, while a page that reads gets every snapshot."""
    mission, clock = make_mission(tmp_path)
    fly_a_circle(mission, clock, n=10)

    async def go() -> tuple[int, int, int, int]:
        server = WebServer(mission, web_cfg(rate_hz=10.0))
        await server.start()
        stuck = _Client(StuckSocket(), "stuck")  # type: ignore[arg-type]
        server._clients.add(stuck)
        pump = asyncio.create_task(stuck.pump())
        try:
            async with aiohttp.ClientSession() as http, http.ws_connect(server.url + "ws") as ws:
                seqs = []
                for _ in range(8):
                    seqs.append(json.loads((await ws.receive(timeout=5)).data)["seq"])
        finally:
            taken = server.snapshots.taken
            server._clients.discard(stuck)
            pump.cancel()
            await server.close()
        return stuck.dropped, stuck.queue.qsize(), len(set(seqs)), taken

    dropped, queued, distinct, taken = run(go())
    assert queued == 1
    assert dropped >= 5  # 8+ snapshots offered; one is stuck in send_str, one queued
    assert distinct == 8
    assert taken >= 8


def test_closing_pushes_a_final_snapshot_then_closes_the_pages(tmp_path: Path) -> None:
    mission, clock = make_mission(tmp_path)
    fly_a_circle(mission, clock, n=20)

    async def go() -> tuple[list[dict[str, Any]], int | None]:
        server = WebServer(mission, web_cfg(rate_hz=2.0))
        await server.start()
        got: list[dict[str, Any]] = []
        async with aiohttp.ClientSession() as http, http.ws_connect(server.url + "ws") as ws:
            got.append(json.loads((await ws.receive(timeout=5)).data))
            closer = asyncio.create_task(server.close())
            while True:
                msg = await ws.receive(timeout=5)
                if msg.type is not aiohttp.WSMsgType.TEXT:
                    break
                got.append(json.loads(msg.data))
            await closer
            return got, ws.close_code

    got, code = run(go())
    assert got[-1]["final"] is True and not got[0]["final"]
    assert code == aiohttp.WSCloseCode.GOING_AWAY


def test_a_port_in_use_is_a_clear_error(tmp_path: Path) -> None:
    mission, _clock = make_mission(tmp_path)

    async def go() -> None:
        async with serve(mission, web_cfg()) as first:
            with pytest.raises(CompanionError, match=r"cannot listen on 127\.0\.0\.1:\d+.*web\.port"):
                async with serve(mission, web_cfg(port=first.port)):
                    pass

    run(go())


def test_url_names_a_reachable_host() -> None:
    server = WebServer.__new__(WebServer)
    server.port = 8080
    for bind, url in [("127.0.0.1", "http://127.0.0.1:8080/"), ("0.0.0.0", "http://127.0.0.1:8080/"),
                      ("::", "http://[::1]:8080/"), ("::1", "http://[::1]:8080/"),
                      ("localhost", "http://localhost:8080/")]:
        server.cfg = web_cfg(bind=bind)
        assert server.url == url


def test_the_demo_takes_a_free_port_when_its_own_is_taken_and_run_does_not(tmp_path: Path) -> None:
    from companion.cli.flight import web_page

    mission, _clock = make_mission(tmp_path)

    async def go() -> None:
        async with serve(mission, web_cfg()) as taken:
            mission.cfg = replace_path(replace_path(mission.cfg, "web.enabled", True), "web.port", taken.port)
            async with web_page(mission, any_port=True) as server:  # the demo
                assert server is not None and server.port not in (None, 0, taken.port)
            with pytest.raises(CompanionError, match="cannot listen"):
                async with web_page(mission):  # run
                    pass
        mission.cfg = replace_path(mission.cfg, "web.enabled", False)
        async with web_page(mission) as none:
            assert none is None

    run(go())


def test_a_failing_snapshot_is_logged_and_the_server_goes_on(tmp_path: Path,
                                                             caplog: pytest.LogCaptureFixture) -> None:
    mission, _clock = make_mission(tmp_path)

    def broken() -> dict[str, Any]:
        raise ZeroDivisionError("a bug in the snapshot")

    async def go() -> tuple[int, bool]:
        async with serve(mission, web_cfg(rate_hz=10.0)) as server, aiohttp.ClientSession() as http:
            server.snapshots.take = broken  # type: ignore[method-assign]
            async with http.get(server.url + "snapshot.json") as r:
                status = r.status
            async with http.ws_connect(server.url + "ws") as ws:
                await asyncio.sleep(0.5)  # a few ticks, each failing
                alive = not ws.closed
            return status, alive

    status, alive = run(go())
    assert status == 500 and alive
    assert "web: snapshot failed" in caplog.text and "a bug in the snapshot" in caplog.text

