"""Where the view listens and who may look: the port, the loopback rule and the token. No web
library here, so that the flight's process never imports one."""

from __future__ import annotations

import secrets
import socket

DEFAULT_PORT = 8470  # the view's port unless --view says; taken: any free one
LOOPBACK = ("127.0.0.1", "localhost", "::1")
TOKEN_ENV = "QUADLINK_VIEW_TOKEN"  # how the server's process is given the token (not argv: ps shows it)


def listen(host: str, port: int) -> socket.socket:
    """A bound, listening TCP socket; port 0: a free one. OSError when it cannot be had."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
        sock.listen(16)
    except OSError:
        sock.close()
        raise
    sock.setblocking(False)
    return sock


def token_for(host: str) -> str | None:
    """Off loopback, a random token the page must carry; on loopback none."""
    return None if host in LOOPBACK else secrets.token_urlsafe(16)


def url_for(host: str, port: int, token: str | None) -> str:
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/" + (f"?token={token}" if token else "")
