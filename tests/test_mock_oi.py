"""The mock's OI state machine stepped in process with robot time: values, determinism, time scaling."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from antnav.driver.oi.codec import decode_packets
from antnav.firmware_mock.oi_robot import BOOT_BANNER, FIRMWARE_VERSION, drive_wheel_speeds
from antnav.firmware_mock.server import build_session, serve_mock
from antnav.firmware_mock.session import MockSession
from antnav.localization.boundary_map import load_map

START, SAFE, FULL, DRIVE, DRIVE_DIRECT, DRIVE_PWM, STREAM, SENSORS = 128, 131, 132, 137, 145, 146, 148, 142
STRAIGHT = (0x80, 0x00)


@pytest.fixture(scope="module")
def field():
    return load_map("paper-map-1")


def session(field, start=(3.0, 3.0, 0.0), **kwargs) -> MockSession:
    return build_session(field, seed=kwargs.pop("seed", 7), start=start, noise=kwargs.pop("noise", 0.0), **kwargs)


def i16(value: int) -> list[int]:
    return list((value & 0xFFFF).to_bytes(2, "big"))


def query(s: MockSession, packet_id: int) -> dict[int, int]:
    return decode_packets(packet_id, s.receive(bytes([SENSORS, packet_id])))


def run(s: MockSession, seconds: float) -> bytes:
    out = bytearray()
    for _ in range(round(seconds / 0.015)):
        out += s.slot().data
    return bytes(out)


# -- drive semantics -----------------------------------------------------------------------------------
def test_drive_radius_special_cases():
    assert drive_wheel_speeds(200, 32767) == (0.2, 0.2)
    assert drive_wheel_speeds(200, -32768) == (0.2, 0.2)
    assert drive_wheel_speeds(200, 1) == (-0.2, 0.2)  # counter-clockwise in place
    assert drive_wheel_speeds(200, -1) == (0.2, -0.2)  # clockwise in place
    left, right = drive_wheel_speeds(200, 500)  # forward turning left on a 0.5 m radius
    assert (left + right) / 2 == pytest.approx(0.2)
    assert (right - left) / 0.235 == pytest.approx(0.2 / 0.5)
    left, right = drive_wheel_speeds(-200, 500)  # reverse: the same circle, backwards
    assert (left + right) / 2 == pytest.approx(-0.2) and (right - left) / 0.235 == pytest.approx(-0.4)


def test_drive_keeps_the_radius_when_a_wheel_would_exceed_its_limit():
    left, right = drive_wheel_speeds(500, 200)
    assert max(abs(left), abs(right)) == pytest.approx(0.5)
    radius = 0.235 / 2 * (right + left) / (right - left)
    assert radius == pytest.approx(0.2)


def test_drive_direct_is_right_wheel_first_and_moves_the_world(field):
    s = session(field)
    s.receive(bytes([START, FULL, DRIVE_DIRECT, *i16(100), *i16(-100)]))  # right forward, left back: CCW
    run(s, 1.0)
    assert s.robot.world.command == pytest.approx((0.0, 0.2 / 0.235))
    assert s.robot.world.pose[2] > 0.5  # turned counter-clockwise (noise aside)
    values = query(s, 5)
    assert values[41] == 100 and values[42] == -100


def test_drive_pwm_maps_full_duty_to_top_speed(field):
    s = session(field)
    s.receive(bytes([START, FULL, DRIVE_PWM, *i16(255), *i16(255)]))
    assert s.robot.world.command == pytest.approx((0.5, 0.0))
    s.receive(bytes([DRIVE_PWM, *i16(-1000), *i16(-1000)]))  # out of range: clamped to -255
    assert s.robot.world.command == pytest.approx((-0.5, 0.0))


def test_out_of_range_velocities_are_clamped(field):
    s = session(field)
    s.receive(bytes([START, FULL, DRIVE, *i16(900), *STRAIGHT, DRIVE_DIRECT, *i16(-700), *i16(600)]))
    values = query(s, 5)
    assert values[39] == 500 and values[41] == -500 and values[42] == 500


# -- sensor values -------------------------------------------------------------------------------------
def test_encoders_wrap_at_16_bits(field):
    s = session(field)
    s.receive(bytes([START, FULL, DRIVE, *i16(500), *STRAIGHT]))
    readings = []
    for _ in range(70):  # 31.5 s at 0.5 m/s = 15.75 m: beyond the 14.57 m roll-over
        run(s, 0.45)
        readings.append(query(s, 43)[43])
    jumps = np.diff(readings)
    assert (jumps < -60000).sum() == 1  # one roll-over from +32767 to -32768
    assert readings[-1] < 0 and max(readings) > 32000
    unwrapped = (readings[-1] - readings[0]) % 65536 + readings[0]
    assert unwrapped * math.pi * 0.072 / 508.8 == pytest.approx(15.75, abs=0.01)


def test_distance_and_angle_are_since_last_request(field):
    s = session(field)
    s.receive(bytes([START, FULL, DRIVE, *i16(200), *STRAIGHT]))
    run(s, 1.5)
    assert query(s, 19)[19] == pytest.approx(300, abs=2)
    assert query(s, 19)[19] == 0  # reset by the request
    s.receive(bytes([DRIVE, *i16(100), *i16(1)]))  # in place CCW: 0.2/0.235 rad/s
    query(s, 20)
    run(s, 1.5)
    assert query(s, 20)[20] == pytest.approx(math.degrees(1.5 * 0.2 / 0.235), abs=2)


def test_battery_drains_faster_while_driving(field):
    s = session(field)
    s.receive(bytes([START, FULL]))
    run(s, 0.1)
    idle = query(s, 3)
    run(s, 30.0)
    after_idle = query(s, 3)
    s.receive(bytes([DRIVE, *i16(400), *STRAIGHT]))
    run(s, 0.1)
    driving = query(s, 3)
    run(s, 30.0)
    after_drive = query(s, 3)
    assert idle[23] < 0 and driving[23] < idle[23]  # mA, negative = discharging
    idle_used = idle[25] - after_idle[25]
    drive_used = driving[25] - after_drive[25]
    assert idle_used == pytest.approx(-idle[23] * 30 / 3600, abs=1)
    assert drive_used == pytest.approx(-driving[23] * 30 / 3600, abs=1)
    assert drive_used > idle_used
    assert after_drive[22] < idle[22]  # the voltage sags as the charge goes
    assert after_drive[26] == 2600 and after_drive[21] == 0


def test_charger_charges_in_passive_and_trips_safe(field):
    s = session(field)
    s.receive(bytes([START, SAFE, DRIVE, *i16(100), *STRAIGHT]))
    s.robot.charging_sources = 2  # home base present and powered
    run(s, 0.03)
    values = query(s, 100)
    assert values[35] == 1 and values[39] == 0  # Safe -> Passive, motors stopped
    assert values[34] == 2 and values[21] == 2 and values[23] > 0
    s.receive(bytes([FULL]))
    run(s, 0.03)
    values = query(s, 3)
    assert query(s, 35)[35] == 3 and values[21] == 0 and values[23] < 0  # Full ignores it; no charging


def test_stasis_and_motor_currents_follow_the_wheels(field):
    s = session(field)
    s.receive(bytes([START, FULL]))
    run(s, 0.03)
    assert query(s, 107) == {54: 0, 55: 0, 56: 0, 57: 0, 58: 0}
    s.receive(bytes([DRIVE, *i16(300), *STRAIGHT]))
    run(s, 0.03)
    values = query(s, 107)
    assert values[58] == 1 and values[54] == values[55] > 0
    s.receive(bytes([DRIVE, *i16(300), *i16(1)]))  # turning in place: no forward progress
    run(s, 0.03)
    assert query(s, 58)[58] == 0


def test_song_play_and_buttons(field):
    s = session(field)
    s.receive(bytes([START, 140, 2, 2, 60, 32, 62, 32]))  # song 2: two half-second notes (Passive allows it)
    s.receive(bytes([FULL, 141, 2]))
    run(s, 0.3)
    assert query(s, 36)[36] == 2 and query(s, 37)[37] == 1
    run(s, 0.9)
    assert query(s, 37)[37] == 0
    s.receive(bytes([165, 0x01]))  # push Clean
    assert query(s, 18)[18] == 1
    run(s, 0.2)
    assert query(s, 18)[18] == 0  # released after 1/6 s


def test_reset_banner_names_the_firmware():
    text = BOOT_BANNER.decode("ascii")
    assert FIRMWARE_VERSION in text and FIRMWARE_VERSION.startswith("r3_robot/tags/release-")


def test_stream_frames_longer_than_the_slot_are_cut(field):
    s = session(field)
    s.receive(bytes([START, STREAM, 2, 100, 6]))  # 3 + (1 + 80) + (1 + 52) = 137 bytes: fits 172
    assert len(s.slot().data) == 137 and s.overruns == 0
    s.receive(bytes([STREAM, 3, 100, 6, 101]))  # + (1 + 28) = 166 bytes: still fits
    assert len(s.slot().data) == 166
    s.receive(bytes([STREAM, 4, 100, 6, 101, 0]))  # + (1 + 26) = 193 bytes > 172
    frame = s.slot().data
    assert len(frame) == 172 and s.overruns == 1
    s.receive(bytes([129, 7]))  # 19200 baud: 28 bytes a slot
    assert len(s.slot().data) == 28


# -- determinism and time ------------------------------------------------------------------------------
SCRIPT = {
    0: bytes([START, FULL, DRIVE, *i16(300), *STRAIGHT, STREAM, 4, 35, 43, 44, 29]),
    40: bytes([DRIVE, *i16(200), *i16(400)]),
    200: bytes([DRIVE_DIRECT, *i16(-150), *i16(150)]),
    300: bytes([DRIVE, *i16(-100), *i16(-700)]),
}


def scripted_run(field, slots: int, observe: bool) -> tuple[np.ndarray, bytes]:
    s = session(field, seed=11, noise=0.1)
    truths = []
    if observe:  # observers, queries and a CAN-like 20 ms sampler must not change what happens
        s.robot.add_observer(0.05, lambda t: truths.append(s.robot.world.pose.copy()))
        s.robot.add_observer(0.02, lambda t: s.robot.world.binary_reading((0.3, 0.0)))
    out = bytearray()
    poses = []
    for k in range(slots):
        if k in SCRIPT:
            out += s.receive(SCRIPT[k])
        if observe and k % 7 == 0:
            s.receive(bytes([149, 3, 35, 43, 22]))
        out += s.slot().data
        poses.append(s.robot.world.pose.copy())
    return np.array(poses), bytes(out)


def test_same_seed_and_commands_give_the_same_run_bit_for_bit(field):
    poses_a, stream_a = scripted_run(field, 400, observe=False)
    poses_b, stream_b = scripted_run(field, 400, observe=True)
    assert np.array_equal(poses_a, poses_b)
    assert stream_a == stream_b
    assert np.abs(np.diff(poses_a[:, :2], axis=0)).sum() > 1.0  # it did drive somewhere


def reference_truth(field, fed_at_slot: int, commands: bytes, until: float) -> dict[float, np.ndarray]:
    s = session(field, start=(5.0, 2.0, 0.3), seed=4, noise=0.1)
    truth: dict[float, np.ndarray] = {}
    s.robot.add_observer(0.05, lambda t: truth.__setitem__(round(t, 6), s.robot.world.pose.copy()))
    for _ in range(fed_at_slot):
        s.slot()
    s.receive(commands)
    while s.robot_time < until:
        s.slot()
    return truth


def served_truth(field, speed: float, robot_seconds: float, commands: bytes):
    """Truth of a served mock, commands fed at a known slot; also the wall time robot_seconds took."""
    truth: dict[float, np.ndarray] = {}
    done = threading.Event()
    with serve_mock(field, speed=speed, seed=4, noise=0.1, start=(5.0, 2.0, 0.3)) as mock:
        with mock.lock:
            fed_at = mock.session.slots
            mock.session.receive(commands)
        wall_start = time.monotonic()

        def listen(t, pose, stream_time):
            truth[round(t, 6)] = pose
            if t >= fed_at * 0.015 + robot_seconds:
                done.set()

        mock.add_truth_listener(listen)
        assert done.wait(60.0)
        wall = time.monotonic() - wall_start
    return fed_at, truth, wall


def test_speed_scales_wall_time_and_keeps_the_trajectory(field):
    commands = bytes([START, FULL, DRIVE, *i16(250), *i16(800)])
    for speed, robot_seconds in ((20.0, 6.0), (1.0, 0.6)):
        fed_at, truth, wall = served_truth(field, speed, robot_seconds, commands)
        reference = reference_truth(field, fed_at, commands, max(truth))
        common = sorted(set(truth) & set(reference))
        assert len(common) >= robot_seconds / 0.05
        for t in common:
            assert np.array_equal(truth[t], reference[t]), t
        # 6 s of robot time at speed 20 is about 0.3 s of wall time; generous bounds against a busy machine
        assert robot_seconds / speed * 0.5 < wall < robot_seconds / speed * 5 + 0.5


def test_brush_motors_draw_current_in_safe_and_full_only(field):
    s = session(field)
    s.receive(bytes([START, 138, 0b101]))  # Passive: Motors is an actuator command, ignored
    assert query(s, 107)[56] == 0
    s.receive(bytes([FULL, 138, 0b101]))  # main brush (bit 2) and side brush (bit 0)
    run(s, 0.015)
    values = query(s, 107)
    assert values[56] == 300 and values[57] == 120
    assert query(s, 23)[23] == -(180 + 300 + 120)
    s.receive(bytes([144, 0, 64, 0]))  # PWM Motors: side brush only
    assert query(s, 107)[56] == 0 and query(s, 107)[57] == 120
