"""Sans-I/O codec of the Create 2 Open Interface: bytes in, values out; commands in, bytes out.

Nothing here touches a port: the serial session (driver side) and the mock robot both wrap it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from driver.oi.spec import GROUPS, PACKETS, STREAM_HEADER, packet_size


class CodecError(ValueError):
    """Bytes or values that do not fit the specification."""


def expand_packet_ids(packet_ids: Iterable[int]) -> list[int]:
    """Member single packets, in wire order, of a list of single and group packet ids."""
    out: list[int] = []
    for pid in packet_ids:
        if pid in PACKETS:
            out.append(pid)
        elif pid in GROUPS:
            out.extend(GROUPS[pid])
        else:
            raise CodecError(
                f"packet id {pid} is not defined by the Create 2 OI (valid: 7-58, groups 0-6, 100, 101, 106, 107)"
            )
    return out


def encode_value(packet_id: int, value: int) -> bytes:
    """Bytes of one single packet's value, high byte first, two's complement where signed.

    Values outside the packet's width are wrapped like the robot's counters (encoders roll over).
    """
    spec = PACKETS[packet_id]
    bits = 8 * spec.size
    raw = int(value) & ((1 << bits) - 1)
    return raw.to_bytes(spec.size, "big")


def decode_value(packet_id: int, data: bytes) -> int:
    """Value of one single packet from exactly its bytes."""
    spec = PACKETS[packet_id]
    if len(data) != spec.size:
        raise CodecError(f"packet {packet_id} takes {spec.size} bytes, got {len(data)}")
    return int.from_bytes(data, "big", signed=spec.signed)


def encode_packets(packet_id: int, values: Mapping[int, int]) -> bytes:
    """The raw response to ``[142][packet_id]``: the member values, no header and no checksum."""
    return b"".join(encode_value(pid, values[pid]) for pid in expand_packet_ids([packet_id]))


def decode_packets(packet_id: int, data: bytes) -> dict[int, int]:
    """Decode the raw response to ``[142][packet_id]`` (single or group) into values by packet id."""
    if len(data) != packet_size(packet_id):
        raise CodecError(f"packet {packet_id} takes {packet_size(packet_id)} bytes, got {len(data)}")
    out: dict[int, int] = {}
    pos = 0
    for pid in expand_packet_ids([packet_id]):
        size = PACKETS[pid].size
        out[pid] = decode_value(pid, data[pos : pos + size])
        pos += size
    return out


def checksum(body: bytes) -> int:
    """The byte that makes the sum of all frame bytes, checksum included, 0 modulo 256."""
    return (-sum(body)) & 0xFF


def encode_stream_frame(packet_ids: Iterable[int], values: Mapping[int, int]) -> bytes:
    """One stream frame ``[19][n][id][data]...[checksum]`` for the requested (single or group) ids.

    Each requested id is followed by its data (a group id by all its members' data), as the robot sends it.
    """
    body = bytearray()
    for pid in packet_ids:
        body.append(pid)
        body += encode_packets(pid, values)
    frame = bytes([STREAM_HEADER, len(body)]) + bytes(body)
    return frame + bytes([checksum(frame)])
