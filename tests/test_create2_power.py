"""The driver meets the first day's robot on the mock: on its charger, asleep, at 19200, low on battery,
docking, with a speed cap, read-only (antnav status).

BRC tests run on the mock's RFC 2217 port: the driver sets RTS through pyserial exactly as on a USB cable
(``port.rts = ...``) and the mock's simulated cable wires RTS to BRC. What they prove: the driver pulses
the line it is told to, when it should, and the robot model reacts as the spec says. What they cannot
prove: that a given real cable wires that line to BRC (see driver/brc.py).
"""

from __future__ import annotations

import contextlib
import time

import pytest

from antnav.driver.brc import KeepAwake, brc_problem
from antnav.driver.create2 import Create2
from antnav.driver.errors import ChargerConnected, RobotCharging, RobotNotAnswering
from antnav.driver.interface import RobotError, RobotTimeout
from antnav.driver.oi.spec import HOME_BASE, INTERNAL_CHARGER, ChargingState, OIMode
from antnav.driver.serial_session import SerialSession
from antnav.firmware_mock.dock import in_contact
from antnav.firmware_mock.oi_robot import FIRMWARE_VERSION, FirmwareConfig
from antnav.firmware_mock.server import serve_mock
from antnav.localization.boundary_map import load_map

START = (2.0, 2.0, 0.0)


@pytest.fixture(scope="module")
def boundary():
    return load_map("paper-map-1")


def _mock(boundary, speed=2.0, start=START, **kwargs):
    return serve_mock(boundary, speed=speed, seed=3, start=start, **kwargs)


def _eventually(condition, limit=5.0) -> bool:
    deadline = time.monotonic() + limit
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def _drive_until(robot, v, omega, done, limit=8.0):
    """Drive and read samples until ``done(sample)`` (a scheduling hiccup's RobotTimeout only costs a retry)."""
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
        with pytest.raises(RobotNotAnswering, match=r"asleep after 5 minutes in Passive\? .*--brc rts\|dtr"):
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
