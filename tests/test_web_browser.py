"""The operator's page in a real browser: ``companion demo`` with its page open in headless Chromium.

The demo runs as a subprocess (the command a person types, its page on a free port, whose URL it
prints); Playwright drives Debian's Chromium (``/usr/bin/chromium``, no browser download). The
test waits for the estimate to appear, checks what is drawn while the mission flies, lets the
demo finish, and then checks what the page shows against the run's report.json (the page keeps
the final snapshot after the companion has gone). It also checks that the page fetched nothing
but from the companion, and the demo's mission.geojson against report.json.

Screenshots (live, and at the end) go to the test's tmp_path; docs/operator_page.png is the live
one (README "The operator's page" says how to refresh it).

Without Chromium or Playwright: skipped, naming ``apt-get install chromium``; in CI (CI=true) a
failure, so that a CI image without the browser cannot pass by skipping.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path(shutil.which("chromium") or "/usr/bin/chromium")
URL_LINE = re.compile(r"operator's page is at (http://\S+)")
OBSTACLE = "{north_m: 12.0, east_m: -18.0, radius_m: 4.0}"  # off the demo's path, to be drawn
LIVE_STATES = {"TAKEOFF", "ENGAGING", "SEARCH", "HOLD", "LOCALIZED"}


def require_browser() -> Any:
    """The playwright module, or skip (fail in CI) saying what to install."""
    missing = []
    try:
        from playwright import sync_api
    except ImportError:
        sync_api = None
        missing.append("the playwright package (.venv/bin/pip install -e '.[test]')")
    if not CHROMIUM.exists():
        missing.append("Debian's Chromium at /usr/bin/chromium (apt-get install chromium)")
    if missing:
        msg = "the browser test needs " + " and ".join(missing)
        if os.environ.get("CI") == "true":
            pytest.fail(f"{msg}; CI must install it (.ci/run does)")
        pytest.skip(msg)
    return sync_api


class Demo:
    """``companion demo`` as a subprocess; its stderr read on a thread (the URL, and so that the
    pipe never fills up and blocks it)."""

    def __init__(self, out: Path) -> None:
        cmd = [sys.executable, "-m", "companion.cli.main", "demo", "--out", str(out), "--seed", "1",
               "--set", "web.port=0", "--set", f"area.obstacles=[{OBSTACLE}]"]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.url: str | None = None
        self.got_url = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line)
            m = URL_LINE.search(line)
            if m and self.url is None:
                self.url = m.group(1)
                self.got_url.set()
        self.got_url.set()  # ended without one: let the waiter see it

    def wait_url(self, timeout_s: float) -> str:
        self.got_url.wait(timeout_s)
        assert self.url is not None, "the demo printed no page URL:\n" + "".join(self.lines[-20:])
        return self.url

    def wait(self, timeout_s: float) -> tuple[int, str]:
        out, _ = self.proc.communicate(timeout=timeout_s)
        self._reader.join(5)
        return self.proc.returncode, out

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def attr(page: Any, selector: str, name: str) -> str:
    value = page.get_attribute(selector, name)
    assert value is not None, f"{selector} has no {name}"
    return str(value)


def points(page: Any, selector: str) -> list[tuple[float, float]]:
    """An SVG polyline/polygon's points as (north, east): the page draws x = east, y = -north."""
    out = []
    for pair in attr(page, selector, "points").split():
        x, y = (float(v) for v in pair.split(","))
        out.append((-y, x))
    return out


def text(page: Any, selector: str) -> str:
    return str(page.text_content(selector) or "").strip()


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_the_page_shows_the_demo_mission_as_report_json_has_it(tmp_path: Path) -> None:
    sync_api = require_browser()
    out = tmp_path / "demo"
    demo = Demo(out)
    requests: list[str] = []
    try:
        url = demo.wait_url(60)
        origin = url.rstrip("/")
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True)
            page = browser.new_page(viewport={"width": 1440, "height": 960})
            page.on("request", lambda r: requests.append(r.url))
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)

            # ---- live: the estimate appears, with its ellipse, on the area, along the path
            page.wait_for_selector("#estimate-0", state="attached", timeout=150_000)
            # 60 measurements into the search (or its end, if that comes first)
            page.wait_for_function("document.querySelector('#estimate-0').dataset.n >= 60 || ['LOCALIZED', "
                                   "'DONE'].includes(document.querySelector('#state').dataset.state)",
                                   timeout=150_000)
            state = attr(page, "#state", "data-state")
            assert state in LIVE_STATES | {"DONE"}, state
            assert text(page, "#state") == state
            assert "live" in attr(page, "#conn", "class") or state == "DONE"
            assert len(points(page, "#path")) > 10
            assert len(points(page, "#ellipse-0")) > 10
            assert page.is_visible("#area") and page.is_visible("#estimate-0") and page.is_visible("#vehicle")
            assert page.is_visible("#density") and int(attr(page, "#density", "data-n-estimates")) > 0
            page.screenshot(path=str(tmp_path / "operator_page_live.png"))

            # ---- the demo ends; the page keeps its final snapshot
            code, stdout = demo.wait(300)
            assert code == 0, f"demo exited {code}:\n{stdout}\n" + "".join(demo.lines[-20:])
            page.wait_for_selector("#conn.ended", timeout=15_000)
            page.screenshot(path=str(tmp_path / "operator_page_end.png"))
            shown = {
                "state": text(page, "#state"), "result": text(page, "#result"),
                "north": float(attr(page, "#estimate-0", "data-north")),
                "east": float(attr(page, "#estimate-0", "data-east")),
                "sigma": float(attr(page, "#estimate-0", "data-sigma")),
                "lat": float(attr(page, "#estimate-0", "data-lat")),
                "lon": float(attr(page, "#estimate-0", "data-lon")),
                "north_text": text(page, "#est-north-0"), "east_text": text(page, "#est-east-0"),
                "sigma_text": text(page, "#est-sigma-0"), "lat_text": text(page, "#est-lat-0"),
                "replans": text(page, "#replans-count"), "meas": text(page, "#m-meas"),
                "setpoints": text(page, "#m-setpoints"),
                "ellipse": points(page, "#ellipse-0"), "path_points": int(attr(page, "#path", "data-points")),
                "area": [float(attr(page, "#area", k)) for k in ("x", "y", "width", "height")],
                "obstacle": [float(attr(page, "#obstacles .obstacle", k)) for k in ("cx", "cy", "r")],
            }
            assert errors == [], errors
            browser.close()
    finally:
        demo.stop()

    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    est = report["estimate"]
    assert est is not None
    # the final state and the estimate, to the last digit (the same float carried as JSON twice)
    assert shown["state"] == report["final_state"]
    assert shown["result"] == ("localized" if report["localized"] else report["reason"])
    assert (shown["north"], shown["east"], shown["sigma"]) == pytest.approx(
        (est["north_m"], est["east_m"], est["sigma_m"]), abs=1e-9)
    assert (shown["lat"], shown["lon"]) == pytest.approx((est["lat"], est["lon"]), abs=1e-12)
    assert shown["north_text"] == f"{est['north_m']:.2f} m"
    assert shown["east_text"] == f"{est['east_m']:.2f} m"
    assert shown["sigma_text"] == f"{est['sigma_m']:.2f} m"
    assert shown["lat_text"] == f"{est['lat']:.7f}"
    c = report["counters"]
    assert shown["replans"] == str(c["replans"])
    assert shown["meas"].startswith(f"{c['accepted']} used, {c['rejected']} rejected")
    assert shown["setpoints"] == str(c["setpoints_sent"])
    # the ellipse around the estimate, its major semi-axis the 1-sigma radius
    radii = [math.hypot(n - est["north_m"], e - est["east_m"]) for n, e in shown["ellipse"]]
    assert max(radii) == pytest.approx(est["sigma_m"], abs=5e-4)
    # the search area of the demo's config (configs/default.yaml), north up: y = -north
    assert shown["area"] == [-35.0, -35.0, 70.0, 70.0]
    assert shown["obstacle"] == [-18.0, -12.0, 4.0]
    # nothing from outside: the page, its WebSocket, data: URLs
    ours = (origin, origin.replace("http", "ws", 1), "data:")
    assert requests and all(r.startswith(ours) for r in requests), requests

    # the demo's exports beside report.json
    geo = json.loads((out / "mission.geojson").read_text(encoding="utf-8"))
    import geojson
    import pymap3d

    assert geojson.loads(json.dumps(geo)).is_valid
    (pt,) = [f for f in geo["features"] if f["properties"]["kind"] == "estimate"]
    lon, lat = pt["geometry"]["coordinates"]
    n, e, _d = pymap3d.geodetic2ned(lat, lon, 0.0, est["lat"], est["lon"], 0.0)
    assert math.hypot(n, e) < 0.01
    (track,) = [f for f in geo["features"] if f["properties"]["kind"] == "track"]
    assert len(track["geometry"]["coordinates"]) == shown["path_points"]  # the page drew the whole path
    assert len([f for f in geo["features"] if f["properties"]["kind"] == "obstacle"]) == 1
    assert (out / "mission.kml").stat().st_size > 0
    for name in ("operator_page_live.png", "operator_page_end.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.timeout(120)
def test_the_page_draws_every_beacon_and_marks_the_one_found(tmp_path: Path) -> None:
    """Several beacons: a mission that never runs (tests/fake_mission.py) served on a thread's
    event loop; beacons 0 and 1 heard along a circle, 2 never, 1 localized."""
    sync_api = require_browser()
    import asyncio

    import numpy as np
    from fake_mission import CONFIGS, fly_a_circle, make_mission

    from companion.app.web import serve
    from companion.config import replace_path
    from companion.config.loader import load_config
    from companion.config.schema import WebConfig

    cfg = replace_path(load_config(CONFIGS / "default.yaml"), "beacon.ids", [0, 1, 2])
    mission, _clock = make_mission(tmp_path, cfg)
    fly_a_circle(mission, _clock, seed=5, targets=((-12.0, 7.0), (9.0, -10.0)))
    e1 = mission.search.beacons[1].estimate
    assert e1 is not None
    assert mission.search.is_localized(np.array([e1.north_m, e1.east_m])) is False  # 0 is left
    focus = mission.search.focus_id

    loop = asyncio.new_event_loop()
    ready, url = threading.Event(), []
    stop = asyncio.Event()

    async def main() -> None:
        async with serve(mission, WebConfig(enabled=True, port=0)) as server:
            url.append(server.url)
            ready.set()
            await stop.wait()

    th = threading.Thread(target=loop.run_until_complete, args=(main(),), daemon=True)
    th.start()
    try:
        assert ready.wait(30), "the page's server did not start"
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True)
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url[0])
            page.wait_for_selector("#estimate-1", state="attached", timeout=30_000)
            page.screenshot(path=str(tmp_path / "operator_page_beacons.png"))
            shown = {
                "groups": page.eval_on_selector_all("#beacons > g", "gs => gs.map(g => g.id)"),
                "class0": attr(page, "#beacon-0", "class"), "class1": attr(page, "#beacon-1", "class"),
                "label0": text(page, "#label-0"), "label1": text(page, "#label-1"),
                "state0": text(page, "#est-state-0"), "state1": text(page, "#est-state-1"),
                "north": [float(attr(page, f"#estimate-{i}", "data-north")) for i in (0, 1)],
                "ellipse1": points(page, "#ellipse-1"), "zoom": attr(page, "#zoom", "data-beacon"),
            }
            assert errors == [], errors
            browser.close()
    finally:
        loop.call_soon_threadsafe(stop.set)
        th.join(15)

    assert shown["groups"] == ["beacon-0", "beacon-1"]  # beacon 2 has no estimate: nothing drawn
    assert "found" in shown["class1"].split() and "found" not in shown["class0"].split()
    assert shown["label1"] == "beacon 1 ✓" and shown["label0"] == "beacon 0"
    assert shown["state1"].startswith("localized at ")
    assert shown["state0"] in ("flying to it", "listening")
    for i in (0, 1):
        est = mission.search.beacons[i].estimate
        assert est is not None and shown["north"][i] == pytest.approx(est.north_m, abs=1e-9)
    radii = [math.hypot(n - e1.north_m, e - e1.east_m) for n, e in shown["ellipse1"]]
    assert max(radii) == pytest.approx(e1.sigma_m, abs=5e-4)
    assert shown["zoom"] == str(focus)  # the zoom follows the beacon being planned for
