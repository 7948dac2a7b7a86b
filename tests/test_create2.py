"""The Create2 driver against the mock robot over a pseudo-terminal (and TCP, RFC 2217), faults included, and
the first day's robot: on its charger, asleep, at 19200, docking, with a speed cap, read-only (antnav status).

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
from antnav.driver.brc import KeepAwake, brc_problem
from antnav.driver.create2 import LOOP_PACKETS, Create2, SafetyConfig
from antnav.driver.errors import (
    ChargerConnected,
    LowBattery,
    PortBusy,
    PortClosed,
    PortNotFound,
    PortPermissionDenied,
    RobotCharging,
    RobotModeError,
    RobotNotAnswering,
    StreamTooLarge,
    WrongBaud,
)
from antnav.driver.interface import Robot, RobotError, RobotTimeout, SafetyStop
from antnav.driver.oi.codec import drive_direct, encode_stream_frame, start, stream
from antnav.driver.oi.spec import HOME_BASE, INTERNAL_CHARGER, PACKETS, ChargingState, OIMode
from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS
from antnav.driver.serial_session import RESYNC, SerialSession, _open_error
from antnav.firmware_mock.dock import in_contact
from antnav.firmware_mock.oi_robot import FIRMWARE_VERSION, BatteryConfig, FirmwareConfig
from antnav.firmware_mock.server import serve_mock
from antnav.localization.boundary_map import load_map

SPEED = 2.0
START = (2.0, 2.0, 0.0)  # well inside paper-map-1: all four cliff sensors over the field


@pytest.fixture(scope="module")
def boundary():
    return load_map("paper-map-1")


def _mock(boundary, faults=None, transport="pty", speed=SPEED, **kwargs):
    return serve_mock(boundary, transport=transport, speed=speed, seed=3, start=START, faults=faults, **kwargs)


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
        assert robot.sensor_offset == CLIFF_SENSOR_POSITIONS["front-right"]  # the default floor sensor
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


def _as_from_a_terminal() -> None:
    """Ctrl-C as a terminal delivers it: a shell that starts a job in the background (CI scripts, nohup) makes
    it ignore SIGINT, which Python then leaves ignored; the child here must start as a terminal's would."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_and_ctrl_c_leave_the_robot_stopped_in_passive(boundary, signum):
    with _mock(boundary) as mock:
        child = subprocess.Popen(
            [sys.executable, "-c", _CHILD, mock.port],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=_as_from_a_terminal,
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


# -- the first day: chargers, docking, the speed cap, sleep and BRC, read-only sessions ------------------------
# BRC tests run on the mock's RFC 2217 port: the driver sets RTS through pyserial exactly as on a USB cable
# (``port.rts = ...``) and the mock's simulated cable wires RTS to BRC. What they prove: the driver pulses the
# line it is told to, when it should, and the robot model reacts as the spec says. What they cannot prove:
# that a given real cable wires that line to BRC (see driver/brc.py).


def _asleep(mock) -> None:
    """Put the mock to sleep the way the spec says it falls asleep: 5 minutes in Passive (at speed)."""
    with mock.lock:
        mock.oi.feed(bytes([128]), mock.robot_time)
    assert _eventually(lambda: mock.oi.asleep, 30.0)


# -- chargers ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("firmware", "where"),
    [
        (FirmwareConfig(home_base=START), "home base"),
        (FirmwareConfig(charging_sources=INTERNAL_CHARGER), "internal charger"),
    ],
)
def test_a_robot_on_a_powered_charger_is_refused_and_left_charging(boundary, firmware, where):
    with _mock(boundary, firmware=firmware) as mock:
        with pytest.raises(RobotCharging, match=rf"on a powered charger \({where}; charging state 'Full Charging'\)"):
            Create2(mock.port)
        with mock.lock:  # never put in Full: it still charges, it never moved
            assert mock.oi.mode == OIMode.PASSIVE and mock.oi.charging_state == ChargingState.FULL_CHARGING
            assert mock.oi.world.command == (0.0, 0.0) and mock.oi.stream_paused


def test_a_charger_appearing_while_driving_stops_the_wheels(boundary):
    home = (START[0] + 0.2, START[1], 0.0)
    with _mock(boundary, firmware=FirmwareConfig(home_base=home)) as mock, Create2(mock.port) as robot:
        with pytest.raises(ChargerConnected, match=r"a charger appeared \(home base\)"):
            _drive_until(robot, 0.1, 0.0, lambda s: False)
        assert _eventually(lambda: (mock.oi.requested_left, mock.oi.requested_right) == (0, 0))
        assert mock.oi.sources_present == HOME_BASE


def test_seek_dock_hands_the_robot_over_and_it_docks_and_charges(boundary):
    home = (2.6, 2.3, 0.5)
    with _mock(boundary, speed=5.0, firmware=FirmwareConfig(home_base=home)) as mock:
        with Create2(mock.port) as robot:
            _drive_until(robot, 0.1, 0.0, lambda s: s.packets[41] == 100)
            robot.seek_dock()
            with pytest.raises(RobotError, match="docking"):
                robot.drive(0.1, 0.0)
        assert _eventually(lambda: in_contact(mock.world.pose, home), 30.0)  # driving by itself, after close
        with mock.lock:
            assert mock.oi.mode == OIMode.PASSIVE and not mock.oi.seeking_dock
        charge = mock.oi.charge_mah
        assert _eventually(
            lambda: mock.oi.charging_state == ChargingState.FULL_CHARGING and mock.oi.charge_mah > charge
        )


# -- the speed cap --------------------------------------------------------------------------------------------
def test_max_speed_caps_the_faster_wheel_and_keeps_the_curvature(boundary):
    with _mock(boundary) as mock, Create2(mock.port, max_speed=0.1) as robot:
        # left 0.2 - 0.1175 * 0.5 = 0.14125, right 0.25875 m/s: both scaled by 0.1 / 0.25875 -> 54.6, 100
        _drive_until(robot, 0.2, 0.5, lambda s: (s.packets[42], s.packets[41]) == (55, 100))
        _drive_until(robot, 0.05, 0.0, lambda s: (s.packets[42], s.packets[41]) == (50, 50))  # under the cap
    with pytest.raises(ValueError, match=r"max speed 0\.6 m/s must be within \(0, 0\.5\]"):
        Create2("/dev/null", max_speed=0.6)


# -- sleep and BRC ----------------------------------------------------------------------------------------------
FAST_SLEEP = FirmwareConfig(sleep_after=90.0)  # the spec's 5 minutes, shortened so that tests run quickly


def test_a_sleeping_robot_is_woken_by_a_pulse_on_the_brc_line(boundary):
    with _mock(boundary, speed=30.0, transport="rfc2217", firmware=FAST_SLEEP) as mock:
        _asleep(mock)
        with Create2(mock.port, brc="rts") as robot:  # RTS held deasserted from the open: the pulse wakes it
            assert not mock.oi.asleep and robot.next_sample(1.0).packets[35] == OIMode.FULL


def test_a_cable_that_does_not_wire_brc_cannot_wake_it_and_the_errors_say_so(boundary):
    with _mock(boundary, speed=30.0, transport="rfc2217", firmware=FAST_SLEEP, brc_line=None) as mock:
        _asleep(mock)
        with pytest.raises(
            RobotNotAnswering,
            match=r"sleeps after 5 minutes in Passive.*wakes it itself where the cable wires BRC: pass --brc rts\|dtr",
        ):
            Create2(mock.port)
        with pytest.raises(RobotNotAnswering, match=r"BRC was pulsed on RTS and it stayed silent"):
            Create2(mock.port, brc="rts")
        assert mock.oi.asleep


def test_opening_a_port_asserts_rts_which_wakes_a_robot_whose_cable_wires_it(boundary):
    """pyserial (and the kernel, on a real tty) assert RTS and DTR on open: on a cable that wires RTS to BRC
    that alone is a falling edge, so --brc none wakes such a robot too, by accident, and then holds BRC low."""
    with _mock(boundary, speed=30.0, transport="rfc2217", firmware=FAST_SLEEP) as mock:
        _asleep(mock)
        with Create2(mock.port) as robot:
            assert robot.next_sample(1.0).packets[35] == OIMode.FULL and mock.oi.brc_low


def _hold_in_passive(robot, mock, robot_seconds: float) -> bool:
    """Read a read-only session's stream for ``robot_seconds``; True if the robot stayed awake throughout."""
    end = mock.robot_time + robot_seconds
    while mock.robot_time < end:
        with contextlib.suppress(RobotTimeout):
            robot.next_sample(0.5)
        if mock.oi.asleep:
            return False
    return True


def test_brc_pulses_keep_a_robot_held_in_passive_awake_and_without_them_it_sleeps(boundary):
    with _mock(boundary, speed=30.0, transport="rfc2217", firmware=FAST_SLEEP) as mock:
        with Create2(mock.port, brc="rts", drive=False) as robot:  # pulses once a minute of robot time
            assert _hold_in_passive(robot, mock, 100.0)
        with Create2(mock.port, drive=False) as robot:
            assert not _hold_in_passive(robot, mock, 100.0)  # slept at 90 s although it streamed


def test_a_port_without_the_line_is_named(boundary):
    with _mock(boundary) as mock:
        with pytest.raises(RobotError, match=r"/dev/pts/\d+ is a pseudo-terminal, which has no RTS line"):
            Create2(mock.port, brc="rts")  # a pty has no modem lines: refused before the port is opened
        session = SerialSession(mock.port, 115200, handler=None)  # type: ignore[arg-type]  # never started
        try:
            with pytest.raises(RobotError, match=r"cannot set DTR on /dev/pts/\d+ .*no DTR line"):
                session.set_line("dtr", True)
        finally:
            session.close()
    with pytest.raises(RobotError, match=r"socket:// carries no control lines"):
        Create2("socket://127.0.0.1:9", brc="rts")


# -- read-only sessions (antnav status) -----------------------------------------------------------------------
def test_a_read_only_session_stays_in_passive_knows_the_mode_before_and_reads_the_reset_banner(boundary):
    with _mock(boundary) as mock:
        with Create2(mock.port, drive=False) as robot:
            assert robot.mode_before is None  # Off after power-on: it answered nothing
            assert robot.next_sample(1.0).packets[35] == OIMode.PASSIVE and mock.oi.mode == OIMode.PASSIVE
            with pytest.raises(RobotError, match="read-only"):
                robot.drive(0.1, 0.0)
            banner = robot.reset()
            assert FIRMWARE_VERSION in banner
            assert robot.next_sample(1.0).packets[35] == OIMode.PASSIVE  # streaming again after the Reset
        with Create2(mock.port, drive=False) as robot:
            assert robot.mode_before == OIMode.PASSIVE


# -- the BRC helpers alone ----------------------------------------------------------------------------------
def test_keep_awake_pulses_one_second_a_minute_in_passive_only():
    keep = KeepAwake()
    assert keep.update(0.0, passive=True) is None  # the period starts
    assert keep.update(59.9, passive=True) is None
    assert keep.update(60.0, passive=True) is True  # low ...
    assert keep.update(60.5, passive=True) is None
    assert keep.update(61.0, passive=True) is False  # ... for 1 s
    assert keep.update(100.0, passive=False) is None  # Full: no pulses, and the minute starts over
    assert keep.update(150.0, passive=True) is None
    assert keep.update(209.9, passive=True) is None
    assert keep.update(210.0, passive=True) is True


def test_brc_problem_names_ports_without_lines():
    assert brc_problem("/dev/ttyUSB0", "rts") is None and brc_problem("rfc2217://robot:2217", "dtr") is None
    assert brc_problem("socket://127.0.0.1:1", None) is None
    assert "carries no control lines" in brc_problem("loop://", "rts")
