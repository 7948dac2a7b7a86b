"""Reading an antnav MCAP log back: streamed record by record, from truncated and from damaged files.

mcap's own readers cannot be used: ``make_reader`` reads the footer first and fails on every truncated
file, and ``StreamReader`` ends its generator at the first bad record, so one flipped byte in the middle
of a log lost everything after it. This reader frames the records itself (opcode, length, body; the
record types come from ``mcap.records``) and checks every chunk before it trusts it: its header must be
consistent with the record's length, it must decompress, and its CRC (the writer stores one per chunk)
must match. A chunk that fails costs that chunk only:

- its body is skipped and reading goes on at the next record when the framing is still sound;
- when the framing is lost too (a damaged length or opcode), the reader scans forward for the next
  record that proves itself (a chunk whose lengths agree and whose CRC matches, or the DataEnd record);
- when nothing follows, the file was cut there (a crash, SIGKILL, a power loss): ``truncated``.

Every damaged region is reported (:class:`Damage`: where, how many bytes, why). Messages are yielded in
file order and never held: replaying an hour of log takes the memory of one chunk (~1 s of log). The
run's metadata record (written before any chunk) is read when the log is opened; antnav logs since
format 4 also keep the channel table there, so messages still decode when the chunk that declared their
channels is the damaged one.

Messages decode by their channel's encoding: JSON (antnav's own topics, and every topic of a format-2
log) to dicts, which must be objects; protobuf (the ``foxglove.*`` topics since format 3) to the protobuf
message its schema describes (mcap-protobuf-support), so fields are attributes (``m.pose.position.x``);
any other encoding stays bytes. A message that does not decode is counted (``undecodable``), not raised.
"""

from __future__ import annotations

import io
import json
import os
import re
import struct
import zlib
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import numpy as np
import zstandard
from google.protobuf.message import DecodeError
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Header, Metadata, Schema
from mcap_protobuf.decoder import DecoderFactory

from antnav.hil import foxglove

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "antnav"
METADATA_NAME = "antnav"
#: Largest record the reader accepts (a damaged length must not allocate gigabytes).
RECORD_SIZE_LIMIT = 256 * 2**20
#: Bytes read at a time while scanning for the next sound record after damage.
SCAN_BLOCK = 1 << 20
_RECORD_HEADER = 9  # opcode (1) + length (8)
_MESSAGE_HEADER = 22  # a Message record's fields before its data
_DATA_OPCODES = frozenset(
    {
        Opcode.HEADER,
        Opcode.SCHEMA,
        Opcode.CHANNEL,
        Opcode.MESSAGE,
        Opcode.CHUNK,
        Opcode.MESSAGE_INDEX,
        Opcode.ATTACHMENT,
        Opcode.METADATA,
        Opcode.DATA_END,
        Opcode.FOOTER,
    }
)
_COMPRESSIONS = ("", "zstd", "lz4")
#: Where reading may resume after damage: a Chunk or the DataEnd record.
_RESYNC_OPCODES = re.compile(b"[\x06\x0f]")
#: What mcap's record parsers raise on bytes that do not parse (json and unicode errors are ValueErrors).
_PARSE_ERRORS = (McapError, ValueError, struct.error, OverflowError)
#: What a message's decoder raises on bytes that do not decode (deeply nested JSON: RecursionError).
_DECODE_ERRORS = (*_PARSE_ERRORS, DecodeError, RecursionError)
#: A decoder of one channel's message bytes.
Decoder = Callable[[bytes], Any]


class LogFormatError(ValueError):
    """The file is not an antnav MCAP log (or its metadata is unreadable); the message says why in one line."""


class _Damaged(Exception):
    """A record that failed its checks (internal: becomes a :class:`Damage`)."""


@dataclass(frozen=True)
class Damage:
    """A region of the file that was skipped: where it starts, how long it is, why it was not trusted."""

    offset: int
    length: int
    reason: str


@dataclass
class LogReader:
    """An open antnav log: metadata at once, messages streamed by :meth:`stream` (one pass)."""

    path: Path
    metadata: dict[str, Any]
    file: BinaryIO
    size: int
    #: topic -> schema name, as the channels and schemas are met (and from the metadata's channel table).
    schemas: dict[str, str] = field(default_factory=dict)
    damage: list[Damage] = field(default_factory=list)
    #: The file ended before the end of its data section (crash, SIGKILL, power loss).
    truncated: bool = False
    truncation_reason: str = ""
    #: Messages in sound chunks that did not decode (bad JSON or protobuf, a JSON value that is not an object,
    #: a schema that does not load) or named an unknown channel.
    undecodable: int = 0
    _channels: dict[int, str] = field(default_factory=dict)  # channel id -> topic
    _decoders: dict[int, Decoder | None] = field(default_factory=dict)  # channel id -> decoder (None: none loads)
    _schema_records: dict[int, Schema] = field(default_factory=dict)
    _protobuf: DecoderFactory = field(default_factory=DecoderFactory)
    _position: int = 0
    _done: bool = False

    @property
    def damaged(self) -> bool:
        return bool(self.damage)

    @property
    def bytes_skipped(self) -> int:
        return sum(d.length for d in self.damage)

    def close(self) -> None:
        self.file.close()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def robot_time(self, log_time: int) -> float:
        """Robot seconds of a message's log time (log times are the time base plus the robot time)."""
        return (log_time - int(self.metadata.get("time_base_ns", 0))) / 1e9

    # -- messages ---------------------------------------------------------------------------------------
    def stream(self, topics: Collection[str] | None = None) -> Iterator[tuple[str, int, Any]]:
        """(topic, log time, decoded message) in file order, to the end of the data section or the cut.

        ``topics`` limits the messages decoded (decoding is most of the reading time; replay needs three
        topics of thirteen).
        """
        if self._done:
            raise RuntimeError("LogReader.stream() reads the file once; open the log again to re-read it")
        self._done = True
        while True:
            record = self._next_record()
            if record is None:
                return
            opcode, body, offset = record
            if opcode == Opcode.CHUNK:
                try:
                    inner = _chunk_records(body)
                except _Damaged as exc:
                    self.damage.append(Damage(offset, _RECORD_HEADER + len(body), str(exc)))
                    continue
                for inner_opcode, inner_body in inner:
                    yield from self._decode(inner_opcode, inner_body, topics)
            elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
                return
            else:
                yield from self._decode(opcode, body, topics)

    def _decode(self, opcode: int, body: bytes, topics: Collection[str] | None) -> Iterator[tuple[str, int, Any]]:
        if opcode == Opcode.MESSAGE:  # channel id (2), sequence (4), log time (8), publish time (8), data
            channel_id = int.from_bytes(body[0:2], "little")
            topic = self._channels.get(channel_id)
            if topic is None or len(body) < _MESSAGE_HEADER:
                self.undecodable += 1
                return
            if topics is not None and topic not in topics:
                return
            decoder = self._decoders.get(channel_id)
            if decoder is None:  # its schema did not load
                self.undecodable += 1
                return
            try:
                message = decoder(body[_MESSAGE_HEADER:])
            except _DECODE_ERRORS:
                self.undecodable += 1
                return
            yield topic, int.from_bytes(body[6:14], "little"), message
            return
        try:
            stream = ReadDataStream(io.BytesIO(body))
            if opcode == Opcode.CHANNEL:
                channel = Channel.read(stream)
                self._channels[channel.id] = channel.topic
                schema = self._schema_records.get(channel.schema_id)
                self._decoders[channel.id] = _channel_decoder(channel.message_encoding, schema, self._protobuf)
                if schema is not None:
                    self.schemas[channel.topic] = schema.name
            elif opcode == Opcode.SCHEMA:
                schema = Schema.read(stream)
                self._schema_records[schema.id] = schema
        except _PARSE_ERRORS:
            self.undecodable += 1

    def _add_channel_table(self, table: Any) -> None:
        """The metadata's channel table (format 4): channels known before (and without) their Channel records.

        An entry is ``{"topic", "message_encoding", "schema"}``; the schema's own record may be lost with the
        chunk, so a protobuf topic decodes with foxglove-sdk's schema of that name. Entries that are not
        well-formed are ignored (the Channel records, when they are there, still declare the channels).
        """
        if not isinstance(table, dict):
            return
        for channel_id, entry in table.items():
            if not (str(channel_id).isdigit() and isinstance(entry, dict)):
                continue
            topic, encoding, schema_name = (entry.get(k) for k in ("topic", "message_encoding", "schema"))
            if isinstance(topic, str) and isinstance(encoding, str) and isinstance(schema_name, str):
                self._channels[int(channel_id)] = topic
                self._decoders[int(channel_id)] = _known_decoder(encoding, schema_name)
                self.schemas[topic] = schema_name

    # -- framing ----------------------------------------------------------------------------------------
    def _next_record(self) -> tuple[int, bytes, int] | None:
        """The next sound record (opcode, body, offset); None at the end (the cut is noted as truncation)."""
        offset = self._position
        head = self._read_at(offset, _RECORD_HEADER)
        if len(head) < _RECORD_HEADER:
            return self._cut(offset, "the file ends before the MCAP footer")
        opcode, length = head[0], int.from_bytes(head[1:], "little")
        if opcode in _DATA_OPCODES and length <= RECORD_SIZE_LIMIT:
            end = offset + _RECORD_HEADER + length
            if end <= self.size:
                body = self._read_at(offset + _RECORD_HEADER, length)
                if _consistent(opcode, body):
                    self._position = end
                    return opcode, body, offset
        # A record that runs past the end, or whose opcode, length or content no writer produces: the last
        # record was cut, or its framing is damaged and the next sound record is somewhere ahead.
        resumed = self._scan(offset + 1)
        if resumed is None:
            return self._cut(offset, f"the file ends inside a record at byte {offset}")
        self.damage.append(Damage(offset, resumed - offset, "record framing damaged (bad opcode or length)"))
        self._position = resumed
        return self._next_record()

    def _cut(self, offset: int, reason: str) -> None:
        self.truncated = True
        self.truncation_reason = reason
        self._position = self.size
        return None

    def _scan(self, start: int) -> int | None:
        """Offset of the next record at or after ``start`` that proves itself sound, None if none does."""
        block_start = start
        while block_start < self.size:
            block = self._read_at(block_start, SCAN_BLOCK)
            for candidate in _RESYNC_OPCODES.finditer(block):
                if self._sound_record_at(block_start + candidate.start()):
                    return block_start + candidate.start()
            block_start += SCAN_BLOCK
        return None

    def _sound_record_at(self, offset: int) -> bool:
        head = self._read_at(offset, _RECORD_HEADER)
        if len(head) < _RECORD_HEADER:
            return False
        opcode, length = head[0], int.from_bytes(head[1:], "little")
        if opcode == Opcode.DATA_END:
            return length == 4 and offset + _RECORD_HEADER + length <= self.size
        if length > RECORD_SIZE_LIMIT or offset + _RECORD_HEADER + length > self.size:
            return False
        try:
            _chunk_records(self._read_at(offset + _RECORD_HEADER, length))
        except _Damaged:
            return False
        return True

    def _read_at(self, offset: int, length: int) -> bytes:
        self.file.seek(offset)
        return self.file.read(length)


def _consistent(opcode: int, body: bytes) -> bool:
    """Whether a record's content agrees with its length (a damaged length must not swallow what follows).

    Chunks get the cheap header check here; their decompression and CRC are checked when they are read.
    """
    stream = ReadDataStream(io.BytesIO(body))
    try:
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(stream)
            return stream.count == len(body) and chunk.compression in _COMPRESSIONS
        if opcode == Opcode.MESSAGE_INDEX:  # channel id (2), records length (4), 16 bytes per record
            return len(body) >= 6 and int.from_bytes(body[2:6], "little") == len(body) - 6 and (len(body) - 6) % 16 == 0
        if opcode == Opcode.DATA_END:
            return len(body) == 4
        if opcode == Opcode.FOOTER:
            return len(body) == 20
        if opcode == Opcode.MESSAGE:
            return len(body) >= _MESSAGE_HEADER
        reader = {
            Opcode.HEADER: Header.read,
            Opcode.SCHEMA: Schema.read,
            Opcode.CHANNEL: Channel.read,
            Opcode.METADATA: Metadata.read,
            Opcode.ATTACHMENT: Attachment.read,
        }[opcode]
        reader(stream)
        return stream.count == len(body)
    except (*_PARSE_ERRORS, KeyError):
        return False


def _chunk_records(body: bytes) -> list[tuple[int, bytes]]:
    """The (opcode, body) records inside a chunk record's body; :class:`_Damaged` unless it checks out."""
    stream = ReadDataStream(io.BytesIO(body))
    try:
        chunk = Chunk.read(stream)
    except _PARSE_ERRORS as exc:
        raise _Damaged(f"chunk header unreadable ({type(exc).__name__})") from None
    if stream.count != len(body) or chunk.compression not in _COMPRESSIONS:
        raise _Damaged("chunk header inconsistent with its record length")
    if chunk.uncompressed_size > RECORD_SIZE_LIMIT:
        raise _Damaged("chunk claims an implausible uncompressed size")
    try:
        if chunk.compression == "zstd":
            data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        elif chunk.compression == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(chunk.data)
        else:
            data = chunk.data
    except Exception as exc:  # zstandard.ZstdError, lz4's RuntimeError: the compressed bytes are damaged
        raise _Damaged(f"chunk does not decompress ({type(exc).__name__})") from None
    if len(data) != chunk.uncompressed_size:
        raise _Damaged("chunk decompresses to the wrong size")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Damaged("chunk CRC mismatch")
    records = []
    position = 0
    while position < len(data):
        if position + _RECORD_HEADER > len(data):
            raise _Damaged("chunk ends inside a record")
        opcode, length = data[position], int.from_bytes(data[position + 1 : position + _RECORD_HEADER], "little")
        start = position + _RECORD_HEADER
        if start + length > len(data):
            raise _Damaged("chunk ends inside a record")
        records.append((opcode, data[start : start + length]))
        position = start + length
    return records


def open_log(path: str | Path) -> LogReader:
    """Open an antnav log and read its metadata; :class:`LogFormatError` (one line) when it is not one."""
    path = Path(path)
    if not path.is_file():
        what = "is not a regular file" if path.exists() else "not found"
        raise LogFormatError(f"{str(path)!r} {what}: pass the path of an MCAP log written by antnav")
    f = open(path, "rb")  # noqa: SIM115 - owned by the LogReader
    try:
        return _read_head(path, f)
    except BaseException:
        f.close()
        raise


def _read_head(path: Path, f: BinaryIO) -> LogReader:
    if f.read(len(MAGIC)) != MAGIC:
        raise LogFormatError(f"{str(path)!r} is not an MCAP file (wrong magic bytes)")
    reader = LogReader(path, {}, f, os.fstat(f.fileno()).st_size, _position=len(MAGIC))
    profile = None
    while True:  # the header, then records outside chunks up to the antnav metadata
        record = reader._next_record()
        if record is None or record[0] in (Opcode.CHUNK, Opcode.DATA_END, Opcode.FOOTER):
            break
        opcode, body, _ = record
        stream = ReadDataStream(io.BytesIO(body))
        metadata = None
        try:
            if opcode == Opcode.HEADER:
                profile = Header.read(stream).profile
            elif opcode == Opcode.METADATA:
                metadata = Metadata.read(stream)
        except _PARSE_ERRORS:
            raise LogFormatError(
                f"{str(path)!r}: the log's {'header' if opcode == Opcode.HEADER else 'metadata'} record is damaged "
                "(the run's map, parameters and seed cannot be read back)"
            ) from None
        if metadata is not None and metadata.name == METADATA_NAME:
            reader.metadata = _decode_metadata(path, metadata.metadata)
            break
    if not reader.metadata and reader.damage:
        raise LogFormatError(f"{str(path)!r}: the log's header or metadata record is damaged (it cannot be replayed)")
    if profile != PROFILE or not reader.metadata:
        raise LogFormatError(f"{str(path)!r} is an MCAP file but not an antnav log (no antnav metadata)")
    reader._add_channel_table(reader.metadata.get("channels"))
    return reader


def _decode_metadata(path: Path, raw: dict[str, str]) -> dict[str, Any]:
    """The metadata record's JSON values; a one-line :class:`LogFormatError` when one does not decode."""
    try:
        return {k: json.loads(v) for k, v in raw.items()}
    except (ValueError, RecursionError) as exc:
        reason = f"{type(exc).__name__}: {exc}".splitlines()[0]
        message = f"{str(path)!r}: its antnav metadata is damaged ({reason}); it cannot be replayed"
        raise LogFormatError(message) from None


def _json_object(data: bytes) -> dict[str, Any]:
    """A JSON message: antnav writes objects only, so anything else is damage."""
    message = json.loads(data)
    if not isinstance(message, dict):
        raise ValueError("a JSON message is not an object")
    return message


def _channel_decoder(encoding: str, schema: Schema | None, protobuf: DecoderFactory) -> Decoder | None:
    """How a channel's messages decode: JSON to dicts (objects only), protobuf with the schema's own
    descriptors, any other encoding as bytes; None when the schema does not load (damaged descriptors)."""
    if encoding == "json":
        return _json_object
    try:
        return protobuf.decoder_for(encoding, schema) or bytes
    except Exception:  # protobuf raises McapError, DecodeError, TypeError, ... on descriptors that do not load
        return None


@cache
def _known_decoder(encoding: str, schema_name: str) -> Decoder | None:
    """The decoder of a channel known only from the channel table: foxglove-sdk's schema by name for protobuf."""
    if encoding == "json":
        return _json_object
    if schema_name not in foxglove.MESSAGE_TYPES:
        return None
    _, sdk_schema = foxglove.channel_schema(schema_name)
    schema = Schema(id=1, name=sdk_schema.name, encoding=sdk_schema.encoding, data=sdk_schema.data)
    return _channel_decoder(encoding, schema, DecoderFactory())


@dataclass
class RunLog:
    """A whole antnav log in memory: metadata and every topic's messages in file order (tests, small logs;
    replay streams with :func:`open_log` instead). Messages are as :meth:`LogReader.stream` decodes them:
    dicts for JSON topics, protobuf messages for the ``foxglove.*`` topics since format 3."""

    path: Path
    metadata: dict[str, Any]
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    #: The file ended before the end of its data section (crash, SIGKILL, power loss): messages up to the cut.
    truncated: bool = False
    #: Why reading stopped early, for the warning.
    truncation_reason: str = ""
    damage: list[Damage] = field(default_factory=list)
    #: Every (topic, log time, message) in file order (the same message objects as ``messages``).
    ordered: list[tuple[str, int, Any]] = field(default_factory=list)

    @property
    def bytes_skipped(self) -> int:
        return sum(d.length for d in self.damage)

    def stream(self, topics: Collection[str] | None = None) -> Iterator[tuple[str, int, Any]]:
        """The messages in file order, like :meth:`LogReader.stream` (replay takes either)."""
        return (m for m in self.ordered if topics is None or m[0] in topics)

    def topic(self, name: str) -> list[Any]:
        return [message for _, message in self.messages.get(name, [])]

    def robot_time(self, log_time: int) -> float:
        return (log_time - int(self.metadata.get("time_base_ns", 0))) / 1e9

    def truths(self) -> list[tuple[float, np.ndarray]]:
        """The mock's ground truth as (robot time, planar pose) pairs."""
        return [(self.robot_time(t), truth_pose(m)) for t, m in self.messages.get("/antnav/truth", [])]


def truth_pose(message: Any) -> np.ndarray:
    """The planar pose of a ``/antnav/truth`` message: protobuf (format 3 on) or the JSON dict of format 2."""
    return foxglove.planar_pose(message["pose"] if isinstance(message, dict) else message.pose)


def read_run(path: str | Path) -> RunLog:
    """Read a whole log into memory (see :class:`RunLog`); damaged chunks are skipped and listed."""
    with open_log(path) as reader:
        ordered = list(reader.stream())
        messages: dict[str, list[tuple[int, Any]]] = {}
        for topic, log_time, message in ordered:
            messages.setdefault(topic, []).append((log_time, message))
        return RunLog(
            reader.path,
            reader.metadata,
            messages,
            dict(reader.schemas),
            reader.truncated,
            reader.truncation_reason,
            list(reader.damage),
            ordered,
        )
