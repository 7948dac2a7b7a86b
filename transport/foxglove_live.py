"""Foxglove live: a run's visual topics served over the Foxglove WebSocket protocol by foxglove-sdk's server.

The Foxglove app opens ``ws://127.0.0.1:8765`` (Open connection > Foxglove WebSocket) and shows what the
MCAP log holds, as it happens: the map, the estimate (``/tf``, ``/antnav/pose``), the particles, a mock's
ground truth, the events and the per-tick state. The topics, schemas and messages are the log's
(:data:`antnav.hil.recorder.TOPICS`, built by :mod:`antnav.hil.foxglove`), so a live view and a log
opened later look the same.

A slow or absent client never slows the loop:

- while no client subscribed to anything, a publishing call is one attribute read (the subscription
  count, kept by the server's callbacks) and returns;
- a topic sends at most :data:`MAX_RATE` messages a wall second (50: more than a display shows; a demo at
  speed 10 ticks 200 times a second), the map and the log's events excepted; the MCAP log keeps every tick;
- else the call only queues the work and returns (bounded: when the server's thread falls that far
  behind, the oldest work is dropped and counted in ``dropped``); the server's own thread builds the
  messages of the subscribed topics (nothing for the others) and hands them to the SDK, which queues
  them per client (``message_backlog_size``) and drops the oldest when a client does not keep up, so
  nothing waits for the network;
- the map is sent to every new subscriber of ``/antnav/boundary`` when it subscribes, so a client that
  connects late still sees it (the WebSocket protocol has no latched topics).
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

import foxglove
import numpy as np
from foxglove.websocket import ChannelView, Client, ServerListener
from numpy.typing import ArrayLike

from antnav.hil import foxglove as messages
from antnav.hil.recorder import TOPICS
from antnav.localization.boundary_map import BoundaryMap

#: The usual address: the Foxglove app's default port, on loopback so nothing leaves the laptop.
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
#: The log's topics that are served live (the rest are for replay and diagnosis, not for watching).
LIVE_TOPICS: dict[str, str] = {
    topic: TOPICS[topic]
    for topic in (
        "/tf",
        "/antnav/pose",
        "/antnav/particle_poses",
        "/antnav/truth",
        "/antnav/boundary",
        "/antnav/log",
        "/antnav/state",
    )
}
#: Publishing calls queued for the server's thread at most (about 20 s of a run at 20 Hz).
QUEUE_LIMIT = 1024
#: At most this many messages a wall second per topic (the map and the log's events go out whole): a display
#: refreshes about 60 times a second, while at demo speed 10 the loop ticks 200 times; the log keeps every tick.
MAX_RATE = 50.0
RATE_LIMITED = ("/tf", "/antnav/pose", "/antnav/state", "/antnav/particle_poses", "/antnav/truth")

logger = logging.getLogger(__name__)


class LiveServerError(RuntimeError):
    """The server cannot listen where asked (port taken, host not an address of this machine)."""


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8765`` for IPv6) -> (host, port); port 0 means any free port. ValueError if malformed."""
    host, sep, port = text.strip().rpartition(":")
    host = host.removeprefix("[").removesuffix("]")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise ValueError(f"{text!r} is not HOST:PORT: pass an address such as {DEFAULT_HOST}:{DEFAULT_PORT}")
    return host, int(port)


class _Subscriptions(ServerListener):
    """Counts the clients' subscriptions (the publishing fast path) and re-sends the map to a new subscriber of it
    (to every subscriber: harmless, it replaces). The SDK calls these on its own threads."""

    def __init__(self, boundary: foxglove.Channel, scene: bytes, log_time: int) -> None:
        self.boundary, self.scene, self.log_time = boundary, scene, log_time
        self.count = 0
        self._lock = threading.Lock()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            self.count += 1
        if channel.id == self.boundary.id():
            self.boundary.log(self.scene, log_time=self.log_time)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:  # also on a client's disconnect
        with self._lock:
            self.count -= 1


class LiveServer:
    """Serves one run live on ``host:port``; every publishing method returns at once (see the module docstring).

    Log times are ``time_base_ns`` plus the robot time, as in the MCAP log (pass the recorder's time base
    so the two agree). Use as a context manager or call :meth:`close`.
    """

    def __init__(
        self,
        host: str,
        port: int,
        boundary: BoundaryMap,
        *,
        robot_id: str = "robot",
        time_base_ns: int | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.robot_id = robot_id
        self._clock = clock
        self._next_due = dict.fromkeys(RATE_LIMITED, -math.inf)  # wall time a rate-limited topic may send again
        self.time_base_ns = time.time_ns() if time_base_ns is None else int(time_base_ns)
        self._context = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        for topic, schema_name in LIVE_TOPICS.items():
            encoding, schema = messages.channel_schema(schema_name)
            self._channels[topic] = foxglove.Channel(
                topic, schema=schema, message_encoding=encoding, context=self._context
            )
        scene = messages.encode(messages.boundary_scene(self.time_base_ns, boundary))
        self._subscriptions = _Subscriptions(self._channels["/antnav/boundary"], scene, self.time_base_ns)
        try:
            self._server = foxglove.start_server(
                name=f"antnav {robot_id}",
                host=host,
                port=port,
                context=self._context,
                server_listener=self._subscriptions,
            )
        except RuntimeError as exc:  # FoxgloveError: Failed to bind port: Address already in use (os error 98)
            reason = str(exc).removeprefix("FoxgloveError: ").strip().splitlines()[0]
            raise LiveServerError(
                f"cannot serve Foxglove live on {host}:{port}: {reason}; pick a free port or an address of this machine"
            ) from None
        self.host = host
        #: The port listened on (the one picked when 0 was asked).
        self.port = self._server.port
        #: Publishing calls dropped because the server's thread was behind; messages that failed to build.
        self.dropped = self.errors = 0
        self._queue: queue.Queue[tuple[Callable[..., None], tuple[Any, ...]] | None] = queue.Queue(QUEUE_LIMIT)
        self._worker = threading.Thread(target=self._run, name="antnav-foxglove-live", daemon=True)
        self._worker.start()
        self._closed = False

    @property
    def url(self) -> str:
        """What to open in the Foxglove app."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    # -- publishing (the loop's thread): queue the work when somebody watches, return -----------------------
    def has_subscribers(self, topic: str) -> bool:
        return self._channels[topic].has_sinks()

    def publish(self, topic: str, robot_time: float, build: Callable[[int], messages.Message]) -> None:
        """Send ``build(log_time)`` on ``topic`` (built on the server's thread, only if somebody subscribed to it)."""
        if self._subscriptions.count:
            self._submit(self._send, topic, robot_time, build)

    def tick(self, robot_time: float, pose: ArrayLike | None, state: Callable[[], dict[str, Any]]) -> None:
        """A tick: its ``state()`` message and the estimate (immutable, or copied first) as ``/tf`` and a pose."""
        if self._subscriptions.count and self._due("/antnav/state"):
            self._submit(self._send_tick, robot_time, pose, state)

    def particles(self, robot_time: float, particles: ArrayLike) -> None:
        """The particles as arrows (copied now: the localizer may update its array in place)."""
        if self._subscriptions.count and self._due("/antnav/particle_poses"):
            copy = np.array(particles, dtype=float)
            self._submit(self._send, "/antnav/particle_poses", robot_time, lambda t: messages.particle_poses(t, copy))

    def truth(self, robot_time: float, pose: ArrayLike) -> None:
        if self._subscriptions.count and self._due("/antnav/truth"):
            copy = np.array(pose, dtype=float)
            self._submit(self._send, "/antnav/truth", robot_time, lambda t: messages.pose_in_frame(t, copy))

    def log(self, robot_time: float, level: messages.LogLevel, message: str) -> None:
        self.publish("/antnav/log", robot_time, lambda t: messages.log(t, level, message))

    def send(self, topic: str, log_time: int, data: bytes) -> None:
        """An encoded message of any of the log's topics, sent if it is served and subscribed (any thread; the
        recorder's writer thread forwards what it writes, so a recorded run is encoded once for both)."""
        if self._subscriptions.count and (topic not in self._next_due or self._due(topic)):
            channel = self._channels.get(topic)
            if channel is not None and channel.has_sinks():
                channel.log(data, log_time=log_time)

    def _due(self, topic: str) -> bool:
        """Whether a rate-limited topic may send now (then it may not again for 1 / :data:`MAX_RATE` s)."""
        now = self._clock()
        if now < self._next_due[topic]:
            return False
        self._next_due[topic] = now + 1.0 / MAX_RATE
        return True

    def _submit(self, fn: Callable[..., None], *args: Any) -> None:
        """Queue the work; when the server's thread is that far behind, the oldest work goes (a viewer wants now)."""
        while True:
            try:
                self._queue.put_nowait((fn, args))
                return
            except queue.Full:
                with contextlib.suppress(queue.Empty):
                    self._queue.get_nowait()
                    self.dropped += 1

    # -- the server's thread ----------------------------------------------------------------------------------
    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            fn, args = item
            try:
                fn(*args)
            except Exception:  # a viewer's problem must never stop the robot: report it, go on
                self.errors += 1
                if self.errors == 1:
                    logger.exception("Foxglove live: a message could not be sent; the run goes on")

    def _send(self, topic: str, robot_time: float, build: Callable[[int], messages.Message]) -> None:
        channel = self._channels[topic]
        if channel.has_sinks():
            log_time = self.time_base_ns + round(robot_time * 1e9)
            channel.log(messages.encode(build(log_time)), log_time=log_time)

    def _send_tick(self, robot_time: float, pose: ArrayLike | None, state: Callable[[], dict[str, Any]]) -> None:
        self._send("/antnav/state", robot_time, lambda _: state())
        if pose is not None:
            self._send("/tf", robot_time, lambda t: messages.frame_transform(t, pose))
            self._send("/antnav/pose", robot_time, lambda t: messages.pose_in_frame(t, pose))

    # -- lifetime -------------------------------------------------------------------------------------------
    def close(self) -> None:
        """Send what is queued, stop serving (idempotent); connected clients see the connection close."""
        if not self._closed:
            self._closed = True
            self._queue.put(None)
            self._worker.join()
            self._server.stop()
            for channel in self._channels.values():
                channel.close()

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
