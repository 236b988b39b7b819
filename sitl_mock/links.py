"""Transports, kept apart from the vehicles: UDP as PX4 SITL has it, TCP as ArduPilot's.

A link moves bytes. ``recv()`` returns what arrived since the last call (datagrams, or TCP
stream chunks); ``send()`` sends one MAVLink packet to every peer.
"""

from __future__ import annotations

import contextlib
import errno
import socket


class UdpLink:
    """Bound to ``listen``; sends to ``remote`` and to every address that has sent to it
    (PX4 answers whoever talks to it, which is how MAVSDK and QGroundControl find it)."""

    def __init__(self, listen: tuple[str, int], remote: tuple[str, int]) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self.sock.bind(listen)
        except OSError:
            self.sock.close()  # a port taken: nothing of ours left open
            raise
        self.sock.setblocking(False)
        self.local = self.sock.getsockname()
        self.peers: list[tuple[str, int]] = [remote]

    def fileno(self) -> int:
        return self.sock.fileno()

    def recv(self) -> list[bytes]:
        out: list[bytes] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionRefusedError:
                continue  # an ICMP error from an earlier send; nothing to read
            if addr not in self.peers:
                self.peers.append(addr)
                if len(self.peers) > 8:  # keep the default remote and the newest talkers
                    del self.peers[1]
            out.append(data)

    def send(self, data: bytes) -> None:
        for peer in self.peers:
            try:
                self.sock.sendto(data, peer)
            except OSError as exc:  # nobody listening yet, or a full buffer: a lost packet
                if exc.errno not in (errno.ECONNREFUSED, errno.ENOBUFS, errno.EAGAIN):
                    raise

    def close(self) -> None:
        self.sock.close()


class TcpServerLink:
    """A TCP server (ArduPilot SITL's SERIAL0 on 5760 + 10 i); any number of clients."""

    def __init__(self, listen: tuple[str, int]) -> None:
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.server.bind(listen)
            self.server.listen(4)
        except OSError:
            self.server.close()  # a port taken: nothing of ours left open
            raise
        self.server.setblocking(False)
        self.local = self.server.getsockname()
        self.clients: list[socket.socket] = []
        self.pending: dict[socket.socket, bytearray] = {}

    def fileno(self) -> int:
        return self.server.fileno()

    def filenos(self) -> list[int]:
        """Every socket to wait on: the listener (new clients) and each client's stream."""
        return [self.server.fileno(), *(c.fileno() for c in self.clients)]

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.server.accept()
            except (BlockingIOError, InterruptedError):
                return
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.clients.append(conn)
            self.pending[conn] = bytearray()

    def recv(self) -> list[bytes]:
        self._accept()
        out = []
        for c in list(self.clients):
            while True:
                try:
                    data = c.recv(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    data = b""
                if not data:
                    self._drop(c)
                    break
                out.append(data)
        return out

    def send(self, data: bytes) -> None:
        # Whole packets only: what the socket does not take now waits in a per-client buffer
        # (a half-sent packet would corrupt the stream); a client that falls 1 MB behind is
        # dropped, as a saturated serial link would drop it.
        for c in list(self.clients):
            buf = self.pending[c]
            buf += data
            try:
                sent = c.send(buf)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except OSError:
                self._drop(c)
                continue
            del buf[:sent]
            if len(buf) > 1 << 20:
                self._drop(c)

    def _drop(self, c: socket.socket) -> None:
        with contextlib.suppress(OSError):
            c.close()
        if c in self.clients:
            self.clients.remove(c)
        self.pending.pop(c, None)

    def close(self) -> None:
        for c in list(self.clients):
            self._drop(c)
        self.server.close()


def free_udp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def free_tcp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
