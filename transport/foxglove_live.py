"""Foxglove live: a run's visual topics served over the Foxglove WebSocket protocol by foxglove-sdk's server.

The Foxglove app opens ``ws://127.0.0.1:8765`` (Open connection > Foxglove WebSocket) and shows what the
MCAP log holds, as it happens: the map, the estimate (``/tf``, ``/antnav/pose``), the particles, a mock's
ground truth, the events and the per-tick state. The topics, schemas and messages are the log's
(:data:`antnav.hil.recorder.TOPICS`, built by :mod:`antnav.hil.foxglove`), so a live view and a log
opened later look the same.

A slow or absent client never slows the loop:

- a topic nobody subscribed to costs one ``has_sinks()`` check (~65 ns) per publish and nothing is built;
- for a subscribed topic the message is built and handed to the SDK, which queues it for each client
  (``message_backlog_size``) and drops the oldest when a client does not keep up: nothing waits for the
  network on the caller's thread;
- the map is sent to every new subscriber of ``/antnav/boundary`` when it subscribes, so a client that
  connects late still sees it (the WebSocket protocol has no latched topics).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

import foxglove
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


class LiveServerError(RuntimeError):
    """The server cannot listen where asked (port taken, host not an address of this machine)."""


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8765`` for IPv6) -> (host, port); port 0 means any free port. ValueError if malformed."""
    host, sep, port = text.strip().rpartition(":")
    host = host.removeprefix("[").removesuffix("]")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise ValueError(f"{text!r} is not HOST:PORT: pass an address such as {DEFAULT_HOST}:{DEFAULT_PORT}")
    return host, int(port)


class _Latch(ServerListener):
    """Re-sends the map to the channel when a client subscribes to it (to every subscriber: harmless, it replaces)."""

    def __init__(self, channel: foxglove.Channel, data: bytes, log_time: int) -> None:
        self.channel, self.data, self.log_time = channel, data, log_time

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        if channel.id == self.channel.id():
            self.channel.log(self.data, log_time=self.log_time)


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
    ) -> None:
        self.robot_id = robot_id
        self.time_base_ns = time.time_ns() if time_base_ns is None else int(time_base_ns)
        self._context = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        for topic, schema_name in LIVE_TOPICS.items():
            encoding, schema = messages.channel_schema(schema_name)
            self._channels[topic] = foxglove.Channel(
                topic, schema=schema, message_encoding=encoding, context=self._context
            )
        scene = messages.encode(messages.boundary_scene(self.time_base_ns, boundary))
        latch = _Latch(self._channels["/antnav/boundary"], scene, self.time_base_ns)
        try:
            self._server = foxglove.start_server(
                name=f"antnav {robot_id}", host=host, port=port, context=self._context, server_listener=latch
            )
        except RuntimeError as exc:  # FoxgloveError: Failed to bind port: Address already in use (os error 98)
            reason = str(exc).removeprefix("FoxgloveError: ").strip().splitlines()[0]
            raise LiveServerError(
                f"cannot serve Foxglove live on {host}:{port}: {reason}; pick a free port or an address of this machine"
            ) from None
        self.host = host
        #: The port listened on (the one picked when 0 was asked).
        self.port = self._server.port
        self._closed = False

    @property
    def url(self) -> str:
        """What to open in the Foxglove app."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    # -- publishing (the loop's thread) -------------------------------------------------------------------
    def has_subscribers(self, topic: str) -> bool:
        return self._channels[topic].has_sinks()

    def publish(self, topic: str, robot_time: float, build: Callable[[int], messages.Message]) -> None:
        """Send ``build(log_time)`` on ``topic`` if anybody subscribed to it; else build nothing."""
        channel = self._channels[topic]
        if channel.has_sinks():
            log_time = self.time_base_ns + round(robot_time * 1e9)
            channel.log(messages.encode(build(log_time)), log_time=log_time)

    def tick(self, robot_time: float, pose: ArrayLike | None, state: Callable[[], dict[str, Any]]) -> None:
        """A tick: its ``state`` message (built only when subscribed) and the estimate as ``/tf`` and a pose."""
        self.publish("/antnav/state", robot_time, lambda _: state())
        if pose is not None:
            self.publish("/tf", robot_time, lambda t: messages.frame_transform(t, pose))
            self.publish("/antnav/pose", robot_time, lambda t: messages.pose_in_frame(t, pose))

    def particles(self, robot_time: float, particles: ArrayLike) -> None:
        self.publish("/antnav/particle_poses", robot_time, lambda t: messages.particle_poses(t, particles))

    def truth(self, robot_time: float, pose: ArrayLike) -> None:
        self.publish("/antnav/truth", robot_time, lambda t: messages.pose_in_frame(t, pose))

    def log(self, robot_time: float, level: messages.LogLevel, message: str) -> None:
        self.publish("/antnav/log", robot_time, lambda t: messages.log(t, level, message))

    # -- lifetime -------------------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop serving (idempotent); connected clients see the connection close."""
        if not self._closed:
            self._closed = True
            self._server.stop()

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
