"""Incremental, sans-I/O parser of Create 2 stream frames (opcode 148): bytes in, validated frames out.

A frame is ``[19][n][id 1][data 1]...[id k][data k][checksum]``, every 15 ms, with the ids in the order
they were requested. The parser knows the requested list, so it knows the exact layout: the length byte
``n``, where each id must sit, the frame length, and the checksum (all frame bytes sum to 0 mod 256).
A window of bytes is yielded only if all of these hold; nothing else is ever yielded.

Resynchronisation: the parser scans for 19; a candidate that fails any check is dropped and the scan
restarts at the byte after *its* header (not after the whole window), so a real frame starting inside a
false one is never lost. Lost, flipped or inserted bytes and ASCII text the robot prints (boot banner,
charging messages; 19 is not printable) are skipped the same way.

One ambiguity an 8-bit checksum leaves: if a frame lost its last bytes, the window starting at its
header runs into the next frame and may pass the checksum by chance (1 in 256), swallowing the next
frame's header. So before a valid window is accepted, any 19 inside it is tried as the start of a later
frame; if such a later window is valid too (or could still be, pending bytes not yet received), the later
one wins. Genuine consecutive frames never overlap, so this costs nothing on a clean stream except for
the rare frame whose checksum or last bytes look like the start of another frame: that one waits for the
next few bytes (one slot at most). The output depends only on the byte sequence, never on how it was
split into reads.

Counting: ``frames_good``; ``frames_bad`` counts damaged frames (binary garbage between two good frames,
at least one per gap); ``slots_lost`` estimates the 15 ms slots whose frames were lost, as the garbage
bytes of a gap divided by the frame length, rounded (a short burst of noise loses no slot, a frame with
a flipped or missing byte loses one). Runs of at least :data:`MIN_TEXT_RUN` printable characters are text
and count as neither. Each frame carries its ``slot`` (0 for the first frame, then +1 per frame plus the
lost slots before it), the robot clock the driver reports (15 ms per slot).
"""

from __future__ import annotations

import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from antnav.driver.oi.codec import CodecError, expand_packet_ids
from antnav.driver.oi.spec import GROUPS, PACKETS, STREAM_HEADER

#: A run of at least this many printable ASCII characters (or tab, CR, LF) is text the robot printed.
MIN_TEXT_RUN = 8
_TEXT_LIKE_RUN = re.compile(rb"[\t\n\r\x20-\x7e]+")


@dataclass(frozen=True, slots=True)
class StreamFrame:
    """One validated stream frame."""

    raw: bytes  # the frame's bytes, header to checksum
    values: dict[int, int]  # decoded value of every single packet in it, by packet id
    slot: int  # stream slot index (see the module docstring)


def _value_format(packet_id: int) -> str:
    spec = PACKETS[packet_id]
    code = {1: "b", 2: "h"}[spec.size]
    return code if spec.signed else code.upper()


class StreamParser:
    """Feed it bytes as they arrive; it returns the complete, valid frames among them, in order."""

    def __init__(self, packet_ids: Sequence[int]) -> None:
        self.packet_ids = tuple(packet_ids)
        if not self.packet_ids:
            raise CodecError("a stream needs at least one packet id")
        self.members = tuple(expand_packet_ids(self.packet_ids))
        id_layout, value_layout, offsets = "xx", "xx", []
        offset = 2
        for pid in self.packet_ids:
            members = GROUPS.get(pid, (pid,))
            data_size = sum(PACKETS[m].size for m in members)
            offsets.append((offset, pid))
            id_layout += "B" + "x" * data_size
            value_layout += "x" + "".join(_value_format(m) for m in members)
            offset += 1 + data_size
        self.frame_length = offset + 1
        self._n = self.frame_length - 3
        if self._n > 255:
            raise CodecError(f"the requested packets need n = {self._n} data bytes, more than one frame holds (255)")
        self._ids = struct.Struct(">" + id_layout)
        self._values = struct.Struct(">" + value_layout + "x")
        self._expected_ids = tuple(pid for _, pid in offsets)
        self._id_offsets = tuple(offsets)
        self._buf = bytearray()
        self.frames_good = 0
        self.frames_bad = 0
        self.slots_lost = 0
        self.bytes_discarded = 0
        self.text_bytes = 0
        self._next_slot = 0
        self._gap_binary = 0  # garbage bytes since the last good frame
        self._text_run = 0  # trailing printable run not yet classified (it may continue in the next read)
        self._ended = False  # set while flushing: no more bytes will come

    # -- checks ------------------------------------------------------------------------------------
    def _valid(self, buf: bytearray, i: int) -> bool:
        """Header, length byte, every id at its position and the checksum of the window at ``i``."""
        end = i + self.frame_length
        return (
            buf[i + 1] == self._n
            and self._ids.unpack_from(buf, i) == self._expected_ids
            and sum(buf[i:end]) & 0xFF == 0
        )

    def _could_start_frame(self, buf: bytearray, k: int) -> bool:
        """Whether the bytes available from ``k`` on agree with a frame starting there (window incomplete)."""
        if self._ended:
            return False
        available = len(buf) - k
        if available > 1 and buf[k + 1] != self._n:
            return False
        return all(buf[k + offset] == pid for offset, pid in self._id_offsets if offset < available)

    def _later_frame_inside(self, buf: bytearray, i: int) -> int | None:
        """Start of a valid or still possible frame beginning inside the valid window at ``i``, if any."""
        end = i + self.frame_length
        k = buf.find(STREAM_HEADER, i + 1, end)
        while k >= 0:
            if k + self.frame_length <= len(buf):
                if self._valid(buf, k):
                    return k
            elif self._could_start_frame(buf, k):
                return k
            k = buf.find(STREAM_HEADER, k + 1, end)
        return None

    # -- accounting ----------------------------------------------------------------------------------
    def _discard(self, chunk: bytes | bytearray) -> None:
        if not chunk:
            return
        self.bytes_discarded += len(chunk)
        position = 0
        for match in _TEXT_LIKE_RUN.finditer(chunk):
            if match.start() > position:  # binary bytes end any pending text run
                self._close_text_run()
                self._gap_binary += match.start() - position
            self._text_run += match.end() - match.start()
            position = match.end()
            if position < len(chunk):
                self._close_text_run()
        if position < len(chunk):
            self._close_text_run()
            self._gap_binary += len(chunk) - position

    def _close_text_run(self) -> None:
        if self._text_run >= MIN_TEXT_RUN:
            self.text_bytes += self._text_run
        else:
            self._gap_binary += self._text_run
        self._text_run = 0

    def _accept(self, buf: bytearray, i: int) -> StreamFrame:
        self._close_text_run()
        if self.frames_good:
            lost = round(self._gap_binary / self.frame_length)
            if self._gap_binary:
                self.frames_bad += max(1, lost)
            self.slots_lost += lost
            self._next_slot += lost
        self._gap_binary = 0
        raw = bytes(buf[i : i + self.frame_length])
        frame = StreamFrame(raw, dict(zip(self.members, self._values.unpack(raw), strict=True)), self._next_slot)
        self._next_slot += 1
        self.frames_good += 1
        return frame

    # -- the parser ------------------------------------------------------------------------------------
    def feed(self, data: bytes | bytearray | memoryview) -> list[StreamFrame]:
        """Add received bytes; return the frames completed by them (possibly none)."""
        buf = self._buf
        buf += data
        frames: list[StreamFrame] = []
        pos = 0
        length = self.frame_length
        while True:
            i = buf.find(STREAM_HEADER, pos)
            if i < 0:
                self._discard(buf[pos:])
                pos = len(buf)
                break
            if i + length > len(buf):
                if self._could_start_frame(buf, i):
                    self._discard(buf[pos:i])
                    pos = i  # wait for the rest of this candidate
                    break
                self._discard(buf[pos : i + 1])
                pos = i + 1
                continue
            if not self._valid(buf, i):
                self._discard(buf[pos : i + 1])
                pos = i + 1
                continue
            later = self._later_frame_inside(buf, i)
            if later is not None and later + length > len(buf):
                self._discard(buf[pos:i])
                pos = i  # a later frame may start inside this one: decide when its bytes arrive
                break
            if later is not None:
                self._discard(buf[pos:later])
                pos = later
                continue
            self._discard(buf[pos:i])
            frames.append(self._accept(buf, i))
            pos = i + length
        del buf[:pos]
        return frames

    def flush(self) -> list[StreamFrame]:
        """The stream has ended (port closed, end of a log): decide what is pending, then forget it.

        A valid frame held back because a later frame might start inside it is yielded now; the
        parser's buffer is empty afterwards. Counters and the slot clock carry on.
        """
        self._ended = True
        try:
            frames = self.feed(b"")
        finally:
            self._ended = False
        self._discard(bytes(self._buf))
        self._buf.clear()
        return frames
