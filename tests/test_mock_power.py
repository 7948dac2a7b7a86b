"""The mock's sleep, BRC pin, baud pulses, charger and Seek Dock, stepped in process with robot time.

What the OI spec says (p.4, p.7, p.9, p.28): Passive sleeps after 5 minutes without activity and a BRC
pulse wakes the robot and restarts the timer; Safe and Full never sleep; three BRC pulses of 50-500 ms
from 2 s after power-on switch to 19200 baud; the battery charges in Passive on a powered charger only;
Seek Dock enters Passive. The choices the spec leaves open are the mock's (firmware_mock.oi_robot).
"""

from __future__ import annotations

import pytest

from antnav.driver.oi.codec import decode_packets
from antnav.driver.oi.spec import HOME_BASE, INTERNAL_CHARGER, ChargingState, OIMode
from antnav.firmware_mock.dock import in_contact
from antnav.firmware_mock.oi_robot import FirmwareConfig
from antnav.firmware_mock.power import BatteryConfig
from antnav.firmware_mock.server import build_session
from antnav.firmware_mock.session import MockSession
from antnav.localization.boundary_map import load_map

START, SAFE, FULL, DRIVE_DIRECT, STREAM, SENSORS, SEEK_DOCK = 128, 131, 132, 145, 148, 142, 143


@pytest.fixture(scope="module")
def field():
    return load_map("paper-map-1")


def session(field, start=(3.0, 3.0, 0.0), **kwargs) -> MockSession:
    return build_session(field, seed=7, start=start, noise=0.0, **kwargs)


def run(s: MockSession, seconds: float) -> bytes:
    out = bytearray()
    for _ in range(round(seconds / 0.015)):
        out += s.slot().data
    return bytes(out)


def query(s: MockSession, packet_id: int) -> dict[int, int]:
    return decode_packets(packet_id, s.receive(bytes([SENSORS, packet_id])))


def pulse(s: MockSession, seconds: float) -> None:
    """BRC low for ``seconds`` of robot time, then high again."""
    s.robot.set_brc(True, s.robot_time)
    run(s, seconds)
    s.robot.set_brc(False, s.robot_time)


# -- sleep and wake ------------------------------------------------------------------------------------------
def test_passive_sleeps_after_five_minutes_although_it_streams(field):
    s = session(field)
    s.receive(bytes([START, STREAM, 1, 35]))
    assert run(s, 299.0)[-4:] != b""  # still streaming at 299 s
    assert not s.robot.asleep and query(s, 35) == {35: OIMode.PASSIVE}
    run(s, 1.5)
    assert s.robot.asleep and s.robot.mode == OIMode.OFF
    assert run(s, 1.0) == b""  # the stream has stopped
    assert s.receive(bytes([START, SENSORS, 35])) == b""  # it hears nothing, not even Start


def test_a_brc_pulse_wakes_it_in_off_and_keeps_its_baud(field):
    s = session(field)
    s.receive(bytes([START, 129, 10]))  # Baud 57600
    run(s, 301.0)
    assert s.robot.asleep
    pulse(s, 1.0)
    assert not s.robot.asleep and s.robot.mode == OIMode.OFF and s.robot.baud == 57600
    assert s.receive(bytes([SENSORS, 35])) == b""  # Off: Start first
    s.receive(bytes([START]))
    assert query(s, 35) == {35: OIMode.PASSIVE}


def test_a_brc_pulse_a_minute_keeps_passive_awake(field):
    s = session(field)
    s.receive(bytes([START]))
    for _ in range(7):  # 7 minutes
        run(s, 59.0)
        pulse(s, 1.0)
    assert not s.robot.asleep and query(s, 35) == {35: OIMode.PASSIVE}


def test_a_mode_command_restarts_the_timer_and_full_never_sleeps(field):
    s = session(field)
    s.receive(bytes([START]))
    run(s, 200.0)
    s.receive(bytes([START]))  # Start again: a mode command is activity
    run(s, 200.0)
    assert not s.robot.asleep
    s.receive(bytes([FULL]))
    run(s, 400.0)
    assert not s.robot.asleep and query(s, 35) == {35: OIMode.FULL}


def test_a_robot_on_a_powered_charger_does_not_sleep(field):
    s = session(field, firmware=FirmwareConfig(charging_sources=INTERNAL_CHARGER))
    s.receive(bytes([START]))
    run(s, 400.0)
    assert not s.robot.asleep and query(s, 35) == {35: OIMode.PASSIVE}


# -- baud -----------------------------------------------------------------------------------------------------
def test_three_short_brc_pulses_after_power_on_switch_to_19200_and_long_ones_do_not(field):
    s = session(field)
    run(s, 2.1)
    for _ in range(3):
        pulse(s, 1.0)  # the driver's wake and keep-awake pulses are too long to count
        run(s, 0.2)
    assert s.robot.baud == 115200
    for _ in range(3):
        pulse(s, 0.2)  # spec p.4, method 2
        run(s, 0.2)
    assert s.robot.baud == 19200


def test_pulses_within_two_seconds_of_power_on_do_not_count(field):
    s = session(field)
    for _ in range(3):
        pulse(s, 0.2)
        run(s, 0.2)
    assert s.robot.baud == 115200


def test_the_robot_powers_on_at_its_configured_rate_and_reset_returns_to_115200(field):
    s = session(field, firmware=FirmwareConfig(baud=19200))
    assert s.robot.baud == 19200
    s.receive(bytes([7]))
    assert s.robot.baud == 115200


# -- charging ------------------------------------------------------------------------------------------------
def test_charging_goes_through_the_specs_states(field):
    battery = BatteryConfig(capacity_mah=2600.0, initial_charge_mah=100.0)
    s = session(field, battery=battery, firmware=FirmwareConfig(charging_sources=INTERNAL_CHARGER))
    s.receive(bytes([START]))
    run(s, 0.03)
    values = query(s, 3)  # 21-26
    assert values[21] == ChargingState.RECONDITIONING and values[23] == 300 and values[25] == 100
    run(s, 60.0)
    assert query(s, 25)[25] == 105  # 300 mA for a minute: +5 mAh
    s.robot.charge_mah = 0.05 * 2600.0
    run(s, 60.0)
    values = query(s, 3)
    assert values[21] == ChargingState.FULL_CHARGING and values[23] == 1500 and values[25] == 155
    s.robot.charge_mah = 0.95 * 2600.0
    run(s, 0.03)
    assert query(s, 21)[21] == ChargingState.TRICKLE and query(s, 23)[23] == 60
    s.robot.charge_mah = 2600.0 - 0.5
    run(s, 60.0)  # 60 mA for a minute: +1 mAh, capped at the capacity
    values = query(s, 3)
    assert values[21] == ChargingState.WAITING and values[23] == 0 and values[25] == 2600


def test_no_charging_in_full_mode_and_a_fault_out_of_the_temperature_range(field):
    s = session(field, firmware=FirmwareConfig(charging_sources=INTERNAL_CHARGER))
    s.receive(bytes([START, FULL]))
    run(s, 0.03)
    values = query(s, 3)
    assert values[21] == ChargingState.NOT_CHARGING and values[23] < 0 and query(s, 34)[34] == INTERNAL_CHARGER
    hot = session(field, battery=BatteryConfig(temperature_c=50.0), firmware=FirmwareConfig(charging_sources=1))
    hot.receive(bytes([START]))
    run(hot, 0.03)
    assert query(hot, 21)[21] == ChargingState.FAULT and query(hot, 23)[23] == 0


# -- the home base and Seek Dock --------------------------------------------------------------------------
HOME = (3.0, 3.0, 0.0)


def test_seek_dock_drives_onto_the_home_base_and_it_charges_there(field):
    s = session(field, start=(2.0, 2.2, 2.0), firmware=FirmwareConfig(home_base=HOME))
    s.receive(bytes([START, FULL, SEEK_DOCK]))
    assert s.robot.mode == OIMode.PASSIVE and s.robot.seeking_dock
    assert query(s, 34)[34] == 0
    for _ in range(60):
        run(s, 1.0)
        if not s.robot.seeking_dock:
            break
    assert in_contact(s.robot.world.pose, HOME) and s.robot.wheel_speeds == (0.0, 0.0)
    run(s, 0.03)
    values = query(s, 3)
    assert query(s, 34)[34] == HOME_BASE and values[21] == ChargingState.FULL_CHARGING and values[23] > 0


def test_a_mode_command_ends_seek_dock_and_without_a_home_base_it_stays_put(field):
    s = session(field, firmware=FirmwareConfig(home_base=HOME))
    s.receive(bytes([START, SEEK_DOCK]))
    run(s, 0.5)
    s.receive(bytes([FULL]))
    assert not s.robot.seeking_dock
    lost = session(field)
    lost.receive(bytes([START, SEEK_DOCK]))
    before = lost.robot.world.pose.copy()
    run(lost, 5.0)
    assert lost.robot.mode == OIMode.PASSIVE and (lost.robot.world.pose == before).all()


def test_driving_onto_the_home_base_makes_it_a_charging_source(field):
    s = session(field, start=(2.8, 3.0, 0.0), firmware=FirmwareConfig(home_base=HOME))
    s.receive(bytes([START, FULL]))
    run(s, 0.03)
    assert query(s, 34)[34] == 0
    s.receive(bytes([DRIVE_DIRECT, 0, 100, 0, 100]))  # 0.1 m/s straight ahead: 0.2 m in 2 s
    for _ in range(200):
        run(s, 0.015)
        if query(s, 34)[34]:
            break
    assert query(s, 34)[34] == HOME_BASE and query(s, 21)[21] == ChargingState.NOT_CHARGING  # Full: no charging
