"""The zenoh bus: closed default config, JSON across sessions, queryables, presence, no stalls, clean exit."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import threading
import time

import pytest
import zenoh

from antnav.transport.zenoh_bus import Bus, BusError, free_tcp_endpoint, make_config, open_bus, robot_key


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
    assert wait_for(lambda: commands)
    time.sleep(0.05)
    assert commands == [{"command": "pause"}]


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
