"""Foxglove live against a real WebSocket client: channels, messages after subscribing, the late map, no stalls."""

from __future__ import annotations

import json
import socket
import threading
import time

import numpy as np
import pytest
from websockets.sync.client import connect

from antnav.cli.main import main
from antnav.cli.run import RunOptions, execute
from antnav.evaluation.foxglove_client import SUBPROTOCOLS, FoxgloveClient
from antnav.firmware_mock.sim_robot import SimulatedRobot
from antnav.firmware_mock.world import SimulatedWorld, random_start_pose
from antnav.hil.foxglove import LogLevel
from antnav.hil.log_reader import read_run
from antnav.hil.recorder import TOPICS
from antnav.hil.replay import ROUNDING, largest_difference
from antnav.localization.boundary_map import load_map
from antnav.transport.foxglove_live import LIVE_TOPICS, MAX_RATE, LiveServer, LiveServerError, parse_address

#: What issue 13 asks to be served live: the MCAP log's visual topics and its state.
TOPICS_LIVE = ["/tf", "/antnav/pose", "/antnav/particle_poses", "/antnav/truth", "/antnav/boundary"]
TOPICS_LIVE += ["/antnav/log", "/antnav/state"]


@pytest.fixture
def boundary():
    return load_map("paper-map-1")


@pytest.fixture
def live(boundary):
    with LiveServer("127.0.0.1", 0, boundary, robot_id="r1", time_base_ns=1_700_000_000_000_000_000) as server:
        yield server


def receive_until(client: FoxgloveClient, done, timeout: float = 10.0) -> dict[str, list]:
    """Messages by topic, received until ``done(messages)`` holds (AssertionError after ``timeout``)."""
    got: dict[str, list] = {}
    deadline = time.monotonic() + timeout
    while not done(got):
        assert time.monotonic() < deadline, f"gave up waiting; received { ({k: len(v) for k, v in got.items()}) }"
        message = client.receive(0.1)
        if message is not None:
            got.setdefault(message[0], []).append(message)
    return got


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_the_log_topics_are_advertised_with_the_logs_schemas(live):
    with FoxgloveClient(live.url) as client:
        client.wait_for_channels(TOPICS_LIVE)
        assert set(client.channels) == set(TOPICS_LIVE) == set(LIVE_TOPICS)
        for topic, channel in client.channels.items():
            assert channel["schemaName"] == TOPICS[topic]  # the log's schema of the topic
            expected = ("json", "jsonschema") if topic == "/antnav/state" else ("protobuf", "protobuf")
            assert (channel["encoding"], channel["schemaEncoding"]) == expected
        assert client.server_info["name"] == "antnav r1"


@pytest.mark.parametrize("recording", [False, True], ids=["live-only", "recording"])
def test_a_loop_streams_every_topic_to_a_subscribed_client(live, boundary, recording, tmp_path):
    """Without a log the loop feeds the server's thread; with one the recorder forwards what it writes."""
    rng = np.random.default_rng(5)
    robot = SimulatedRobot(SimulatedWorld(boundary, random_start_pose(boundary, rng), rng), sensor_offset=(0.07, -0.14))
    # global-mcl: particles and an estimate from the first tick on
    options = RunOptions(
        boundary=boundary,
        robot_id="r1",
        method="global-mcl",
        overrides=("particle_filter.n_particles=200",),
        until="forever",
        timeout=10.0,
        status=False,
        record=tmp_path / "run.mcap" if recording else None,
    )
    with FoxgloveClient(live.url) as client:
        client.wait_for_channels(TOPICS_LIVE)
        client.subscribe(TOPICS_LIVE)
        loop = threading.Thread(
            target=execute,
            args=(robot, options),
            kwargs={"backend": "simulated", "truth": lambda wall: (wall, robot.truth), "live": live},
        )

        def ended(got: dict[str, list]) -> bool:
            return any("loop ended" in client.decode("/antnav/log", m[2]).message for m in got.get("/antnav/log", []))

        loop.start()
        try:
            got = receive_until(client, ended, timeout=60.0)
        finally:
            loop.join()
    assert set(got) == set(TOPICS_LIVE)  # the map too: sent to the new subscriber
    states = [client.decode("/antnav/state", payload) for _, _, payload in got["/antnav/state"]]
    ticks = [s["tick"] for s in states]
    assert ticks == sorted(ticks) and states[-1]["robot_id"] == "r1"  # dropped under load maybe, never reordered
    tf = client.decode("/tf", got["/tf"][-1][2])
    assert (tf.parent_frame_id, tf.child_frame_id) == ("map", "base_link")
    log_time = got["/tf"][-1][1]
    assert (tf.timestamp.seconds, tf.timestamp.nanos) == divmod(log_time, 1_000_000_000)  # stamp = log time
    pose = client.decode("/antnav/pose", got["/antnav/pose"][-1][2]).pose.position
    assert states[-1]["pose"] is None or (pose.x, pose.y) != (0.0, 0.0)
    particles = client.decode("/antnav/particle_poses", got["/antnav/particle_poses"][-1][2])
    assert 0 < len(particles.poses) <= 100 and particles.frame_id == "map"
    assert client.decode("/antnav/truth", got["/antnav/truth"][-1][2]).frame_id == "map"
    scene = client.decode("/antnav/boundary", got["/antnav/boundary"][0][2])
    assert [[p.x, p.y] for p in scene.entities[0].lines[0].points] == boundary.vertices.tolist()
    if recording:  # what was sent live is what was logged, byte for byte, at the same log times
        logged = {t: m.SerializeToString() for t, m in read_run(tmp_path / "run.mcap").messages["/tf"]}
        assert all(logged[t] == payload for _, t, payload in got["/tf"])


def test_a_client_that_connects_late_still_gets_the_map(live, boundary):
    for i in range(100):  # a run is under way before anybody watches
        live.tick(0.05 * i, (1.0, 2.0, 0.1), lambda i=i: {"tick": i})
    with FoxgloveClient(live.url) as first, FoxgloveClient(live.url) as second:
        for client in (first, second):
            client.wait_for_channels(["/antnav/boundary"])
            client.subscribe(["/antnav/boundary"])
            got = receive_until(client, lambda got: "/antnav/boundary" in got)
            (topic, log_time, payload) = got["/antnav/boundary"][0]
            scene = client.decode(topic, payload)
            assert log_time == live.time_base_ns and scene.entities[0].id == "boundary"
            assert len(scene.entities[0].lines) == 1 + len(boundary.holes)


def test_nothing_is_built_for_a_topic_nobody_subscribed_to(live):
    built = []

    def build(topic):
        return lambda log_time: built.append((topic, log_time)) or {"tick": 1}

    live.publish("/tf", 1.0, build("/tf"))  # no client at all
    with FoxgloveClient(live.url) as client:
        client.wait_for_channels(TOPICS_LIVE)
        client.subscribe(["/antnav/state"])
        assert receive_until(client, lambda _: live.has_subscribers("/antnav/state")) == {}
        live.publish("/tf", 1.0, build("/tf"))  # connected, but subscribed to another topic
        live.publish("/antnav/state", 1.0, build("/antnav/state"))
        got = receive_until(client, lambda got: "/antnav/state" in got)  # the work is done in order
        assert client.decode("/antnav/state", got["/antnav/state"][0][2]) == {"tick": 1}
    assert built == [("/antnav/state", live.time_base_ns + 1_000_000_000)] and live.errors == 0


def test_a_fast_loop_is_sent_at_most_max_rate_per_wall_second(boundary):
    """A loop ticking every 6 ms of wall time (a demo at speed ~8): every 4th tick is sent (at most 50 a wall
    second), every event is."""
    now = [0.0]
    with LiveServer("127.0.0.1", 0, boundary, clock=lambda: now[0]) as live, FoxgloveClient(live.url) as client:
        client.wait_for_channels(TOPICS_LIVE)
        client.subscribe(["/antnav/state", "/tf", "/antnav/log"])
        receive_until(client, lambda _: live.has_subscribers("/antnav/log"))
        for i in range(200):  # 1.2 wall seconds
            now[0] = 0.006 * i
            live.tick(0.05 * i, (1.0, 2.0, 0.1), lambda i=i: {"tick": i})
            live.log(0.05 * i, LogLevel.Info, f"event {i}")
        got = receive_until(client, lambda got: len(got.get("/antnav/log", [])) == 200)
    ticks = [client.decode("/antnav/state", payload)["tick"] for _, _, payload in got["/antnav/state"]]
    assert MAX_RATE == 50 and ticks == list(range(0, 200, 4)) and len(got["/tf"]) == len(ticks)


def test_a_client_that_never_reads_does_not_block_publishing(live):
    """3000 particle sets (~12 MB) to a client that never reads: the calls return and the other client still gets
    what comes after them (the SDK queues per client and drops the oldest)."""
    particles = np.random.default_rng(0).normal(size=(100, 3))
    with FoxgloveClient(live.url) as reader:
        reader.wait_for_channels(TOPICS_LIVE)
        reader.subscribe(["/antnav/log"])
        with connect(live.url, subprotocols=SUBPROTOCOLS, close_timeout=0.1) as stalled:  # it would not answer
            channel_id = reader.channels["/antnav/particle_poses"]["id"]
            stalled.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channel_id}]}))
            deadline = time.monotonic() + 10
            while not (live.has_subscribers("/antnav/particle_poses") and live.has_subscribers("/antnav/log")):
                assert time.monotonic() < deadline
                time.sleep(0.01)

            def flood() -> None:
                for i in range(3000):
                    live.particles(0.2 * i, particles)
                live.log(600.0, LogLevel.Info, "flood done")

            publisher = threading.Thread(target=flood, daemon=True)
            publisher.start()
            publisher.join(60)
            assert not publisher.is_alive(), "publishing blocked behind a client that does not read"

            def done(got: dict[str, list]) -> bool:
                return any(reader.decode(*m[::2]).message == "flood done" for m in got.get("/antnav/log", []))

            receive_until(reader, done, timeout=30)


@pytest.mark.parametrize("text", ["8765", "localhost", "host:port", "127.0.0.1:70000", ":8765", ""])
def test_malformed_addresses_are_rejected(text):
    with pytest.raises(ValueError, match="HOST:PORT"):
        parse_address(text)


def test_addresses_parse():
    assert parse_address("127.0.0.1:8765") == ("127.0.0.1", 8765)
    assert parse_address("[::1]:0") == ("::1", 0)


def test_a_taken_port_is_a_one_line_error(live, boundary):
    with pytest.raises(LiveServerError, match=f"127.0.0.1:{live.port}") as err:
        LiveServer("127.0.0.1", live.port, boundary)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("command", [["run", "--port", "socket://127.0.0.1:9"], ["demo"]])
def test_cli_bad_or_taken_address_exits_2_before_the_robot_is_touched(command, live, capsys):
    for value, expected in (("nonsense", "is not HOST:PORT"), (f"127.0.0.1:{live.port}", "in use")):
        assert main([*command, "--foxglove", value]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--foxglove" in err[0] and expected in err[0], err


def test_replay_publish_serves_the_replayed_states_live(format2_log, capsys):
    port = free_port()
    args = ["replay", str(format2_log), "--publish", "--rate", "4", "--foxglove", f"127.0.0.1:{port}", "--json"]
    codes = []
    replaying = threading.Thread(target=lambda: codes.append(main(args)))
    replaying.start()
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                client = FoxgloveClient(f"ws://127.0.0.1:{port}", timeout=1.0)
                break
            except OSError:
                assert time.monotonic() < deadline, "the replay's live server did not come up"
                time.sleep(0.05)
        with client:
            client.wait_for_channels(TOPICS_LIVE)
            client.subscribe(["/antnav/state", "/antnav/boundary"])
            got = receive_until(client, lambda got: len(got.get("/antnav/state", [])) >= 3 and len(got) == 2)
    finally:
        replaying.join()
    assert codes == [0]
    recorded = {s["tick"]: s for s in read_run(format2_log).topic("/antnav/state")}
    states = [client.decode("/antnav/state", payload) for _, _, payload in got["/antnav/state"]]
    # The replayed estimates, the log's in every field it recorded (a newer antnav adds some), to the last
    # bit on the machine that recorded it and within rounding on another (the log is antnav 0.1.0's).
    assert all(
        largest_difference(recorded[s["tick"]], {key: s[key] for key in recorded[s["tick"]]}) <= ROUNDING
        for s in states
    )
    capsys.readouterr()


def test_replay_foxglove_needs_publish(format2_log, capsys):
    assert main(["replay", str(format2_log), "--foxglove", "127.0.0.1:0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--publish" in err[0]
