"""Zenoh transport for the onboard loop: JSON on ``antnav/<robot-id>/<subkey>``, never stalling the loop.

Measured traps this module exists to avoid (see the project's libraries notes):

- a session that is never closed keeps a non-daemon thread alive and the process never exits
  (zenoh-python#434), so :class:`Bus` is a context manager and ``close`` is idempotent;
- ``put`` with BLOCK congestion control stalls the caller behind a slow subscriber, so every publisher
  here uses DROP + express: a slow or absent viewer loses samples instead of slowing the 20 Hz loop;
- zenoh's defaults suit a lab, not a robot (multicast scouting, gossip, listening on every interface),
  so :func:`make_config` starts from a closed setup: peer mode on loopback only;
- a loop's port is not fixed (7447 may be taken), so :func:`open_loop_bus` registers where it listens
  (:mod:`antnav.transport.discovery`) and `antnav view` reads it; the same step refuses a second loop with the
  same robot id, on this laptop (the registry's lock) and on whatever the session reaches (a liveliness
  query for ``antnav/<robot-id>/alive``);
- on a loopback peer any local process of any user can publish, so remote control
  (``antnav/<robot-id>/command``) is only accepted from a Zenoh config that authenticates peers and
  denies by default (:func:`remote_control_problem`; see docs/remote-control.md).
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import socket
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import zenoh

from antnav.transport.discovery import DiscoveryError, DuplicateRobot, Registration

#: Prefix of every key expression antnav uses.
KEY_PREFIX = "antnav"
#: Endpoint `antnav run`/`demo` listen on and `antnav view` connects to by default (zenoh's usual port).
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: Listen endpoint of :func:`make_config` when none is given: loopback, any free port.
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"
#: How long a starting loop waits for other loops' answers to "does robot id X run?" (wall seconds).
PRESENCE_QUERY_TIMEOUT = 1.0
#: The shipped example configs for remote control (a starting point; see docs/remote-control.md).
REMOTE_CONTROL_DOC = "docs/remote-control.md"

_ROBOT_ID = re.compile(r"^[A-Za-z0-9_.-]+$")


class BusError(RuntimeError):
    """Zenoh could not be set up as asked; the message says what to change."""


class RobotIdInUse(BusError):
    """Another loop runs with this robot id (here or where Zenoh reaches): a usage error, before the robot."""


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


#: Matching statuses a publisher's listener keeps until read (a ring: the oldest go first) ...
MATCHING_QUEUE = 8
#: ... and samples or queries a subscriber or queryable keeps while its handler is busy.
DELIVERY_QUEUE = 64
#: How long ``close`` waits (s) for a handler call in progress to return.
DISPATCH_JOIN_TIMEOUT = 5.0

LOG = logging.getLogger(__name__)


class Bus:
    """One zenoh session publishing and serving under ``antnav/<robot-id>/``.

    Publishers are declared once per subkey and cached: declaring costs a round of messages, and a put
    right after a declaration is lost until it has propagated. Each publisher has a matching listener, so
    whether anybody listens is a flag read (``matching_status`` costs milliseconds per call) and a put to
    nobody is skipped: with no viewer connected the 20 Hz loop pays nothing for the bus.

    No zenoh thread ever calls into Python: one that does while the interpreter shuts down is ended by it
    mid-call, and the process aborts ("FATAL: exception not rethrown", SIGABRT) instead of exiting (`antnav
    mock --zenoh` did so in 2 of 25 stops, its subscriber leaving just before and its matching status
    changing as the process ended). Matching listeners, subscribers and queryables deliver into zenoh's own
    ring channels instead; the publishing thread reads the matching statuses, and a thread of this bus per
    subscriber or queryable hands samples and queries to the Python handler, ending when it is undeclared
    (``close`` waits for it).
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
        self._matching: dict[str, bool] = {}  # the newest status each matching listener delivered
        self._listeners: dict[str, zenoh.MatchingListener] = {}
        self._dispatchers: list[threading.Thread] = []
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
            listener = pub.declare_matching_listener(zenoh.handlers.RingChannel(MATCHING_QUEUE))
            self._entities.append(listener)
            self._listeners[subkey] = listener
            self._matching[subkey] = bool(pub.matching_status.matching)
        return pub

    def _matching_now(self, subkey: str) -> bool:
        """Whether ``subkey``'s publisher has subscribers: the newest status its listener has delivered."""
        listener = self._listeners[subkey]
        status = listener.try_recv()
        while status is not None:
            self._matching[subkey] = bool(status.matching)
            status = listener.try_recv()
        return self._matching[subkey]

    def publish(self, subkey: str, payload: dict[str, Any]) -> None:
        """Put ``payload`` as compact JSON; never blocks behind a slow subscriber (DROP); no-op for nobody."""
        if self.has_subscribers(subkey):
            self.publish_json_text(subkey, json.dumps(payload, separators=(",", ":")))

    def publish_json_text(self, subkey: str, text: str) -> None:
        """Put an already encoded JSON document (lets a caller encode once for the log and the bus)."""
        pub = self.publisher(subkey)
        if self._matching_now(subkey):
            pub.put(text)

    def has_subscribers(self, subkey: str) -> bool:
        """Whether anybody listens on ``subkey`` now (lets a caller skip building an expensive payload)."""
        self.publisher(subkey)
        return self._matching_now(subkey)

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

        queryable = self.session.declare_queryable(key, zenoh.handlers.RingChannel(DELIVERY_QUEUE))
        self._entities.append(queryable)
        self._dispatch(subkey, queryable.handler, answer)
        return queryable

    def declare_subscriber(self, subkey: str, callback: Callable[[Any], None]) -> zenoh.Subscriber:
        """Call ``callback(decoded_json)`` for each sample on ``subkey``; undecodable samples are ignored.

        The callback runs on this bus's thread for ``subkey``; while it runs, newer samples wait in a ring of
        DELIVERY_QUEUE and the oldest are dropped.
        """

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                value = json.loads(sample.payload.to_bytes())
            except ValueError:
                return
            callback(value)

        subscriber = self.session.declare_subscriber(self.key(subkey), zenoh.handlers.RingChannel(DELIVERY_QUEUE))
        self._entities.append(subscriber)
        self._dispatch(subkey, subscriber.handler, on_sample)
        return subscriber

    def _dispatch(self, subkey: str, channel: Any, handle: Callable[[Any], None]) -> None:
        """A thread handing what arrives on ``channel`` to ``handle``, until the channel's entity is undeclared."""

        def run() -> None:
            for item in channel:
                try:
                    handle(item)
                except Exception:  # one bad sample or handler call must not stop the deliveries
                    LOG.exception("antnav/%s/%s: handler failed", self.robot_id, subkey)

        thread = threading.Thread(target=run, name=f"antnav-zenoh-{subkey}", daemon=True)
        thread.start()
        self._dispatchers.append(thread)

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
        self._listeners.clear()
        for thread in self._dispatchers:
            if thread is not threading.current_thread():
                thread.join(DISPATCH_JOIN_TIMEOUT)
        self._dispatchers.clear()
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


def check_robot_id_free(bus: Bus, timeout: float = PRESENCE_QUERY_TIMEOUT) -> None:
    """:class:`DuplicateRobot` when a live ``antnav/<robot-id>/alive`` token answers (a loop elsewhere)."""
    for reply in bus.session.liveliness().get(bus.key("alive"), timeout=timeout):
        if reply.ok is not None:
            raise DuplicateRobot(
                f"robot id {bus.robot_id!r} is already in use by a loop Zenoh reaches ({reply.ok.key_expr}): stop it "
                "first or choose another --robot-id"
            )


@contextlib.contextmanager
def open_loop_bus(robot_id: str, config_file: str | Path | None, command: str) -> Iterator[Bus]:
    """The bus of a loop, registered for `antnav view` and refused when the robot id is taken.

    Call it before the robot is opened: a duplicate robot id is an error before any wheel turns.
    """
    validate_robot_id(robot_id)
    try:
        registration = Registration(robot_id, command)
    except DuplicateRobot as exc:
        raise RobotIdInUse(str(exc)) from None
    except DiscoveryError as exc:
        raise BusError(str(exc)) from None
    with registration:
        bus = open_bus(robot_id, config_file)
        with bus:
            try:
                check_robot_id_free(bus)
            except DuplicateRobot as exc:
                raise RobotIdInUse(str(exc)) from None
            registration.publish(bus.listen_endpoints)
            yield bus


def remote_control_problem(config_file: str | Path | None) -> str | None:
    """Why a Zenoh config may not carry remote commands, or None when it authenticates and denies by default.

    Required: peers authenticate (``transport.auth.usrpwd`` with a ``dictionary_file``, or TLS with
    ``enable_mtls``) and ``access_control`` is enabled with ``default_permission: "deny"`` (so only the
    rules the owner wrote let an operator put on ``antnav/<robot-id>/command``).
    """
    fix = f"see {REMOTE_CONTROL_DOC} and its example configs"
    if config_file is None:
        return (
            "--allow-remote-control needs an authenticated Zenoh session: pass --zenoh-config with user/password "
            f"or TLS client certificates and access control ({fix})"
        )
    config = make_config(config_file)

    def get(key: str) -> Any:
        return json.loads(config.get_json(key) or "null")

    authenticated = bool(get("transport/auth/usrpwd/dictionary_file")) or get("transport/link/tls/enable_mtls") is True
    if not authenticated:
        return (
            f"zenoh config {str(config_file)!r} does not authenticate peers (transport.auth.usrpwd.dictionary_file "
            f"or transport.link.tls.enable_mtls): remote control would obey anybody ({fix})"
        )
    if get("access_control/enabled") is not True or get("access_control/default_permission") != "deny":
        return (
            f'zenoh config {str(config_file)!r} needs access_control enabled with default_permission "deny" and a '
            f"rule that lets only operators put on antnav/<robot-id>/command ({fix})"
        )
    return None
