"""Conformance of the mock robot with the Create 2 OI specification, checked over its pty with raw bytes.

The client and the tables below are typed from the specification text (iRobot Create 2 OI Spec, 2016)
and use nothing from driver/: a client written only to the spec must work against the mock.
"""

from __future__ import annotations

import math
import time

import pytest
import serial

from antnav.firmware_mock.server import serve_mock
from antnav.localization.boundary_map import load_map

# Opcodes (spec p.8-22).
RESET, START, BAUD, SAFE, FULL, DRIVE, SENSORS, DRIVE_DIRECT, STREAM, QUERY_LIST, PAUSE_RESUME, STOP = (
    7,
    128,
    129,
    131,
    132,
    137,
    142,
    145,
    148,
    149,
    150,
    173,
)
OFF, PASSIVE, SAFE_MODE, FULL_MODE = 0, 1, 2, 3  # packet 35

# Data bytes of every single packet 7-58 (spec p.23-32; 32 is 1 byte and 33 is 2).
PACKET_SIZES = {pid: 1 for pid in range(7, 59)}
for pid in (19, 20, 22, 23, 25, 26, 27, 28, 29, 30, 31, 33, 39, 40, 41, 42, 43, 44, 46, 47, 48, 49, 50, 51):
    PACKET_SIZES[pid] = 2
for pid in (54, 55, 56, 57):
    PACKET_SIZES[pid] = 2
# Group packet sizes (spec p.37).
GROUP_SIZES = {0: 26, 1: 10, 2: 6, 3: 10, 4: 14, 5: 12, 6: 52, 100: 80, 101: 28, 106: 12, 107: 9}
SIGNED = {19, 20, 23, 24, 39, 40, 41, 42, 43, 44, 54, 55, 56, 57}


def s16(data: bytes) -> int:
    return int.from_bytes(data, "big", signed=True)


class SpecClient:
    """The smallest client the spec allows: write bytes, read bytes, find [19][n]...[checksum] frames."""

    def __init__(self, url: str) -> None:
        self.port = serial.serial_for_url(url, baudrate=115200, timeout=1.0)

    def close(self) -> None:
        self.port.close()

    def send(self, *data: int) -> None:
        self.port.write(bytes(data))

    def read_for(self, seconds: float) -> bytes:
        deadline = time.monotonic() + seconds
        data = bytearray()
        self.port.timeout = 0.01
        while time.monotonic() < deadline:
            data += self.port.read(max(1, self.port.in_waiting))
        self.port.timeout = 1.0
        return bytes(data)

    def exactly(self, size: int) -> bytes:
        """Read ``size`` bytes, then make sure nothing else follows."""
        data = self.port.read(size)
        assert len(data) == size, f"expected {size} bytes, got {len(data)}"
        assert self.read_for(0.03) == b"", "the robot sent more than the packet"
        return data

    def query(self, packet_id: int, size: int) -> bytes:
        self.send(SENSORS, packet_id)
        return self.exactly(size)

    def mode(self) -> int:
        return self.query(35, 1)[0]

    def read_until(self, done, timeout: float = 10.0) -> bytes:
        """Read until ``done(data)`` holds (robot time is not wall time: never assume how fast it runs)."""
        deadline = time.monotonic() + timeout
        data = bytearray()
        self.port.timeout = 0.01
        while not done(bytes(data)) and time.monotonic() < deadline:
            data += self.port.read(max(1, self.port.in_waiting))
        self.port.timeout = 1.0
        return bytes(data)

    def drain(self, quiet: float = 0.05, timeout: float = 5.0) -> None:
        """Read until the robot has been silent for ``quiet`` seconds."""
        deadline = time.monotonic() + timeout
        while self.read_for(quiet) and time.monotonic() < deadline:
            pass

    def frames_with(self, n: int, count: int) -> list[bytes]:
        """Read until ``count`` frames whose n-bytes is ``n`` arrived; those frames."""
        data = self.read_until(lambda d: len([f for f in find_frames(d) if f[1] == n]) >= count)
        return [f for f in find_frames(data) if f[1] == n]


def wait_robot_time(mock, seconds: float, timeout: float = 20.0) -> None:
    """Wait until ``seconds`` more of robot time have passed."""
    target, deadline = mock.robot_time + seconds, time.monotonic() + timeout
    while mock.robot_time < target and time.monotonic() < deadline:
        time.sleep(0.005)


def find_frames(data: bytes) -> list[bytes]:
    frames, i = [], 0
    while i + 2 < len(data):
        n = data[i + 1]
        if data[i] == 19 and i + n + 3 <= len(data) and sum(data[i : i + n + 3]) % 256 == 0:
            frames.append(data[i : i + n + 3])
            i += n + 3
        else:
            i += 1
    return frames


def parse_frame(frame: bytes, sizes: dict[int, int]) -> dict[int, bytes]:
    """Split a frame body into {id: data} using the spec's sizes; fails when an id is not where it must be."""
    body, out, pos = frame[2:-1], {}, 0
    while pos < len(body):
        pid = body[pos]
        assert pid in sizes, f"unexpected id {pid} at {pos}"
        out[pid] = body[pos + 1 : pos + 1 + sizes[pid]]
        pos += 1 + sizes[pid]
    assert pos == len(body)
    return out


ALL_SIZES = {**PACKET_SIZES, **GROUP_SIZES}


@pytest.fixture(scope="module")
def field():
    return load_map("paper-map-1")


@pytest.fixture()
def mock(field):
    """A mock in Off mode (power-on) far from the boundary."""
    with serve_mock(field, speed=5.0, noise=0.0, seed=5, start=(3.0, 3.0, 0.0)) as handle:
        yield handle


@pytest.fixture()
def client(mock):
    """A spec client on the mock's pty."""
    spec_client = SpecClient(mock.port)
    yield spec_client
    spec_client.close()


# -- modes -----------------------------------------------------------------------------------------------
def test_off_listens_only_for_start(client):
    # In Off, Sensors, Stream, Safe and the start of a Drive must all be ignored.
    client.send(SENSORS, 35, STREAM, 1, 35, SAFE, DRIVE)
    assert client.read_for(0.1) == b""
    # Had the Drive opcode been taken, Start would be swallowed as its data and Sensors would not answer.
    client.send(START)
    assert client.mode() == PASSIVE


def test_passive_ignores_drive_silently(client):
    client.send(START, DRIVE, 0, 200, 0x80, 0x00, DRIVE_DIRECT, 0, 100, 0, 100)
    assert client.read_for(0.05) == b""
    assert client.query(39, 2) == b"\x00\x00"
    assert client.query(41, 2) == b"\x00\x00"
    before = client.query(43, 2)
    time.sleep(0.1)
    assert client.query(43, 2) == before
    assert client.mode() == PASSIVE


def test_mode_commands_and_packet_35(client):
    client.send(START)
    assert client.mode() == PASSIVE
    client.send(SAFE)
    assert client.mode() == SAFE_MODE
    client.send(FULL)
    assert client.mode() == FULL_MODE
    client.send(130)  # Control: identical to Safe
    assert client.mode() == SAFE_MODE
    client.send(START)
    assert client.mode() == PASSIVE


def drive_for(client, mock, robot_seconds, ids=(35, 9, 10, 11, 12, 39)):
    client.send(STREAM, len(ids), *ids)
    target = mock.robot_time + robot_seconds
    frames = find_frames(client.read_until(lambda _: mock.robot_time >= target, timeout=30.0))
    sizes = {i: PACKET_SIZES[i] for i in ids}
    return [parse_frame(f, sizes) for f in frames if f[1] == sum(1 + sizes[i] for i in ids)]


def cliff_bits(frame: dict[int, bytes]) -> int:
    return sum(frame[i][0] for i in (9, 10, 11, 12))


def test_safe_reverts_to_passive_on_cliff_while_moving_forward(field):
    # Facing the edge y = 0 from 0.5 m: the front cliff sensors (0.15 m ahead) cross it after ~1.75 s.
    with serve_mock(field, speed=5.0, noise=0.0, seed=1, start=(2.0, 0.5, -math.pi / 2)) as mock:
        client = SpecClient(mock.port)
        client.send(START, SAFE, DRIVE, 0, 200, 0x80, 0x00)
        frames = drive_for(client, mock, 4.0)
        _, pose = mock.truth()
        wait_robot_time(mock, 0.5)
        _, later = mock.truth()
        client.close()
    modes = [f[35][0] for f in frames]
    assert modes[0] == SAFE_MODE and modes[-1] == PASSIVE
    first_passive = modes.index(PASSIVE)
    assert cliff_bits(frames[first_passive]) > 0  # the cliff is what stopped it
    assert all(cliff_bits(f) == 0 for f in frames[: first_passive - 1])
    assert s16(frames[-1][39]) == 0  # motors stopped
    assert later[1] == pytest.approx(pose[1], abs=0.01)  # and the robot stands
    assert 0.05 < pose[1] < 0.2


def test_safe_ignores_cliff_while_reversing_straight(field):
    with serve_mock(field, speed=5.0, noise=0.0, seed=1, start=(2.0, 0.5, math.pi / 2)) as mock:
        client = SpecClient(mock.port)
        client.send(START, SAFE, DRIVE, 0xFF, 0x38, 0x80, 0x00)  # -200 mm/s straight
        frames = drive_for(client, mock, 5.0)
        client.close()
    assert any(cliff_bits(f) == 4 for f in frames)  # every cliff sensor is off the field
    assert all(f[35][0] == SAFE_MODE for f in frames)


def test_full_ignores_cliffs(field):
    with serve_mock(field, speed=5.0, noise=0.0, seed=1, start=(2.0, 0.5, -math.pi / 2)) as mock:
        client = SpecClient(mock.port)
        client.send(START, FULL, DRIVE, 0, 200, 0x80, 0x00)
        frames = drive_for(client, mock, 4.0)
        _, pose = mock.truth()
        client.close()
    assert any(cliff_bits(f) == 4 for f in frames)
    assert all(f[35][0] == FULL_MODE for f in frames)
    assert s16(frames[-1][39]) == 200
    assert pose[1] < 0.0  # drove on across the edge


def test_safe_reverts_to_passive_on_wheel_drop(field):
    with serve_mock(field, speed=5.0, noise=0.0, seed=1, start=(3.0, 3.0, 0.0), faults="wheel_drop@0.6s") as mock:
        client = SpecClient(mock.port)
        client.send(START, SAFE, DRIVE_DIRECT, 0, 100, 0, 100)
        client.send(STREAM, 2, 35, 7)
        data = client.read_until(lambda _: mock.robot_time >= 1.2, timeout=30.0)
        frames = [parse_frame(f, PACKET_SIZES) for f in find_frames(data) if f[1] == 4]
        client.close()
    assert frames[0][35][0] == SAFE_MODE and frames[0][7][0] == 0
    assert frames[-1][35][0] == PASSIVE and frames[-1][7][0] & 0b1100 == 0b1100
    first_drop = next(i for i, f in enumerate(frames) if f[7][0])
    assert frames[first_drop][35][0] == PASSIVE  # reverted in the same slot the drop was seen


def test_full_keeps_driving_on_wheel_drop(field):
    with serve_mock(field, speed=5.0, noise=0.0, seed=1, start=(3.0, 3.0, 0.0), faults="wheel_drop@0.1s") as mock:
        client = SpecClient(mock.port)
        client.send(START, FULL, DRIVE_DIRECT, 0, 100, 0, 100)
        wait_robot_time(mock, 0.3)
        assert client.query(7, 1)[0] & 0b1100 == 0b1100
        assert client.mode() == FULL_MODE
        assert s16(client.query(41, 2)) == 100
        client.close()


def test_stop_ends_streams_and_goes_off(client):
    client.send(START, STREAM, 1, 35)
    assert len(client.frames_with(2, 3)) >= 3  # the stream runs (one read may bring more than three frames)
    client.send(STOP)
    client.drain(quiet=0.3)  # longer than this VM's worst scheduling stalls (~160 ms): Stop has been read
    assert client.read_for(0.1) == b""  # no stream
    client.send(SENSORS, 35)
    assert client.read_for(0.05) == b""  # Off: deaf to everything but Start
    client.send(START)
    assert client.mode() == PASSIVE
    assert client.read_for(0.1) == b""  # the stream list is gone


def test_reset_prints_banner_and_goes_off(client):
    client.send(START, FULL)
    assert client.mode() == FULL_MODE
    client.send(RESET)
    banner = client.read_for(0.1)
    text = banner.decode("ascii")
    assert "r3_robot/tags/release-" in text
    client.send(SENSORS, 35)
    assert client.read_for(0.05) == b""
    client.send(START)
    assert client.mode() == PASSIVE


# -- commands with data ----------------------------------------------------------------------------------
def test_unfinished_command_swallows_following_bytes(client):
    client.send(START, FULL)
    # Drive with only 2 of its 4 data bytes; the next Start and 0 complete it: radius 0x8000 = straight.
    client.send(DRIVE, 0, 100)
    client.send(START)
    client.send(0)
    assert client.mode() == FULL_MODE  # the Start was data, not a mode change
    assert s16(client.query(39, 2)) == 100
    assert s16(client.query(40, 2)) == -32768


def test_unfinished_sensors_request_takes_next_byte_as_its_id(client):
    client.send(START, SENSORS)
    client.send(35)  # arrives later, still the packet id
    assert client.exactly(1) == bytes([PASSIVE])


def test_requested_velocities_are_signed_and_echo_the_last_command(client):
    client.send(START, FULL, DRIVE, 255, 56, 1, 244)  # spec example: -200 mm/s, radius 500 mm
    assert client.query(39, 2) == b"\xff\x38"
    assert client.query(40, 2) == b"\x01\xf4"
    client.send(DRIVE_DIRECT, 0xFF, 0x9C, 0x00, 0xFA)  # right -100, left +250
    assert s16(client.query(41, 2)) == -100
    assert s16(client.query(42, 2)) == 250
    client.send(DRIVE, 0xFE, 0x0C, 0x80, 0x00)  # -500: limit of the range
    assert s16(client.query(39, 2)) == -500


def test_encoders_count_the_commanded_direction(mock, client):
    client.send(START, FULL)
    left0, right0 = s16(client.query(43, 2)), s16(client.query(44, 2))
    client.send(DRIVE, 0, 200, 0, 1)  # turn in place counter-clockwise: left back, right forward
    wait_robot_time(mock, 1.0)
    client.send(DRIVE, 0, 0, 0, 0)
    left1, right1 = s16(client.query(43, 2)), s16(client.query(44, 2))
    d_left, d_right = (left1 - left0 + 32768) % 65536 - 32768, (right1 - right0 + 32768) % 65536 - 32768
    assert d_left < -10 and d_right > 10
    assert d_left == pytest.approx(-d_right, abs=2)


def test_query_every_packet_and_group_has_its_size(client):
    client.send(START)
    for pid, size in ALL_SIZES.items():
        assert len(client.query(pid, size)) == size, pid


def test_query_list_returns_packets_in_order(client):
    client.send(START, FULL, DRIVE_DIRECT, 0xFF, 0x9C, 0x00, 0xFA)
    client.send(QUERY_LIST, 4, 42, 35, 41, 7)  # spec: returned in the order asked, no ids, no checksum
    data = client.exactly(2 + 1 + 2 + 1)
    assert s16(data[0:2]) == 250 and data[2] == FULL_MODE and s16(data[3:5]) == -100 and data[5] == 0


def test_undefined_group_ids_are_ignored(client):
    client.send(START)
    for pid in (102, 103, 104, 105, 59, 99, 108, 255):
        client.send(SENSORS, pid)
        assert client.read_for(0.03) == b"", pid
    client.send(QUERY_LIST, 3, 102, 35, 105)
    assert client.exactly(1) == bytes([PASSIVE])


def test_stream_frames_of_every_packet_and_group(client):
    client.send(START)
    # Stream lists that fit a 15 ms slot at 115200 baud (172 bytes, spec p.22).
    singles = list(PACKET_SIZES)
    lists = [singles[:26], singles[26:], *[[g] for g in GROUP_SIZES]]
    for ids in lists:
        n = sum(1 + ALL_SIZES[i] for i in ids)
        assert n + 3 <= 172
        client.send(STREAM, len(ids), *ids)
        frames = client.frames_with(n, 2)
        assert len(frames) >= 2, ids
        for frame in frames:
            assert sum(frame) & 0xFF == 0  # checksum: all bytes sum to 0 mod 256
            assert list(parse_frame(frame, ALL_SIZES)) == ids


def test_stream_value_follows_the_spec_example_layout(client):
    client.send(START, STREAM, 2, 29, 13)  # spec p.22 example request
    frame = client.frames_with(5, 1)[-1]
    assert frame[:3] == bytes([19, 5, 29]) and frame[5] == 13 and frame[6] == 0
    assert 0 <= int.from_bytes(frame[3:5], "big") <= 4095  # cliff front left signal


def test_pause_and_resume_keep_the_list(client):
    client.send(START, STREAM, 1, 35)
    assert client.frames_with(2, 1)
    client.send(PAUSE_RESUME, 0)
    client.drain()
    assert client.read_for(0.1) == b""
    client.send(PAUSE_RESUME, 1)
    frames = client.frames_with(2, 3)
    assert frames and all(f == bytes([19, 2, 35, PASSIVE, (-(19 + 2 + 35 + PASSIVE)) & 0xFF]) for f in frames)


def test_signed_packets_decode_in_range(client):
    client.send(START)
    data = client.query(100, 80)
    pos = 0
    for pid in range(7, 59):
        size = PACKET_SIZES[pid]
        value = int.from_bytes(data[pos : pos + size], "big", signed=pid in SIGNED)
        pos += size
        if pid == 23:
            assert value < 0  # discharging: current flows out of the battery
        if pid == 35:
            assert value == PASSIVE
        if pid in (28, 29, 30, 31):
            assert 1500 < value <= 4095  # over the bright field, no cliff
        if pid in (9, 10, 11, 12):
            assert value == 0


def test_baud_change_takes_effect(mock, client):
    client.send(START)
    client.send(BAUD, 7)  # 19200
    time.sleep(0.1)  # spec: wait 100 ms before using the new rate
    assert mock.baud == 19200
    client.send(SENSORS, 35)  # still at 115200: the robot cannot read it
    assert client.read_for(0.05) == b""
    client.port.baudrate = 19200
    assert client.mode() == PASSIVE
    client.send(STREAM, 1, 35)
    assert client.frames_with(2, 1)
    client.port.baudrate = 115200  # now the robot's frames arrive as garbage
    client.port.reset_input_buffer()
    garbled = client.read_until(lambda d: len(d) > 100)
    assert garbled and bytes([19, 2, 35, PASSIVE]) not in garbled
