"""`antnav view --once --json` against a publishing bus, and the shared run drawing (headless)."""

from __future__ import annotations

import json
import threading

import matplotlib.pyplot as plt
import numpy as np
import pytest

from antnav.cli.main import main
from antnav.cli.view import status_text
from antnav.evaluation.plotting import RunArtists
from antnav.localization.boundary_map import load_map
from antnav.transport.zenoh_bus import Bus, free_tcp_endpoint, make_config

STATE = {
    "robot_id": "r1",
    "tick": 7,
    "robot_time": 12.5,
    "phase": "tracking",
    "localized": True,
    "pose": {"x": 1.0, "y": 2.0, "theta": 0.5},
    "cov": [[0.01, 0, 0], [0, 0.03, 0], [0, 0, 0.0004]],
    "frames_good": 800,
    "frames_bad": 2,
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

    class NoBus:
        def declare_subscriber(self, key, callback):
            return None

    feed = Feed(NoBus())
    particles = np.array([[1.0, 2.0, 0.5], [3.0, 4.0, -1.0]])
    feed._on_particles(particles_message(1.0, particles, np.ones(2)))
    np.testing.assert_allclose(feed.snapshot()["particles"], particles, rtol=1e-6)
    feed._on_particles({"x": [9.0], "y": [9.0], "theta": [0.0]})  # an older antnav's format: ignored
    np.testing.assert_allclose(feed.snapshot()["particles"], particles, rtol=1e-6)
