"""MCAP recording of a run, crash-safe, and reading it back (also from a truncated file).

The loop hands every record to :class:`Recorder` without waiting: a single writer thread (mcap's Writer
is not thread-safe, mcap#1137) builds and encodes the messages, writes them and flushes about once a
second with an fsync, so a killed process or a power cut loses at most about a second of log while
complete files keep mcap's chunking, compression and index.

Topics (antnav's own are JSON with the schemas in ``hil/schemas/``; the visual ones are foxglove-sdk's
types and schemas, protobuf, so the log opens in the Foxglove app; see :mod:`antnav.hil.foxglove`):

================================  =========================  =============================================
topic                             schema                     content
================================  =========================  =============================================
``/antnav/input``                 antnav.TickInput           per-tick localizer inputs (what replay re-runs)
``/antnav/state``                 antnav.State               per-tick state: phase, estimate, covariance...
``/antnav/command``               antnav.Command             body velocities sent to the robot
``/antnav/sensors``               antnav.Samples             the decoded sensor readings of a tick (columns)
``/antnav/serial``                antnav.SerialFrames        the raw serial bytes of those readings (base64)
``/antnav/particles``             antnav.Particles           particle set, at most 5 Hz
``/antnav/localizer``             antnav.LocalizerState      the localizer's state_dict on phase changes
``/tf``                           foxglove.FrameTransform    map -> base_link from the estimate
``/antnav/pose``                  foxglove.PoseInFrame       the estimate
``/antnav/particle_poses``        foxglove.PosesInFrame      particles as arrows (at most 100)
``/antnav/truth``                 foxglove.PoseInFrame       ground truth from a mock robot
``/antnav/boundary``              foxglove.SceneUpdate       the map as LINE_LOOP primitives
``/antnav/log``                   foxglove.Log               events: start, phase changes, stops, faults
================================  =========================  =============================================

Log times are ``time_base_ns`` (wall clock at the start) plus the robot time, so a log plays back on
the robot's clock. The run's metadata (map GeoJSON, parameters, seed, package version, ...) is an MCAP
Metadata record named ``antnav`` written before any message, every value JSON-encoded.
"""

from __future__ import annotations

import base64
import json
import os
import queue
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory
from numpy.typing import ArrayLike

from antnav.driver.interface import RobotSample
from antnav.hil import foxglove
from antnav.hil.state import TickRecord, particles_message
from antnav.localization.boundary_map import BoundaryMap

PROFILE = "antnav"
METADATA_NAME = "antnav"
#: 2: particle columns as base64 float32; 3: the foxglove.* topics in protobuf with foxglove-sdk's schemas
#: (JSON with copied JSON schemas before). :func:`read_run` reads both.
FORMAT_VERSION = 3
#: Largest record the reader accepts (a corrupted length must not allocate gigabytes).
RECORD_SIZE_LIMIT = 256 * 2**20

TOPICS: dict[str, str] = {
    "/antnav/input": "antnav.TickInput",
    "/antnav/state": "antnav.State",
    "/antnav/command": "antnav.Command",
    "/antnav/sensors": "antnav.Samples",
    "/antnav/serial": "antnav.SerialFrames",
    "/antnav/particles": "antnav.Particles",
    "/antnav/localizer": "antnav.LocalizerState",
    "/tf": "foxglove.FrameTransform",
    "/antnav/pose": "foxglove.PoseInFrame",
    "/antnav/particle_poses": "foxglove.PosesInFrame",
    "/antnav/truth": "foxglove.PoseInFrame",
    "/antnav/boundary": "foxglove.SceneUpdate",
    "/antnav/log": "foxglove.Log",
}


class RecorderError(RuntimeError):
    """The log cannot be written (disk full, path not writable); the message names the file."""


class LogFormatError(ValueError):
    """The file is not an antnav MCAP log; the message says why in one line."""


#: What the writer thread sees when nothing arrived before the next flush is due.
_IDLE = (lambda: None, ())


class Recorder:
    """Writes one run to an MCAP file from a background thread; every method returns at once.

    ``run_info`` is the run's metadata (JSON-able values); ``boundary`` is drawn once at the start.
    A failure of the writer thread is raised as :class:`RecorderError` by the next call, so the loop
    stops (and stops the wheels) instead of driving on without the log the user asked for.
    """

    def __init__(
        self,
        path: str | Path,
        run_info: dict[str, Any],
        boundary: BoundaryMap,
        *,
        robot_id: str = "robot",
        flush_interval: float = 1.0,
        time_base_ns: int | None = None,
        forward: Callable[[str, int, bytes], None] | None = None,
    ) -> None:
        """``forward(topic, log_time, data)``, called on the writer thread with every message it writes (encoded
        once), feeds the Foxglove live server (:meth:`antnav.transport.foxglove_live.LiveServer.send`)."""
        self.path = Path(path)
        self._forward = forward
        self.robot_id = robot_id
        self.flush_interval = float(flush_interval)
        self.time_base_ns = time.time_ns() if time_base_ns is None else int(time_base_ns)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed by the writer thread
        except OSError as exc:
            raise RecorderError(f"cannot write the log {str(self.path)!r}: {exc.strerror or exc}") from exc
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=f"antnav {run_info.get('package_version', '')}".strip())
        self._channels = self._register_channels()
        self._sequence = dict.fromkeys(self._channels, 0)
        metadata = {"format_version": FORMAT_VERSION, "time_base_ns": self.time_base_ns, **run_info}
        self._writer.add_metadata(METADATA_NAME, {k: json.dumps(v) for k, v in metadata.items()})
        self._write("/antnav/boundary", self.time_base_ns, foxglove.boundary_scene(self.time_base_ns, boundary))
        self._flush()
        self._queue: queue.SimpleQueue[tuple[Callable[..., None], tuple[Any, ...]] | None] = queue.SimpleQueue()
        self._error: BaseException | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="antnav-mcap-writer", daemon=True)
        self._thread.start()

    # -- the loop's side: enqueue and return --------------------------------------------------------
    def samples(self, samples: Sequence[RobotSample]) -> None:
        """Record sensor readings, batched (a Create 2 streams ~3 per tick; one message each is too slow)."""
        if samples:
            self._put(self._write_samples, tuple(samples))

    def tick(self, record: TickRecord) -> None:
        self._put(self._write_tick, record)

    def particles(self, robot_time: float, particles: ArrayLike, weights: ArrayLike | None) -> None:
        """Record a particle set (copied now: the localizer may update its arrays in place)."""
        w = None if weights is None else np.array(weights, dtype=float)
        self._put(self._write_particles, robot_time, np.array(particles, dtype=float), w)

    def truth(self, robot_time: float, pose: ArrayLike) -> None:
        self._put(self._write_pose, "/antnav/truth", robot_time, np.array(pose, dtype=float))

    def localizer_state(self, robot_time: float, phase: str, state: dict[str, Any]) -> None:
        self._put(
            self._write_message,
            "/antnav/localizer",
            robot_time,
            {"robot_time": robot_time, "phase": phase, "state": state},
        )

    def log(self, robot_time: float, level: foxglove.LogLevel, message: str) -> None:
        self._put(self._write_log, robot_time, level, message)

    def close(self) -> None:
        """Drain the queue, write the summary and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        if self._error is not None:
            raise RecorderError(f"writing the log {str(self.path)!r} failed: {self._error}") from self._error

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _put(self, fn: Callable[..., None], *args: Any) -> None:
        if self._error is not None:
            raise RecorderError(f"writing the log {str(self.path)!r} failed: {self._error}") from self._error
        if not self._closed:
            self._queue.put((fn, args))

    # -- the writer thread ----------------------------------------------------------------------------
    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_interval
        try:
            while True:
                try:
                    item = self._queue.get(timeout=max(0.0, next_flush - time.monotonic()))
                except queue.Empty:
                    item = _IDLE
                if item is None:
                    break
                if item is not _IDLE:
                    fn, args = item
                    fn(*args)
                if time.monotonic() >= next_flush:
                    self._flush()
                    next_flush = time.monotonic() + self.flush_interval
            self._writer.finish()
        except BaseException as exc:  # reported to the loop by the next call or by close()
            self._error = exc
        finally:
            self._file.close()

    def _flush(self) -> None:
        self._writer.flush()
        os.fsync(self._file.fileno())

    def _register_channels(self) -> dict[str, int]:
        schema_ids: dict[str, int] = {}
        channels = {}
        for topic, schema_name in TOPICS.items():
            encoding, schema = foxglove.channel_schema(schema_name)
            if schema_name not in schema_ids:
                schema_ids[schema_name] = self._writer.register_schema(schema.name, schema.encoding, schema.data)
            channels[topic] = self._writer.register_channel(topic, encoding, schema_ids[schema_name])
        return channels

    def _log_time(self, robot_time: float) -> int:
        return self.time_base_ns + round(robot_time * 1e9)

    def _write(self, topic: str, log_time: int, message: foxglove.Message) -> None:
        self._sequence[topic] += 1
        data = foxglove.encode(message)
        self._writer.add_message(self._channels[topic], log_time, data, log_time, self._sequence[topic])
        if self._forward is not None:
            self._forward(topic, log_time, data)

    def _write_message(self, topic: str, robot_time: float, message: dict[str, Any]) -> None:
        self._write(topic, self._log_time(robot_time), message)

    def _write_samples(self, samples: tuple[RobotSample, ...]) -> None:
        """One columnar message per batch: the sensors of a tick, and their raw bytes when there are some."""
        log_time = self._log_time(samples[-1].robot_time)
        robot_times = [s.robot_time for s in samples]
        wall_times = [s.wall_time for s in samples]
        packet_ids = sorted({k for s in samples for k in s.packets})
        decoded = {
            "robot_time": robot_times,
            "wall_time": wall_times,
            "left_counts": [s.left_counts for s in samples],
            "right_counts": [s.right_counts for s in samples],
            "floor": [s.floor for s in samples],
            "packets": {str(k): [s.packets.get(k) for s in samples] for k in packet_ids},
            "frames_good": [s.frames_good for s in samples],
            "frames_bad": [s.frames_bad for s in samples],
        }
        self._write("/antnav/sensors", log_time, decoded)
        if any(s.raw for s in samples):
            data = [base64.b64encode(s.raw).decode() for s in samples]
            raw = {"robot_time": robot_times, "wall_time": wall_times, "data": data}
            self._write("/antnav/serial", log_time, raw)

    def _write_tick(self, record: TickRecord) -> None:
        log_time = self._log_time(record.robot_time)
        self._write("/antnav/input", log_time, record.input_message())
        self._write("/antnav/state", log_time, record.state_message(self.robot_id))
        v, omega = record.command
        self._write("/antnav/command", log_time, {"robot_time": record.robot_time, "v": v, "omega": omega})
        if record.pose is not None:
            self._write("/tf", log_time, foxglove.frame_transform(log_time, record.pose))
            self._write("/antnav/pose", log_time, foxglove.pose_in_frame(log_time, record.pose))

    def _write_particles(self, robot_time: float, particles: np.ndarray, weights: np.ndarray | None) -> None:
        log_time = self._log_time(robot_time)
        self._write("/antnav/particles", log_time, particles_message(robot_time, particles, weights))
        self._write("/antnav/particle_poses", log_time, foxglove.particle_poses(log_time, particles))

    def _write_pose(self, topic: str, robot_time: float, pose: np.ndarray) -> None:
        log_time = self._log_time(robot_time)
        self._write(topic, log_time, foxglove.pose_in_frame(log_time, pose))

    def _write_log(self, robot_time: float, level: foxglove.LogLevel, message: str) -> None:
        log_time = self._log_time(robot_time)
        self._write("/antnav/log", log_time, foxglove.log(log_time, level, message))


# -- reading ------------------------------------------------------------------------------------------
@dataclass
class RunLog:
    """An antnav MCAP log read back: metadata and the decoded messages of every topic, in file order.

    A JSON message reads back as a dict; a protobuf one (the ``foxglove.*`` topics since format 3) as the
    protobuf message its schema describes, so fields are attributes (``m.pose.position.x``).
    """

    path: Path
    metadata: dict[str, Any]
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    #: The file ended before mcap's footer (crash, SIGKILL, power loss): messages up to the cut only.
    truncated: bool = False
    #: Why reading stopped early, for the warning.
    truncation_reason: str = ""

    def topic(self, name: str) -> list[Any]:
        return [message for _, message in self.messages.get(name, [])]

    def robot_time(self, log_time: int) -> float:
        """Robot seconds of a message's log time (log times are the time base plus the robot time)."""
        return (log_time - int(self.metadata.get("time_base_ns", 0))) / 1e9

    def truths(self) -> list[tuple[float, np.ndarray]]:
        """The mock's ground truth as (robot time, planar pose) pairs."""
        return [
            (self.robot_time(t), foxglove.planar_pose(m["pose"] if isinstance(m, dict) else m.pose))
            for t, m in self.messages.get("/antnav/truth", [])
        ]


def read_run(path: str | Path) -> RunLog:
    """Read an antnav log linearly; a truncated file yields what was flushed before the cut.

    ``make_reader`` cannot be used: it reads the footer first and fails on every truncated file.
    """
    path = Path(path)
    if not path.is_file():
        what = "is not a regular file" if path.exists() else "not found"
        raise LogFormatError(f"{str(path)!r} {what}: pass the path of an MCAP log written by antnav")
    with open(path, "rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise LogFormatError(f"{str(path)!r} is not an MCAP file (wrong magic bytes)")
        f.seek(0)
        metadata: dict[str, Any] | None = None
        channels: dict[int, Channel] = {}
        schemas: dict[int, Schema] = {}
        decoders: dict[int, Callable[[bytes], Any]] = {}  # channel id -> decoder of its messages
        protobuf = DecoderFactory()
        messages: dict[str, list[tuple[int, Any]]] = {}
        complete = False
        reason = ""
        profile = None
        metadata_error = ""
        try:
            for record in _records(f):
                if isinstance(record, Header):
                    profile = record.profile
                elif isinstance(record, Metadata) and record.name == METADATA_NAME and metadata is None:
                    metadata, metadata_error = _decode_metadata(record.metadata)
                elif isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                    decoders[record.id] = _decoder(record, schemas.get(record.schema_id), protobuf)
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    message = decoders[record.channel_id](record.data)
                    messages.setdefault(channel.topic, []).append((record.log_time, message))
                elif isinstance(record, DataEnd | Footer):
                    complete = True
                    break
        except Exception as exc:  # the stream reader's error type on a cut record varies
            reason = f"{type(exc).__name__}: {exc}".splitlines()[0]
    if metadata_error:
        raise LogFormatError(f"{str(path)!r}: its antnav metadata is damaged ({metadata_error}); it cannot be replayed")
    if profile != PROFILE or metadata is None:
        raise LogFormatError(f"{str(path)!r} is an MCAP file but not an antnav log (no antnav metadata)")
    if not complete and not reason:
        reason = "the file ends before the MCAP footer"
    topics = {ch.topic: schemas[ch.schema_id].name if ch.schema_id in schemas else "" for ch in channels.values()}
    return RunLog(path, metadata, messages, topics, truncated=not complete, truncation_reason=reason)


def _decode_metadata(raw: dict[str, str]) -> tuple[dict[str, Any] | None, str]:
    """The metadata record's JSON values, or None and why they cannot be decoded."""
    try:
        return {k: json.loads(v) for k, v in raw.items()}, ""
    except (ValueError, RecursionError) as exc:
        return None, f"{type(exc).__name__}: {exc}".splitlines()[0]


def _json_object(data: bytes) -> dict[str, Any]:
    message = json.loads(data)
    if not isinstance(message, dict):
        raise ValueError("a JSON message is not an object")
    return message


def _decoder(channel: Channel, schema: Schema | None, protobuf: DecoderFactory) -> Callable[[bytes], Any]:
    """How a channel's messages decode: JSON to dicts (objects only), protobuf with the schema's own descriptors,
    anything else as bytes."""
    if channel.message_encoding == "json":
        return _json_object
    return protobuf.decoder_for(channel.message_encoding, schema) or bytes


def _records(f: Any) -> Iterator[Any]:
    yield from StreamReader(f, record_size_limit=RECORD_SIZE_LIMIT).records
