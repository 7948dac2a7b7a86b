"""Record a run, replay it bit for bit; what-if overrides, plots, publishing, truncated and foreign files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from antnav.cli.main import main
from antnav.cli.run import RunOptions, execute
from antnav.firmware_mock.sim_robot import SimulatedRobot
from antnav.firmware_mock.world import SimulatedWorld, random_start_pose
from antnav.hil.log_reader import read_run
from antnav.hil.replay import ROUNDING, largest_difference, replay
from antnav.hil.runtime import recipe_from_run_info
from antnav.localization.boundary_map import load_map
from antnav.transport.zenoh_bus import free_tcp_endpoint, make_config

CREATE2_RIGHT_CLIFF = (0.07, -0.14)


#: A start that localizes quickly (about 280 robot seconds) keeps the module fast; any run would do.
QUICK_SEED = 5


def record_simulated_run(path: Path, seed: int = QUICK_SEED, timeout: float = 600.0, until: str = "localized") -> None:
    boundary = load_map("paper-map-1")
    rng = np.random.default_rng(seed)
    world = SimulatedWorld(boundary, random_start_pose(boundary, rng), rng)
    robot = SimulatedRobot(world, sensor_offset=CREATE2_RIGHT_CLIFF)
    options = RunOptions(boundary=boundary, seed=seed, record=path, until=until, timeout=timeout, status=False)
    execute(robot, options, backend="simulated", truth=lambda wall_time: (wall_time, robot.truth))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "run.mcap"
    record_simulated_run(path)
    return path


def test_replay_reproduces_every_recorded_estimate(recorded, capsys):
    assert main(["replay", str(recorded), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    log = read_run(recorded)
    states = log.topic("/antnav/state")
    assert out["identical"] is True and out["mismatches"] == 0 and out["truncated"] is False
    assert out["ticks"] == len(states) == out["compared"]
    assert out["localized"] == states[-1]["localized"]
    assert out["final"]["pose"] == states[-1]["pose"]  # bit for bit, not approximately


def test_other_parameters_change_the_estimates(recorded, capsys):
    code = main(["replay", str(recorded), "--set", "particle_filter.n_particles=300", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["identical"] is False and out["mismatches"] > 0
    assert out["overrides"] == ["particle_filter.n_particles=300"]


def test_an_unknown_parameter_is_a_one_line_error(recorded, capsys):
    assert main(["replay", str(recorded), "--set", "no_such.key=1"]) == 2  # a usage error
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no_such" in err[0]


def test_a_changed_log_is_detected_as_not_reproduced(recorded, tmp_path):
    """Replay must notice when the recorded estimates are not what the localizer computes."""
    log = read_run(recorded)
    states = log.topic("/antnav/state")
    k = next(i for i, s in enumerate(states) if s["pose"] is not None) + 3
    states[k]["pose"] = {**states[k]["pose"], "x": np.nextafter(states[k]["pose"]["x"], np.inf)}  # one ulp
    result = replay(log)
    assert not result.identical and result.mismatches == 1 and result.first_mismatch == states[k]["tick"]
    # One ulp is what another machine's rounding does: not bit for bit, but reproduced.
    assert 0.0 < result.max_difference <= ROUNDING and result.reproduced


@pytest.mark.parametrize(
    "change, difference",
    [
        (lambda s: {**s, "pose": {**s["pose"], "x": s["pose"]["x"] + 1e-6}}, 1e-6),
        (lambda s: {**s, "phase": "recover"}, np.inf),
        (lambda s: {**s, "pose": None}, np.inf),
    ],
)
def test_a_difference_beyond_rounding_is_not_reproduced(recorded, change, difference):
    log = read_run(recorded)
    states = log.topic("/antnav/state")
    k = next(i for i, s in enumerate(states) if s["pose"] is not None) + 3
    states[k].update(change(states[k]))
    result = replay(log)
    assert not result.reproduced and result.max_difference == pytest.approx(difference, rel=1e-6)


def test_largest_difference_compares_numbers_and_nothing_else():
    state = {"pose": {"x": 1.0, "y": 2.0, "theta": 0.5}, "cov": [[1.0, 0.0], [0.0, 1.0]], "localized": True}
    assert largest_difference(state, state) == 0.0
    assert largest_difference(state, {**state, "cov": [[1.0, 3e-16], [0.0, 1.0]]}) == 3e-16
    assert largest_difference(state, {**state, "localized": 1}) == np.inf  # a flag is not a number
    assert largest_difference(state, {**state, "cov": [[1.0, 0.0]]}) == np.inf
    assert largest_difference({"x": float("nan")}, {"x": float("nan")}) == np.inf  # nan never equals
    assert largest_difference({"x": float("inf")}, {"x": float("inf")}) == 0.0


def test_a_log_of_an_older_version_and_format_still_replays(format2_log, capsys):
    """Recorded by antnav 0.1.0 (format 2, JSON Foxglove messages, global-mcl): every tick is read and re-run,
    the parameters 0.1.0 had and this version dropped are left out, and the exit status says whether this
    version's localizer reproduced the recorded estimates."""
    log = read_run(format2_log)
    assert log.metadata["format_version"] == 2 and log.schemas["/tf"] == "foxglove.FrameTransform"
    assert log.metadata["package_version"] == "0.1.0"
    assert all(s["pose"] is not None for s in log.topic("/antnav/state"))
    recipe = recipe_from_run_info(log.metadata)
    assert "land_navigation.auto" in recipe.ignored_params and recipe.config.method.value == "global-mcl"
    code = main(["replay", str(format2_log), "--json"])
    out = json.loads(capsys.readouterr().out)
    # Bit for bit where it was recorded, within rounding on another machine's sin, cos and atan2.
    assert out["ticks"] == out["compared"] == 80 and out["reproduced"] and code == 0
    assert out["max_difference"] <= ROUNDING and out["identical"] == (out["max_difference"] == 0.0)
    truths = log.truths()
    assert len(truths) == 20 and all(-np.pi < pose[2] <= np.pi for _, pose in truths)
    assert [t for t, _ in truths] == sorted(t for t, _ in truths) and 0 < truths[0][0] < truths[-1][0] <= 4.05


def test_plot_writes_a_png(recorded, tmp_path, capsys):
    png = tmp_path / "run.png"
    assert main(["replay", str(recorded), "--plot", str(png), "--json"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(capsys.readouterr().out)["plot"] == str(png)


def test_publish_streams_the_replay_to_zenoh(recorded, peer_config_file, capsys):
    endpoint = free_tcp_endpoint()
    viewer = zenoh.open(make_config(listen=[endpoint]))
    states = []
    sub = viewer.declare_subscriber("antnav/robot/state", lambda s: states.append(json.loads(s.payload.to_bytes())))
    try:
        config = peer_config_file(endpoint)  # a standard zenoh config file: a peer that connects to the viewer
        assert main(["replay", str(recorded), "--publish", "--rate", "0", "--zenoh-config", str(config)]) == 0
        recorded_states = read_run(recorded).topic("/antnav/state")
        # As fast as possible with DROP congestion control: some states are dropped, never queued or reordered.
        deadline = time.monotonic() + 10
        while len(states) <= len(recorded_states) / 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        ticks = [s["tick"] for s in states]
        assert len(ticks) > len(recorded_states) / 2 and ticks == sorted(set(ticks))
        by_tick = {s["tick"]: s for s in recorded_states}
        assert all(s == by_tick[s["tick"]] for s in states)  # the replayed estimates, identical to the log
    finally:
        sub.undeclare()
        viewer.close()
    capsys.readouterr()


def test_a_truncated_log_replays_up_to_the_cut_with_a_warning(recorded, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    data = recorded.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    assert main(["replay", str(cut)]) == 0
    captured = capsys.readouterr()
    assert captured.err.startswith("warning:") and "truncated" in captured.err and "up to the cut" in captured.err
    assert "identical to the recorded estimates (bit for bit)" in captured.out


def _flip_in_middle_chunk(recorded: Path, out: Path) -> None:
    """One byte flipped in the compressed data of the chunk in the middle of the file."""
    from mcap.reader import make_reader

    with open(recorded, "rb") as f:
        chunks = sorted((c.chunk_start_offset, c.chunk_length) for c in make_reader(f).get_summary().chunk_indexes)
    offset, length = chunks[len(chunks) // 2]
    data = bytearray(recorded.read_bytes())
    data[offset + length // 2] ^= 0x01
    out.write_bytes(bytes(data))


def test_a_damaged_chunk_costs_its_ticks_only_and_the_exit_status_says_damaged(recorded, tmp_path, capsys):
    damaged = tmp_path / "damaged.mcap"
    _flip_in_middle_chunk(recorded, damaged)
    assert main(["replay", str(damaged), "--json"]) == 3
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    total = len(read_run(recorded).topic("/antnav/input"))
    assert out["damaged"] is True and out["damaged_chunks"] == 1 and out["bytes_skipped"] > 0
    assert 0 < out["ticks_lost"] < total / 4 and out["ticks"] + out["ticks_lost"] == total  # the rest is read
    assert out["identical"] is True and out["truncated"] is False  # reproduced up to the loss
    assert 0 < out["uncompared"] < out["ticks"] and out["compared"] == out["ticks"] - out["uncompared"]
    assert f"{out['ticks_lost']} ticks lost" in captured.err and captured.err.startswith("warning:")
    assert main(["replay", str(damaged)]) == 3
    assert "identical to the recorded estimates up to the first lost tick" in capsys.readouterr().out


def test_an_existing_record_file_is_refused_before_any_port_is_opened(tmp_path, capsys):
    existing = tmp_path / "run.mcap"
    existing.write_bytes(b"an earlier run")
    closed_port = "socket://127.0.0.1:9"  # the run would fail on it (exit 1) if it got that far
    assert main(["run", "--port", closed_port, "--record", str(existing)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--overwrite" in err[0] and str(existing) in err[0]
    assert main(["demo", "--record", str(existing)]) == 2
    assert "--overwrite" in capsys.readouterr().err and existing.read_bytes() == b"an earlier run"


@pytest.mark.parametrize("content", [b"not an mcap file", None])
def test_a_file_that_is_not_an_antnav_log_is_a_one_line_error(tmp_path, capsys, content):
    path = tmp_path / "x.mcap"
    if content is not None:
        path.write_bytes(content)
    assert main(["replay", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0]


def test_sigkill_a_recording_process_and_replay_what_is_on_disk(tmp_path, capsys):
    """A loop killed mid-run (power loss) leaves a log that replays identically up to the last flush."""
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(
        f"""
        import sys, time
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        import test_replay
        from antnav.firmware_mock.sim_robot import SimulatedRobot

        slow = SimulatedRobot.next_sample
        def paced(self, timeout=0.0):  # a robot that streams at 10x real time, so the kill lands mid-run
            time.sleep(0.005)
            sample = slow(self, timeout)
            if round(sample.robot_time / 0.05) % 40 == 0:
                print(round(sample.robot_time), flush=True)
            return sample
        SimulatedRobot.next_sample = paced
        test_replay.record_simulated_run(__import__("pathlib").Path({str(path)!r}), until="forever", timeout=1e9)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    progress = []  # (wall time, robot seconds) as the recording process reports them
    try:
        while not progress or progress[-1][1] < 20:
            line = proc.stdout.readline()
            assert line, "the recording process died"
            progress.append((time.monotonic(), int(line)))
    finally:
        proc.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        proc.wait(10)
    assert main(["replay", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["truncated"] is True and out["identical"] is True
    # Flushed about every second: what the process reported 1.5 s before the kill is on disk.
    safe = max((robot for wall, robot in progress if wall < killed - 1.5), default=0)
    assert out["ticks"] * 0.05 >= safe


def test_a_step_whose_state_was_lost_with_the_next_ticks_is_uncompared_not_missing():
    """A damaged region that begins between a tick's input and its state takes the state and the next ticks:
    that tick counts as uncompared, so the replay says "damaged" (3), not "not reproduced" (1)."""
    from antnav.hil.replay import _Comparison

    comparison = _Comparison(None)
    outputs = {"phase": "follow"}

    def step(tick: int) -> dict:
        return {"tick": tick, "robot_time": 0.05 * tick, "floor": True}

    comparison.stepped(step(0), outputs, None)
    comparison.recorded({**step(0), "phase": "follow"}, None)
    comparison.stepped(step(1), outputs, None)  # its state lies in the damaged region ...
    comparison.stepped(step(5), outputs, None)  # ... with ticks 2-4
    comparison.recorded({**step(5), "phase": "follow"}, None)
    comparison.finish(None)
    assert (comparison.ticks, comparison.compared, comparison.lost) == (3, 1, 3)
    assert comparison.ticks - comparison.compared - comparison.uncompared == 0
