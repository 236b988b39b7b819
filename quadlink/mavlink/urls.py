"""Link URLs as pymavlink takes them, checked without opening anything (the config's checker
and the link both ask here)."""

from __future__ import annotations

_PREFIXES = ("udpin:", "udpout:", "udp:", "tcp:", "tcpin:", "serial:")


def url_problem(url: str) -> str | None:
    """What is wrong with a link URL, or None (the config checker, the link)."""
    if url.startswith("/dev/") or url.startswith("COM"):
        return None
    if not url.startswith(_PREFIXES):
        return "expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device"
    rest = url.split(":", 1)[1]
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        return "expected HOST:PORT after the scheme, with a port 1-65535"
    return None
