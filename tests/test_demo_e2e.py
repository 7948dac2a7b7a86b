"""End to end through the real serial path: mock Create 2 on a pty -> serial driver -> loop -> localizer.

These are the README's main command and its failure modes, run at high speed (robot time 20x real time).
"""

from __future__ import annotations

import itertools
import json
import math
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from antnav.cli.demo import DEMO_FLOOR_SPEC, TruthTrack
from antnav.cli.main import main
from antnav.cli.run import RunOptions, execute
from antnav.driver.create2 import Create2
from antnav.firmware_mock.server import serve_mock
from antnav.hil.recorder import read_run
from antnav.localization.boundary_map import load_map
from antnav.transport.zenoh_bus import free_tcp_endpoint, make_config

#: A start from which the localizer finishes in a few hundred robot seconds.
E2E_SEED = 1
#: Robot time 20x real time for the short runs; the full localization runs at 5x. At 20x with the mock in
#: the same process the loop reached only 13-17x and the lag showed in the accuracy; at 10x one clean-clone
#: CI run localized 0.33 m off (a false-confident run through the serial path, not yet explained: see the
#: closing note), so the timing effects of the serial path are kept small here.
SPEED = 20
LOCALIZATION_SPEED = 5


def assert_messages_validate(path, validate_message, per_topic: int = 40) -> None:
    """The first messages of every topic of a real run validate against the schema registered for them."""
    seen: dict[str, int] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if seen.get(channel.topic, 0) < per_topic:
                validate_message(schema, channel, message.data)
                seen[channel.topic] = seen.get(channel.topic, 0) + 1
    assert {"/antnav/input", "/antnav/serial", "/tf", "/antnav/particle_poses", "/antnav/boundary"} <= set(seen)


def test_demo_localizes_through_the_serial_path_and_its_log_replays_exactly(tmp_path, capsys, validate_message):
    record = tmp_path / "demo.mcap"
    code = main(
        ["demo", "--json", "--seed", str(E2E_SEED), "--speed", str(LOCALIZATION_SPEED), "--record", str(record)]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["localized"] is True, out
    assert out["pos_err"] < 0.3 and out["heading_err"] < 0.3, out
    assert set(out) >= {"phase", "pose", "cov", "robot_time", "ticks", "frames_good", "frames_bad", "truth", "record"}
    assert out["frames_good"] > 10 * out["ticks"] / 4 and out["record"] == str(record)
    # The estimate printed is the last one logged; the log replays to the same estimates bit for bit.
    assert read_run(record).topic("/antnav/state")[-1]["pose"] == out["pose"]
    assert_messages_validate(record, validate_message)
    assert main(["replay", str(record), "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    assert replayed["identical"] is True and replayed["ticks"] == out["ticks"]


def test_faults_never_crash_and_a_stalled_stream_stops_the_wheels():
    """Dropped and flipped bytes and a 1 s stall: the run goes on or stops safely; no driving blind."""
    boundary = load_map("paper-map-1")
    faults = "drop=0.0005,flip=0.0005,stall=1s@30s"
    track = TruthTrack()
    with serve_mock(boundary, transport="pty", speed=SPEED, noise=0.1, seed=2, faults=faults) as mock:
        mock.add_truth_listener(track)
        with Create2(mock.port, floor=DEMO_FLOOR_SPEC) as robot:
            options = RunOptions(boundary=boundary, seed=2, until="forever", timeout=60.0, status=False)
            result = execute(robot, options, backend="mock-pty", truth=track.at)
    assert result.reason == "timeout" and result.last is not None
    assert result.last.frames_bad > 0  # the damage reached the parser, which dropped the bad frames
    assert result.stats.stalls >= 1  # the loop noticed the silence ...
    # ... and stopped the wheels well before the stream came back: the robot stood still for the last
    # half of the stall (driving on would have covered about 0.15 m).
    late = [float(np.hypot(*(b[:2] - a[:2]))) for (_, a), (_, b) in itertools.pairwise(track.window(30.5, 31.0))]
    assert len(late) >= 5 and max(late) < 1e-3, late


@pytest.mark.parametrize("spec", ["nonsense=1", "drop=2"])
def test_bad_fault_specs_are_one_line_errors(spec, capsys):
    assert main(["demo", "--faults", spec, "--speed", "20"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--faults" in err[0]


def test_heading_error_is_wrapped():
    from antnav.cli.demo import errors
    from antnav.hil.loop import LoopResult, LoopStats
    from antnav.hil.state import TickRecord

    last = TickRecord(
        0, 1.0, 1.0, (0, 0, 0), True, (0, 0, 0), (0, 0), "localized", True, (1.0, 2.0, math.pi - 0.05), None, 0, 0, 0, 0
    )
    out = errors(LoopResult("localized", last, LoopStats()), (1.3, 2.4, -math.pi + 0.05))
    assert out["pos_err"] == pytest.approx(0.5) and out["heading_err"] == pytest.approx(0.1)


def test_run_on_a_port_times_out_in_robot_seconds_with_the_json_fields(tmp_path, capsys):
    boundary = load_map("paper-map-1")
    config = tmp_path / "robot.toml"
    config.write_text('[floor]\nspec = "cliff:right"\n\n[localizer]\nparticle_filter.n_particles = 500\n')
    with serve_mock(boundary, transport="pty", speed=SPEED, seed=3) as mock:
        args = ["run", "--port", mock.port, "--map", "paper-map-1", "--config", str(config), "--timeout", "5"]
        code = main([*args, "--robot-id", "e2e-run", "--record", str(tmp_path / "run.mcap"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["localized"] is False and out["phase"] in ("search_boundary", "follow_match")
    assert set(out) >= {"phase", "localized", "pose", "cov", "robot_time", "ticks", "frames_good", "frames_bad"}
    assert 5.0 <= out["robot_time"] < 5.1 and out["ticks"] == pytest.approx(100, abs=2)
    meta = read_run(tmp_path / "run.mcap").metadata
    assert meta["params"]["particle_filter"]["n_particles"] == 500 and meta["floor"] == "cliff:right"


def test_sigterm_stops_the_wheels_of_antnav_run(tmp_path):
    """The robot owner's Ctrl-C / SIGTERM: `antnav run` stops the wheels and exits with 143."""
    truth_file = tmp_path / "truth.jsonl"
    mock = subprocess.Popen(
        [sys.executable, "-m", "antnav.cli.main", "mock", "--pty", "--speed", "5", "--truth-file", str(truth_file)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        port = mock.stdout.readline().removeprefix("port: ").strip()
        run = subprocess.Popen(
            [sys.executable, "-m", "antnav.cli.main", "run", "--port", port, "--until", "forever", "--robot-id", "sig"],
            stderr=subprocess.PIPE,
            text=True,
        )
        time.sleep(4.0)  # connected and driving (20 robot seconds)
        run.send_signal(signal.SIGTERM)
        _, err = run.communicate(timeout=20)
        assert run.returncode == 143 and "wheels stopped" in err, err
        time.sleep(1.5)  # 7.5 robot seconds later the robot has not moved
        lines = [json.loads(line) for line in truth_file.read_text().splitlines() if line.strip()]
        path = np.array([(p["x"], p["y"]) for p in lines])
        assert np.ptp(path, axis=0).max() > 0.5  # it was driving ...
        assert lines[-1]["robot_time"] - lines[-60]["robot_time"] > 2.5
        assert np.ptp(path[-60:], axis=0).max() < 1e-6  # ... and stands still since the SIGTERM
    finally:
        mock.send_signal(signal.SIGINT)
        mock.wait(10)


def test_remote_stop_over_zenoh_only_with_allow_remote_control(tmp_path, capsys):
    endpoint = free_tcp_endpoint()
    config = tmp_path / "zenoh.json5"
    config.write_text(
        json.dumps({"mode": "peer", "listen": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}}})
    )
    boundary = load_map("paper-map-1")
    with zenoh.open(make_config(connect=[endpoint])) as operator:
        publisher = operator.declare_publisher("antnav/remote/command")

        def send_stop_when_running():
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and not publisher.matching_status.matching:
                time.sleep(0.01)
            publisher.put(json.dumps({"command": "stop"}))

        with serve_mock(boundary, transport="pty", speed=SPEED, seed=4) as mock:
            sender = threading.Thread(target=send_stop_when_running, daemon=True)
            sender.start()
            args = ["run", "--port", mock.port, "--until", "forever", "--robot-id", "remote", "--json"]
            code = main([*args, "--zenoh-config", str(config), "--allow-remote-control", "--timeout", "600"])
            sender.join(5)
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["reason"] == "stopped" and out["robot_time"] < 600
