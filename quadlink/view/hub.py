"""What the server holds and hands out: the hello, the plan, a bounded history of frames, every
event, and the newest frame; each browser gets its own sender that sends only the newest frame
(a slow browser skips frames, it never makes a queue)."""

from __future__ import annotations

import asyncio
import json
from collections import deque
from collections.abc import Awaitable, Callable

HISTORY_S = 70.0  # a reload catches up this much mission time (the page plots 60 s)
HISTORY_EVERY_S = 0.1  # ... at this spacing
MAX_EVENTS = 5000  # a flood of events keeps the newest
CLOCK_RESET_S = 1.0  # mission time this far back is a new clock, not a vehicle dropping out


class Client:
    """One browser: send is its websocket's send_str."""

    def __init__(self, send: Callable[[str], Awaitable[None]]) -> None:
        self.send = send
        self.dirty = asyncio.Event()
        self.events_sent = 0
        self.frames_sent = 0
        self.ended_sent = False
        self.hello_sent: str | None = None  # the hello and plan it has: a browser that came
        self.plan_sent: str | None = None  # before them (or a new flight's) is sent them
        self.frame_seen = -1  # the hub's frames_in when this browser was last sent a frame


class Hub:
    def __init__(self, history_s: float = HISTORY_S, every_s: float = HISTORY_EVERY_S) -> None:
        """history_s, every_s: how much mission time of frames a new browser is sent, at what
        spacing (a replay keeps them all: inf, 0)."""
        self.history_s = history_s
        self.every_s = every_s
        self.hello: str | None = None
        self.plan: str | None = None
        self.latest: str | None = None
        self.history: deque[tuple[float, str]] = deque()
        self.events: deque[str] = deque(maxlen=MAX_EVENTS)
        self.events_total = 0  # ever received: a client's cursor counts against this
        self.ended: str | None = None
        self.clients: set[Client] = set()
        self.frames_in = 0

    # ------------------------------------------------------------------ in
    def put(self, text: str) -> None:
        """One message from the flight (or the replay): kept as it came, re-encoded never."""
        msg = json.loads(text)
        kind = msg.get("type")
        if kind == "frame":
            self._frame(text, msg.get("t"))
        elif kind == "event":
            self.events.append(text)
            self.events_total += 1
        elif kind == "hello":
            self.hello = text
        elif kind == "plan":
            self.plan = text
        elif kind == "history":
            for f in msg["frames"]:
                self._frame(json.dumps(f, separators=(",", ":")), f.get("t"))
        elif kind == "end":
            self.ended = text
        for c in self.clients:
            c.dirty.set()

    def _frame(self, text: str, t: float | None) -> None:
        self.frames_in += 1
        self.latest = text
        if t is None:
            return
        h = self.history
        if h and t < h[-1][0] - CLOCK_RESET_S:  # a new mission clock (never in one flight)
            h.clear()
        while h and h[-1][0] > t:  # the newest vehicle left: time steps back a little
            h.pop()
        if not h or t - h[-1][0] >= self.every_s:
            h.append((t, text))
        while h and h[-1][0] - h[0][0] > self.history_s:
            h.popleft()

    # ------------------------------------------------------------------ out
    def catch_up(self) -> list[str]:
        """What a browser that just connected is sent first, in order."""
        out = [m for m in (self.hello, self.plan) if m is not None]
        if self.history:
            out.append('{"type":"history","frames":[' + ",".join(f for _, f in self.history) + "]}")
        return out

    async def serve(self, client: Client) -> None:
        """Until the browser goes: the catch-up, then every new event and the newest frame."""
        self.clients.add(client)
        try:
            client.hello_sent, client.plan_sent = self.hello, self.plan
            for m in self.catch_up():
                await client.send(m)
            client.events_sent = self.events_total - len(self.events)
            client.dirty.set()
            while True:
                await client.dirty.wait()
                client.dirty.clear()
                await self._send_new(client)
        finally:
            self.clients.discard(client)

    async def _send_new(self, client: Client) -> None:
        if self.hello is not None and client.hello_sent is not self.hello:
            client.hello_sent = self.hello
            client.events_sent = self.events_total - len(self.events)  # the page starts afresh
            await client.send(self.hello)
        if self.plan is not None and client.plan_sent is not self.plan:
            client.plan_sent = self.plan
            await client.send(self.plan)
        # One event at a time, the cursor moved after each: more may come while a send waits.
        while client.events_sent < self.events_total:
            kept_from = self.events_total - len(self.events)
            client.events_sent = max(client.events_sent, kept_from)  # older ones were dropped
            text = self.events[client.events_sent - kept_from]
            client.events_sent += 1
            await client.send(text)
        if self.latest is not None and client.frame_seen != self.frames_in:
            client.frame_seen = self.frames_in
            await client.send(self.latest)
            client.frames_sent += 1
        if self.ended is not None and not client.ended_sent:
            client.ended_sent = True
            await client.send(self.ended)
