"""The live view's own process (``python -m quadlink.view.serve``), started by ``publisher``:
it reads the flight's messages from an inherited socket and serves them on an inherited,
already listening one, so that no browser, however slow, shares the flight loop's process.

It ignores SIGINT (a Ctrl-C at the terminal is the flight's to handle: the view stays up while
the fleet lands) and exits when the flight closes its end."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import socket

from .hub import Hub
from .server import make_app, start
from .sockets import TOKEN_ENV

NICE = 10  # below the flight loop, should they ever share a core
LINGER_S = 0.5  # after the flight's end: time for the browsers to be sent the last messages


async def _main(listen_fd: int, feed_fd: int, token: str | None) -> None:
    hub = Hub()
    listener = socket.socket(fileno=listen_fd)
    feed = socket.socket(fileno=feed_fd)
    feed.setblocking(False)
    runner = await start(make_app(hub, token), listener)
    loop = asyncio.get_running_loop()
    closed = asyncio.Event()

    def readable() -> None:
        while True:
            try:
                data = feed.recv(1 << 20)
            except BlockingIOError:
                return
            except OSError:
                data = b""
            if not data:
                loop.remove_reader(feed)
                closed.set()
                return
            # Not ours to fail on: the flight encodes every message (messages.encode).
            with contextlib.suppress(ValueError, KeyError, TypeError):
                hub.put(data.decode())

    loop.add_reader(feed, readable)
    await closed.wait()
    await asyncio.sleep(LINGER_S)
    await runner.cleanup()


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.nice(NICE)
    ap = argparse.ArgumentParser(prog="python -m quadlink.view.serve")
    ap.add_argument("--listen-fd", type=int, required=True)
    ap.add_argument("--feed-fd", type=int, required=True)
    args = ap.parse_args()
    asyncio.run(_main(args.listen_fd, args.feed_fd, os.environ.get(TOKEN_ENV) or None))


if __name__ == "__main__":
    main()
