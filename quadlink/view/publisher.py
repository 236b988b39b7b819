"""The flight's side of the live view: the server's process started with the listening
socket and a message socket, and ``send``, which never blocks the flight loop.

A frame that cannot go at once (the server busy, its buffer full) is dropped: the next one
replaces it. Hello, plan, events and the end must arrive, so they wait in a bounded outbox and
go first at the next send."""

from __future__ import annotations

import errno
import os
import socket
import subprocess
import sys
from collections import deque
from typing import Any

from ..errors import QuadlinkError
from .messages import encode
from .sockets import TOKEN_ENV, listen, token_for, url_for

OUTBOX_MAX = 10_000
STOP_WAIT_S = 3.0
CLOSE_FLUSH_S = 1.0


class LiveView:
    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        """Bind host:port (0: a free port) and start the server's process. QuadlinkError when
        the port cannot be had. Off loopback, a random token guards the page (``url``)."""
        try:
            sock = listen(host, port)
        except OSError as exc:
            raise QuadlinkError(
                f"--view {port}: cannot listen on {host}:{port}: {exc.strerror or exc}"
            ) from None
        self.port = int(sock.getsockname()[1])
        self.token = token_for(host)
        self.url = url_for(host, self.port, self.token)
        mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        env = dict(os.environ)
        env.pop(TOKEN_ENV, None)
        if self.token:
            env[TOKEN_ENV] = self.token
        fds = (sock.fileno(), theirs.fileno())
        cmd = [
            sys.executable,
            "-m",
            "quadlink.view.serve",
            "--listen-fd",
            str(fds[0]),
            "--feed-fd",
            str(fds[1]),
        ]
        try:
            self.proc = subprocess.Popen(cmd, pass_fds=fds, stdin=subprocess.DEVNULL, env=env)
        finally:
            sock.close()
            theirs.close()
        mine.setblocking(False)
        self._sock: socket.socket | None = mine
        self._outbox: deque[bytes] = deque()
        self.frames_sent = 0
        self.frames_dropped = 0
        self.lost_messages = 0

    @property
    def alive(self) -> bool:
        return self._sock is not None

    def send(self, msg: dict[str, Any] | bytes) -> None:
        """A frame (bytes: ``messages.frame_text``) goes now or never; any other message is
        kept until it has gone."""
        if self._sock is None:
            return
        data = msg if isinstance(msg, bytes) else encode(msg)
        if not isinstance(msg, bytes):
            if len(self._outbox) >= OUTBOX_MAX:
                self._outbox.popleft()
                self.lost_messages += 1
            self._outbox.append(data)
            self._flush()
            return
        if self._flush() and self._try(data):
            self.frames_sent += 1
        else:
            self.frames_dropped += 1

    def _flush(self) -> bool:
        """Send what waits; True when nothing is left waiting."""
        while self._outbox:
            if not self._try(self._outbox[0]):
                return False
            self._outbox.popleft()
        return True

    def _try(self, data: bytes) -> bool:
        assert self._sock is not None
        try:
            self._sock.send(data)
            return True
        except (BlockingIOError, InterruptedError, TimeoutError):
            return False
        except OSError as exc:
            if exc.errno == errno.EMSGSIZE:  # one message larger than the socket takes
                self.lost_messages += 1
                return True  # dropped: never retried
            self._dead()
            return False

    def _dead(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def close(self, why: str = "flight over") -> None:
        """Send the end, close our side (the server exits once it has passed it on), wait."""
        if self._sock is not None:
            self._outbox.append(encode({"type": "end", "why": why}))
            self._sock.settimeout(CLOSE_FLUSH_S)  # the end, and the events before it, must go
            self._flush()
            self._dead()
        try:
            self.proc.wait(STOP_WAIT_S)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            try:
                self.proc.wait(STOP_WAIT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
