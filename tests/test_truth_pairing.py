"""Pairing a sample with the mock's truth of its own moment: by the serial driver's stream time, exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from antnav.cli.demo import TruthTrack
from antnav.driver.oi import codec
from antnav.driver.oi.stream import StreamParser
from antnav.firmware_mock.server import build_session
from antnav.localization.boundary_map import load_map

IDS = (7, 30, 43, 44)


@pytest.mark.parametrize("faults", [None, "stall=0.5s@2s"])
def test_the_stream_time_of_a_truth_is_the_drivers_robot_time_of_that_moment(faults):
    session = build_session(load_map("paper-map-1"), seed=1, start=(3.0, 3.0, 0.0), faults=faults)
    world = session.robot.world
    truths: dict[float, np.ndarray] = {}
    session.robot.add_observer(0.05, lambda t: truths.setdefault(session.stream_time(t), world.pose.copy()))
    for _ in range(20):
        session.slot()  # the robot runs a while before the driver starts the stream
    assert all(stream_time is None for stream_time in truths)
    session.receive(codec.start() + codec.full() + codec.stream(IDS) + codec.drive_direct(left=150, right=250))
    parser, frames = StreamParser(IDS), {}
    for _ in range(400):
        out = session.slot()
        for frame in parser.feed(out.data):
            frames[round(frame.slot * 0.015, 6)] = world.pose.copy()  # the driver's clock (driver.create2)
    stamped = {round(t, 6): pose for t, pose in truths.items() if t is not None}
    common = sorted(set(stamped) & set(frames))  # 15 ms frames meet the 50 ms truth grid every 150 ms
    assert len(common) >= 30
    for t in common:
        assert np.array_equal(stamped[t], frames[t])
    if faults:  # the stall lost no driver time: pairs after it are still exact
        assert session.faults.counts["stall"] > 0 and common[-1] > 3.0


def test_the_track_interpolates_between_truths_by_stream_time_and_falls_back_to_wall_time():
    track = TruthTrack()
    track.add(10.0, np.array([0.0, 0.0, math.pi - 0.05]), 100.0, None)  # before the stream started
    track.add(10.05, np.array([1.0, 2.0, math.pi - 0.05]), 100.05, 1.0)
    track.add(10.10, np.array([2.0, 2.0, -math.pi + 0.05]), 100.10, 1.05)
    robot_time, pose = track.at_stream_time(1.02)
    assert robot_time == pytest.approx(10.07)
    assert pose[:2] == pytest.approx([1.4, 2.0])
    assert pose[2] == pytest.approx(math.pi - 0.01)  # across the wrap, not through zero
    assert track.at_stream_time(1.05)[0] == 10.10
    with pytest.raises(LookupError):
        track.at_stream_time(1.2)
    assert track.of(0.5, 100.01)[0] == 10.0  # no stream time there: the truth nearest in wall time
