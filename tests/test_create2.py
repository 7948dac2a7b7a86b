"""The Create2 driver against the mock robot over a pseudo-terminal (and TCP), faults included.

Every scenario ends with the wheels stopped as the mock itself reports them: requested velocities
(packets 41/42) zero and the OI in Passive once the driver is closed.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
import tty

import pytest
import serial

from antnav.driver import create2 as create2_module
from antnav.driver.create2 import LOOP_PACKETS, Create2, SafetyConfig
from antnav.driver.errors import (
    LowBattery,
    PortBusy,
    PortClosed,
    PortNotFound,
    PortPermissionDenied,
    RobotModeError,
    RobotNotAnswering,
    StreamTooLarge,
    WrongBaud,
)
from antnav.driver.interface import Robot, RobotError, RobotTimeout, SafetyStop
from antnav.driver.oi.codec import drive_direct, encode_stream_frame, start, stream
from antnav.driver.oi.spec import PACKETS, OIMode
from antnav.driver.serial_session import RESYNC, SerialSession, _open_error
from antnav.firmware_mock.oi_robot import BatteryConfig, FirmwareConfig
from antnav.firmware_mock.server import serve_mock
from antnav.localization.boundary_map import load_map

SPEED = 2.0
START = (2.0, 2.0, 0.0)  # well inside paper-map-1: all four cliff sensors over the field


@pytest.fixture(scope="module")
def boundary():
    return load_map("paper-map-1")


def _mock(boundary, faults=None, transport="pty", **kwargs):
    return serve_mock(boundary, transport=transport, speed=SPEED, seed=3, start=START, faults=faults, **kwargs)


@contextlib.contextmanager
def _robot_on_mock(boundary, faults=None, transport="pty", safety=None, **kwargs):
    """A Create2 on a running mock; once the driver is closed, the mock must show the robot released."""
    with _mock(boundary, faults, transport, **kwargs) as mock:
        with Create2(mock.port, safety=safety) as robot:
            yield mock, robot
        _assert_released(mock)


def _wheels(mock) -> tuple[int, int]:
    """(left, right) velocities the mock robot was last asked for, mm/s (what packets 42/41 report)."""
    with mock.lock:
        return mock.oi.requested_left, mock.oi.requested_right


def _mode(mock) -> OIMode:
    with mock.lock:
        return OIMode(mock.oi.mode)


def _eventually(condition, limit=1.0) -> bool:
    """The mock applies a command when its thread next reads the pty: give it a moment."""
    deadline = time.monotonic() + limit
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def _stopped(mock) -> bool:
    return _eventually(lambda: _wheels(mock) == (0, 0))


def _assert_released(mock):
    """Wheels stopped, Passive, stream paused: as the (still running) mock reports it."""

    def released() -> bool:
        with mock.lock:
            return mock.oi.stream_paused and mock.oi.mode == OIMode.PASSIVE

    assert _eventually(released)
    assert _wheels(mock) == (0, 0)


def _next(robot):
    """The next sample, over a 100 ms hiccup of this laptop's scheduler if one trips the stream watchdog."""
    try:
        return robot.next_sample(1.0)
    except RobotTimeout:
        return robot.next_sample(1.0)


def _drive_until(robot, v, omega, done, limit=8.0):
    """Drive and read samples until ``done(sample)``; this laptop's scheduling hiccups may trip the 100 ms
    stream watchdog now and then, so a RobotTimeout here only costs a retry (the next drive resumes)."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        try:
            sample = robot.next_sample(0.5)
            robot.drive(v, omega)
        except RobotTimeout:
            continue
        if done(sample):
            return sample
    raise AssertionError("condition not reached")


# -- connect and drive ---------------------------------------------------------------------------------------


def test_connect_drive_and_release(boundary):
    with _robot_on_mock(boundary) as (mock, robot):
        assert isinstance(robot, Robot)
        assert _mode(mock) == OIMode.FULL
        with mock.lock:
            assert mock.oi.stream_ids == list(LOOP_PACKETS)
        assert robot.sensor_offset == (0.07, -0.14)
        first = _next(robot)
        assert first.floor is True and len(first.raw) == 52 and first.packets[35] == OIMode.FULL
        # v = 0.2 m/s, omega = 0.5 rad/s: right = 0.2 + 0.1175 * 0.5, left = 0.2 - 0.1175 * 0.5
        sample = _drive_until(robot, 0.2, 0.5, lambda s: (s.packets[42], s.packets[41]) == (141, 259))
        assert _wheels(mock) == (141, 259)
        later = _drive_until(robot, 0.2, 0.5, lambda s: s.robot_time >= sample.robot_time + 0.5)
        assert 0 < (later.right_counts - sample.right_counts) % 65536 < 700
        assert later.frames_good > sample.frames_good and later.raw[0] == 19
        assert later.robot_time == pytest.approx(round(later.robot_time / 0.015) * 0.015, abs=1e-12)


def test_clamping_keeps_the_curvature(boundary):
    with _robot_on_mock(boundary) as (_, robot):
        _drive_until(robot, 1.0, 0.0, lambda s: (s.packets[42], s.packets[41]) == (500, 500))
        # left 0.5 - 0.235 = 0.265, right 0.735 m/s: scaled by 0.5/0.735 -> 180, 500 (ratio kept)
        _drive_until(robot, 0.5, 2.0, lambda s: (s.packets[42], s.packets[41]) == (180, 500))
        _drive_until(robot, 0.0, -10.0, lambda s: (s.packets[42], s.packets[41]) == (500, -500))
        robot.stop()
        _drive_until(robot, 0.0, 0.0, lambda s: (s.packets[42], s.packets[41]) == (0, 0))


def test_tcp_transport(boundary):
    with _robot_on_mock(boundary, transport="tcp") as (mock, robot):
        assert mock.port.startswith("socket://")
        _drive_until(robot, 0.1, 0.0, lambda s: s.packets[41] == 100)


def test_drive_refuses_non_finite_input(boundary):
    with _robot_on_mock(boundary) as (_, robot):
        _drive_until(robot, 0.1, 0.0, lambda s: s.packets[41] == 100)
        with pytest.raises(ValueError, match="finite"):
            robot.drive(float("nan"), 0.0)
        _drive_until(robot, 0.0, 0.0, lambda s: s.packets[41] == 0)


# -- faults ----------------------------------------------------------------------------------------------------


def test_lost_stream_stops_the_wheels_and_recovers(boundary):
    # 3 s of robot time without a byte from the robot (1.5 s wall at speed 2): more than the recovery interval
    with _robot_on_mock(boundary, faults="stall=3s@1.5s") as (mock, robot):
        while True:
            try:
                sample = robot.next_sample(1.0)
                robot.drive(0.2, 0.0)
            except RobotTimeout:
                if mock.robot_time >= 1.5:
                    break
        assert _stopped(mock)  # by the 100 ms watchdog, although the robot is mute
        robot.drive(0.2, 0.0)  # refused while the stream is lost: the wheels stay stopped
        assert _stopped(mock)
        after = robot.next_sample(5.0)  # the stall ends: frames again, after Start/Full/Stream were re-sent
        assert after.robot_time > sample.robot_time
        assert robot.recoveries >= 1
        assert after.packets[35] in (OIMode.PASSIVE, OIMode.FULL)
        _drive_until(robot, 0.2, 0.0, lambda s: s.packets[41] == 200)  # driving works again


def test_mode_drop_is_a_safety_stop(boundary):
    with _robot_on_mock(boundary, faults="mode_drop@1s") as (mock, robot):
        with pytest.raises(SafetyStop, match=r"left Full mode on its own \(now Passive\)"):
            _drive_until(robot, 0.2, 0.0, lambda s: False)
        assert _stopped(mock)
        assert _mode(mock) == OIMode.PASSIVE
        with pytest.raises(SafetyStop):
            robot.drive(0.2, 0.0)  # latched
        assert _stopped(mock)


def test_wheel_drop_is_a_safety_stop(boundary):
    with _robot_on_mock(boundary, faults="wheel_drop@1s") as (mock, robot):
        with pytest.raises(SafetyStop, match=r"wheel drop \(right and left\)"):
            _drive_until(robot, 0.2, 0.0, lambda s: False)
        assert _stopped(mock)
        assert _mode(mock) == OIMode.FULL  # stopped, still under our control
        with pytest.raises(SafetyStop):
            robot.drive(0.2, 0.0)


def test_bump_stops_only_when_configured(boundary):
    with _robot_on_mock(boundary, faults="bump=0.5s@1s", safety=SafetyConfig(stop_on_bump=False)) as (mock, robot):
        bumped = _drive_until(robot, 0.1, 0.0, lambda s: s.packets[7] & 0x03 == 0x03)
        _drive_until(robot, 0.1, 0.0, lambda s: s.robot_time > bumped.robot_time + 0.1)
        assert _wheels(mock) == (100, 100)
    with _robot_on_mock(boundary, faults="bump=0.5s@1s") as (mock, robot):
        with pytest.raises(SafetyStop, match=r"bumper pressed \(right and left\)"):
            _drive_until(robot, 0.1, 0.0, lambda s: False)
        assert _stopped(mock)
        while _next(robot).packets[7]:  # the obstacle is gone after 0.5 s
            pass
        robot.rearm()
        _drive_until(robot, 0.1, 0.0, lambda s: s.packets[41] == 100)  # driving again after rearm


def test_low_battery_is_a_safety_stop(boundary):
    with _robot_on_mock(boundary, battery=BatteryConfig(initial_charge_mah=200.0)) as (mock, robot):
        with pytest.raises(LowBattery, match=r"battery low \(8 % of 2600 mAh\)"):  # a SafetyStop
            _drive_until(robot, 0.1, 0.0, lambda s: False)
        assert _stopped(mock)


def test_command_watchdog_stops_a_hung_loop(boundary):
    # A generous stream watchdog: a 100+ ms scheduling stall of a loaded machine would otherwise stop the
    # wheels first (rightly), and this test is about the command watchdog.
    safety = SafetyConfig(command_timeout=0.3, stream_timeout=1.0)
    with _robot_on_mock(boundary, safety=safety) as (mock, robot):
        _drive_until(robot, 0.1, 0.0, lambda s: s.packets[41] == 100)
        time.sleep(0.6)  # the loop "hangs": no drive() for longer than command_timeout
        assert _stopped(mock)
        assert robot.command_timeouts == 1


def test_reconnect_after_the_connection_drops(boundary):
    with _robot_on_mock(boundary, faults="disconnect@1s", transport="tcp") as (mock, robot):
        while True:  # until the disconnect (not a scheduling hiccup before it) is reported
            try:
                robot.next_sample(1.0)
            except RobotTimeout:
                if mock.robot_time >= 1.0:
                    break
        after = _drive_until(robot, 0.1, 0.0, lambda s: s.packets[41] == 100)
        assert after.packets[35] == OIMode.FULL


# -- signals ------------------------------------------------------------------------------------------------------

_CHILD = textwrap.dedent(
    """
    import sys
    from antnav.driver.create2 import Create2
    with Create2(sys.argv[1]) as robot:
        print("driving", flush=True)
        while True:
            try:
                robot.next_sample(1.0)
                robot.drive(0.2, 0.0)
            except RuntimeError:
                pass
    """
)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_and_ctrl_c_leave_the_robot_stopped_in_passive(boundary, signum):
    with _mock(boundary) as mock:
        child = subprocess.Popen(
            [sys.executable, "-c", _CHILD, mock.port], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        try:
            assert child.stdout.readline().strip() == "driving"
            deadline = time.monotonic() + 5.0
            while _wheels(mock) != (200, 200) and time.monotonic() < deadline:
                time.sleep(0.01)
            assert _wheels(mock) == (200, 200)
            child.send_signal(signum)
            child.wait(timeout=10)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
        _assert_released(mock)


# -- errors people meet ------------------------------------------------------------------------------------------


def test_missing_port():
    with pytest.raises(PortNotFound, match=r"serial port /dev/ttyUSB97 does not exist \(.*\); plug in"):
        Create2("/dev/ttyUSB97")


def test_busy_port(boundary):
    with _mock(boundary) as mock, Create2(mock.port), pytest.raises(PortBusy, match="is busy: another program"):
        Create2(mock.port)


def test_bad_url_and_refused_connection():
    with pytest.raises(RobotError, match="cannot use port 'nosuch://x'"):
        Create2("nosuch://x")
    with pytest.raises(PortClosed, match="connection refused"):
        Create2("socket://127.0.0.1:9")


def test_stream_that_does_not_fit_the_slot(boundary):
    """The stream runs at 115200 whatever rate the robot started at (19200 is switched): more than 172 bytes
    a frame is refused before the port is opened."""
    with pytest.raises(StreamTooLarge, match=r"needs 215 bytes per 15 ms frame but only 172 fit at 115200 baud"):
        Create2("/dev/null", baud=19200, extra_packets=(100, 101, 6))


def test_wrong_baud_is_named_and_its_advice_connects(boundary, monkeypatch):
    """A robot that powered on at 19200 (Clean held 10 s) and still streams from an earlier session: at 115200
    only garbage arrives, the error says --baud 19200, and with it the driver connects (switching the robot
    and the port to 115200 with the Baud command)."""
    monkeypatch.setattr(create2_module, "CONNECT_WAIT", 0.3)
    with _mock(boundary, firmware=FirmwareConfig(baud=19200)) as mock:
        earlier = serial.serial_for_url(mock.port, baudrate=19200)
        earlier.write(start() + stream([35]))  # a short stream: one that fits a 19200 slot
        assert _eventually(lambda: mock.oi.streaming)
        earlier.close()
        with pytest.raises(WrongBaud, match=r"only garbage: the robot runs at another baud rate \(try --baud 19200"):
            Create2(mock.port)  # what arrives at the wrong rate is noise
        with Create2(mock.port, baud=19200) as robot:
            assert mock.baud == 115200 and robot.session.baud == 115200
            assert _next(robot).packets[35] == OIMode.FULL
        _assert_released(mock)


class _FakePty:
    """A pseudo-terminal whose robot end the test plays: silent, or streaming frames in one fixed mode."""

    def __init__(self, mode: int | None) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.port = os.ttyname(self.slave)
        self.mode = mode
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        values = dict.fromkeys(PACKETS, 0) | {26: 2600, 25: 2400}
        streaming = False
        os.set_blocking(self.master, False)
        while not self._stop.wait(0.015):
            with contextlib.suppress(BlockingIOError):
                streaming = streaming or 148 in os.read(self.master, 4096)
            if streaming and self.mode is not None:
                os.write(self.master, encode_stream_frame(LOOP_PACKETS, values | {35: self.mode}))

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        os.close(self.master)
        os.close(self.slave)


def test_robot_not_answering(monkeypatch):
    monkeypatch.setattr(create2_module, "CONNECT_WAIT", 0.2)
    fake = _FakePty(mode=None)
    try:
        with pytest.raises(RobotNotAnswering, match=r"nothing received at 115200 baud; is it switched on"):
            Create2(fake.port)
    finally:
        fake.close()


def test_robot_stuck_in_passive(monkeypatch):
    monkeypatch.setattr(create2_module, "CONNECT_WAIT", 0.2)
    fake = _FakePty(mode=OIMode.PASSIVE)
    try:
        with pytest.raises(RobotModeError, match=r"stays in Passive mode after Full \(132\): take it off the dock"):
            Create2(fake.port)
    finally:
        fake.close()


@pytest.mark.parametrize(
    ("code", "kind", "message"),
    [
        (errno.EACCES, PortPermissionDenied, r"permission denied on /dev/ttyUSB0: add yourself to the dialout group"),
        (errno.EBUSY, PortBusy, r"serial port /dev/ttyUSB0 is busy"),
        (errno.ENOENT, PortNotFound, r"serial port /dev/ttyUSB0 does not exist"),
    ],
)
def test_open_errors_name_the_fix(code, kind, message):
    error = _open_error("/dev/ttyUSB0", serial.SerialException(code, "could not open port"))
    assert isinstance(error, kind) and isinstance(error, RobotError)
    assert re.match(message, str(error)) and "\n" not in str(error)


# -- the serial session alone (pyserial's loop:// echoes what is written) ---------------------------------------


class _Collect:
    def __init__(self) -> None:
        self.data = bytearray()
        self.times: list[float] = []
        self.idle = 0
        self.got = threading.Event()

    def on_bytes(self, data: bytes, wall_time: float) -> None:
        self.data += data
        self.times.append(wall_time)
        self.got.set()

    def on_idle(self, wall_time: float) -> None:
        self.idle += 1

    def on_disconnect(self, error: Exception) -> None: ...

    def on_reconnect(self) -> None: ...


def test_session_reads_in_a_thread_with_monotonic_times():
    handler = _Collect()
    session = SerialSession("loop://", 115200, handler)
    session.start()
    try:
        before = time.monotonic()
        session.write(drive_direct(left=100, right=-100))
        assert _eventually(lambda: len(handler.data) == 5)
        assert bytes(handler.data) == bytes([145, 0xFF, 0x9C, 0x00, 0x64])
        assert all(before <= t <= time.monotonic() for t in handler.times)
        assert _eventually(lambda: handler.idle > 3)  # the reader wakes up even when nothing arrives
        assert session.bytes_sent == 5 and session.bytes_received == 5
    finally:
        session.close()


def test_after_an_interrupted_write_the_next_command_completes_any_pending_one_first():
    handler = _Collect()
    session = SerialSession("loop://", 115200, handler)
    session.start()
    try:
        session.desynchronised = True  # as after Ctrl-C in the middle of a write
        session.write(start())
        assert _eventually(lambda: len(handler.data) == 36)
        assert bytes(handler.data) == RESYNC + bytes([128]) and bytes(35) == RESYNC
        assert not session.desynchronised
    finally:
        session.close()


def test_can_floor_sensor_through_the_driver(boundary):
    from antnav.firmware_mock.sensors import CanLineSensorConfig

    channel = f"antnav-create2-{os.getpid()}"
    can_config = CanLineSensorConfig(channel=channel, noise_factor=0.0)
    spec = f"can:channel={channel}:interface=virtual:id=0x120"
    with _mock(boundary, can=can_config) as mock:
        with Create2(mock.port, floor=spec) as robot:
            assert robot.sensor_offset == (0.3, 0.0)
            assert robot.packet_ids == LOOP_PACKETS  # nothing extra to stream for an external sensor
            samples = [_next(robot) for _ in range(20)]
            assert all(s.floor is True for s in samples)  # 0.3 m ahead of (2, 2): over the field
        _assert_released(mock)


def test_drive_commands_skip_tcdrain_but_stops_drain(boundary):
    """tcdrain on every tick cost ~0.4 ms at speed 20; a stop must still have left the laptop on return."""
    with _robot_on_mock(boundary) as (_, robot):
        port = robot.session._port
        drains = []
        original = port.flush
        port.flush = lambda: (drains.append(True), original())
        robot.drive(0.1, 0.0)
        assert drains == []
        robot.stop()
        assert drains == [True]
