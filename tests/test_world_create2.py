"""The create2 world: biased odometry from real wheels, survey error, floor disturbances, bursty noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from antnav.driver.odometry import OdometryIntegrator
from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS, CREATE2
from antnav.firmware_mock.create2_world import Create2World, draw_create2
from antnav.firmware_mock.floor import SIGNAL_MAX
from antnav.firmware_mock.profiles import IDEAL_CREATE2, world_profile
from antnav.firmware_mock.sensors import CliffSensorConfig, CliffSensors
from antnav.firmware_mock.server import build_session
from antnav.firmware_mock.survey import ring_samples, smooth_displacement, true_boundary
from antnav.firmware_mock.world import SimulatedWorld, WorldConfig, build_world
from antnav.localization.boundary_map import load_map

STEP = 0.05
FRONT_RIGHT = CLIFF_SENSOR_POSITIONS["front-right"]


@pytest.fixture(scope="module")
def field():
    return load_map("paper-map-1")


def ideal_but(field, *settings, pose=(3.0, 3.0, 0.0), seed=0, noise=0.0):
    overrides = dict(s.split("=") for s in IDEAL_CREATE2)
    overrides.update(dict(s.split("=") for s in settings))
    profile = world_profile("create2", [f"{k}={v}" for k, v in overrides.items()])
    return build_world(profile, field, np.random.default_rng(seed), noise, np.array(pose))


def drive(world, v, omega, seconds):
    """Drive; odometry from the encoders with the nominal model, and the true path's length and turning."""
    odometry = OdometryIntegrator()
    odometry.update(*world.encoder_counts, STEP)
    world.set_command(v, omega)
    true_turn, odom_turn, path = 0.0, 0.0, 0.0
    for _ in range(round(seconds / STEP)):
        start = world.pose.copy()
        world.advance(STEP)
        odom_turn += odometry.update(*world.encoder_counts, STEP)[2]
        true_turn += math.remainder(world.pose[2] - start[2], 2 * math.pi)
        path += float(np.hypot(*(world.pose[:2] - start[:2])))
    return odometry, true_turn, odom_turn, path


@pytest.mark.parametrize("scale", [0.97, 1.02, 1.03])
def test_a_wheel_base_error_scales_the_odometry_heading_of_a_turn_on_the_spot(field, scale):
    world = ideal_but(field, f"wheel_base_scale={scale}")
    _, true_turn, odom_turn, _ = drive(world, 0.0, 0.6, 20.0)
    left, right = world.wheels.command_mm  # 0.6 rad/s is +-70.5 mm/s, sent as +-70 (whole mm/s)
    assert (left, right) == (-70, 70)
    assert true_turn == pytest.approx(2 * 0.070 * 20.0 / (CREATE2.wheel_base * scale), rel=1e-3)
    assert odom_turn / true_turn == pytest.approx(scale, rel=1e-3)


def test_a_wheel_radius_ratio_bends_a_straight_line_the_odometry_calls_straight(field):
    ratio = 1.01
    world = ideal_but(field, f"wheel_ratio={ratio}")
    odometry, true_turn, odom_turn, _ = drive(world, 0.2, 0.0, 10.0)
    distance = odometry.pose[0]
    assert distance == pytest.approx(2.0, rel=1e-3)
    assert abs(odom_turn) < 1e-9  # equal counts on both wheels: odometry sees a straight line
    # Right wheel ratio x further than the left: dtheta = (r_r - r_l) / (r_r + r_l) * 2 d / b
    expected = 2.0 * (ratio - 1.0) / (ratio + 1.0) * distance / CREATE2.wheel_base
    assert true_turn == pytest.approx(expected, rel=2e-2)
    assert true_turn > 0.05  # 3 degrees over 2 m: a curve, not noise


def test_slip_shortens_the_true_travel_by_its_mean_fraction(field):
    slip = 0.05
    world = ideal_but(field, f"slip={slip}", "slip_time=0.3")
    odometry, _, odom_turn, path = drive(world, 0.3, 0.0, 300.0)
    assert odom_turn == 0.0 and odometry.pose[0] == pytest.approx(90.0, rel=1e-3)  # the encoders count no slip
    assert path / odometry.pose[0] == pytest.approx(1.0 - slip, abs=0.006)


def test_slip_is_larger_when_turning_on_the_spot(field):
    straight = ideal_but(field, "slip=0.05", "turn_slip=1")
    spin = ideal_but(field, "slip=0.05", "turn_slip=1")
    drive(straight, 0.3, 0.0, 0.05)
    drive(spin, 0.0, 1.0, 0.05)
    assert spin.wheels.slip_fractions()[0] == pytest.approx(2.0 * straight.wheels.slip_fractions()[0])


def test_drive_direct_quantises_to_whole_mm_per_second_and_limits_the_wheels(field):
    world = ideal_but(field)
    world.set_command(0.10037, 0.0)
    assert world.wheels.command_mm == (100, 100)
    world.set_command(0.5, 2.0)  # the outer wheel would need 0.735 m/s: both are scaled, the curvature kept
    left, right = world.wheels.command_mm
    assert right == 500 and left == round(500 * (0.5 - 0.1175 * 2) / (0.5 + 0.1175 * 2))


def test_a_lifted_robot_turns_its_encoders_but_does_not_move(field):
    world = ideal_but(field)
    world.lifted = True
    start = world.pose.copy()
    counts = world.encoder_counts
    world.set_command(0.2, 0.0)
    world.advance(1.0)
    assert np.array_equal(world.pose, start) and world.encoder_counts[0] - counts[0] > 400


def test_the_drawn_errors_stay_within_their_bounds_and_change_with_the_seed(field):
    profile = world_profile("create2")
    drawn = [draw_create2(profile, field, np.random.default_rng(seed)) for seed in range(30)]
    scales = np.array([d.wheel_errors.wheel_base_scale for d in drawn])
    ratios = np.array([d.wheel_errors.wheel_ratio for d in drawn])
    mounts = np.array([np.hypot(*d.mount_errors.T) for d in drawn])
    assert np.all(np.abs(scales - 1.0) <= 0.03) and np.ptp(scales) > 0.02
    assert np.all(np.abs(ratios - 1.0) <= 0.01) and np.ptp(ratios) > 0.005
    assert np.all(mounts <= 0.01) and mounts.max() > 0.005
    fixed = draw_create2(world_profile("create2", ["wheel_base_scale=1.02"]), field, np.random.default_rng(0))
    assert fixed.wheel_errors.wheel_base_scale == 1.02
    assert fixed.wheel_errors.wheel_ratio == drawn[0].wheel_errors.wheel_ratio  # fixing one keeps the other draws


def test_the_sensor_sits_off_its_nominal_position_by_the_mounting_error(field):
    world = ideal_but(field, "sensor_dx=0.004", "sensor_dy=-0.007", pose=(3.0, 3.0, math.pi / 2))
    nominal = np.array([3.0, 3.0]) + np.array([-FRONT_RIGHT[1], FRONT_RIGHT[0]])
    assert world.sensor_position(FRONT_RIGHT) == pytest.approx(nominal + np.array([0.007, 0.004]))


def test_the_survey_error_stays_within_its_amplitude_and_is_smooth(field):
    amplitude, wavelength = 0.03, 5.0
    for seed in range(5):
        truth = true_boundary(field, amplitude, wavelength, np.random.default_rng(seed))
        distance = field.polygon.boundary.hausdorff_distance(truth.polygon.boundary)
        assert amplitude * 0.5 < distance <= amplitude + 1e-9
        assert truth.area == pytest.approx(field.area, rel=0.02)
    _, arcs, _ = ring_samples(field.vertices)
    d = smooth_displacement(arcs, field.circumference, amplitude, wavelength, np.random.default_rng(1))
    assert np.abs(d).max() == pytest.approx(amplitude)
    # Bernstein: a trigonometric polynomial with no wavelength below L has |d'| <= 2 pi / L * max |d|.
    slope = np.abs(np.diff(d)) / np.diff(arcs)
    assert slope.max() <= 2 * math.pi / wavelength * amplitude * 1.01


def test_the_world_simulates_the_true_boundary_not_the_map(field):
    world = ideal_but(field, "survey_error=0.05")
    assert world.boundary is not field
    distance = field.polygon.boundary.hausdorff_distance(world.boundary.polygon.boundary)
    assert 0.025 < distance <= 0.05 + 1e-9


def wrong_runs(wrong):
    """Lengths of the runs of consecutive True values."""
    runs, current = [], 0
    for w in wrong:
        if w:
            current += 1
        elif current:
            runs.append(current)
            current = 0
    return runs + ([current] if current else [])


def test_a_bare_patch_gives_a_run_of_wrong_readings_as_the_sensor_crosses_it(field):
    world = ideal_but(field, "patches=1", "patch_radius=0.3")
    disturbances = world.truth.disturbances
    centre, radius = disturbances.starts[0], disturbances.radii[0]
    # Drive the sensor (0.15 m ahead) straight through the patch's centre along x.
    world.pose = np.array([centre[0] - 1.0 - FRONT_RIGHT[0], centre[1] - FRONT_RIGHT[1], 0.0])
    world.set_command(0.2, 0.0)
    wrong = []
    for _ in range(round(2.0 / 0.2 / STEP)):
        world.advance(STEP)
        wrong.append(world.binary_reading(FRONT_RIGHT) != world.inside(FRONT_RIGHT))
    runs = wrong_runs(wrong)
    chord_steps = 2 * radius / (0.2 * STEP)
    assert len(runs) <= 2 and max(runs) >= chord_steps - 2  # one run (two if the boundary cuts the patch)
    assert sum(runs) == pytest.approx(chord_steps, abs=2)


def test_a_wet_stripe_dims_the_signal_along_its_whole_length(field):
    world = ideal_but(field, "wet_stripes=1", "wet_length=3", "wet_width=0.2", "disturbance_spread=0")
    d = world.truth.disturbances
    points = d.starts[0] + np.linspace(0.0, d.lengths[0], 20)[:, None] * d.axes[0]
    _, gain = d.effect(points)
    assert np.allclose(gain, 1.0 - 0.6)
    inverted, _ = d.effect(points)
    assert not inverted.any()


def test_bursty_noise_makes_wrong_readings_come_in_runs_at_the_same_average_rate(field):
    def errors(share, seed):
        world = ideal_but(field, f"burst_share={share}", "burst_time=0.5", "burst_fraction=0.1", noise=0.1, seed=seed)
        wrong = []
        for _ in range(20000):
            world.advance(STEP)
            wrong.append(world.binary_reading(FRONT_RIGHT) != world.inside(FRONT_RIGHT))
        return np.array(wrong)

    white, bursty = errors(0.0, 1), errors(1.0, 1)
    # A coin flip is wrong half the time: 0.1 flips are 0.05 wrong readings, bursty or not.
    assert white.mean() == pytest.approx(0.05, abs=0.006)
    assert bursty.mean() == pytest.approx(0.05, abs=0.015)

    def after_wrong(w):
        return w[1:][w[:-1]].mean()

    assert after_wrong(white) == pytest.approx(white.mean(), abs=0.02)  # independent
    assert after_wrong(bursty) > 0.3  # in a burst, the next reading is a coin flip too
    assert max(wrong_runs(bursty)) > 3 * max(wrong_runs(white)) / 2


def test_reflectance_varies_over_the_floor_so_the_levels_are_broad(field):
    world = ideal_but(field, "reflectance_variation=0.15", "reflectance_wavelength=2")
    sensors = CliffSensors(CliffSensorConfig(noise_factor=0.0), np.random.default_rng(0))
    signals = []
    world.set_command(0.25, 0.05)
    for _ in range(2000):
        world.advance(STEP)
        if all(world.inside(o) for o in CLIFF_SENSOR_POSITIONS.values()):
            signals.extend(sensors.read(world).signals)
    signals = np.array(signals)
    assert 2450 < np.median(signals) < 2750
    assert np.std(signals) > 0.08 * 2600 and signals.max() <= SIGNAL_MAX


def test_the_serial_mock_runs_the_create2_world_with_its_levels(field):
    profile = world_profile("create2", ["field_level=3000", "outside_level=500"])
    session = build_session(field, seed=4, world=profile)
    assert isinstance(session.robot.world, Create2World)
    config = session.robot.cliff_sensors.config
    assert (config.field_level, config.outside_level, config.cliff_threshold) == (3000.0, 500.0, 1750.0)
    again = build_session(field, seed=4, world=profile)
    assert np.array_equal(session.robot.world.pose, again.robot.world.pose)
    assert session.robot.world.drawn() == again.robot.world.drawn()


def test_a_paper_world_command_acts_at_once_also_between_its_noise_grid_points(field):
    world = SimulatedWorld(field, (3.0, 3.0, 0.0), np.random.default_rng(0), WorldConfig(noise_factor=0.0))
    world.advance(0.02)  # inside the first 50 ms noise period, standing still
    world.set_command(0.2, 0.0)
    counts = world.encoder_counts
    world.advance(0.015)  # one stream slot, before the next grid point at 0.05 s
    counted = (world.encoder_counts[0] - counts[0]) * CREATE2.metres_per_count
    assert counted == pytest.approx(0.003, abs=CREATE2.metres_per_count)
    assert world.pose[0] - 3.0 == pytest.approx(0.003, rel=0.2)  # the robot moved with its encoders
