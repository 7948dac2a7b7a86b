"""The zenoh bus: closed default config, JSON across sessions, queryables, presence, no stalls, clean exit."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import zenoh

from antnav.transport.discovery import running_loops
from antnav.transport.zenoh_bus import (
    Bus,
    BusError,
    RobotIdInUse,
    free_tcp_endpoint,
    make_config,
    open_bus,
    open_loop_bus,
    remote_control_problem,
    robot_key,
)


def wait_for(predicate, timeout: float = 5.0) -> bool:
    """Poll until ``predicate()`` (declarations propagate asynchronously, ~10 ms on loopback)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@pytest.fixture
def pair():
    """A robot-side bus listening on loopback and a second session (a viewer) connected to it."""
    endpoint = free_tcp_endpoint()
    robot = Bus("r1", make_config(listen=[endpoint]))
    viewer = zenoh.open(make_config(connect=[endpoint]))
    try:
        yield robot, viewer
    finally:
        viewer.close()
        robot.close()


def test_default_config_is_closed_peer_on_loopback():
    config = make_config()
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/enabled")) is False
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]


def test_given_endpoints_replace_the_loopback_default():
    config = make_config(listen=["tcp/127.0.0.1:7999"], connect=["tcp/127.0.0.1:7998"])
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7999"]
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7998"]


def test_config_file_replaces_the_defaults(tmp_path):
    path = tmp_path / "zenoh.json5"
    path.write_text('{ mode: "client", connect: { endpoints: ["tcp/10.0.0.1:7447"] } }')
    config = make_config(path)
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447"]


@pytest.mark.parametrize("content", [None, "{ mode: "])
def test_missing_or_broken_config_file_is_a_one_line_error(tmp_path, content):
    path = tmp_path / "zenoh.json5"
    if content is not None:
        path.write_text(content)
    with pytest.raises(BusError) as err:
        make_config(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("bad", ["", "a/b", "r*", "r 1", "$x"])
def test_robot_ids_that_would_widen_the_keys_are_refused(bad):
    with pytest.raises(BusError, match="robot id"):
        robot_key(bad, "state")


def test_keys_live_under_antnav_robot_id():
    assert robot_key("create-7", "state") == "antnav/create-7/state"


def test_a_subscriber_in_another_session_receives_json(pair):
    robot, viewer = pair
    received: list[dict] = []
    sub = viewer.declare_subscriber("antnav/r1/state", lambda s: received.append(json.loads(s.payload.to_bytes())))
    try:
        assert wait_for(lambda: robot.has_subscribers("state"))
        robot.publish("state", {"robot_time": 1.25, "phase": "wall_following"})
        assert wait_for(lambda: received)
        assert received[0] == {"robot_time": 1.25, "phase": "wall_following"}
    finally:
        sub.undeclare()


def test_a_queryable_answers_gets_with_its_handler_result(pair):
    robot, viewer = pair
    geojson = {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 0]]]}
    robot.declare_queryable("map", lambda: geojson)

    def query():
        return [r.ok.payload.to_bytes() for r in viewer.get("antnav/r1/map", timeout=2.0) if r.ok is not None]

    assert wait_for(lambda: bool(query()))
    assert json.loads(query()[0]) == geojson


def test_a_failing_handler_replies_an_error_instead_of_hanging(pair):
    robot, viewer = pair

    def broken():
        raise ValueError("no map loaded")

    robot.declare_queryable("map", broken)
    errors: list[str] = []

    def query():
        for reply in viewer.get("antnav/r1/map", timeout=2.0):
            if reply.err is not None:
                errors.append(reply.err.payload.to_string())
        return errors

    assert wait_for(lambda: bool(query()))
    assert "no map loaded" in errors[0]


def test_liveliness_token_is_visible_while_declared(pair):
    robot, viewer = pair

    def alive() -> list[str]:
        return [str(r.ok.key_expr) for r in viewer.liveliness().get("antnav/r1/**", timeout=2.0) if r.ok]

    robot.liveliness_token()
    assert wait_for(lambda: alive() == ["antnav/r1/alive"])


def test_a_stalled_subscriber_never_blocks_the_publisher(pair):
    """A frozen viewer fills the TCP buffers; with BLOCK one put then waits ~5 s, with DROP it returns at once."""
    robot, viewer = pair
    release = threading.Event()
    delivered = []

    def stalled(sample):
        delivered.append(1)
        release.wait(30.0)  # a viewer frozen until the publisher is done

    sub = viewer.declare_subscriber("antnav/r1/state", stalled)
    try:
        assert wait_for(lambda: robot.has_subscribers("state"))
        text = json.dumps({"x": [0.123456] * 2000})  # ~18 KB: enough to fill the socket buffers quickly
        longest_put = 0.0
        for _ in range(2000):
            started = time.monotonic()
            robot.publish_json_text("state", text)
            longest_put = max(longest_put, time.monotonic() - started)
        assert delivered  # the subscriber is really there and really stuck
        assert longest_put < 1.0, f"a put stalled for {longest_put:.1f} s behind a frozen subscriber"
    finally:
        release.set()
        sub.undeclare()


def test_remote_samples_reach_a_bus_subscriber_as_decoded_json(pair):
    robot, viewer = pair
    commands: list[object] = []
    robot.declare_subscriber("command", commands.append)
    pub = viewer.declare_publisher("antnav/r1/command")
    assert wait_for(lambda: pub.matching_status.matching)
    pub.put(b"not json")
    pub.put('{"command": "pause"}')
    pub.put('{"command": "resume"}')
    assert wait_for(lambda: {"command": "resume"} in commands)  # one publisher's samples arrive in order
    assert commands == [{"command": "pause"}, {"command": "resume"}]


def test_handlers_run_on_the_bus_threads_never_on_zenoh_threads(pair):
    """A zenoh thread inside Python while the interpreter shuts down aborts the process (SIGABRT, "FATAL:
    exception not rethrown"): the bus hands samples and queries to its own threads, which close ends."""
    robot, viewer = pair
    threads: list[str] = []
    robot.declare_subscriber("command", lambda value: threads.append(threading.current_thread().name))
    robot.declare_queryable("map", lambda: threads.append(threading.current_thread().name) or {})
    pub = viewer.declare_publisher("antnav/r1/command")
    assert wait_for(lambda: pub.matching_status.matching)
    pub.put('{"command": "pause"}')
    assert wait_for(lambda: len(threads) >= 1)
    assert wait_for(lambda: any(r.ok is not None for r in viewer.get("antnav/r1/map", timeout=2.0)))
    assert set(threads) == {"antnav-zenoh-command", "antnav-zenoh-map"}
    robot.close()
    assert not [t for t in threading.enumerate() if t.name.startswith("antnav-zenoh-")]


def test_a_handler_that_raises_does_not_stop_the_deliveries(pair, caplog):
    robot, viewer = pair
    seen: list[object] = []

    def handler(value: object) -> None:
        seen.append(value)
        if value == 1:
            raise RuntimeError("bad command")

    robot.declare_subscriber("command", handler)
    pub = viewer.declare_publisher("antnav/r1/command")
    assert wait_for(lambda: pub.matching_status.matching)
    pub.put("1")
    pub.put("2")
    assert wait_for(lambda: 2 in seen)
    assert seen == [1, 2]
    assert "antnav/r1/command: handler failed" in caplog.text


def test_close_is_idempotent_and_context_managed():
    with Bus("r1", make_config()) as bus:
        bus.declare_queryable("map", lambda: {})
        bus.liveliness_token()
        bus.publish("state", {})
    assert bus.session.is_closed()
    bus.close()


def test_open_bus_falls_back_to_a_free_port_when_the_default_is_taken():
    endpoint = free_tcp_endpoint()
    with open_bus("r1", listen=[endpoint]) as first, open_bus("r2", listen=[endpoint]) as second:
        assert first.listen_endpoints == [endpoint]
        assert second.listen_endpoints != [endpoint] and second.listen_endpoints[0].startswith("tcp/127.0.0.1:")
    with open_bus("r1", listen=[endpoint]), pytest.raises(BusError, match="cannot open"):
        open_bus("r2", listen=[endpoint], fallback_listen=False)


def test_a_process_with_callbacks_exits_once_the_bus_closes():
    """zenoh-python#434: callback threads are non-daemon; closing the session must let the process end."""
    script = textwrap.dedent(
        """
        from antnav.transport.zenoh_bus import Bus, make_config
        with Bus("r1", make_config()) as bus:
            bus.declare_queryable("map", lambda: {})
            bus.declare_subscriber("command", lambda v: None)
            bus.liveliness_token()
            bus.publish("state", {"ok": True})
        print("closed")
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0 and proc.stdout.strip() == "closed", proc.stderr


def test_matching_follows_subscribers_coming_and_going(pair):
    robot, viewer = pair
    assert robot.has_subscribers("state") is False
    sub = viewer.declare_subscriber("antnav/r1/state", lambda s: None)
    assert wait_for(lambda: robot.has_subscribers("state"))
    sub.undeclare()
    assert wait_for(lambda: not robot.has_subscribers("state"))


def test_a_loop_bus_registers_where_it_listens_and_withdraws_on_close():
    with open_loop_bus("r1", None, "test") as bus:
        (entry,) = running_loops()
        assert entry.robot_id == "r1" and list(entry.endpoints) == bus.listen_endpoints and entry.command == "test"
    assert running_loops() == []


def test_a_second_loop_with_the_same_robot_id_is_refused_and_another_id_is_not():
    with open_loop_bus("r1", None, "first"):
        with pytest.raises(RobotIdInUse, match="'r1' is already in use by the loop 'r1' \\(first, pid"):
            open_loop_bus("r1", None, "second").__enter__()
        with open_loop_bus("r2", None, "other"):
            assert {e.robot_id for e in running_loops()} == {"r1", "r2"}
    with open_loop_bus("r1", None, "again"):  # free again once the first is gone
        pass


def test_the_entry_of_a_killed_loop_is_stale_and_does_not_block_its_robot_id(tmp_path):
    script = textwrap.dedent(
        """
        import time
        from antnav.transport.zenoh_bus import open_loop_bus
        with open_loop_bus("r1", None, "doomed"):
            print("registered", flush=True)
            time.sleep(60)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "registered"
        assert [e.command for e in running_loops()] == ["doomed"]
    finally:
        proc.kill()
        proc.wait()
    assert running_loops() == []  # its file is still there, but nobody holds its lock
    with open_loop_bus("r1", None, "successor"):
        assert [e.command for e in running_loops()] == ["successor"]


def test_a_robot_id_alive_elsewhere_on_zenoh_is_refused(peer_config_file):
    """A loop this laptop's registry does not know (another machine, a router): its liveliness token answers."""
    endpoint = free_tcp_endpoint()
    config = peer_config_file(endpoint)
    with Bus("far", make_config(listen=[endpoint])) as elsewhere:
        elsewhere.liveliness_token()
        with pytest.raises(RobotIdInUse, match="already in use by a loop Zenoh reaches"):
            open_loop_bus("far", config, "here").__enter__()
        assert running_loops() == []


def test_remote_control_needs_authentication_and_deny_by_default(tmp_path):
    assert "--zenoh-config" in remote_control_problem(None)
    plain = tmp_path / "plain.json5"
    plain.write_text('{ mode: "peer" }')
    assert "does not authenticate peers" in remote_control_problem(plain)
    allow_all = tmp_path / "allow.json5"
    allow_all.write_text(
        '{ transport: { auth: { usrpwd: { user: "r", password: "p", dictionary_file: "/x" } } },'
        ' access_control: { enabled: true, default_permission: "allow" } }'
    )
    assert "default_permission" in remote_control_problem(allow_all)
    shipped = Path(__file__).parents[1] / "docs" / "zenoh" / "robot.json5"
    assert remote_control_problem(shipped) is None
