"""The vehicles' hot telemetry packed without pymavlink's message objects, byte for byte what
``MAVLink.<name>_send`` writes (``tests/test_sitl_codec.py`` compares them), at a third of its
cost. Only unsigned links: a signing vehicle's packets go through pymavlink (its signature,
timestamps and link id).
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


class Packer:
    """One message type's packer: ``pack(codec, *fields)`` takes the fields in the order of
    pymavlink's ``<name>_send`` (arrays as sequences) and the codec's sequence number and ids,
    and counts the packet on the codec as its ``send`` does."""

    def __init__(self, cls: Any) -> None:
        self.msg_id = int(cls.id)
        self.crc_extra = bytes((int(cls.crc_extra),))
        self.payload = cls.unpacker
        declared = list(cls.fieldnames)
        # the wire order (largest types first), arrays flattened: (declared index, array length)
        self.plan = [
            (declared.index(name), int(n))
            for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True)  # both wire order
        ]
        self.flat = all(n == 0 for _, n in self.plan)
        self.order = [k for k, _ in self.plan]

    def pack(self, codec: Any, *fields: Any) -> bytes:
        if self.flat:
            wire: list[Any] = [fields[k] for k in self.order]
        else:
            wire = []
            for k, n in self.plan:
                if n:
                    wire.extend(fields[k][:n])
                else:
                    wire.append(fields[k])
        payload = self.payload.pack(*wire)
        payload = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2 drops trailing zeros, keeps one byte
        seq = codec.seq
        head = _HEADER.pack(
            mav.PROTOCOL_MARKER_V2,
            len(payload),
            0,
            0,
            seq,
            codec.srcSystem,
            codec.srcComponent,
            self.msg_id & 0xFFFF,
            self.msg_id >> 16,
        )
        body = head[1:] + payload
        packet = head + payload + _CRC.pack(mav.x25crc(body + self.crc_extra).crc)
        codec.seq = (seq + 1) % 256
        codec.total_packets_sent += 1
        codec.total_bytes_sent += len(packet)
        return packet


PACKERS = {
    name: Packer(getattr(mav, f"MAVLink_{name.lower()}_message"))
    for name in (
        "ATTITUDE",
        "ATTITUDE_QUATERNION",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "ATTITUDE_TARGET",
    )
}
