"""The mock's sensor model: cliff signals from the field under each sensor, noise, and the CAN line sensor."""

from __future__ import annotations

import math
import time

import can
import numpy as np
import pytest

from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS
from antnav.firmware_mock.sensors import CLIFF_ORDER, CanLineSensorConfig, CliffSensorConfig, CliffSensors
from antnav.firmware_mock.server import serve_mock
from antnav.firmware_mock.world import SimulatedWorld
from antnav.localization.boundary_map import load_map


@pytest.fixture(scope="module")
def field():
    return load_map("paper-map-1")


def world_at(field, pose):
    return SimulatedWorld(field, pose, np.random.default_rng(0))


def readings(field, pose, n=1, seed=0, **config):
    sensors = CliffSensors(CliffSensorConfig(**config), np.random.default_rng(seed))
    world = world_at(field, pose)
    return [sensors.read(world) for _ in range(n)]


def test_inside_the_field_reads_the_field_level(field):
    reading = readings(field, (3.0, 3.0, 0.0), sigma=0.0, noise_factor=0.0)[0]
    assert reading.signals == (2600, 2600, 2600, 2600)
    assert reading.cliffs == (False, False, False, False) and all(reading.inside)


def test_outside_the_field_reads_a_cliff_everywhere(field):
    reading = readings(field, (8.0, 8.0, 1.0), sigma=0.0, noise_factor=0.0)[0]  # in the L's notch
    assert reading.signals == (700, 700, 700, 700)
    assert all(reading.cliffs) and not any(reading.inside)


def test_each_sensor_sees_its_own_point(field):
    # Facing the edge y = 0 from y = 0.1: the front sensors (0.15 m ahead) are over the edge, the side ones not.
    pose = (2.0, 0.1, -math.pi / 2)
    reading = readings(field, pose, sigma=0.0, noise_factor=0.0)[0]
    world = world_at(field, pose)
    expected = tuple(bool(field.contains(world.sensor_position(CLIFF_SENSOR_POSITIONS[n]))) for n in CLIFF_ORDER)
    assert expected == (True, False, False, True)
    assert reading.inside == expected
    assert reading.cliffs == tuple(not inside for inside in expected)


def test_brighter_outside_is_configurable(field):
    config = {"field_level": 500.0, "outside_level": 3000.0, "sigma": 0.0, "noise_factor": 0.0}
    inside = readings(field, (3.0, 3.0, 0.0), **config)[0]
    outside = readings(field, (8.0, 8.0, 0.0), **config)[0]
    assert inside.signals == (500,) * 4 and outside.signals == (3000,) * 4
    assert all(inside.cliffs) and not any(outside.cliffs)  # a cliff is a dark floor


def test_noise_factor_replaces_readings_by_a_coin_flip(field):
    many = readings(field, (3.0, 3.0, 0.0), n=5000, sigma=0.0, noise_factor=0.4)
    signals = np.array([r.signals for r in many])
    assert set(np.unique(signals)) == {700, 2600}
    assert (signals == 700).mean() == pytest.approx(0.4 * 0.5, abs=0.01)


def test_gaussian_signal_noise_and_threshold(field):
    many = readings(field, (3.0, 3.0, 0.0), n=4000, sigma=80.0, noise_factor=0.0)
    signals = np.array([r.signals for r in many])
    assert signals.mean() == pytest.approx(2600, abs=5) and signals.std() == pytest.approx(80, rel=0.05)
    low = readings(field, (3.0, 3.0, 0.0), sigma=0.0, noise_factor=0.0, threshold=3000.0)[0]
    assert all(low.cliffs)  # the cliff threshold is configurable too


def test_same_seed_same_readings(field):
    a = readings(field, (3.0, 3.0, 0.0), n=50, seed=9)
    b = readings(field, (3.0, 3.0, 0.0), n=50, seed=9)
    c = readings(field, (3.0, 3.0, 0.0), n=50, seed=10)
    assert a == b and a != c


@pytest.mark.parametrize(
    "bad",
    [{"field_level": 5000.0}, {"outside_level": -1.0}, {"field_level": 700.0}, {"noise_factor": 1.5}, {"sigma": -1}],
)
def test_bad_cliff_config_is_rejected(bad):
    with pytest.raises(ValueError):
        CliffSensorConfig(**bad)


@pytest.mark.parametrize("bad", [{"byte": 8}, {"bit": 9}, {"arbitration_id": 0x800}, {"rate_hz": 0.0}])
def test_bad_can_config_is_rejected(bad):
    with pytest.raises(ValueError):
        CanLineSensorConfig(**bad)


def test_can_line_sensor_sends_the_inside_bit_at_its_rate(field):
    config = CanLineSensorConfig(channel="antnav-test-line", arbitration_id=0x155, byte=2, bit=5, rate_hz=50.0)
    with can.Bus(interface="virtual", channel=config.channel) as listener:
        with serve_mock(field, speed=10.0, noise=0.0, seed=2, start=(3.0, 3.0, 0.0), can=config) as mock:
            time.sleep(0.3)
        robot_time = mock.robot_time
        messages = []
        while (message := listener.recv(timeout=0.0)) is not None:
            messages.append(message)
    assert abs(len(messages) - robot_time * 50.0) <= 1  # 50 Hz of robot time
    assert all(m.arbitration_id == 0x155 and not m.is_extended_id and len(m.data) == 8 for m in messages)
    assert all(m.data == bytes([0, 0, 1 << 5, 0, 0, 0, 0, 0]) for m in messages)  # over the field


def test_can_line_sensor_reads_outside_as_zero(field):
    config = CanLineSensorConfig(channel="antnav-test-line-out", rate_hz=100.0)
    with (
        can.Bus(interface="virtual", channel=config.channel) as listener,
        serve_mock(field, speed=10.0, noise=0.0, seed=2, start=(8.0, 8.0, 0.0), can=config),
    ):
        message = listener.recv(timeout=2.0)
    assert message is not None and message.data == bytes(8)
