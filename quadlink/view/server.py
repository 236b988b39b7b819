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

STATIC = ("view.js", "view.css")
COOKIE = "quadlink_view"
CONTENT_TYPES = {".js": "text/javascript", ".css": "text/css", ".html": "text/html"}
WS_SEND_TIMEOUT_S = 5.0  # a browser that takes longer to take one message is dropped


def _asset(name: str) -> bytes:
    return resources.files("quadlink.view").joinpath("static", name).read_bytes()


def make_app(hub: Hub, token: str | None = None) -> web.Application:
    assets = {name: _asset(name) for name in ("index.html", *STATIC)}

    @web.middleware
    async def guard(request: web.Request, handler: Any) -> web.StreamResponse:
        if request.method not in ("GET", "HEAD"):
            raise web.HTTPMethodNotAllowed(request.method, ["GET"], text="the view is read-only\n")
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
        try:
            async for msg in sock:  # read-only: whatever comes is dropped
                if msg.type in (WSMsgType.ERROR, WSMsgType.CLOSE):
                    break
        finally:
            feeder.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await feeder
        return sock

    app = web.Application(middlewares=[guard])
    app.router.add_get("/", page)
    app.router.add_get("/static/{name}", asset)
    app.router.add_get("/ws", ws)
    app.router.add_get("/favicon.ico", _no_icon)
    return app


async def _no_icon(_request: web.Request) -> web.Response:
    return web.Response(status=204)


def _no_cache() -> dict[str, str]:
    return {"Cache-Control": "no-store"}


async def start(app: web.Application, sock: socket.socket) -> web.AppRunner:
    """Serve app on an already bound, listening socket (the caller chose and reported the port)."""
    runner = web.AppRunner(app, access_log=None, handle_signals=False)
    await runner.setup()
    await web.SockSite(runner, sock).start()
    return runner
