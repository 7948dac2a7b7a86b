"""serve_mock over a real pty and TCP socket: streams, driving, ground truth, clean shutdown, time scaling.

The client here speaks raw bytes typed from the OI specification; nothing from driver/ is used.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest
import serial

from antnav.firmware_mock.server import serve_mock
from antnav.localization.boundary_map import load_map

START, FULL, DRIVE_DIRECT, STREAM, SENSORS, PAUSE_RESUME = 128, 132, 145, 148, 142, 150


@pytest.fixture(scope="module")
def field():
    return load_map("paper-map-1")


def read_frames(port: serial.Serial, seconds: float) -> bytes:
    deadline = time.monotonic() + seconds
    data = bytearray()
    while time.monotonic() < deadline:
        data += port.read(max(1, port.in_waiting))
    return bytes(data)


def split_frames(data: bytes, n: int) -> list[bytes]:
    """Frames of a stream whose n-bytes is ``n``: [19][n][...n bytes...][checksum], checked."""
    start = data.index(bytes([19, n]))
    frames = []
    while start + n + 3 <= len(data):
        frame = data[start : start + n + 3]
        assert frame[0] == 19 and frame[1] == n
        assert sum(frame) % 256 == 0
        frames.append(frame)
        start += n + 3
    return frames


@pytest.mark.parametrize("transport", ["pty", "tcp"])
def test_stream_and_drive_direct_over_the_port(field, transport, tmp_path):
    truth_file = tmp_path / "truth.jsonl"
    with serve_mock(field, transport=transport, speed=10.0, seed=3, noise=0.0, truth_file=truth_file) as mock:
        assert mock.port.startswith("/dev/pts/" if transport == "pty" else "socket://127.0.0.1:")
        with serial.serial_for_url(mock.port, baudrate=115200, timeout=0.05) as port:
            # right wheel 100 mm/s, left wheel 100 mm/s; stream mode (35) and requested right/left (41, 42)
            port.write(bytes([START, FULL, DRIVE_DIRECT, 0, 100, 0, 100, STREAM, 3, 35, 41, 42]))
            frames = split_frames(read_frames(port, 0.5), 8)
    t_end, pose = mock.truth()  # after stop: the last truth the file got too
    assert len(frames) > 10
    # [19][8][35][3][41][0 100][42][0 100][checksum]
    assert frames[-1][:-1] == bytes([19, 8, 35, 3, 41, 0, 100, 42, 0, 100])
    lines = [json.loads(line) for line in truth_file.read_text().splitlines()]
    assert [line["robot_time"] for line in lines[:3]] == [0.0, 0.05, 0.1]
    assert lines[-1]["robot_time"] == pytest.approx(t_end)
    assert np.hypot(lines[-1]["x"] - lines[0]["x"], lines[-1]["y"] - lines[0]["y"]) > 0.01
    assert pose.shape == (3,)


def open_fds() -> set[str]:
    return set(os.listdir("/proc/self/fd"))


def test_stop_closes_port_and_joins_thread(field, tmp_path):
    before = open_fds()
    with serve_mock(field, seed=1, truth_file=tmp_path / "t.jsonl") as mock:
        assert mock.running and len(open_fds() - before) >= 3  # master, slave, truth file
    assert not mock.running
    assert open_fds() <= before
    with serve_mock(field, transport="tcp", seed=1) as mock:
        pass
    assert not mock.running and open_fds() <= before


def test_client_can_close_and_reopen_the_pty(field):
    with serve_mock(field, speed=5.0, seed=1) as mock:
        with serial.serial_for_url(mock.port, baudrate=115200, timeout=1.0) as port:
            port.write(bytes([START, SENSORS, 35]))
            assert port.read(1) == bytes([1])
        with serial.serial_for_url(mock.port, baudrate=115200, timeout=1.0) as port:
            port.write(bytes([FULL, SENSORS, 35]))  # the robot kept its state: Start is not needed again
            assert port.read(1) == bytes([3])


def test_a_client_that_stops_reading_never_blocks_the_robot(field):
    with (
        serve_mock(field, speed=20.0, seed=1) as mock,
        serial.serial_for_url(mock.port, baudrate=115200, timeout=1.0) as port,
    ):
        port.write(bytes([START, STREAM, 2, 100, 6]))  # 137-byte frames, never read
        t0, wall0 = mock.robot_time, time.monotonic()
        while mock.dropped_bytes == 0 and time.monotonic() - wall0 < 10.0:
            time.sleep(0.05)
        assert mock.dropped_bytes > 0
        time.sleep(0.2)
        assert mock.robot_time - t0 > 2.0  # robot time went on (speed 20)
        port.write(bytes([PAUSE_RESUME, 0]))
        read_frames(port, 0.2)  # what was still buffered
        port.write(bytes([SENSORS, 35]))
        assert port.read(1) == bytes([1])  # still answering
