"""The dashboard's web server: aiohttp on its own thread, in the dashboard's own process.

Routes (all GET: the dashboard is read-only, there is no control endpoint):

* ``/`` the page (``static/index.html``, its script and the vendored uPlot);
* ``/api/latest`` one JSON object: the latest estimate, health state and counters;
* ``/ws`` a WebSocket, ``/api/stream`` the same messages as server-sent events: first a
  ``snapshot`` (every kept point), then an ``update`` every ``period`` s (the new points,
  the latest estimate, health, flagged spans) and an ``allan`` every ``allan_period`` s.

Every ``period`` s the server thread drains the inbox (what the run's process sent,
``accel_rt.dashboard.child``) into ``LiveState`` (the decimation), encodes each message
once and hands it to every client's own bounded queue; a client too slow for its queue is
sent a fresh snapshot instead of the updates it missed. The message formats are in
docs/DASHBOARD.md.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import json
import threading
import time
from pathlib import Path

from aiohttp import WSMsgType, web

from .state import LiveState
from .wire import json_plain

__all__ = ["DashboardServer", "STATIC"]

STATIC = Path(__file__).resolve().parent / "static"
_CLIENT_MESSAGES = 64  # per client: ~13 s of updates
_END = '{"type": "end"}'


def _dumps(msg: dict) -> str:
    return json.dumps(msg, default=json_plain)


class _Client:
    def __init__(self) -> None:
        self.q: asyncio.Queue = asyncio.Queue(_CLIENT_MESSAGES)
        self.resync = False

    def offer(self, text: str) -> None:
        if self.resync:
            return
        try:
            self.q.put_nowait(text)
        except asyncio.QueueFull:
            self.resync = True  # it missed updates: the next thing it gets is a snapshot


class DashboardServer:
    """Serve ``inbox`` (``drain()``: the items received so far; ``queued``, ``dropped``,
    ``received``: the run's queue counts, ``accel_rt.dashboard.child.Inbox``) on ``host:port``;
    ``meta``: what the page says of the run (``title``, ``source``, …); ``delta0``,
    ``window``: the Allan deviation's τ and decimation. ``start()`` returns once it
    listens (``port``: the one bound, for port 0) or raises ValueError, one sentence."""

    def __init__(
        self,
        inbox,
        host: str,
        port: int,
        *,
        delta0: float,
        window: int | None,
        meta: dict | None = None,
        period: float = 0.2,
        allan_period: float = 3.0,
        option: str = "--dashboard",
    ) -> None:
        self.inbox = inbox
        self.host, self.port = host, int(port)
        self.meta = dict(meta or {})
        self.period, self.allan_period = float(period), float(allan_period)
        self.option = option
        self.state = LiveState(delta0=delta0, window=window)
        self._allan: dict | None = None
        self._clients: set[_Client] = set()
        self._ready = threading.Event()
        self._error: Exception | None = None
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopping: asyncio.Event | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    # -- life --------------------------------------------------------------------------
    def start(self, timeout: float = 15.0) -> None:
        self._thread = threading.Thread(target=self._main, name="dashboard", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise ValueError(f"{self.option}: the web server did not start in {timeout:g} s")
        if self._error is not None:
            raise self._error

    def stop(self, timeout: float = 5.0) -> None:
        """Close every client and the listening socket (any thread; idempotent)."""
        loop, ev = self._loop, self._stopping
        if loop is not None and ev is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # the loop ended meanwhile
                loop.call_soon_threadsafe(ev.set)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def _main(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except Exception as exc:  # noqa: BLE001 - said to start(), not a traceback
            if not self._ready.is_set():
                self._error = ValueError(f"{self.option}: the web server failed: {exc}")
                self._ready.set()
        finally:
            loop.close()

    async def _serve(self) -> None:
        self._stopping = asyncio.Event()
        app = web.Application()
        app.add_routes(
            [
                web.get("/", self._index),
                web.get("/api/latest", self._latest),
                web.get("/api/stream", self._sse),
                web.get("/ws", self._ws),
                web.static("/static", STATIC),
            ]
        )
        runner = web.AppRunner(app, access_log=None, handle_signals=False, shutdown_timeout=2.0)
        await runner.setup()
        site = web.TCPSite(runner, self.host, self.port)
        try:
            await site.start()
        except OSError as exc:
            self._error = ValueError(self._bind_sentence(exc))
            self._ready.set()
            await runner.cleanup()
            return
        self.port = runner.addresses[0][1]
        self._ready.set()
        pump = asyncio.ensure_future(self._pump())
        try:
            await self._stopping.wait()
        finally:
            pump.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await pump
            with contextlib.suppress(Exception):
                self._update()  # the last items (the final health tick) reach the page
            self._send_all(_END)
            await asyncio.sleep(0.05)  # the handlers send "end" and close
            await runner.cleanup()

    def _bind_sentence(self, exc: OSError) -> str:
        where = f"{self.option} {self.host}:{self.port}"
        if exc.errno == errno.EADDRINUSE:
            return (
                f"{where}: the port is in use (another program listens on it); "
                "give another port, or 0 for any free one"
            )
        if exc.errno == errno.EACCES:
            return f"{where}: not allowed to listen there (ports below 1024 need privileges)"
        if exc.errno == errno.EADDRNOTAVAIL:
            return f"{where}: {self.host} is not an address of this machine"
        return f"{where}: cannot listen there ({exc.strerror or exc})"

    # -- the pump: queue → state → messages ---------------------------------------------
    async def _pump(self) -> None:
        next_allan = time.monotonic() + min(1.0, self.allan_period)
        failed = False
        while True:
            await asyncio.sleep(self.period)
            try:
                self._update()
                if time.monotonic() >= next_allan:
                    next_allan = time.monotonic() + self.allan_period
                    self._allan = self.state.allan()
                    if self._allan is not None:
                        self._send_all(_dumps({"type": "allan", **self._allan}))
            except Exception as exc:  # noqa: BLE001 - the page must not stop the run
                if not failed:  # said once; the pump goes on with the next items
                    failed = True
                    print(f"accel-rt: dashboard: {type(exc).__name__}: {exc}", flush=True)

    def _update(self) -> None:
        pts = self.state.ingest(self.inbox.drain())
        msg = {"type": "update", "points": pts, **self._now()}
        self._send_all(_dumps(msg))

    def _now(self) -> dict:
        st = self.state
        return {
            "latest": st.latest,
            "health": st.health,
            "spans": st.spans[-50:],
            "spans_total": st.spans_total,
            "estimates": st.estimates,
            "mismatched": st.mismatched,
            "dashboard": {
                "queued": self.inbox.queued,
                "dropped": self.inbox.dropped,
                "received": self.inbox.received,
                "clients": len(self._clients),
            },
        }

    def _send_all(self, text: str) -> None:
        for c in list(self._clients):
            c.offer(text)

    def _snapshot(self) -> str:
        msg = {
            "type": "snapshot",
            "meta": self.meta,
            "points": self.state.points(),
            "allan": self._allan,
            **self._now(),
        }
        return _dumps(msg)

    async def _messages(self, client: _Client):
        """A client's messages: its snapshot, then what the pump hands it (a snapshot
        again after it fell behind), until "end"."""
        yield self._snapshot()
        while True:
            if client.resync:
                while not client.q.empty():
                    client.q.get_nowait()
                client.resync = False
                yield self._snapshot()
            text = await client.q.get()
            yield text
            if text == _END:
                return

    # -- routes --------------------------------------------------------------------------
    async def _index(self, request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html")

    async def _latest(self, request) -> web.Response:
        body = {"state": self.state.health["state"], "meta": self.meta, **self._now()}
        return web.json_response(body, dumps=_dumps)

    async def _ws(self, request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=20.0)
        await ws.prepare(request)
        client = _Client()
        self._clients.add(client)

        async def reader():  # read-only: what a client sends is ignored; a close ends it
            async for m in ws:
                if m.type in (WSMsgType.CLOSE, WSMsgType.ERROR):
                    break

        rd = asyncio.ensure_future(reader())
        try:
            async for text in self._messages(client):
                if ws.closed or rd.done():
                    break
                await ws.send_str(text)
        except (ConnectionError, RuntimeError):
            pass  # the client went away
        finally:
            self._clients.discard(client)
            rd.cancel()
            await ws.close()
        return ws

    async def _sse(self, request) -> web.StreamResponse:
        resp = web.StreamResponse(
            headers={"Content-Type": "text/event-stream", "Cache-Control": "no-cache"}
        )
        await resp.prepare(request)
        client = _Client()
        self._clients.add(client)
        try:
            async for text in self._messages(client):
                await resp.write(b"data: " + text.encode() + b"\n\n")
        except (ConnectionError, RuntimeError):
            pass
        finally:
            self._clients.discard(client)
        return resp
