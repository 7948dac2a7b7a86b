"""serve_mock over a real pty, TCP and RFC 2217: streams, driving, ground truth, clean shutdown, time scaling,
and the cable's control lines on RFC 2217.

The client here speaks raw bytes typed from the OI specification; nothing from driver/ is used.
"""

from __future__ import annotations

import itertools
import json
import os
import time

import numpy as np
import pytest
import serial

from antnav.evaluation.dead_man_bench import wait_for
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


PORT_PREFIX = {"pty": "/dev/pts/", "tcp": "socket://127.0.0.1:", "rfc2217": "rfc2217://127.0.0.1:"}


@pytest.mark.parametrize("transport", ["pty", "tcp", "rfc2217"])
def test_stream_and_drive_direct_over_the_port(field, transport, tmp_path):
    truth_file = tmp_path / "truth.jsonl"
    with serve_mock(field, transport=transport, speed=10.0, seed=3, noise=0.0, truth_file=truth_file) as mock:
        assert mock.port.startswith(PORT_PREFIX[transport])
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


# -- RFC 2217: the cable's control lines and the client's rate ---------------------------------------------
def _rfc2217_client(url: str, **settings) -> serial.SerialBase:
    """A pyserial RFC 2217 client with RTS and DTR deasserted from the open on (pyserial asserts both)."""
    port = serial.serial_for_url(url, baudrate=115200, timeout=0.5, do_not_open=True, **settings)
    port.rts = port.dtr = False
    port.open()
    return port


@pytest.mark.parametrize(("wired", "line"), [("rts", "rts"), ("dtr", "dtr"), ("rts", "dtr"), (None, "rts")])
def test_the_wired_control_line_drives_brc_low_while_asserted(field, wired, line):
    with serve_mock(field, transport="rfc2217", speed=5.0, seed=1, brc_line=wired) as mock:
        port = _rfc2217_client(mock.port)
        try:
            assert not mock.oi.brc_low
            setattr(port, line, True)  # an FTDI's RTS#/DTR# output goes low: BRC low
            if wired == line:
                wait_for(lambda: mock.oi.brc_low, 2, "BRC low")
                setattr(port, line, False)
                wait_for(lambda: not mock.oi.brc_low, 2, "BRC high again")
                setattr(port, line, True)
                wait_for(lambda: mock.oi.brc_low, 2, "BRC low")
            else:
                wait_for(lambda: mock.control_lines.get(line), 2, f"the mock to see {line} asserted")
                assert not mock.oi.brc_low  # the cable does not wire that line to BRC
        finally:
            port.close()  # a closed port releases its lines
        wait_for(lambda: not mock.oi.brc_low and not any(mock.control_lines.values()), 2, "the lines released")


def test_a_pulse_on_the_wired_line_wakes_the_sleeping_robot(field):
    with serve_mock(field, transport="rfc2217", speed=5.0, seed=1, brc_line="rts") as mock:
        with mock.lock:
            mock.oi.feed(bytes([START]))
            mock.oi.asleep, mock.oi.mode = True, 0  # as after 5 minutes in Passive (tests/test_mock_power.py)
        port = _rfc2217_client(mock.port)
        try:
            port.write(bytes([START, SENSORS, 35]))
            assert port.read(1) == b""  # asleep: nothing heard
            port.rts = True
            port.rts = False
            wait_for(lambda: not mock.oi.asleep, 2, "the robot to wake")
            port.write(bytes([START, SENSORS, 35]))
            assert port.read(1) == bytes([1])
        finally:
            port.close()


def test_the_rate_a_client_sets_must_match_the_robots(field):
    with serve_mock(field, transport="rfc2217", speed=5.0, seed=1) as mock:
        port = _rfc2217_client(mock.port)
        try:
            port.write(bytes([START, SENSORS, 35]))
            assert port.read(1) == bytes([1])
            port.baudrate = 19200
            port.write(bytes([SENSORS, 35]))  # framing errors on the robot's side: dropped
            assert port.read(1) == b""
            port.write(bytes([129, 7]))  # not heard either: Baud needs the same rate
            port.baudrate = 115200
            port.write(bytes([129, 7]))  # Baud 19200
            wait_for(lambda: mock.baud == 19200, 2, "the robot to switch to 19200")
            port.baudrate = 19200
            port.write(bytes([SENSORS, 35]))
            assert port.read(1) == bytes([1]) and mock.baud == 19200
        finally:
            port.close()


def test_bytes_0xff_of_the_robot_survive_the_telnet_stream(field):
    """Encoder counts below zero are 0xFF.. on the wire; telnet doubles IAC (0xFF) and the client undoubles."""
    with serve_mock(field, transport="rfc2217", speed=10.0, seed=1, noise=0.0) as mock:
        port = _rfc2217_client(mock.port)
        try:
            port.write(bytes([START, STREAM, 2, 43, 44, FULL, DRIVE_DIRECT, 0xFF, 0x9C, 0xFF, 0x9C]))  # -100 mm/s
            frames = split_frames(read_frames(port, 0.5), 6)
        finally:
            port.close()
        lefts = [int.from_bytes(frame[3:5], "big", signed=True) for frame in frames]  # every checksum was right
        assert any(0xFF in frame for frame in frames) and lefts[-1] < 0
        assert all(b <= a <= 0 for a, b in itertools.pairwise(lefts))
