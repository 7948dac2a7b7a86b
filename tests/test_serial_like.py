"""The serial-like in-process backend: 15 ms frames, learned floor, command latency, stalls; deterministic."""

from __future__ import annotations

import math

import numpy as np
import pytest

from antnav.driver.interface import Robot, RobotTimeout
from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS
from antnav.evaluation.bench import LocalizationRun, localization_run
from antnav.firmware_mock.profiles import PAPER, world_profile
from antnav.firmware_mock.serial_like import SerialLikeRobot, backend_settings
from antnav.firmware_mock.world import build_world
from antnav.hil.loop import Loop, LoopConfig
from antnav.localization.boundary_map import load_map
from antnav.localization.wall_follower import Command

FRONT_RIGHT = CLIFF_SENSOR_POSITIONS["front-right"]


@pytest.fixture(scope="module")
def field():
    return load_map("paper-map-1")


def robot_at(field, pose=(3.0, 3.0, 0.0), seed=0, world=PAPER, **settings):
    """A serial-like robot; no late commands and no stalls unless asked for."""
    world_ = build_world(world, field, np.random.default_rng(seed), 0.1, np.array(pose))
    settings = {"late": 0, "stalls": 0, **settings}
    config = backend_settings("serial-like", [f"{k}={v}" for k, v in settings.items()])
    return SerialLikeRobot(world_, FRONT_RIGHT, np.random.default_rng(seed + 1), config)


def test_it_is_a_robot_streaming_every_15_ms_of_robot_time(field):
    robot = robot_at(field)
    assert isinstance(robot, Robot)
    times = [robot.next_sample().robot_time for _ in range(4)]
    assert times == pytest.approx([0.015, 0.03, 0.045, 0.06])


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_a_command_acts_latency_slots_after_its_sample(field, latency):
    # create2: the wheels take a command at once (the paper world holds it to its 50 ms noise grid)
    robot = robot_at(field, world=world_profile("create2"), latency=latency)
    robot.next_sample()
    robot.drive(0.2, 0.0)
    moving = []
    for _ in range(5):
        start = robot.world.pose.copy()
        robot.next_sample()
        moving.append(bool(np.any(robot.world.pose != start)))
    assert moving == [False] * latency + [True] * (5 - latency)


def test_late_commands_are_late_by_whole_slots_and_never_overtake(field):
    robot = robot_at(field, latency=1, late=0.5)
    effects = []
    for i in range(200):
        robot.next_sample()
        robot.drive(0.1 + 0.001 * i, 0.0)
        effects.append(robot._pending[-1][0])  # the slot the command acts in
    delays = np.array(effects) - np.arange(1, 201)
    assert delays.min() >= 2 and delays.max() > 3 and robot.late_commands > 50
    assert np.all(np.diff(effects) >= 0)  # in order, as bytes on a serial line


def test_a_stall_stops_the_stream_and_reports_once_and_robot_time_skips_nothing(field):
    robot = robot_at(field, stalls=30, stall_time=1.0, stall_stop=0.2)
    robot.drive(0.2, 0.0)
    times, timeouts = [], 0
    while len(times) < 2000:
        try:
            times.append(robot.next_sample().robot_time)
        except RobotTimeout:
            timeouts += 1
    assert robot.stalls >= 10 and timeouts >= 5 and timeouts <= robot.stalls
    assert np.diff(times) == pytest.approx(0.015)  # the driver counts frames: no gap in robot time
    assert robot.world.time > times[-1] + 3.0  # the world went on during the stalls


def test_the_loop_stops_the_wheels_at_a_stall(field):
    robot = robot_at(field, stalls=20, stall_time=1.0)

    class Driving:
        phase, localized, particles, weights = "driving", False, None, None

        def step(self, delta, floor):
            return Command(0.1, 0.0), None

        def state_dict(self):
            return {}

    stops_in_stalls = []
    drive_stop = robot.stop

    def stop():
        stops_in_stalls.append(robot._stalled(robot._slots * robot.period))
        drive_stop()

    robot.stop = stop
    result = Loop(robot, Driving(), field, LoopConfig(until="forever", timeout=30.0)).run()
    assert result.reason == "timeout" and result.stats.stalls >= 3
    # a stop for every reported stall, sent while the stream is silent, and the last one when the run ended
    assert stops_in_stalls.count(True) == result.stats.stalls and len(stops_in_stalls) == result.stats.stalls + 1


def test_the_learned_threshold_splits_the_cliff_signal_as_the_sensor_crosses_the_boundary(field):
    robot = robot_at(field, pose=(3.0, 0.6, -math.pi / 2), world=world_profile("create2"))
    robot.drive(0.1, 0.0)
    floors = [robot.next_sample().floor for _ in range(round(10.0 / 0.015))]
    assert all(floors[:100]) and not any(floors[-100:])
    assert robot.floor.threshold is not None and 900 < robot.floor.threshold < 2400


def test_binary_floor_reads_the_world_every_frame(field):
    robot = robot_at(field, floor="binary")
    assert robot.floor is None
    assert sum(robot.next_sample().floor for _ in range(1000)) > 900


def run(seed, **backend):
    spec = LocalizationRun(
        "paper-map-1",
        "antnav",
        0.1,
        seed,
        0,
        timeout=80.0,
        sensor_offset=FRONT_RIGHT,
        backend=backend_settings("serial-like", [f"{k}={v}" for k, v in backend.items()]),
        keep_trajectory=True,
        world=world_profile("create2"),
    )
    return localization_run(spec)


def test_a_serial_like_run_is_deterministic_for_a_seed():
    a, b, c = run(3, late=0.1, stalls=2), run(3, late=0.1, stalls=2), run(4, late=0.1, stalls=2)
    assert np.array_equal(a.trajectory["truth"], b.trajectory["truth"])
    assert a.trajectory["events"] == b.trajectory["events"] and a.robot_time == b.robot_time
    assert not np.array_equal(a.trajectory["truth"][-1], c.trajectory["truth"][-1])
    assert len(a.trajectory["truth"]) == pytest.approx(a.robot_time / 0.05, rel=0.05)  # a tick per 50 ms
