"""The onboard loop against the Robot protocol: tick grid, odometry, safety on every exit, remote control."""

from __future__ import annotations

import json
import math
import os
import signal
import time
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import pytest
import zenoh

from antnav.driver.interface import RobotSample, RobotTimeout, SafetyStop
from antnav.driver.odometry import wheel_increment
from antnav.firmware_mock.sim_robot import SimulatedRobot
from antnav.firmware_mock.world import SimulatedWorld
from antnav.hil.log_reader import read_run
from antnav.hil.loop import (
    PACE_WINDOW,
    TICK_PERIOD,
    Loop,
    LoopConfig,
    LoopStats,
    RemoteControl,
    Terminated,
    raise_on_termination,
)
from antnav.hil.recorder import Recorder
from antnav.localization.boundary_map import load_map
from antnav.localization.geometry import compose
from antnav.transport.zenoh_bus import Bus, free_tcp_endpoint, make_config


class Phase(StrEnum):
    DRIVING = "driving"
    LOCALIZED = "localized"


@dataclass
class Cmd:
    v: float
    omega: float


@dataclass
class Est:
    pose: np.ndarray
    cov: np.ndarray


class ScriptedLocalizer:
    """Drives a fixed arc and 'localizes' after ``localize_after`` steps by dead reckoning from ``start``."""

    def __init__(self, start=(0.0, 0.0, 0.0), localize_after: int | None = 20, n_particles: int = 50, on_step=None):
        self.pose = np.array(start, dtype=float)
        self.localize_after = localize_after
        self.steps = 0
        self.received: list[tuple[tuple[float, float, float], bool]] = []
        self.phase = Phase.DRIVING
        self.localized = False
        self.particles = np.zeros((n_particles, 3))
        self.weights = np.full(n_particles, 1.0 / n_particles)
        self.on_step = on_step

    def step(self, odometry_delta, binary_measurement):
        if self.on_step is not None:
            self.on_step(self)
        self.received.append((tuple(odometry_delta), binary_measurement))
        self.steps += 1
        self.pose = compose(self.pose, odometry_delta)
        self.particles = self.pose + np.zeros_like(self.particles)
        if self.localize_after is not None and self.steps >= self.localize_after:
            self.localized, self.phase = True, Phase.LOCALIZED
        estimate = Est(self.pose.copy(), np.eye(3) * 0.01) if self.steps >= 5 else None
        return Cmd(0.2, 0.1), estimate

    def state_dict(self):
        return {"steps": self.steps}


class StreamRobot:
    """A Create 2-like backend: one sample every 15 ms of robot time, scripted failures, a call log."""

    sensor_offset = (0.07, -0.14)

    def __init__(
        self, counts_per_frame=(3, 5), fail_at: dict[int, BaseException] | None = None, frames=10_000, pace=None
    ):
        self.pace = pace  # wall seconds per robot second of the sample timestamps (None: time.monotonic())
        self.frame = 0
        self.counts = [65530, 10]  # left wraps after two frames
        self.per_frame = counts_per_frame
        self.fail_at = fail_at or {}
        self.frames = frames
        self.calls: list[tuple] = []

    def next_sample(self, timeout):
        self.calls.append(("next_sample", timeout))
        if self.frame in self.fail_at:  # one exception, or a list raised one per call
            failure = self.fail_at[self.frame]
            if not isinstance(failure, list):
                raise self.fail_at.pop(self.frame)
            error = failure.pop(0)
            if not failure:
                del self.fail_at[self.frame]
            raise error
        if self.frame >= self.frames:
            raise RobotTimeout("stream lost")
        self.frame += 1
        self.counts = [(c + d) % 65536 for c, d in zip(self.counts, self.per_frame, strict=True)]
        t = 0.015 * self.frame
        wall = time.monotonic() if self.pace is None else self.pace * t
        return RobotSample(t, wall, self.counts[0], self.counts[1], self.frame % 2 == 0, frames_good=self.frame)

    def drive(self, v, omega):
        self.calls.append(("drive", v, omega))

    def stop(self):
        self.calls.append(("stop",))

    def close(self):
        self.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def wait_until(predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)
    return predicate()


@pytest.fixture
def boundary():
    return load_map("paper-map-1")


def sim_robot(boundary, seed=0):
    world = SimulatedWorld(boundary, (3.0, 3.0, 0.0), np.random.default_rng(seed))
    return SimulatedRobot(world), world


def test_ticks_fall_on_the_50ms_grid_of_robot_time_and_odometry_spans_the_tick(boundary):
    robot = StreamRobot()
    localizer = ScriptedLocalizer(localize_after=6)
    ticks = []
    result = Loop(robot, localizer, boundary, on_tick=ticks.append).run()
    assert result.reason == "localized" and result.localized
    # Frames every 15 ms from 0.015; the first sets the reference; ticks close on the first frame at or
    # after each 50 ms grid point: 0.06, 0.105, 0.15, 0.21, 0.255, 0.3.
    times = [record.robot_time for record in ticks]
    assert times == pytest.approx([0.06, 0.105, 0.15, 0.21, 0.255, 0.3])
    frames_per_tick = [3, 3, 3, 4, 3, 3]  # frames since the previous tick (the first: since frame 1)
    expected = [wheel_increment(3 * n, 5 * n) for n in frames_per_tick]  # the left wrap is invisible
    assert [d for d, _ in localizer.received] == expected
    assert [f for _, f in localizer.received] == [True, False, True, True, False, True]  # frames 4, 7, 10, 14, 17, 20
    assert result.last.pose == pytest.approx(tuple(localizer.pose))
    assert result.stats.missed_ticks == 0


def test_the_wheels_stop_after_localizing(boundary):
    robot, world = sim_robot(boundary)
    result = Loop(robot, ScriptedLocalizer(localize_after=30), boundary).run()
    assert result.reason == "localized" and result.last.tick == 29
    assert world.command == (0.0, 0.0)
    assert result.last.robot_time == pytest.approx(31 * TICK_PERIOD)  # first sample = reference, then 30 ticks


def test_odometry_pose_matches_the_encoders_of_the_simulated_world(boundary):
    robot, _ = sim_robot(boundary)
    result = Loop(robot, ScriptedLocalizer(localize_after=100), boundary).run()
    # The world's encoders count the commanded wheel travel; integrated odometry follows the commanded arc,
    # driven for 99 tick periods (the first command goes out at the first tick).
    v, omega = 0.2, 0.1
    t = 99 * TICK_PERIOD
    expected = np.array([v / omega * math.sin(omega * t), v / omega * (1 - math.cos(omega * t)), omega * t])
    assert np.array(result.last.odom_pose) == pytest.approx(expected, abs=3e-3)  # whole encoder counts


@pytest.mark.parametrize(
    "failure",
    [SafetyStop("wheel drop: lift"), RobotTimeout("no data"), KeyboardInterrupt(), RuntimeError("bug")],
    ids=["safety-stop", "robot-timeout", "ctrl-c", "bug"],
)
def test_every_exception_stops_the_wheels(boundary, failure):
    robot = StreamRobot(fail_at={30: failure} if not isinstance(failure, RobotTimeout) else {})
    if isinstance(failure, RobotTimeout):
        robot.frames = 30  # the stream ends: first a stall (wheels stopped), then lost
    with pytest.raises(type(failure)):
        Loop(robot, ScriptedLocalizer(localize_after=None), boundary, LoopConfig(lost_timeout=0.3)).run()
    assert robot.calls[-1] == ("stop",)
    drives = [c for c in robot.calls if c[0] == "drive"]
    assert drives, "the loop never drove"


def test_a_localizer_crash_stops_the_wheels(boundary):
    robot = StreamRobot()

    def boom(loc):
        if loc.steps == 10:
            raise ValueError("localizer bug")

    with pytest.raises(ValueError, match="localizer bug"):
        Loop(robot, ScriptedLocalizer(localize_after=None, on_step=boom), boundary).run()
    assert robot.calls[-1] == ("stop",)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT])
def test_termination_signals_raise_inside_the_loop_and_stop_the_wheels(boundary, signum):
    robot = StreamRobot()

    def send_signal(loc):
        if loc.steps == 5:
            os.kill(os.getpid(), signum)

    previous = signal.getsignal(signum)
    with raise_on_termination(), pytest.raises(Terminated) as raised:
        Loop(robot, ScriptedLocalizer(localize_after=None, on_step=send_signal), boundary).run()
    assert raised.value.signum == signum and raised.value.signal_name == signal.Signals(signum).name
    assert signal.getsignal(signum) is previous
    assert robot.calls[-1] == ("stop",)


def test_a_stall_stops_the_wheels_before_waiting_and_the_run_goes_on(boundary):
    robot = StreamRobot(fail_at={20: RobotTimeout("quiet")})
    result = Loop(robot, ScriptedLocalizer(localize_after=15), boundary, LoopConfig(stall_after=0.1)).run()
    assert result.localized and result.stats.stalls == 1
    stall = next(k for k, c in enumerate(robot.calls) if c == ("stop",))
    assert robot.calls[stall + 1] == ("next_sample", pytest.approx(2.0, abs=0.1))  # the rest of lost_timeout
    assert all(c[0] != "drive" for c in robot.calls[stall : stall + 2])


def test_the_drivers_own_timeout_reports_during_a_stall_do_not_end_the_run(boundary):
    robot = StreamRobot(fail_at={20: [RobotTimeout("quiet"), RobotTimeout("driver: no frame for 100 ms")]})
    result = Loop(robot, ScriptedLocalizer(localize_after=15), boundary).run()
    assert result.localized and result.stats.stalls == 1


@pytest.mark.parametrize(("pace", "expected_wait"), [(1.0, 0.2), (1 / 20, 0.02), (1 / 5, 0.04)])
def test_the_stall_watchdog_waits_the_same_robot_time_at_any_speed(boundary, pace, expected_wait):
    """0.2 robot seconds at the pace the robot streams (200 ms real time, 40 ms at speed 5), at least 20 ms."""
    robot = StreamRobot(pace=pace)
    Loop(robot, ScriptedLocalizer(localize_after=60), boundary).run()
    waits = [c[1] for c in robot.calls if c[0] == "next_sample"]
    assert waits[0] == pytest.approx(0.2)  # pace unknown yet: real time assumed
    assert waits[-1] == pytest.approx(expected_wait)


def test_a_lost_stream_never_drives_on(boundary):
    robot = StreamRobot(frames=40)
    with pytest.raises(RobotTimeout):
        Loop(robot, ScriptedLocalizer(localize_after=None), boundary, LoopConfig(lost_timeout=0.3)).run()
    last_sample = max(k for k, c in enumerate(robot.calls) if c[0] == "next_sample")
    assert all(c[0] != "drive" for c in robot.calls[last_sample - 1 :])
    assert ("stop",) in robot.calls[last_sample - 1 :]


def test_timeout_is_in_robot_seconds(boundary):
    robot, world = sim_robot(boundary)
    result = Loop(robot, ScriptedLocalizer(localize_after=None), boundary, LoopConfig(timeout=2.0)).run()
    assert result.reason == "timeout" and not result.localized
    assert result.last.robot_time == pytest.approx(2.0)  # the tick at t0 + 2.0 ends the run without a step
    assert world.command == (0.0, 0.0)


def test_remote_pause_resume_stop(boundary):
    robot = StreamRobot()
    remote = RemoteControl()
    seen_paused = []

    def script(loc):
        if loc.steps == 3:
            remote.handle({"command": "pause"})
        if loc.steps == 4:
            remote.handle("stop")

    def on_tick(record):
        seen_paused.append(record.phase)
        if record.phase == "paused" and seen_paused.count("paused") == 3:
            remote.handle({"command": "resume"})

    result = Loop(
        robot, ScriptedLocalizer(localize_after=None, on_step=script), boundary, remote=remote, on_tick=on_tick
    ).run()
    assert result.reason == "stopped"
    assert seen_paused == ["driving"] * 4 + ["paused"] * 3 + ["driving"]
    paused_ticks = [c for c in robot.calls if c[0] in ("drive", "stop")][4:7]
    assert paused_ticks == [("stop",)] * 3
    remote.handle({"command": "resume"})
    assert remote.stop_requested  # stop cannot be undone
    remote.handle({"command": "dance"})
    assert remote.rejected == 1


def test_pause_folds_the_paused_odometry_into_the_next_step(boundary):
    robot = StreamRobot()
    remote = RemoteControl()
    ticks = []

    def on_tick(record):
        ticks.append(record)
        if len(ticks) == 2:
            remote.handle("pause")
        if len(ticks) == 4:
            remote.handle("resume")

    localizer = ScriptedLocalizer(localize_after=4)
    Loop(robot, localizer, boundary, remote=remote, on_tick=on_tick).run()
    # Ticks close on frames 4, 7, 10, 14, 17, 20: two paused ticks, then one step over frames 7 -> 17.
    assert [d for d, _ in localizer.received][2] == wheel_increment(30, 50)


def test_state_particles_and_map_over_zenoh(boundary):
    endpoint = free_tcp_endpoint()
    with Bus("r9", make_config(listen=[endpoint])) as bus:
        viewer = zenoh.open(make_config(connect=[endpoint]))
        try:
            states, particles = [], []
            subs = [
                viewer.declare_subscriber("antnav/r9/state", lambda s: states.append(json.loads(s.payload.to_bytes()))),
                viewer.declare_subscriber("antnav/r9/particles", lambda s: particles.append(s.payload.to_bytes())),
            ]
            assert wait_until(lambda: bus.has_subscribers("particles"))
            robot, _ = sim_robot(boundary)
            loop = Loop(robot, ScriptedLocalizer(localize_after=40), boundary, LoopConfig(robot_id="r9"), bus=bus)
            alive_during, replies = [], []

            def query_while_running(record):
                # Pace the ticks a little (a real loop publishes at 20 Hz): an unpaced burst of 40 messages
                # may lose some to DROP congestion control on a busy machine, by design.
                time.sleep(0.002)
                if record.tick == 5:  # declarations need a moment to propagate: wait inside the tick
                    wait_until(lambda: list(viewer.liveliness().get("antnav/r9/**")))
                    alive_during.append(len(list(viewer.liveliness().get("antnav/r9/**"))))
                    wait_until(lambda: [r for r in viewer.get("antnav/r9/map") if r.ok])
                    replies.extend(r.ok.payload.to_bytes() for r in viewer.get("antnav/r9/map") if r.ok)

            loop.on_tick = query_while_running
            result = loop.run()
            assert result.stats.summary()["ticks"] == 40
            # DROP congestion control may drop messages on a busy machine (by design: a slow viewer never
            # slows the loop), so no count is exact: what arrives arrives in order, once, and the end arrives.
            assert wait_until(lambda: bool(states) and states[-1]["tick"] == 39)
            assert json.loads(replies[0]) == boundary.to_geojson()
            ticks = [s["tick"] for s in states]
            assert ticks == sorted(set(ticks)) and set(ticks) <= set(range(40))
            last = states[-1]
            assert last["localized"] and last["phase"] == "localized"
            assert set(last) >= {"robot_time", "phase", "pose", "cov", "odom_pose", "floor", "command", "frames_good"}
            assert 1 <= len(particles) <= 10  # at most 2 s of robot time at 5 Hz
            assert alive_during[-1] == 1  # present while the loop runs ...
            assert wait_until(lambda: not list(viewer.liveliness().get("antnav/r9/**")))  # ... and gone after it
            for sub in subs:
                sub.undeclare()
        finally:
            viewer.close()


def test_recorded_inputs_are_what_the_localizer_received(boundary, tmp_path):
    robot, _ = sim_robot(boundary)
    localizer = ScriptedLocalizer(localize_after=50)
    with Recorder(tmp_path / "run.mcap", {"seed": 0}, boundary) as rec:
        Loop(robot, localizer, boundary, recorder=rec, truth=lambda wall_time: (wall_time, robot.truth)).run()
    log = read_run(tmp_path / "run.mcap")
    inputs = log.topic("/antnav/input")
    assert [(tuple(m["odometry_delta"]), m["floor"]) for m in inputs] == localizer.received
    assert len(log.topic("/antnav/state")) == 50 and len(log.topic("/antnav/particles")) == 13
    assert len(log.topic("/antnav/truth")) == 13 and len(log.topic("/antnav/sensors")) == 50
    assert sum(len(m["robot_time"]) for m in log.topic("/antnav/sensors")) == 51  # every sample, batched per tick
    messages = [m.message for m in log.topic("/antnav/log")]
    assert messages[0].startswith("loop started") and messages[-1] == "loop ended: localized; wheels stopped"
    assert [m["phase"] for m in log.topic("/antnav/localizer")] == ["driving", "localized", "localized"]


def test_truth_not_yet_available_is_skipped_not_fatal(boundary, tmp_path):
    robot, _ = sim_robot(boundary)
    asked = []

    def truth(wall_time):  # a mock in another process: its first poses arrive after a while
        asked.append(wall_time)
        if len(asked) <= 5:
            raise LookupError("the mock has not reported its pose yet")
        return wall_time, robot.truth

    with Recorder(tmp_path / "run.mcap", {"seed": 0}, boundary) as rec:
        result = Loop(robot, ScriptedLocalizer(localize_after=50), boundary, recorder=rec, truth=truth).run()
    assert result.reason == "localized" and len(asked) == 13
    assert len(read_run(tmp_path / "run.mcap").topic("/antnav/truth")) == 13 - 5


def test_stats_report_jitter_compute_and_realtime_factor(boundary):
    robot, _ = sim_robot(boundary)
    result = Loop(robot, ScriptedLocalizer(localize_after=100), boundary).run()
    summary = result.stats.summary()
    assert summary["ticks"] == 100 and summary["overruns"] == 0 and summary["missed_ticks"] == 0
    assert summary["compute_ms_p50"] > 0 and summary["realtime_factor"] > 1  # the simulator is not real time
    # Jitter counts once the pace of 40 ticks is known: from the 40th tick on, against the tick before it.
    assert result.stats.jitter.count == 100 - PACE_WINDOW + 1
    assert 0 <= summary["jitter_ms_p50"] <= summary["jitter_ms_p99"] <= summary["jitter_ms_max"]


def test_stats_memory_does_not_grow_with_the_run(boundary):
    """Ten times the ticks take no more memory (a list per tick grew by MBs); quantiles stay within 1 %."""
    import tracemalloc

    stats = LoopStats()
    rng = np.random.default_rng(0)
    compute = rng.lognormal(np.log(2e-3), 0.5, 40_000)
    tracemalloc.start()
    try:
        for i, c in enumerate(compute):
            stats.add_tick(0.05 * i, 0.05 * i + c, 0.05 * i, c, c, 1.0)
            if i == 4_000:
                after_200_s = tracemalloc.get_traced_memory()[0]
        after_2000_s = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert after_2000_s - after_200_s < 64 * 1024 and stats.compute.count == 40_000
    assert stats.summary()["compute_ms_p99"] == pytest.approx(np.percentile(compute, 99) * 1e3, rel=0.02)
    assert stats.summary()["busy_ms_p50"] == pytest.approx(np.median(compute) * 1e3, rel=0.02)
    assert stats.busy.quantile(1.0) == compute.max()


def test_machine_timer_lateness_measures_the_floor_under_the_jitter():
    from antnav.evaluation.loop_bench import machine_timer_lateness

    with machine_timer_lateness() as report:
        time.sleep(0.5)
    p50, p99, worst = (report[f"machine_sleep_late_ms_{k}"] for k in ("p50", "p99", "max"))
    assert 0.0 <= p50 <= p99 <= worst < 500.0


def test_truth_tail_pairs_the_mock_truth_file_by_wall_time(tmp_path):
    import threading

    from antnav.cli.demo import TruthTrack
    from antnav.evaluation.loop_bench import _tail_truth

    path = tmp_path / "truth.jsonl"
    path.write_text('{"robot_time": 0.0, "x": 1.0, "y": 2.0, "theta": 0.0, "wall_time": 100.0}\n{"robot_time"')
    track, stop = TruthTrack(), threading.Event()
    tail = threading.Thread(target=_tail_truth, args=(path, track, stop, 0.01))
    tail.start()
    try:
        assert wait_until(lambda: track.window(0.0, 1.0))
        with open(path, "a") as f:  # the rest of a half-written line, then another
            f.write(': 0.05, "x": 1.5, "y": 2.0, "theta": 0.1, "wall_time": 100.1}\n')
        assert wait_until(lambda: len(track.window(0.0, 1.0)) == 2)
    finally:
        stop.set()
        tail.join()
    assert track.at(100.09)[0] == 0.05 and track.at(100.02)[0] == 0.0
    assert list(track.at(100.2)[1]) == [1.5, 2.0, 0.1]


def test_loop_bench_summary_counts_a_safety_stop_as_a_run_that_did_not_localize():
    from antnav.evaluation.loop_bench import summarize

    localized = {"localized": True, "pos_err": 0.05, "heading_err": 0.01, "overruns": 3, "wall_s": 30.0}
    localized |= {"jitter_ms_p99": 20.0}
    stopped = {"localized": False, "wall_s": 12.0, "safety_stop": "safety stop: the robot left Full mode"}
    summary = summarize([localized, stopped])
    assert (summary["runs"], summary["localized"], summary["false_confident"]) == (2, 1, 0)
    assert (summary["safety_stops"], summary["overruns_total"], summary["wall_s_max"]) == (1, 3, 30.0)


def test_loop_bench_keeps_the_log_and_truth_of_a_run_that_failed_and_the_log_replays(tmp_path):
    """A run stopped before it could localize (30 robot seconds) is a failure: its MCAP log and the mock's
    truth outlive the run's temporary folder, and the log reproduces its recorded estimates."""
    from antnav.cli.main import main
    from antnav.evaluation.loop_bench import bench_once, succeeded

    kept = tmp_path / "kept"
    run = bench_once("paper-map-1", 20.0, 3, 30.0, "localized", True, "process", keep_failed=kept)
    assert not run["localized"] and not succeeded(run)
    log, truth = kept / "paper-map-1-seed3-off.mcap", kept / "paper-map-1-seed3-off.truth.jsonl"
    assert run["kept"] == [str(log), str(truth)]
    lines = [json.loads(line) for line in truth.read_text().splitlines()]
    assert lines and lines[-1]["robot_time"] >= 25.0  # the whole run's truth, flushed when the mock stopped
    assert main(["replay", str(log)]) == 0  # exit 0: reproduced


def test_loop_bench_success_is_localized_within_the_bounds():
    from antnav.evaluation.loop_bench import succeeded

    assert succeeded({"localized": True, "pos_err": 0.05, "heading_err": 0.01})
    assert not succeeded({"localized": True, "pos_err": 0.5, "heading_err": 0.01})  # false-confident
    assert not succeeded({"localized": False, "pos_err": None, "heading_err": None})
    assert not succeeded({"localized": False, "wall_s": 3.0, "safety_stop": "safety stop: the robot left Full mode"})
