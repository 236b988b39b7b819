"""The fleet view's server without a browser: real sockets, the real server process, an aiohttp
websocket client. What it must never do: block the sender, queue old frames for a slow
browser, lose an event, take a command, or answer off loopback without the token."""

from __future__ import annotations

import asyncio
import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import aiohttp
import numpy as np
import pytest

from quadlink import cli
from quadlink.view import messages
from quadlink.view.hub import HISTORY_S, Client, Hub
from quadlink.view.publisher import LiveView
from quadlink.view.server import make_app, start
from quadlink.view.sockets import listen

ROOT = Path(__file__).resolve().parents[1]


def _frame(t: float | None, x: float = 0.0) -> bytes:
    values = np.full((1, len(messages.NUM_COLUMNS)), np.nan)
    values[0, :3] = [x, 0.0, 1.0]
    values[0, 7] = 0.01
    return messages.frame_text(
        t, "mission", [0.0, 0.0, 1.0], values, ["OFFBOARD"], [True], ["flying"], [None]
    )


def _hello() -> dict[str, Any]:
    return {
        "type": "hello",
        "mode": "live",
        "name": "t",
        "duration": 10.0,
        "vehicles": [{"name": "leader", "role": "leader", "tol": 0.5}],
        "fence": None,
        "sep": 1.0,
        "battery_min": 20.0,
    }


def _put(hub: Hub, msg: dict[str, Any] | bytes) -> None:
    hub.put((msg if isinstance(msg, bytes) else messages.encode(msg)).decode())


def test_messages_refuse_non_finite_numbers() -> None:
    """A frame's unknown or non-finite numbers are written null (strict JSON); any other message
    with one is refused rather than sent."""
    values = np.array([[np.nan, 1.23456, np.inf, -np.inf, *([0.5] * 9)]])
    text = messages.frame_text(2.0, "mission", None, values, ["M"], [None], ["flying"], ["a"]).decode()
    doc = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in {text}"))
    assert doc["num"][0][:4] == [None, 1.235, None, None] and doc["t"] == 2.0 and doc["alert"] == ["a"]
    assert messages.num(float("nan")) is None and messages.vec([float("inf"), 1.0]) == [None, 1.0]
    with pytest.raises(ValueError):
        messages.encode({"type": "event", "t": float("nan")})


def test_the_history_is_bounded_and_spaced() -> None:
    hub = Hub()
    _put(hub, _hello())
    for k in range(2000):
        _put(hub, _frame(k * 0.05))
    ts = [t for t, _ in hub.history]
    assert ts[-1] - ts[0] <= HISTORY_S and ts[-1] == pytest.approx(99.95)
    assert all(b - a >= 0.1 - 1e-9 for a, b in itertools.pairwise(ts))
    first = hub.catch_up()
    assert json.loads(first[0])["type"] == "hello" and json.loads(first[-1])["type"] == "history"


def test_a_slow_browser_gets_the_newest_frame_and_every_event() -> None:
    """A browser that takes a second per message while 200 frames and 5 events arrive is sent
    every event, in order, and one or two frames, the newest last: never a queue of old ones."""

    async def run() -> list[dict[str, Any]]:
        hub = Hub()
        _put(hub, _hello())
        got: list[dict[str, Any]] = []
        gate = asyncio.Event()

        async def send(text: str) -> None:
            got.append(json.loads(text))
            await gate.wait()

        task = asyncio.ensure_future(hub.serve(Client(send)))
        await asyncio.sleep(0)
        for k in range(200):
            _put(hub, _frame(k * 0.05, x=k))
            if k % 40 == 0:
                _put(hub, messages.event(k * 0.05, "leader", "failsafe", f"e{k}"))
        for _ in range(20):
            gate.set()
            await asyncio.sleep(0)
        task.cancel()
        return got

    got = asyncio.run(run())
    events = [m["what"] for m in got if m["type"] == "event"]
    frames = [m for m in got if m["type"] == "frame"]
    assert events == ["e0", "e40", "e80", "e120", "e160"]
    assert 1 <= len(frames) <= 3 and frames[-1]["num"][0][0] == 199.0


def test_events_that_come_while_a_send_waits_are_sent_too() -> None:
    """Every send yields (a real socket's does): 100 events put one at a time while the
    browser's sends are in flight all reach it, in order."""

    async def run() -> list[str]:
        hub = Hub()
        _put(hub, _hello())
        got: list[str] = []

        async def send(text: str) -> None:
            msg = json.loads(text)
            if msg["type"] == "event":
                got.append(msg["what"])
            await asyncio.sleep(0.001)

        task = asyncio.ensure_future(hub.serve(Client(send)))
        for k in range(100):
            _put(hub, messages.event(None, None, "log", f"e{k}"))
            await asyncio.sleep(0)
        for _ in range(400):
            if len(got) == 100:
                break
            await asyncio.sleep(0.002)
        task.cancel()
        return got

    assert asyncio.run(run()) == [f"e{k}" for k in range(100)]


def _against_server(hub: Hub, token: str | None, client: Callable[[str], Awaitable[Any]]) -> Any:
    """Serve hub on a free loopback port, run client(base URL) against it, and always shut the
    server and its loop down; client's result."""
    loop = asyncio.new_event_loop()
    sock = listen("127.0.0.1", 0)
    base = f"http://127.0.0.1:{sock.getsockname()[1]}"
    runner = loop.run_until_complete(start(make_app(hub, token), sock))
    try:
        return loop.run_until_complete(client(base))
    finally:
        loop.run_until_complete(runner.cleanup())
        loop.close()


def test_the_server_is_read_only_and_guarded_by_its_token() -> None:
    hub = Hub()
    _put(hub, _hello())
    _put(hub, _frame(1.0))

    async def run(base: str) -> dict[str, Any]:
        out: dict[str, Any] = {}
        # unsafe: keep cookies for an IP address, as browsers do (aiohttp's jar would not)
        async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as http:
            async with http.get(f"{base}/") as r:
                out["no token"] = r.status
            async with http.get(f"{base}/?token=wrong") as r:
                out["wrong token"] = r.status
            async with http.get(f"{base}/?token=s3cret") as r:
                out["token"] = r.status
                out["page"] = await r.text()
            async with http.get(f"{base}/static/view.js") as r:  # the cookie the page got
                out["script by cookie"] = r.status
            async with http.get(f"{base}/static/../server.py") as r:
                out["outside static"] = r.status
            for method in ("POST", "PUT", "DELETE"):
                async with http.request(method, f"{base}/?token=s3cret") as r:
                    out[method] = r.status
            async with http.ws_connect(f"{base}/ws") as ws:
                await ws.send_str('{"type":"command","arm":false}')  # read and dropped
                kinds = [json.loads((await ws.receive(timeout=5)).data)["type"] for _ in range(3)]
                out["ws"] = kinds
        return out

    out = _against_server(hub, "s3cret", run)
    assert out["no token"] == 403 and out["wrong token"] == 403
    assert out["token"] == 200 and "quadlink" in out["page"] and "<script" in out["page"]
    assert out["script by cookie"] == 200 and out["outside static"] == 404
    assert out["POST"] == out["PUT"] == out["DELETE"] == 405
    assert out["ws"] == ["hello", "history", "frame"]


def test_another_sites_page_and_a_rebound_name_are_refused() -> None:
    """On loopback without a token: a websocket opened by another site's page (its Origin) and a
    request whose Host is not a loopback name (DNS rebinding) get 403; the page's own get in."""
    hub = Hub()
    _put(hub, _hello())

    async def run(base: str) -> dict[str, Any]:
        out: dict[str, Any] = {}
        async with aiohttp.ClientSession() as http:
            port = base.rsplit(":", 1)[1]
            async with http.get(f"{base}/", headers={"Host": f"evil.example:{port}"}) as r:
                out["rebound"] = r.status
            async with http.get(f"{base}/", headers={"Host": f"localhost:{port}"}) as r:
                out["localhost"] = r.status
            try:
                async with http.ws_connect(f"{base}/ws", origin="http://evil.example"):
                    out["foreign ws"] = 101
            except aiohttp.WSServerHandshakeError as exc:
                out["foreign ws"] = exc.status
            async with http.ws_connect(f"{base}/ws", origin=base) as ws:
                out["own ws"] = json.loads((await ws.receive(timeout=5)).data)["type"]
        return out

    out = _against_server(hub, None, run)
    assert out == {"rebound": 403, "localhost": 200, "foreign ws": 403, "own ws": "hello"}


def _ws_messages(url: str, until: Any, timeout_s: float = 30.0) -> list[dict[str, Any]]:
    async def run() -> list[dict[str, Any]]:
        got: list[dict[str, Any]] = []
        async with aiohttp.ClientSession() as http, http.ws_connect(url.replace("http", "ws") + "ws") as ws:
            while not until(got):
                msg = await ws.receive(timeout=timeout_s)  # a hang guard only
                if msg.type != aiohttp.WSMsgType.TEXT:
                    break
                got.append(json.loads(msg.data))
        return got

    return asyncio.run(run())


def test_the_live_view_never_blocks_the_flight_and_loses_no_event() -> None:
    """The server's process frozen (SIGSTOP), 20,000 frames and 50 events are sent: every send
    returns at once, frames are dropped, the events wait; thawed, a browser gets every event."""
    view = LiveView("127.0.0.1", 0)
    try:
        view.send(_hello())
        os.kill(view.proc.pid, signal.SIGSTOP)
        assert view._sock is not None and not view._sock.getblocking()  # a send can never wait
        for k in range(20_000):  # this returns at all: nothing blocked on the frozen server
            view.send(_frame(k * 0.01, x=k))
            if k % 400 == 0:
                view.send(messages.event(k * 0.01, "leader", "failsafe", f"e{k // 400}"))
        assert view.frames_dropped > 0 and view.lost_messages == 0
        os.kill(view.proc.pid, signal.SIGCONT)
        sent = view.frames_sent
        deadline = time.monotonic() + 30  # a hang guard: the thawed server drains at once
        while view.frames_sent == sent and time.monotonic() < deadline:
            view.send(_frame(500.0, x=-1.0))  # the waiting events go first
            time.sleep(0.01)
        assert view.frames_sent > sent
        got = _ws_messages(view.url, lambda g: any(m["type"] == "frame" and m["t"] == 500.0 for m in g))
        events = [m["what"] for m in got if m["type"] == "event"]
        assert events == [f"e{k}" for k in range(50)]
        assert got[0]["type"] == "hello"
    finally:
        os.kill(view.proc.pid, signal.SIGCONT)
        view.close()
    assert view.proc.returncode == 0


def test_an_open_browser_does_not_hold_up_the_end() -> None:
    """A browser still connected when the flight closes its view: the server sends the end,
    closes the socket and exits by itself (no SIGTERM), well within the close's wait."""
    view = LiveView("127.0.0.1", 0)
    view.send(_hello())

    async def watch() -> list[str]:
        kinds: list[str] = []
        async with (
            aiohttp.ClientSession() as http,
            http.ws_connect(view.url.replace("http", "ws") + "ws") as ws,
        ):
            view.close("test over")  # blocks this loop until the server has gone: fine here
            async for msg in ws:
                if msg.type == aiohttp.WSMsgType.TEXT:
                    kinds.append(json.loads(msg.data)["type"])
        return kinds

    kinds = asyncio.run(watch())
    assert view.proc.returncode == 0  # it left by itself, not by close()'s SIGTERM
    assert kinds[-1] == "end"


def test_the_server_process_leaves_when_the_flight_dies() -> None:
    """kill -9 of the flight: the view's process sees its socket close and exits."""
    code = (
        "import time; from quadlink.view.publisher import LiveView; v = LiveView('127.0.0.1', 0); "
        "print(v.proc.pid, flush=True); time.sleep(60)"
    )
    flight = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert flight.stdout is not None
        server = int(flight.stdout.readline())
        flight.kill()
        flight.wait(timeout=10)
        deadline = time.monotonic() + 20  # a hang guard: it leaves within LINGER_S
        while time.monotonic() < deadline and Path(f"/proc/{server}").exists():
            if Path(f"/proc/{server}/stat").read_text().split()[2] == "Z":
                break
            time.sleep(0.05)
        alive = (
            Path(f"/proc/{server}").exists() and Path(f"/proc/{server}/stat").read_text().split()[2] != "Z"
        )
        assert not alive
    finally:
        if flight.poll() is None:
            flight.kill()


def test_view_options_are_checked_in_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    config = str(ROOT / "configs" / "formation.yaml")
    assert cli.main(["fly", "--config", config, "--out", str(tmp_path / "a"), "--view", "http"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "quadlink: error: --view: expected a TCP port 0-65535 (0: any free one), got 'http'"
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen(1)
    port = taken.getsockname()[1]
    try:
        assert cli.main(["fly", "--config", config, "--out", str(tmp_path / "b"), "--view", str(port)]) == 2
    finally:
        taken.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"quadlink: error: --view {port}: cannot listen on 127.0.0.1:{port}: "), err[-1]
