"""One vehicle's end of the MAVLink link: its ports (``FleetConfig.endpoint_ports``), its
pymavlink codec, signing (``signing.Signer`` judges what comes in and stamps what goes out),
the fault pipes of both directions, its boot clock and its streams' schedule.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from . import signing
from .config import FleetConfig
from .faults import NONE, FaultyPipe, Tamper, since
from .links import TcpServerLink, UdpLink
from .packer import PACKERS
from .streams import ARDUPILOT_RATES, DEFAULT_RATES


def whole_packets(codec: Any, data: bytes) -> list[Any] | None:
    """A UDP datagram of whole MAVLink 2 packets, each decoded as pymavlink's parser would
    (which reads them a byte at a time: most of a fleet's receive time); None when the
    datagram is anything else (MAVLink 1, truncated, a bad CRC or flag), for that parser."""
    out: list[Any] = []
    i, n = 0, len(data)
    while i < n:
        if data[i] != mav.PROTOCOL_MARKER_V2 or i + 12 > n:
            return None
        flags = data[i + 2]
        if flags & ~mav.MAVLINK_IFLAG_SIGNED:
            return None
        signature = mav.MAVLINK_SIGNATURE_BLOCK_LEN if flags & mav.MAVLINK_IFLAG_SIGNED else 0
        end = i + 12 + data[i + 1] + signature
        if end > n:
            return None
        try:
            out.append(codec.decode(bytearray(data[i:end])))
        except Exception:
            return None
        i = end
    return out


class _Sink:
    """pymavlink writes encoded packets into this; ``VehicleLink.encode`` takes them out."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.packets.append(bytes(data))


@dataclass
class Counters:
    received: int = 0
    bad_data: int = 0  # bad CRC, truncated, unknown message id, bad or missing signature
    not_for_us: int = 0
    nonsense: int = 0  # decoded, but values out of range (NaN quaternion, thrust > 1, ...)
    signature_rejected: int = 0  # refused by signing.Signer: unsigned, another key, replayed, too old
    refused: dict[str, int] = field(default_factory=dict)  # ... by verdict


class _Signing(mav.MAVLinkSigning):  # type: ignore[misc]
    """pymavlink signs what the vehicle sends with our timestamp (signing.Signer's)."""

    def __init__(self, signer: signing.Signer) -> None:
        super().__init__()
        self.signer = signer
        self.secret_key = signer.key
        self.link_id = 1
        self.sign_outgoing = True

    @property  # type: ignore[override]
    def timestamp(self) -> int:
        signer = getattr(self, "signer", None)
        return signer.outgoing() if signer is not None else 0

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        signer = getattr(self, "signer", None)
        if signer is not None:
            signer.used(value)  # sign_packet: the one sent plus one


class VehicleLink:
    """One vehicle's MAVLink codec, link and fault pipes."""

    def __init__(self, cfg: FleetConfig, i: int) -> None:
        self.sysid = i + 1
        self.key = cfg.signing_key
        self.sink = _Sink()
        self.mav = mav.MAVLink(self.sink, srcSystem=self.sysid, srcComponent=1)
        self.mav.robust_parsing = True
        # Outgoing: pymavlink signs with signing.Signer's timestamp. Incoming: signing.Signer
        # judges every packet, signature first; pymavlink's own check (which records a
        # stream's timestamp before it verifies) is replaced.
        self.signer: signing.Signer | None = None
        self.checker: signing.Signer | None = None
        if cfg.signing_key is not None:
            self.signer = signing.Signer(cfg.signing_key)
            self.checker = self.signer
            self.mav.signing = _Signing(self.signer)
            self.mav.check_signature = self._check_signature
            self.mav.signing.allow_unsigned_callback = self._unsigned
        self._judged = False
        self._bind(cfg, i)
        up, down = cfg.faults[i] if cfg.faults else (NONE, NONE)
        rng = np.random.default_rng([cfg.seed, i])
        self.up = FaultyPipe(up, rng)
        self.down = FaultyPipe(down, np.random.default_rng([cfg.seed, i, 1]))
        self.tamper = Tamper(up)
        self.boot_t = 0.0  # the simulated time its clock counts from (a reboot moves it)
        self.booting_until = -math.inf  # rebooting: silent, deaf, until then
        self.twin: Any = None  # dup_sysid: the second talker's codec, made when it first talks
        self.twin_next_hb = 0.0
        # spoof_heartbeat: a forger's codec, its own sequence counter (it cannot know ours)
        self.forger = mav.MAVLink(self.sink, srcSystem=self.sysid, srcComponent=1)
        self.forger.seq = 200
        self.counters = Counters()
        self.default_rates = {**DEFAULT_RATES, **(ARDUPILOT_RATES if cfg.personality == "ardupilot" else {})}
        self.intervals = dict(self.default_rates)
        self.next_due = dict.fromkeys(self.default_rates, 0.0)
        self.paused_due: dict[str, float] = {}  # a stream turned off: its next_due, kept aside
        self.text_id = 0  # STATUSTEXT.id of the last text sent in chunks
        self.released_stamp_ms = -1  # newest lockstep telemetry the client has been given
        self.answered_ms = -1  # newest telemetry stamp a setpoint has echoed
        self.engaged = False  # a lockstep client answers this vehicle: wait for it
        self.lockstep_packets: dict[bytes, int] = {}  # LOCAL_POSITION_NED in the up pipe -> stamp
        self._peek = mav.MAVLink(None)
        self._peek.robust_parsing = True
        self.encode_errors = 0

    def _bind(self, cfg: FleetConfig, i: int) -> None:
        """Its ports: PX4 SITL's two UDP links, or ArduPilot SITL's TCP server."""
        listen, remote = cfg.endpoint_ports(i)
        self.links: list[UdpLink | TcpServerLink]
        self.datagrams = cfg.personality != "ardupilot"
        if cfg.personality == "ardupilot":
            self.links = [TcpServerLink((cfg.host, listen))]
            self.endpoint = f"tcp:{cfg.host}:{self.links[0].local[1]}"
        else:
            # PX4 SITL has two links an instance: the offboard API's (14540 + i) and the
            # ground station's, which every instance sends to 14550 from 18570 + i.
            base = cfg.base_port or 14540
            offboard = UdpLink((cfg.host, listen), (cfg.host, remote))
            try:
                ground = UdpLink((cfg.host, base + 4030 + i), (cfg.host, cfg.gcs_port()))
            except OSError:
                offboard.close()  # the fleet releases the vehicles before; this one's first port too
                raise
            self.links = [offboard, ground]
            self.endpoint = (
                f"udp {cfg.host}:{self.links[0].local[1]} -> {cfg.host}:{remote} "
                f"(ground station link {cfg.host}:{self.links[1].local[1]} -> {cfg.host}:{cfg.gcs_port()})"
            )

    def clock_ms(self, t: float) -> int:
        """Its time_boot_ms at simulated time t: from its (last) boot, at its crystal's rate."""
        return round((t - self.boot_t) * 1000.0 * (1.0 + self.up.faults.drift * 1e-6))

    def clock_ns(self, t: float) -> int:
        # rounded, not truncated: t is on the step grid only to a float's rounding, and a
        # truncation took a nanosecond off some ticks' TIMESYNC (the loop lag) and not others
        return round((t - self.boot_t) * 1e9 * (1.0 + self.up.faults.drift * 1e-6))

    def scenario_s(self, t: float) -> float | None:
        """t on the faults' clock (the cuts'), None before it starts."""
        origin = self.up.cut_origin
        return None if origin is None else since(t, origin)

    def pause_stream(self, name: str) -> None:
        """Turned off: never due (``next_due`` +inf) until ``resume_stream``, which gives its
        schedule back as it was."""
        if name not in self.paused_due:
            self.paused_due[name] = self.next_due[name]
        self.next_due[name] = math.inf

    def resume_stream(self, name: str) -> None:
        if name in self.paused_due:
            self.next_due[name] = self.paused_due.pop(name)

    def booting(self, t: float) -> bool:
        return t < self.booting_until

    def decode(self, data: bytes) -> list[Any]:
        if self.datagrams and self.checker is None:
            # (a signing vehicle's judge counts and remembers what it sees: one parse only)
            whole = whole_packets(self.mav, data)
            if whole is not None:
                return whole
        if self.datagrams:
            # A UDP datagram holds whole packets: a truncated one must not swallow the start
            # of the next datagram, as it would in a byte stream.
            self.mav.buf = bytearray()
            self.mav.buf_index = 0
            self.mav.expected_length = mav.HEADER_LEN_V1 + 2
            self.mav.have_prefix_error = False
        msgs = self.mav.parse_buffer(data) or []
        out = []
        for m in msgs:
            if m.get_type() != "BAD_DATA":
                out.append(m)
            elif getattr(m, "reason", "") != "Invalid signature":  # those are counted as refused
                self.counters.bad_data += 1
        return out

    def _check_signature(self, msgbuf: bytearray, _sys: int, _comp: int) -> bool:
        assert self.checker is not None
        verdict = self.checker.judge(msgbuf)
        self._judged = verdict != signing.OK  # pymavlink asks _unsigned next: not counted twice
        if verdict != signing.OK:
            self._refuse(verdict)
        return verdict == signing.OK

    def _unsigned(self, _mav: Any, _msg_id: int) -> bool:
        """pymavlink asks this for an unsigned packet, and for a signed one refused above."""
        if not self._judged:
            self._refuse(signing.NOT_SIGNED)
        self._judged = False
        return False

    def _refuse(self, verdict: str) -> None:
        c = self.counters
        c.signature_rejected += 1
        c.refused[verdict] = c.refused.get(verdict, 0) + 1

    def rekey(self, t: float) -> None:
        """A ``rekey`` fault: from its time on, this vehicle signs (up) or checks (down) with
        another key."""
        if self.signer is None or self.key is None:
            return
        if self.up.rekeyed_at(t) and self.signer.key == self.key:
            self.signer = signing.Signer(signing.rekeyed(self.key), local=self.signer.local)
            self.mav.signing.signer = self.signer
            self.mav.signing.secret_key = self.signer.key
        if self.down.rekeyed_at(t) and self.checker is not None and self.checker.key == self.key:
            self.checker = signing.Signer(signing.rekeyed(self.key), local=self.checker.local)

    def encode(self, send: Callable[..., None], *args: Any) -> bytes:
        send(*args)
        return self.sink.packets.pop()

    def pack(self, name: str, *fields: Any) -> bytes:
        """One of the hot telemetry messages (``packer.PACKERS``), fields as ``<name>_send``
        takes them: packed by our packer on an unsigned link, by pymavlink on a signed one."""
        if self.signer is None:
            return PACKERS[name].pack(self.mav, *fields)
        return self.encode(getattr(self.mav, f"{name.lower()}_send"), *fields)

    def peek(self, data: bytes) -> list[Any]:
        """Decode without touching the vehicle's codec (signatures, sequence numbers); on a
        signing vehicle only what its key signed (a forged packet answers nothing)."""
        whole = whole_packets(self._peek, data) if self.datagrams else None
        if whole is not None:
            msgs = whole
        else:
            if self.datagrams:
                self._peek.buf = bytearray()
                self._peek.buf_index = 0
                self._peek.expected_length = mav.HEADER_LEN_V1 + 2
            try:
                msgs = [m for m in (self._peek.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
            except Exception:  # a broken packet is simply not an answer
                return []
        if self.checker is not None:
            key = self.checker.key
            msgs = [m for m in msgs if signing.genuine(key, m.get_msgbuf())]
        return msgs
