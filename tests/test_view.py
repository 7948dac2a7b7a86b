"""`antnav view --once --json` against a publishing bus, and the shared run drawing (headless)."""

from __future__ import annotations

import json
import threading
import time

import matplotlib.pyplot as plt
import numpy as np
import pytest

from antnav.cli.main import main
from antnav.cli.view import status_text
from antnav.evaluation.plotting import RunArtists
from antnav.localization.boundary_map import load_map
from antnav.transport.zenoh_bus import Bus, free_tcp_endpoint, make_config, open_loop_bus

STATE = {
    "robot_id": "r1",
    "tick": 7,
    "robot_time": 12.5,
    "phase": "tracking",
    "localized": True,
    "pose": {"x": 1.0, "y": 2.0, "theta": 0.5},
    "cov": [[0.01, 0, 0], [0, 0.03, 0], [0, 0, 0.0004]],
    "odom_pose": {"x": 0.5, "y": 0.1, "theta": 0.2},
    "floor": True,
    "command": {"v": 0.1, "omega": -0.2},
    "frames_good": 800,
    "frames_bad": 2,
    "compute_ms": 1.5,
    "overruns": 0,
    "recorder_dropped": 0,
}


@pytest.fixture
def publishing_robot():
    endpoint = free_tcp_endpoint()
    stop = threading.Event()
    with Bus("r1", make_config(listen=[endpoint])) as bus:

        def publish():
            while not stop.wait(0.02):
                bus.publish("state", STATE)

        worker = threading.Thread(target=publish, daemon=True)
        worker.start()
        try:
            yield endpoint
        finally:
            stop.set()
            worker.join(2)


def test_once_json_prints_the_latest_state(publishing_robot, capsys):
    assert main(["view", "--robot-id", "r1", "--connect", publishing_robot, "--once", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == STATE


def test_once_without_json_prints_a_status_line(publishing_robot, capsys):
    assert main(["view", "--robot-id", "r1", "--connect", publishing_robot, "--once"]) == 0
    out = capsys.readouterr().out.strip()
    assert out == status_text(STATE)
    assert "tracking" in out and "x=1.00 y=2.00" in out and "±0.20 m" in out and "800/2" in out


def test_once_with_nobody_publishing_is_a_one_line_error(capsys):
    code = main(["view", "--robot-id", "r1", "--connect", free_tcp_endpoint(), "--once", "--wait", "0.3"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "no state from robot 'r1'" in err[0]


def test_bad_robot_id_is_a_one_line_error(capsys):
    assert main(["view", "--robot-id", "a/b", "--once", "--wait", "0.1"]) == 2  # a usage error
    assert "robot id" in capsys.readouterr().err


def test_run_artists_draw_and_update_in_place():
    plt.switch_backend("Agg")
    boundary = load_map("paper-map-2")
    fig, ax = plt.subplots()
    artists = RunArtists(ax, boundary)
    n_lines = len(ax.lines)
    artists.update(title="waiting")
    estimates = [np.array([1.0, 1.0, 0.0]), np.array([2.0, 1.0, np.pi / 2])]
    artists.update(estimates=estimates, truths=estimates[:1], particles=np.ones((30, 3)), title="tracking")
    assert len(ax.lines) == n_lines  # updated, not re-created
    x, y = artists.pose_arrow.get_data()
    assert x == pytest.approx([2.0, 2.0]) and y == pytest.approx([1.0, 1.4])
    assert artists.particles.get_data()[0].shape == (30,)
    plt.close(fig)


def test_feed_decodes_particles_and_keeps_the_last_good_set():
    from antnav.cli.view import Feed
    from antnav.hil.state import particles_message

    feed = Feed(NoBus())
    on_particles = feed._checked("particles", feed._on_particles)
    particles = np.array([[1.0, 2.0, 0.5], [3.0, 4.0, -1.0]])
    on_particles(particles_message(1.0, particles, np.ones(2)))
    np.testing.assert_allclose(feed.snapshot()["particles"], particles, rtol=1e-6)
    on_particles({"x": [9.0], "y": [9.0], "theta": [0.0]})  # an older antnav's format: ignored
    np.testing.assert_allclose(feed.snapshot()["particles"], particles, rtol=1e-6)
    assert feed.snapshot()["rejected"]["particles"] == 1


def test_once_finds_the_loop_on_this_laptop_without_options(capsys):
    """No --connect, no --robot-id: the registry says where the one loop here listens (any port)."""
    stop = threading.Event()
    with open_loop_bus("r1", None, "test loop") as bus:
        worker = threading.Thread(
            target=lambda: [bus.publish("state", STATE) for _ in iter(lambda: stop.wait(0.02), True)]
        )
        worker.start()
        try:
            assert main(["view", "--once", "--json"]) == 0
        finally:
            stop.set()
            worker.join(2)
    assert json.loads(capsys.readouterr().out) == STATE


def test_several_loops_here_ask_for_a_robot_id_and_none_is_a_one_line_error(capsys):
    with open_loop_bus("r1", None, "a"), open_loop_bus("r2", None, "b"):
        assert main(["view", "--once", "--wait", "0.2"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "'r1'" in err[0] and "'r2'" in err[0] and "--robot-id" in err[0]
    assert main(["view", "--once", "--wait", "0.2"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no antnav loop" in err[0] and "--connect" in err[0]


class NoBus:
    robot_id = "r1"

    def declare_subscriber(self, key, callback):
        return None


@pytest.mark.parametrize(
    "bad",
    [
        {**STATE, "robot_time": "12.5"},  # a string robot_time crashed the status line
        {**STATE, "robot_time": float("nan")},
        {**STATE, "pose": {"x": 1.0}},
        {**STATE, "robot_id": "someone-else"},  # not the robot watched
        {key: value for key, value in STATE.items() if key != "tick"},
        ["not", "a", "state"],
        "stop",
    ],
)
def test_the_feed_ignores_and_counts_messages_that_fail_their_schema(bad):
    from antnav.cli.view import Feed

    feed = Feed(NoBus())
    feed._checked("state", feed._on_state)(STATE)
    feed._checked("state", feed._on_state)(bad)
    snap = feed.snapshot()
    assert snap["state"] == STATE and snap["rejected"]["state"] == 1
    assert status_text(snap["state"])  # what the window draws still works
    feed._checked("truth", feed._on_truth)({"robot_time": "x", "pose": {"x": 1, "y": 2, "theta": 0}})
    feed._checked("particles", feed._on_particles)(
        {"robot_time": 1.0, "count": 2, "encoding": "float32-le-base64", "x": "!", "y": "", "theta": ""}
    )
    assert feed.snapshot()["rejected"] == {"state": 1, "particles": 1, "truth": 1, "map": 0}


def test_a_bad_map_reply_is_ignored_and_counted():
    from antnav.cli.view import Feed

    endpoint = free_tcp_endpoint()
    with Bus("r1", make_config(listen=[endpoint])) as robot, Bus("r1", make_config(connect=[endpoint])) as viewer:
        robot.declare_queryable("map", lambda: {"type": "FeatureCollection", "features": 5})
        feed = Feed(viewer)
        deadline = time.monotonic() + 5
        while feed.snapshot()["rejected"]["map"] == 0 and time.monotonic() < deadline:
            assert feed.fetch_map(timeout=1.0) is None
    assert feed.snapshot()["rejected"]["map"] >= 1
