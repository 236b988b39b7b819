"""One MAVLink link from a pymavlink URL, every packet in and out recorded in the flight log.

URLs as pymavlink and the PX4/ArduPilot tools write them: ``udpin:HOST:PORT`` (listen),
``udpout:HOST:PORT`` (send first), ``tcp:HOST:PORT``, or a serial device ``/dev/ttyUSB0[,BAUD]``.
"""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Callable
from typing import Any, Protocol

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from ..errors import QuadlinkError
from . import signing
from .urls import url_problem as check_url

SOURCE_SYSTEM = 255  # a ground station's system id, as QGroundControl and MAVSDK use
SOURCE_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER: an offboard controller


RCVBUF_BYTES = 4 << 20
MAX_PEERS = 4  # udpin: the most addresses replies go to (a vehicle, its ground-station link)

Refused = Callable[[str], None]


class _Signing(mav.MAVLinkSigning):  # type: ignore[misc]
    """pymavlink's signing record with the timestamp taken from (and given back to) our own
    state: pymavlink signs what we send with it, and never judges what we receive."""

    def __init__(self, state: signing.LinkSigning) -> None:
        super().__init__()
        self.state = state
        self.secret_key = state.key
        self.link_id = state.link_id
        self.sign_outgoing = True
        self.allow_unsigned_callback = lambda _mav, _msg_id: True  # judged in Link._took

    @property  # type: ignore[override]
    def timestamp(self) -> int:
        return self.state.timestamp if hasattr(self, "state") else 0

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        # sign_packet adds one after each packet; MAVLinkSigning.__init__ sets 0 (ignored)
        if hasattr(self, "state") and value > 0:
            self.state.sent(value - 1)


class Recorder(Protocol):
    """Where a link records every packet it sends and takes (logs.tlog_writer.TlogWriter)."""

    def write(self, packet: bytes) -> None: ...


class Link:
    """A pymavlink connection, drained without blocking, recorded in a ``TlogWriter``."""

    def __init__(
        self,
        url: str,
        tlog: Recorder | None = None,
        *,
        connect_timeout_s: float = 5.0,
        signing_key: bytes | None = None,
        link_id: int = 0,
    ) -> None:
        """signing_key: sign everything sent and refuse every packet received that is not
        signed with it (unsigned, another key, replayed, too old); None: refuse signed packets
        (they cannot be checked). link_id: ours in the signature block, one per link."""
        self.url = url
        self.tlog = tlog
        self.conn = _open(url, connect_timeout_s)
        port = getattr(self.conn, "port", None)
        if isinstance(port, socket.socket):
            # Room for a fleet's bursts (a simulator ahead of real time before it is paced,
            # a stall of ours): a full buffer drops the newest packets, a command's answer too.
            with contextlib.suppress(OSError):
                port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        self.conn.mav.robust_parsing = True
        self.conn.mav.set_send_callback(self._sent)
        self.signing: signing.LinkSigning | None = None
        if signing_key is not None:
            self.signing = signing.LinkSigning(signing_key, link_id)
            self.conn.mav.signing = _Signing(self.signing)
            # pymavlink records a stream's timestamp before it checks the signature (DESIGN.md
            # s8): it judges nothing here, signing.LinkSigning does, signature first.
            self.conn.mav.check_signature = lambda _buf, _sys, _comp: True
        # Packets refused for signing, by verdict (signing.UNSIGNED, ...); on_refused hears each.
        self.refused: dict[str, int] = {}
        self.on_refused: Refused | None = None
        self.received = 0
        self.sent = 0
        self.bad = 0  # bad CRC, truncated, or an id the dialect does not know
        self.send_errors = 0

    @property
    def mav(self) -> Any:
        """The encoder: ``link.mav.command_long_send(...)`` sends (and logs) a message."""
        return self.conn.mav

    def fileno(self) -> int:
        return int(self.conn.fd)

    def _sent(self, msg: Any) -> None:
        self.sent += 1
        if self.tlog is not None:
            self.tlog.write(msg.get_msgbuf())

    def recv(self, limit: int = 10_000) -> list[Any]:
        """Every message that has arrived, oldest first, without blocking."""
        port = getattr(self.conn, "port", None)
        if not isinstance(port, socket.socket):
            return self._recv_slow(limit)  # serial and the like: pymavlink's own reader
        out: list[Any] = []
        udp = port.type == socket.SOCK_DGRAM
        for _ in range(limit):
            try:
                data, addr = port.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break  # a UDP peer that went away (ICMP refused) or a reset TCP link
            if not data:
                break  # TCP: the vehicle closed the link
            before = len(out)
            # Decoding here, not through mavutil's recv_msg, skips its per-message
            # bookkeeping (a third of the flight loop's time at 50 vehicles).
            msgs = self._datagram(data) if udp else None
            if msgs is None:
                if udp:  # a datagram is whole: a truncated one must not eat the next one's start
                    self._reset_parser()
                msgs = self.conn.mav.parse_buffer(data) or []
            for m in msgs:
                self._took(m, out)
            if udp and len(out) > before and getattr(self.conn, "udp_server", False):
                self._remember_peer(addr)
        return out

    def _remember_peer(self, addr: Any) -> None:
        """As pymavlink's own recv does, replies go to whoever spoke to us, but only to a peer
        that sent something believed, and to the newest few: datagrams sprayed from many
        ports would otherwise make every send go to all of them."""
        clients, alive = self.conn.clients, self.conn.clients_last_alive
        clients.add(addr)
        alive[addr] = time.time()
        while len(clients) > MAX_PEERS:
            oldest = min(clients, key=lambda a: alive.get(a, 0.0))
            clients.discard(oldest)
            alive.pop(oldest, None)

    def _reset_parser(self) -> None:
        parser = self.conn.mav
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = mav.HEADER_LEN_V1 + 2  # where pymavlink starts a packet
        parser.have_prefix_error = False

    def _datagram(self, data: bytes) -> list[Any] | None:
        """A UDP datagram of whole MAVLink 2 packets, decoded packet by packet without
        pymavlink's byte-at-a-time parser (two thirds of its cost); None when the datagram is
        anything else (truncated, MAVLink 1), for the full parser. Signatures are judged after
        (``_took``), once per packet whichever parser decoded it."""
        out: list[Any] = []
        mav = self.conn.mav
        i, n = 0, len(data)
        while i < n:
            if data[i] != 0xFD or i + 12 > n:  # not v2, or short
                return None
            end = i + 12 + data[i + 1] + (signing.BLOCK_LEN if data[i + 2] & signing.IFLAG_SIGNED else 0)
            if end > n:
                return None
            try:
                out.append(mav.decode(bytearray(data[i:end])))
            except Exception:
                return None  # bad CRC, unknown id: the full parser counts it as BAD_DATA
            i = end
        return out

    def _recv_slow(self, limit: int) -> list[Any]:
        out: list[Any] = []
        for _ in range(limit):
            try:
                m = self.conn.recv_msg()
            except (OSError, ConnectionError):
                break
            if m is None:
                break
            self._took(m, out)
        return out

    def _took(self, m: Any, out: list[Any]) -> None:
        kind = m.get_type()
        if kind == "BAD_DATA" or kind.startswith("UNKNOWN_"):
            # An id the dialect does not know has no CRC seed to check it by: as likely noise
            # that happened to start with a magic byte as a message we could use.
            self.bad += 1
            return
        verdict = self._verdict(m.get_msgbuf())
        if verdict != signing.ACCEPTED:
            self.refused[verdict] = self.refused.get(verdict, 0) + 1
            if self.on_refused is not None:
                self.on_refused(verdict)
            return
        self.received += 1
        if self.tlog is not None:
            self.tlog.write(m.get_msgbuf())
        out.append(m)

    def _verdict(self, packet: bytes | bytearray) -> str:
        if self.signing is not None:
            return self.signing.verify(packet)
        return signing.NO_KEY if signing.is_signed(packet) else signing.ACCEPTED

    @property
    def signing_refused(self) -> int:
        return sum(self.refused.values())

    def send(self, msg: Any) -> None:
        try:
            self.conn.mav.send(msg)
        except OSError:
            self.send_errors += 1  # udpout to a port nobody listens on yet: telemetry tells

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()


def _open(url: str, timeout_s: float) -> Any:
    problem = check_url(url)
    if problem is not None:
        raise QuadlinkError(f"{url}: {problem}")
    kw: dict[str, Any] = {
        "source_system": SOURCE_SYSTEM,
        "source_component": SOURCE_COMPONENT,
        "autoreconnect": False,
        "dialect": "ardupilotmega",  # MAVLink 2 (the package sets MAVLINK20): ArduPilot's superset of common
    }
    if url.startswith("tcp:"):
        kw["retries"] = 0  # one attempt per call, retried here without pymavlink's prints
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return mavutil.mavlink_connection(url, **kw)
        except OSError as exc:
            if not url.startswith("tcp:") or time.monotonic() > deadline:
                raise QuadlinkError(f"{url}: cannot open the link: {exc.strerror or exc}") from None
            time.sleep(0.2)


def open_raw(url: str, source_system: int) -> Any:
    """A pymavlink connection to write packets onto as they are (playback): one attempt, a
    one-line error."""
    kw: dict[str, Any] = {"source_system": source_system, "dialect": "ardupilotmega"}
    if url.startswith("tcp:"):
        kw["retries"] = 0  # one attempt, an error line, rather than pymavlink's retry prints
    try:
        return mavutil.mavlink_connection(url, **kw)
    except (OSError, ValueError) as exc:  # ValueError: a host or port pymavlink cannot parse
        raise QuadlinkError(f"{url}: cannot open the link: {getattr(exc, 'strerror', None) or exc}") from None


def result_name(result: int) -> str:
    """MAV_RESULT as its name (``MAV_RESULT_DENIED``)."""
    entry = mav.enums["MAV_RESULT"].get(int(result))
    return entry.name if entry is not None else f"MAV_RESULT {result}"


def command_name(command: int) -> str:
    entry = mav.enums["MAV_CMD"].get(int(command))
    return entry.name if entry is not None else f"command {command}"


SendCallback = Callable[[Any], None]
