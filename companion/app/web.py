"""The operator's page: a read-only live view of the mission, served by the companion itself.

``GET /`` is one self-contained HTML page (``web_static/index.html``: inline CSS and JS, no map
tiles, no CDN, so it works on a field laptop with no internet): a local NED plot, north up, in
metres, drawn as inline SVG, and panels with the state, the estimates, link health and replans.
``GET /ws`` is a WebSocket that pushes a snapshot (:mod:`companion.app.snapshot`) as JSON a few
times a second; ``GET /snapshot.json`` returns the latest one (for curl and tests).

Read-only: there is no route that takes input, and whatever a page sends on its WebSocket is
read and dropped; the server never commands the vehicle.

It runs on the mission's event loop (aiohttp), so the snapshot reads the mission's attributes
between two of its steps with no lock. The cost is kept off the setpoint stream's path:

- one task of the server's own takes the snapshot at ``web.rate_hz`` (the density about once a
  second) and serializes it once for every page; with no page open it takes none;
- each page has a queue of one message, newest wins: a page that has not taken the previous
  snapshot gets the new one in its place and the old one is counted as dropped; a sender task per
  page awaits the socket (with a timeout), so a slow browser only ever slows its own sender;
- at most ``web.max_clients`` pages at once (503 beyond).

:func:`serve` starts it around a mission and, when the mission ends, pushes a last snapshot
(``"final": true``), lets the pages take it (up to ``FINAL_FLUSH_S``) and closes them.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import json
import logging
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib import resources
from typing import TYPE_CHECKING, Any

from aiohttp import WSCloseCode, WSMsgType, web

from companion.app.snapshot import Snapshotter
from companion.config.schema import WebConfig
from companion.errors import CompanionError

if TYPE_CHECKING:
    from companion.app.mission import Mission

__all__ = ["WebServer", "serve"]

log = logging.getLogger(__name__)

SEND_TIMEOUT_S = 10.0  # a page that takes no data for this long is closed
FINAL_FLUSH_S = 1.0  # at the end, how long the pages get to take the final snapshot
CLOSE_TIMEOUT_S = 2.0
WS_HEARTBEAT_S = 10.0  # ping the page; a dead TCP peer is found within about twice this
DENSITY_PERIOD_S = 1.0


class _Client:
    """One open page: a queue of one message (newest wins) and the task that sends it."""

    def __init__(self, ws: web.WebSocketResponse, peer: str) -> None:
        self.ws = ws
        self.peer = peer
        self.queue: asyncio.Queue[str] = asyncio.Queue(maxsize=1)
        self.sent = 0
        self.bytes_sent = 0
        self.dropped = 0

    def offer(self, text: str) -> bool:
        """Queue ``text`` for this page, replacing a message it has not taken yet (counted as
        dropped); never waits. Returns whether one was dropped."""
        dropped = False
        if self.queue.full():
            with contextlib.suppress(asyncio.QueueEmpty):
                self.queue.get_nowait()
                self.dropped += 1
                dropped = True
        self.queue.put_nowait(text)
        return dropped

    async def pump(self) -> None:
        """Send what is queued, one message at a time; a send that takes longer than
        ``SEND_TIMEOUT_S`` closes the page (its socket buffer is full and stays full)."""
        while not self.ws.closed:
            text = await self.queue.get()
            try:
                async with asyncio.timeout(SEND_TIMEOUT_S):
                    await self.ws.send_str(text)
            except TimeoutError:
                log.warning("web: page %s took nothing for %.0f s; closing it", self.peer, SEND_TIMEOUT_S)
                with contextlib.suppress(Exception):
                    await self.ws.close(code=WSCloseCode.TRY_AGAIN_LATER, message=b"too slow")
                return
            except (ConnectionError, RuntimeError):  # the page went away mid-send
                return
            self.sent += 1
            self.bytes_sent += len(text)


class WebServer:
    """The page's HTTP server on the mission's event loop; :func:`serve` starts and stops it."""

    def __init__(self, mission: Mission, cfg: WebConfig) -> None:
        self.mission = mission
        self.cfg = cfg
        self.snapshots = Snapshotter(mission, density_period_s=DENSITY_PERIOD_S)
        self.period_s = 1.0 / cfg.rate_hz
        self._clients: set[_Client] = set()
        self._latest: tuple[float, str] | None = None  # (loop time, JSON text)
        self._runner: web.AppRunner | None = None
        self._ticker: asyncio.Task[None] | None = None
        self._pumps: set[asyncio.Task[None]] = set()
        self.port: int | None = None
        self.final = False
        # what the server did, for the log and the benchmarks
        self.peak_clients = 0
        self.refused = 0
        self.dropped = 0  # by the pages that closed (the open ones count their own)
        self.sent = 0  # likewise
        self.bytes_sent = 0  # likewise
        self.snapshot_ms: list[float] = []  # time to take and serialize each snapshot

    # ------------------------------------------------------------------ where

    @property
    def url(self) -> str:
        """The page's address as a browser on this machine reaches it."""
        host = self.cfg.bind
        if host != "localhost":
            addr = ipaddress.ip_address(host)
            if addr.is_unspecified:  # listening everywhere: this machine reaches it on loopback
                host = "127.0.0.1" if addr.version == 4 else "::1"
            if ipaddress.ip_address(host).version == 6:
                host = f"[{host}]"
        return f"http://{host}:{self.port}/"

    @property
    def clients(self) -> int:
        return len(self._clients)

    def stats(self) -> dict[str, Any]:
        ms = sorted(self.snapshot_ms)
        return {"clients": len(self._clients), "peak_clients": self.peak_clients, "refused": self.refused,
                "dropped": self.dropped + sum(c.dropped for c in self._clients),
                "sent": self.sent + sum(c.sent for c in self._clients),
                "bytes_sent": self.bytes_sent + sum(c.bytes_sent for c in self._clients),
                "snapshots": len(ms),
                "snapshot_ms_median": ms[len(ms) // 2] if ms else None,
                "snapshot_ms_max": ms[-1] if ms else None}

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/snapshot.json", self._snapshot_json)
        runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await runner.setup()
        site = web.TCPSite(runner, self.cfg.bind, self.cfg.port)
        try:
            await site.start()
        except OSError as exc:
            await runner.cleanup()
            raise CompanionError(f"web page: cannot listen on {self.cfg.bind}:{self.cfg.port}: "
                                 f"{exc.strerror or exc} (web.bind, web.port)") from exc
        self._runner = runner
        addresses = runner.addresses
        self.port = int(addresses[0][1]) if addresses else self.cfg.port
        self._ticker = asyncio.create_task(self._tick(), name="web snapshots")
        log.info("web: operator's page at %s", self.url)

    async def close(self) -> None:
        """Push a final snapshot, give the pages ``FINAL_FLUSH_S`` to take it, close them, stop."""
        if self._ticker is not None:
            self._ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._ticker
            self._ticker = None
        self.final = True
        text = self._safe_take() if self._clients else None
        if text is not None:
            for c in list(self._clients):
                c.offer(text)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(FINAL_FLUSH_S):
                    while any(not c.queue.empty() for c in self._clients):  # noqa: ASYNC110 - pumps drain them
                        await asyncio.sleep(0.02)
        for c in list(self._clients):
            with contextlib.suppress(Exception):
                async with asyncio.timeout(CLOSE_TIMEOUT_S):
                    await c.ws.close(code=WSCloseCode.GOING_AWAY, message=b"mission ended")
        for task in list(self._pumps):
            task.cancel()
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None
        s = self.stats()
        log.info("web: closed; %d snapshots (median %s ms), at most %d pages, %d dropped, %d refused",
                 s["snapshots"], _ms(s["snapshot_ms_median"]), self.peak_clients, s["dropped"], self.refused)

    # ------------------------------------------------------------------ snapshots

    def _take(self) -> str:
        """Take a snapshot and serialize it (once, for every page)."""
        t0 = time.perf_counter()
        snap = self.snapshots.take()
        snap["final"] = self.final
        snap["server"] = {"clients": len(self._clients), "rate_hz": self.cfg.rate_hz,
                          "dropped": self.dropped + sum(c.dropped for c in self._clients),
                          "sent": self.sent + sum(c.sent for c in self._clients)}
        text = json.dumps(snap, allow_nan=False, separators=(",", ":"))
        self.snapshot_ms.append((time.perf_counter() - t0) * 1e3)
        if len(self.snapshot_ms) > 10000:  # a long flight: keep the recent ones
            del self.snapshot_ms[:5000]
        self._latest = (asyncio.get_running_loop().time(), text)
        return text

    def _safe_take(self) -> str | None:
        """:meth:`_take`, or None if it failed: a snapshot bug must never reach the mission."""
        try:
            return self._take()
        except Exception:
            log.exception("web: snapshot failed")
            return None

    def _latest_text(self) -> str | None:
        """The latest snapshot, taken anew only if it is older than one period (so that the
        requests of /snapshot.json cannot take them faster than ``rate_hz``); None if that failed."""
        now = asyncio.get_running_loop().time()
        if self._latest is None or now - self._latest[0] >= self.period_s:
            return self._safe_take()
        return self._latest[1]

    async def _tick(self) -> None:
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            next_t += self.period_s
            await asyncio.sleep(max(next_t - loop.time(), 0.0))
            if not self._clients:
                next_t = loop.time()  # nobody is looking: take none, and start afresh
                continue
            text = self._safe_take()
            if text is None:  # logged; skip the tick
                continue
            for c in list(self._clients):
                if c.offer(text):
                    log.debug("web: page %s is behind; dropped a snapshot", c.peer)

    # ------------------------------------------------------------------ routes

    async def _index(self, _request: web.Request) -> web.Response:
        html = resources.files("companion.app").joinpath("web_static/index.html").read_text(encoding="utf-8")
        return web.Response(text=html, content_type="text/html", charset="utf-8",
                            headers={"Cache-Control": "no-store"})

    async def _snapshot_json(self, _request: web.Request) -> web.Response:
        text = self._latest_text()
        if text is None:
            raise web.HTTPInternalServerError(text="snapshot failed (see the companion's log)")
        return web.Response(text=text, content_type="application/json", headers={"Cache-Control": "no-store"})

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        if len(self._clients) >= self.cfg.max_clients:
            self.refused += 1
            raise web.HTTPServiceUnavailable(text=f"at most {self.cfg.max_clients} pages (web.max_clients)")
        # no permessage-deflate: it would compress the same snapshot once per page, on this loop
        ws = web.WebSocketResponse(heartbeat=WS_HEARTBEAT_S, max_msg_size=4096, compress=False)
        await ws.prepare(request)
        client = _Client(ws, request.remote or "?")
        self._clients.add(client)
        self.peak_clients = max(self.peak_clients, len(self._clients))
        pump = asyncio.create_task(client.pump(), name=f"web page {client.peer}")
        self._pumps.add(pump)
        pump.add_done_callback(self._pumps.discard)
        try:
            first = self._latest_text()
            if first is not None:
                client.offer(first)  # the page gets a picture at once
            async for msg in ws:  # read-only: whatever the page sends is dropped
                if msg.type is WSMsgType.ERROR:
                    break
        finally:
            self._clients.discard(client)
            self.dropped += client.dropped
            self.sent += client.sent
            self.bytes_sent += client.bytes_sent
            pump.cancel()
        return ws


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


@asynccontextmanager
async def serve(mission: Mission, cfg: WebConfig) -> AsyncIterator[WebServer]:
    """The page served for the time of the ``async with`` (on the running loop)."""
    server = WebServer(mission, cfg)
    await server.start()
    try:
        yield server
    finally:
        await server.close()
