"""The view served from this process, of messages known in advance (``quadlink replay
--view``): every frame is kept, so the page's slider reaches the whole flight. Until Ctrl-C."""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
from collections.abc import Callable, Iterable
from typing import Any

from ..errors import QuadlinkError
from .hub import Hub
from .messages import encode
from .server import make_app, start
from .sockets import listen, token_for, url_for


def serve_forever(
    messages: Iterable[dict[str, Any] | bytes], at: tuple[str, int], log: Callable[[str], None], who: str
) -> int:
    host, port = at
    try:
        sock = listen(host, port)
    except OSError as exc:
        raise QuadlinkError(f"--view {port}: cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    token = token_for(host)
    hub = Hub(history_s=math.inf, every_s=0.0)
    for m in messages:
        hub.put((m if isinstance(m, bytes) else encode(m)).decode())
    url = url_for(host, int(sock.getsockname()[1]), token)
    log(f"{who}: view at {url} (Ctrl-C to stop)")

    async def run() -> None:
        runner = await start(make_app(hub, token), sock)
        stop = asyncio.Event()
        # SIGTERM (a service manager, kill) stops it as Ctrl-C does, closing the browsers
        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
        try:
            await stop.wait()
        finally:
            await runner.cleanup()

    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(run())
    log(f"{who}: view stopped")
    return 0
