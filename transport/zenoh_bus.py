"""Zenoh transport for the onboard loop: JSON on ``antnav/<robot-id>/<subkey>``, never stalling the loop.

Measured traps this module exists to avoid (see the project's libraries notes):

- a session that is never closed keeps a non-daemon thread alive and the process never exits
  (zenoh-python#434), so :class:`Bus` is a context manager and ``close`` is idempotent;
- ``put`` with BLOCK congestion control stalls the caller behind a slow subscriber, so every publisher
  here uses DROP + express: a slow or absent viewer loses samples instead of slowing the 20 Hz loop;
- zenoh's defaults suit a lab, not a robot (multicast scouting, gossip, listening on every interface),
  so :func:`make_config` starts from a closed setup: peer mode on loopback only.
"""

from __future__ import annotations

import contextlib
import json
import re
import socket
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import zenoh

#: Prefix of every key expression antnav uses.
KEY_PREFIX = "antnav"
#: Endpoint `antnav run`/`demo` listen on and `antnav view` connects to by default (zenoh's usual port).
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: Listen endpoint of :func:`make_config` when none is given: loopback, any free port.
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"

_ROBOT_ID = re.compile(r"^[A-Za-z0-9_.-]+$")


class BusError(RuntimeError):
    """Zenoh could not be set up as asked; the message says what to change."""


def validate_robot_id(robot_id: str) -> str:
    """A robot id is one key-expression chunk: no '/', wildcards or spaces (they would widen the keys)."""
    if not _ROBOT_ID.match(robot_id):
        raise BusError(f"robot id {robot_id!r} is invalid: use letters, digits, '-', '_' or '.' only")
    return robot_id


def robot_key(robot_id: str, subkey: str) -> str:
    """``antnav/<robot-id>/<subkey>``."""
    return f"{KEY_PREFIX}/{validate_robot_id(robot_id)}/{subkey}"


def make_config(
    config_file: str | Path | None = None, *, listen: Sequence[str] = (), connect: Sequence[str] = ()
) -> zenoh.Config:
    """A zenoh config: a user's standard config file as is, else peer mode closed to the outside.

    A config file replaces the defaults entirely (router/client mode, TLS, access control are the user's
    choice there); ``listen``/``connect`` endpoints are added on top of either.
    """
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise BusError(f"zenoh config file {str(path)!r} not found: pass an existing file to --zenoh-config")
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises its own error type with a multi-line message
            first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise BusError(f"zenoh config file {str(path)!r} is invalid: {first_line}") from exc
    else:
        config = zenoh.Config()
        _insert(config, "mode", "peer")
        _insert(config, "scouting/multicast/enabled", False)
        _insert(config, "scouting/gossip/enabled", False)
        _insert(config, "listen/endpoints", list(listen) or [LOOPBACK_ANY_PORT])
        listen = ()
    if listen:
        _insert(config, "listen/endpoints", list(listen))
    if connect:
        _insert(config, "connect/endpoints", list(connect))
    return config


def _insert(config: zenoh.Config, key: str, value: Any) -> None:
    config.insert_json5(key, json.dumps(value))


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A loopback endpoint on a port that was free a moment ago (zenoh cannot report a port-0 listener)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port = sock.getsockname()[1]
    return f"tcp/{host}:{port}"


class Bus:
    """One zenoh session publishing and serving under ``antnav/<robot-id>/``.

    Publishers are declared once per subkey and cached: declaring costs a round of messages, and a put
    right after a declaration is lost until it has propagated. Each publisher has a matching listener, so
    whether anybody listens is a flag read (``matching_status`` costs milliseconds per call) and a put to
    nobody is skipped: with no viewer connected the 20 Hz loop pays nothing for the bus.
    """

    def __init__(self, robot_id: str, config: zenoh.Config) -> None:
        self.robot_id = validate_robot_id(robot_id)
        try:
            self.session = zenoh.open(config)
        except Exception as exc:
            first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise BusError(f"cannot open a zenoh session: {first_line}") from exc
        listen = json.loads(config.get_json("listen/endpoints") or "null")
        #: Endpoints this session listens on (what a viewer passes to ``--connect``).
        self.listen_endpoints: list[str] = listen if isinstance(listen, list) else []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._matching: dict[str, bool] = {}  # updated by zenoh's matching listeners
        self._entities: list[Any] = []  # queryables, subscribers, tokens: undeclared on close
        self._closed = False

    def key(self, subkey: str) -> str:
        return robot_key(self.robot_id, subkey)

    def publisher(self, subkey: str) -> zenoh.Publisher:
        pub = self._publishers.get(subkey)
        if pub is None:
            pub = self.session.declare_publisher(
                self.key(subkey),
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.DROP,
                express=True,
            )
            self._publishers[subkey] = pub
            self._entities.append(pub.declare_matching_listener(lambda status: self._set_matching(subkey, status)))
            self._matching[subkey] = bool(pub.matching_status.matching)
        return pub

    def _set_matching(self, subkey: str, status: zenoh.MatchingStatus) -> None:
        self._matching[subkey] = bool(status.matching)

    def publish(self, subkey: str, payload: dict[str, Any]) -> None:
        """Put ``payload`` as compact JSON; never blocks behind a slow subscriber (DROP); no-op for nobody."""
        if self.has_subscribers(subkey):
            self.publish_json_text(subkey, json.dumps(payload, separators=(",", ":")))

    def publish_json_text(self, subkey: str, text: str) -> None:
        """Put an already encoded JSON document (lets a caller encode once for the log and the bus)."""
        pub = self.publisher(subkey)
        if self._matching[subkey]:
            pub.put(text)

    def has_subscribers(self, subkey: str) -> bool:
        """Whether anybody listens on ``subkey`` now (lets a caller skip building an expensive payload)."""
        self.publisher(subkey)
        return self._matching[subkey]

    def declare_queryable(self, subkey: str, handler: Callable[[], dict[str, Any] | str]) -> zenoh.Queryable:
        """Answer every get on ``subkey`` with ``handler()`` (a dict is sent as JSON)."""
        key = self.key(subkey)

        def answer(query: zenoh.Query) -> None:
            with query:
                try:
                    reply = handler()
                except Exception as exc:  # a broken handler must answer, not leave the querier hanging
                    query.reply_err(f"{type(exc).__name__}: {exc}")
                    return
                text = reply if isinstance(reply, str) else json.dumps(reply, separators=(",", ":"))
                query.reply(key, text, encoding=zenoh.Encoding.APPLICATION_JSON)

        queryable = self.session.declare_queryable(key, answer)
        self._entities.append(queryable)
        return queryable

    def declare_subscriber(self, subkey: str, callback: Callable[[Any], None]) -> zenoh.Subscriber:
        """Call ``callback(decoded_json)`` for each sample on ``subkey``; undecodable samples are ignored.

        The callback runs on a zenoh thread and must stay short (local delivery is synchronous).
        """

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                value = json.loads(sample.payload.to_bytes())
            except ValueError:
                return
            callback(value)

        subscriber = self.session.declare_subscriber(self.key(subkey), on_sample)
        self._entities.append(subscriber)
        return subscriber

    def liveliness_token(self, subkey: str = "alive") -> zenoh.LivelinessToken:
        """Presence of this robot's loop: viewers see it vanish at once on loopback when the loop ends."""
        token = self.session.liveliness().declare_token(self.key(subkey))
        self._entities.append(token)
        return token

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent; see zenoh-python#434)."""
        if self._closed:
            return
        self._closed = True
        for entity in reversed(self._entities):
            with contextlib.suppress(Exception):  # already gone with a closing session; closing must go on
                entity.undeclare()
        self._entities.clear()
        self._publishers.clear()
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def open_bus(
    robot_id: str,
    config_file: str | Path | None = None,
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    fallback_listen: bool = True,
) -> Bus:
    """A :class:`Bus` for the CLI: with no config file, listen on ``listen`` (default :data:`DEFAULT_ENDPOINT`).

    When that port is taken (another antnav already runs here) and ``fallback_listen`` is set, listen on
    another free loopback port instead, so a second loop still starts; ``bus.listen_endpoints`` names it
    for the viewer's ``--connect``.
    """
    if config_file is not None:
        return Bus(robot_id, make_config(config_file, listen=listen, connect=connect))
    endpoints = list(listen) or [DEFAULT_ENDPOINT]
    try:
        return Bus(robot_id, make_config(listen=endpoints, connect=connect))
    except BusError:
        if not fallback_listen:
            raise
        return Bus(robot_id, make_config(listen=[free_tcp_endpoint()], connect=connect))
