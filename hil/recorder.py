"""MCAP recording of a run, crash-safe and bounded (reading it back: :mod:`antnav.hil.log_reader`).

The loop hands every record to :class:`Recorder` without waiting: a single writer thread (mcap's Writer
is not thread-safe, mcap#1137) builds and encodes the messages, writes them and flushes about once a
second with an fsync, so a killed process or a power cut loses at most about a second of log while
complete files keep mcap's chunking, compression and index. Each flushed chunk carries a CRC, so a reader
can tell a damaged chunk from a sound one and skip only that.

The queue between the loop and the writer is bounded (:data:`QUEUE_LIMIT` records): on a real-time robot a
disk slower than the loop costs records, never the loop's memory or time. A ``lossless`` recorder (the loop
of a simulator that makes samples as fast as the CPU goes, where nothing can be late) waits for the disk
instead, so such a log is always complete. What is dropped is counted
(:attr:`Recorder.dropped`, the ``recorder_dropped`` field of every state message) and said in the log
itself (a ``/antnav/log`` warning at the next flush); replay reports the ticks it lacks.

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
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, IndexType, Writer
from numpy.typing import ArrayLike

from antnav.driver.interface import RobotSample
from antnav.hil import foxglove
from antnav.hil.log_reader import METADATA_NAME, PROFILE
from antnav.hil.state import TickRecord, particles_message
from antnav.localization.boundary_map import BoundaryMap

#: 2: particle columns as base64 float32; 3: the foxglove.* topics in protobuf with foxglove-sdk's schemas
#: (JSON with copied JSON schemas before); 4: the channel table in the metadata, recorder_dropped in states.
#: :mod:`antnav.hil.log_reader` reads them all.
FORMAT_VERSION = 4
#: Records the writer thread may lag behind (about 25 s of robot time at real time, 1 s of wall time at
#: speed 20); beyond that new records are dropped and counted. A particle set is the largest (~40 KB).
QUEUE_LIMIT = 4096
#: mcap's Writer keeps an index entry (~1.4 KB) per chunk in memory for the file's summary: a flush a second
#: for a day would be ~120 MB. Past this many chunks (about an hour) the log gives up its chunk index, and
#: readers read it linearly (mcap's make_reader and the Foxglove app fall back to that; antnav's reader
#: never uses the index). Shorter logs keep it.
CHUNK_INDEX_LIMIT = 3600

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


#: What the writer thread sees when nothing arrived before the next flush is due.
_IDLE = (lambda: None, ())


class Recorder:
    """Writes one run to an MCAP file from a background thread; every method returns at once.

    ``run_info`` is the run's metadata (JSON-able values); ``boundary`` is drawn once at the start.
    An existing file is refused unless ``overwrite``. A failure of the writer thread is raised as
    :class:`RecorderError` by the next call, so the loop stops (and stops the wheels) instead of driving
    on without the log the user asked for.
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
        overwrite: bool = False,
        queue_limit: int = QUEUE_LIMIT,
        lossless: bool = False,
        forward: Callable[[str, int, bytes], None] | None = None,
    ) -> None:
        """``forward(topic, log_time, data)``, called on the writer thread with every message it writes (encoded
        once), feeds the Foxglove live server (:meth:`antnav.transport.foxglove_live.LiveServer.send`).
        ``lossless``: a full queue makes the caller wait for the writer instead of dropping the record."""
        self.path = Path(path)
        self.lossless = lossless
        self._forward = forward
        self.robot_id = robot_id
        self.flush_interval = float(flush_interval)
        self.time_base_ns = time.time_ns() if time_base_ns is None else int(time_base_ns)
        #: Records refused because the writer thread was :data:`QUEUE_LIMIT` records behind.
        self.dropped = 0
        #: The log grew past :data:`CHUNK_INDEX_LIMIT` chunks and is written without a chunk index.
        self.chunk_index_dropped = False
        self._dropped_logged = 0
        self._last_log_time = self.time_base_ns
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            try:
                self._file = open(self.path, "wb" if overwrite else "xb")  # noqa: SIM115 - the writer thread closes it
            except FileExistsError:
                raise RecorderError(existing_log_message(self.path)) from None
        except OSError as exc:
            raise RecorderError(f"cannot write the log {str(self.path)!r}: {exc.strerror or exc}") from exc
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=f"antnav {run_info.get('package_version', '')}".strip())
        self._channels = self._register_channels()
        self._sequence = dict.fromkeys(self._channels, 0)
        metadata = {
            "format_version": FORMAT_VERSION,
            "time_base_ns": self.time_base_ns,
            # The channel table again, outside any chunk: messages decode even if the chunk holding the
            # Schema and Channel records is the one a damaged disk lost.
            "channels": channel_table(self._channels),
            **run_info,
        }
        self._writer.add_metadata(METADATA_NAME, {k: json.dumps(v) for k, v in metadata.items()})
        self._write("/antnav/boundary", self.time_base_ns, foxglove.boundary_scene(self.time_base_ns, boundary))
        self._flush()
        self._queue: queue.Queue[tuple[Callable[..., None], tuple[Any, ...]] | None] = queue.Queue(queue_limit)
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
        while self._thread.is_alive():  # a writer that failed no longer drains a full queue
            try:
                self._queue.put(None, timeout=0.1)
                break
            except queue.Full:
                continue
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
        if self._closed:
            return
        if self.lossless:
            while True:  # wait for the writer, but not for one that has failed and no longer drains
                try:
                    self._queue.put((fn, args), timeout=0.1)
                    return
                except queue.Full:
                    if self._error is not None or not self._thread.is_alive():
                        raise RecorderError(f"writing the log {str(self.path)!r} failed: {self._error}") from None
        try:
            self._queue.put_nowait((fn, args))
        except queue.Full:  # the disk is slower than the loop: lose this record, not the loop's pace
            self.dropped += 1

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
                    self._log_drops()
                    self._flush()
                    next_flush = time.monotonic() + self.flush_interval
            self._log_drops()
            self._writer.finish()
        except BaseException as exc:  # reported to the loop by the next call or by close()
            self._error = exc
        finally:
            self._file.close()

    def _flush(self) -> None:
        self._writer.flush()
        os.fsync(self._file.fileno())
        self._bound_chunk_index()

    def _bound_chunk_index(self) -> None:
        """Drop the in-memory chunk index past :data:`CHUNK_INDEX_LIMIT` chunks, and with it the summary's.

        mcap's Writer offers no public switch for this (it appends an entry per chunk whatever its index
        types), so its two private fields are used, guarded: if a future mcap renames them, nothing is
        dropped and memory grows as before.
        """
        indexes = getattr(self._writer, "_Writer__chunk_indices", None)
        index_types = getattr(self._writer, "_Writer__index_types", None)
        if isinstance(indexes, list) and isinstance(index_types, IndexType) and len(indexes) > CHUNK_INDEX_LIMIT:
            self._writer._Writer__index_types = index_types & ~IndexType.CHUNK  # type: ignore[attr-defined]
            indexes.clear()
            self.chunk_index_dropped = True

    def _log_drops(self) -> None:
        """Say in the log itself that records are missing (once per flush while it goes on)."""
        dropped = self.dropped
        if dropped > self._dropped_logged:
            message = (
                f"recorder queue full: {dropped - self._dropped_logged} records dropped since the last report, "
                f"{dropped} in all (the disk is slower than the loop)"
            )
            self._dropped_logged = dropped
            log_time = self._last_log_time
            self._write("/antnav/log", log_time, foxglove.log(log_time, foxglove.LogLevel.Warning, message))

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
        self._last_log_time = max(self._last_log_time, log_time)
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


def channel_table(channels: dict[str, int]) -> dict[str, dict[str, str]]:
    """The metadata's copy of the channels (id -> topic, message encoding, schema name), from topic -> id.

    A reader that lost the Channel records decodes a JSON topic by this alone, and a protobuf one with
    foxglove-sdk's schema of that name (:func:`antnav.hil.foxglove.channel_schema`).
    """
    table = {}
    for topic, channel_id in channels.items():
        encoding, _ = foxglove.channel_schema(TOPICS[topic])
        table[str(channel_id)] = {"topic": topic, "message_encoding": encoding, "schema": TOPICS[topic]}
    return table


def existing_log_message(path: Path) -> str:
    """The one line for a ``--record`` path that exists (checked before the robot is touched, too)."""
    return f"the log {str(path)!r} exists: pass --overwrite to replace it, or choose another --record path"
