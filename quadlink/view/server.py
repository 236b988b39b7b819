"""The view's web server (aiohttp): the page and its files, and one websocket a browser fed
from a ``Hub``. GET only: the page cannot command anything, and what a browser sends on its
websocket is read and dropped.

Bound to loopback, anyone on the machine may look. Bound elsewhere (``--view-host``), every
request must carry the token printed at start: as ``?token=`` on the page's address, which
sets a cookie for the page's own requests."""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import socket
from importlib import resources
from typing import Any

from aiohttp import WSMsgType, web

from .hub import Client, Hub
from .sockets import LOOPBACK

STATIC = ("view.js", "view.css")
COOKIE = "quadlink_view"
CONTENT_TYPES = {".js": "text/javascript", ".css": "text/css", ".html": "text/html"}
WS_SEND_TIMEOUT_S = 5.0  # a browser that takes longer to take one message is dropped


def _asset(name: str) -> bytes:
    return resources.files("quadlink.view").joinpath("static", name).read_bytes()


def make_app(hub: Hub, token: str | None = None) -> web.Application:
    assets = {name: _asset(name) for name in ("index.html", *STATIC)}

    sockets: set[web.WebSocketResponse] = set()

    @web.middleware
    async def guard(request: web.Request, handler: Any) -> web.StreamResponse:
        if request.method not in ("GET", "HEAD"):
            raise web.HTTPMethodNotAllowed(request.method, ["GET"], text="the view is read-only\n")
        problem = _foreign(request, token is None)
        if problem:
            raise web.HTTPForbidden(text=f"{problem}\n")
        if token is not None:
            given = request.query.get("token") or request.cookies.get(COOKIE) or ""
            if not hmac.compare_digest(given.encode(), token.encode()):
                raise web.HTTPForbidden(text="this view needs the token printed by quadlink at start\n")
        response: web.StreamResponse = await handler(request)
        if token is not None and request.query.get("token"):
            response.set_cookie(COOKIE, token, httponly=True, samesite="Strict")
        return response

    async def page(request: web.Request) -> web.Response:
        return web.Response(body=assets["index.html"], content_type="text/html", headers=_no_cache())

    async def asset(request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in STATIC:
            raise web.HTTPNotFound()
        kind = CONTENT_TYPES[name[name.rfind(".") :]]
        return web.Response(body=assets[name], content_type=kind, headers=_no_cache())

    async def ws(request: web.Request) -> web.WebSocketResponse:
        sock = web.WebSocketResponse(heartbeat=10.0, max_msg_size=4096)
        await sock.prepare(request)

        async def send(text: str) -> None:
            await asyncio.wait_for(sock.send_str(text), WS_SEND_TIMEOUT_S)

        feeder = asyncio.ensure_future(hub.serve(Client(send)))
        # A feeder that stopped (a send timed out) closes the socket: the page reconnects
        # rather than sitting "connected" on a dead feed.
        feeder.add_done_callback(lambda _f: asyncio.ensure_future(sock.close()))
        sockets.add(sock)
        try:
            async for msg in sock:  # read-only: whatever comes is dropped
                if msg.type in (WSMsgType.ERROR, WSMsgType.CLOSE):
                    break
        finally:
            sockets.discard(sock)
            feeder.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await feeder
        return sock

    async def close_all(_app: web.Application) -> None:
        for sock in list(sockets):
            await sock.close(message=b"quadlink: the view is stopping")

    app = web.Application(middlewares=[guard])
    app.on_shutdown.append(close_all)
    app.router.add_get("/", page)
    app.router.add_get("/static/{name}", asset)
    app.router.add_get("/ws", ws)
    app.router.add_get("/favicon.ico", _no_icon)
    return app


def _foreign(request: web.Request, loopback: bool) -> str:
    """Why a request that is not the page's own is refused ('' when it is): a websocket opened
    by another site's page (browsers let any page open one), or, on loopback, a Host that is
    not a loopback name (a DNS rebinding)."""
    host = request.host.lower()  # the Host header, host:port
    if loopback and (request.url.host or "").lower().strip("[]") not in LOOPBACK:
        return f"this view answers to {', '.join(LOOPBACK)} only"
    origin = request.headers.get("Origin")
    if origin is not None and request.path == "/ws" and origin.lower().split("://", 1)[-1] != host:
        return "a websocket from another site's page"
    return ""


async def _no_icon(_request: web.Request) -> web.Response:
    return web.Response(status=204)


def _no_cache() -> dict[str, str]:
    return {"Cache-Control": "no-store"}


async def start(app: web.Application, sock: socket.socket) -> web.AppRunner:
    """Serve app on an already bound, listening socket (the caller chose and reported the port)."""
    runner = web.AppRunner(app, access_log=None, handle_signals=False, shutdown_timeout=1.0)
    await runner.setup()
    await web.SockSite(runner, sock).start()
    return runner
