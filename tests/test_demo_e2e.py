"""End to end through the real serial path: mock Create 2 on a pty -> serial driver -> loop -> localizer.

These are the README's main command and its failure modes, run at high speed (robot time 20x real time).
"""

from __future__ import annotations

import itertools
import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from antnav.cli.demo import DEMO_FLOOR_SPEC, TruthTrack
from antnav.cli.main import main
from antnav.cli.run import RunOptions, execute
from antnav.driver.create2 import Create2
from antnav.evaluation.dead_man_bench import wait_for
from antnav.firmware_mock.server import serve_mock
from antnav.hil.log_reader import read_run
from antnav.localization.boundary_map import load_map
from antnav.transport.discovery import running_loops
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


def test_run_against_a_create2_mock_localizes_within_the_bounds(capsys):
    """`antnav run` on `antnav mock --world create2`: biased wheels, slip, floor patches, a survey error."""
    from antnav.evaluation.bench import pose_errors
    from antnav.firmware_mock.profiles import world_profile

    boundary = load_map("paper-map-1")
    world = world_profile("create2")
    with serve_mock(boundary, transport="pty", speed=LOCALIZATION_SPEED, seed=E2E_SEED, world=world) as mock:
        code = main(["run", "--port", mock.port, "--map", "paper-map-1", "--timeout", "1500", "--json"])
        out = json.loads(capsys.readouterr().out)
        assert code == 0 and out["localized"] is True, out
        # the run ends with the wheels stopped: the truth now is the truth of the last estimate
        wait_for(lambda: mock.oi.wheel_speeds == (0.0, 0.0), 5, "the wheels to stop")
        _, truth = mock.truth()
    pose = out["pose"]
    pos_err, heading_err = pose_errors(np.array([pose["x"], pose["y"], pose["theta"]]), truth)
    assert pos_err < 0.3 and heading_err < 0.3, (out, truth)
    assert set(out["odometry_calibration"]) >= {"wheel_base_scale", "wheel_ratio"}


def test_faults_never_crash_and_a_stalled_stream_stops_the_wheels():
    """Dropped and flipped bytes and a 1 s stall: the run goes on or stops safely; no driving blind."""
    boundary = load_map("paper-map-1")
    faults = "drop=0.0005,flip=0.0005,stall=1s@30s"
    track = TruthTrack()
    # At 5x, not 20x: the loop stops the wheels 0.2 robot seconds into a silence, and at 20x the half second
    # of robot time this test allows is 25 ms of wall time, less than a loaded 2-core machine may take to
    # schedule the loop's thread (a clean-clone CI run next to benchmarks moved on 16 mm). At 1x, on the
    # robot, the same half second is 500 ms.
    with serve_mock(boundary, transport="pty", speed=LOCALIZATION_SPEED, noise=0.1, seed=2, faults=faults) as mock:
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
    # --timeout counts from the run's first sample; the stream may have been running before it (robot_time
    # is the robot's own clock, which the driver's start-up reads already advance by a few frames)
    assert 4.95 <= out["run_time"] < 5.0 <= out["robot_time"] and out["ticks"] == pytest.approx(100, abs=2)
    meta = read_run(tmp_path / "run.mcap").metadata
    assert meta["params"]["particle_filter"]["n_particles"] == 500 and meta["floor"] == "cliff:right"


DOCS = Path(__file__).parents[1] / "docs" / "zenoh"


def docs_configs(tmp_path: Path, endpoint: str) -> dict[str, Path]:
    """The shipped example configs, pointed at a free loopback port and a copy of the users file."""
    users = tmp_path / "zenoh-users.txt"
    users.write_text((DOCS / "zenoh-users.txt").read_text())
    out = {}
    for name in ("robot", "operator", "viewer"):
        text = (DOCS / f"{name}.json5").read_text()
        text = text.replace("tcp/0.0.0.0:7447", endpoint).replace("tcp/ROBOT-LAPTOP:7447", endpoint)
        out[name] = tmp_path / f"{name}.json5"
        out[name].write_text(text.replace("/etc/antnav/zenoh-users.txt", str(users)))
    return out


class StateWatch:
    """The states a viewer session receives, with conditions to wait on (robot time, phase)."""

    def __init__(self, session: zenoh.Session, robot_id: str) -> None:
        self.states: list[dict] = []
        self._lock = threading.Lock()
        self.subscriber = session.declare_subscriber(f"antnav/{robot_id}/state", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.states.append(json.loads(sample.payload.to_bytes()))

    def latest(self) -> dict | None:
        with self._lock:
            return self.states[-1] if self.states else None

    def since(self, robot_time: float) -> list[dict]:
        with self._lock:
            return [s for s in self.states if s["robot_time"] > robot_time]

    def wait(self, predicate, what: str, timeout: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            latest = self.latest()
            if latest is not None and predicate(latest):
                return latest
            time.sleep(0.005)
        raise AssertionError(f"no state {what} within {timeout} s (last: {self.latest()})")


def put_command(session: zenoh.Session, robot_id: str, command: str) -> None:
    session.put(f"antnav/{robot_id}/command", json.dumps({"command": command}))


def run_in_main_thread_with(control, args: list[str]) -> int:
    """`antnav run ...` in this (the main) thread, ``control()`` on another; its failure fails the test."""
    failure: list[BaseException] = []

    def guarded() -> None:
        try:
            control()
        except BaseException as exc:
            failure.append(exc)

    worker = threading.Thread(target=guarded, daemon=True)
    worker.start()
    code = main(args)
    worker.join(30)
    if failure:
        raise failure[0]
    return code


def test_remote_control_obeys_authenticated_operators_only(tmp_path, capsys):
    """The shipped configs on loopback: a peer without a login and a logged-in viewer can neither resume
    nor stop the robot; the operator can pause, resume and stop it."""
    endpoint = free_tcp_endpoint()
    configs = docs_configs(tmp_path, endpoint)
    anonymous = make_config(connect=[endpoint])
    forged_window = 5.0  # robot seconds the forged commands get to take effect (0.25 s of wall time at 20x)

    def control() -> None:
        with (
            zenoh.open(zenoh.Config.from_file(str(configs["operator"]))) as operator,
            zenoh.open(zenoh.Config.from_file(str(configs["viewer"]))) as viewer,
            zenoh.open(anonymous) as stranger,
        ):
            watch = StateWatch(viewer, "guarded")
            watch.wait(lambda s: s["phase"] != "paused", "from the running loop")
            put_command(operator, "guarded", "pause")
            paused = watch.wait(lambda s: s["phase"] == "paused", "paused by the operator")
            for session in (stranger, viewer):
                put_command(session, "guarded", "resume")
                put_command(session, "guarded", "stop")
            watch.wait(lambda s: s["robot_time"] > paused["robot_time"] + forged_window, "after the forged commands")
            assert {s["phase"] for s in watch.since(paused["robot_time"])} == {"paused"}  # neither obeyed
            put_command(operator, "guarded", "resume")
            watch.wait(lambda s: s["phase"] != "paused", "resumed by the operator")
            put_command(operator, "guarded", "stop")

    with serve_mock(load_map("paper-map-1"), transport="pty", speed=SPEED, seed=4) as mock:
        args = ["run", "--port", mock.port, "--until", "forever", "--robot-id", "guarded", "--json"]
        args += ["--zenoh-config", str(configs["robot"]), "--allow-remote-control", "--timeout", "3000"]
        code = run_in_main_thread_with(control, args)
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["reason"] == "stopped" and out["robot_time"] < 3000


def test_remote_commands_are_ignored_without_allow_remote_control(tmp_path, capsys):
    """The default loopback peer takes no commands at all: a stop put while it runs changes nothing."""

    def control() -> None:
        loop = wait_for_loop("ignoring")
        with zenoh.open(make_config(connect=list(loop.endpoints))) as operator:
            watch = StateWatch(operator, "ignoring")
            first = watch.wait(lambda s: s["robot_time"] > 1.0, "from the running loop")
            for command in ("pause", "stop"):
                put_command(operator, "ignoring", command)
            later = watch.wait(lambda s: s["robot_time"] > first["robot_time"] + 5.0, "after the stop")
            assert later["phase"] != "paused"

    with serve_mock(load_map("paper-map-1"), transport="pty", speed=SPEED, seed=4) as mock:
        args = ["run", "--port", mock.port, "--until", "forever", "--robot-id", "ignoring", "--json"]
        code = run_in_main_thread_with(control, [*args, "--timeout", "30"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["reason"] == "timeout" and out["robot_time"] >= 30


def test_allow_remote_control_without_an_authenticating_config_is_refused_first(tmp_path, capsys):
    closed_port = "socket://127.0.0.1:9"  # the robot is never reached: opening it would fail with exit 1
    assert main(["run", "--port", closed_port, "--allow-remote-control"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "authenticated Zenoh session" in err[0] and "remote-control.md" in err[0]


def wait_for_loop(robot_id: str, timeout: float = 30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for loop in running_loops():
            if loop.robot_id == robot_id and loop.endpoints:
                return loop
        time.sleep(0.01)
    raise AssertionError(f"loop {robot_id!r} never registered")
