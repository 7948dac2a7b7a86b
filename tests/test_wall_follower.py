"""Wall follower (Algorithm 1): hand-computed steps, the sign convention, loss recovery, a full lap."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely

from antnav.firmware_mock.sim_robot import SimulatedRobot
from antnav.firmware_mock.world import SimulatedWorld, WorldConfig
from antnav.localization.boundary_map import map_from_geojson
from antnav.localization.wall_follower import Command, Mode, WallFollower, WallFollowerConfig

PERIOD = 0.05
#: antnav's fixes on (the defaults are the paper's behaviour).
FIXED = WallFollowerConfig(single_mean_update=True, initial_relative_velocity=1.0, lost_timeout=10.0)


def square(side: float = 6.0):
    ring = [[0, 0], [side, 0], [side, side], [0, side], [0, 0]]
    return map_from_geojson({"type": "Polygon", "coordinates": [ring]}, name="square")


def test_search_drives_straight_until_contact_then_follows_hand_computed():
    cfg = FIXED
    wf = WallFollower(cfg, PERIOD)
    assert wf.step(True) == Command(0.3, 0.0)
    # 1.0 -> 0.7 -> 0.49 -> 0.343 -> 0.2401: the fourth outside reading crosses the 0.3 threshold.
    means = []
    for _ in range(3):
        wf.step(False)
        means.append(wf.mean)
        assert wf.mode == Mode.SEARCH
    np.testing.assert_allclose(means, [0.7, 0.49, 0.343])
    k = wf.k
    command = wf.step(False)
    assert wf.mode == Mode.FOLLOW and wf.episode == 1
    mean = 0.2401
    d = 2 * (0.5 - mean)
    v_rel = 0.7 * 1.0 + 0.3 * (1 - abs(d))  # starts at 1: no hard brake at the first contact
    omega = 0.5 * (d + math.cos(2 * math.pi * k / 100)) * 0.6
    assert command.v == pytest.approx(v_rel * 0.3)
    assert command.omega == pytest.approx(omega)


def test_contact_must_be_confirmed_for_several_steps():
    """contact_steps=3: the mean is at or below 0.3 from the 4th outside reading on (0.2401, 0.168, ...),
    so following would start at the 6th; an inside reading in between (mean back to 0.418) starts the
    count over, and then 0.292, 0.205, 0.143 are the three steps that confirm the contact."""
    wf = WallFollower(dataclasses.replace(FIXED, contact_steps=3), PERIOD)
    for _ in range(5):
        wf.step(False)
    assert wf.mode == Mode.SEARCH
    wf.step(True)
    assert wf.mean == pytest.approx(0.7 * 0.16807 + 0.3)
    for _ in range(2):
        wf.step(False)
    assert wf.mode == Mode.SEARCH
    wf.step(False)
    assert wf.mode == Mode.FOLLOW and wf.mean == pytest.approx(0.7**3 * (0.7 * 0.16807 + 0.3))


def test_paper_mode_updates_the_mean_twice_and_brakes_at_contact():
    wf = WallFollower(WallFollowerConfig(), PERIOD)
    for _ in range(4):
        command = wf.step(False)
    assert wf.mean == pytest.approx(0.7 * 0.2401)
    d = 2 * (0.5 - 0.7 * 0.2401)
    assert command.v == pytest.approx(0.3 * 0.3 * (1 - d))


def _following(cfg: WallFollowerConfig | None = None) -> WallFollower:
    wf = WallFollower(cfg or FIXED, PERIOD)
    while wf.mode != Mode.FOLLOW:
        wf.step(False)
    return wf


def test_inside_turns_right_outside_turns_left():
    """Boundary on the right: a sensor over the field steers right (towards the boundary)."""
    wf = _following()
    omegas_in = [wf.step(True).omega for _ in range(200)]
    assert max(omegas_in[10:]) <= 1e-6 and min(omegas_in) < -0.3
    wf = _following()
    omegas_out = [wf.step(False).omega for _ in range(150)]
    assert min(omegas_out[5:]) >= -1e-6 and max(omegas_out) > 0.3


def test_lost_inside_searches_again_lost_outside_spirals_left():
    cfg = dataclasses.replace(FIXED, lost_timeout=3.0)
    wf = _following(cfg)
    for _ in range(round(3.0 / PERIOD) + 40):
        wf.step(True)
    assert wf.mode == Mode.SEARCH and wf.losses == 1
    assert wf.step(True) == Command(0.3, 0.0)
    wf = _following(cfg)
    for _ in range(round(3.0 / PERIOD) + 40):
        command = wf.step(False)
    assert wf.mode == Mode.RECOVER
    assert command.v == pytest.approx(0.15) and command.omega > 0
    episode = wf.episode
    for _ in range(5):
        wf.step(True)
    assert wf.mode == Mode.FOLLOW and wf.episode == episode + 1


def test_a_sensor_back_over_the_field_as_the_time_runs_out_is_not_lost():
    """Turning a convex corner slowly, the sensor is outside for seconds; coming back across the line just
    as lost_timeout runs out is the boundary, not "lost inside" (which would search straight into the field
    and throw the path away)."""
    cfg = dataclasses.replace(FIXED, lost_timeout=3.0)
    wf = _following(cfg)
    # The slow mean starts at 0.5 and says "deep outside" after this many outside readings ...
    deep = math.ceil(math.log((1.0 - cfg.lost_level) / 0.5) / math.log(1.0 - PERIOD / cfg.lost_window))
    for _ in range(deep + round(cfg.lost_timeout / PERIOD) - 2):  # ... and the time is up two readings later,
        wf.step(False)
    for _ in range(40):  # when the sensor is back over the field (its mean passes 0.5 on the second)
        wf.step(True)
    assert wf.mode == Mode.FOLLOW and wf.losses == 0 and wf.episode == 1
    wf = _following(cfg)
    for _ in range(deep + round(cfg.lost_timeout / PERIOD) + 5):  # outside for good: lost outside
        wf.step(False)
    assert wf.mode == Mode.RECOVER and wf.losses == 1


def test_lost_outside_homes_to_the_pose_where_the_field_was_sure_not_to_a_flipped_reading():
    """A robot that lost the boundary turning on the spot (its wheels just outside, the short lever arm of a
    Create 2 cliff sensor never reaching back) goes back to the pose where its sensor last surely read the
    field, heading included: two flipped readings outside do not move that pose, and at its position the
    robot turns to its heading instead of turning a fixed angle and driving off in whatever direction."""
    cfg = dataclasses.replace(FIXED, lost_timeout=3.0, recover_turn=2.5, recover_straight=2.0)
    wf = WallFollower(cfg, PERIOD)
    sure = (1.0, 2.0, 0.0)
    for _ in range(20):  # searching straight over the field up to `sure` ...
        wf.step(True, sure)
    stuck = (1.05, 2.0, 1.5)  # ... then out, turned away, two noise flips among the outside readings
    readings = [False] * 10 + [True, True] + [False] * round(4.0 / PERIOD)
    for inside in readings:
        wf.step(inside, stuck)
    assert wf.mode == Mode.RECOVER
    command = wf.step(False, stuck)  # within HOME_REACHED of `sure`: turn back to its heading, on the spot
    assert command.v == 0.0 and command.omega == pytest.approx(-cfg.omega0)
    far = (1.5, 2.0, 0.0)  # away from it: head back to `sure`'s position
    wf = WallFollower(cfg, PERIOD)
    for _ in range(20):
        wf.step(True, sure)
    for inside in readings:
        wf.step(inside, far)
    command = wf.step(False, far)
    assert command.omega == pytest.approx(cfg.omega0) and command.v < 0.01  # turning round towards it first


def test_home_does_not_move_on_flipped_readings_while_recovering():
    """Outside the field, a burst of flipped readings lifts the sensor mean over 1 - contact_threshold for a
    step or two without ending the recovery (that takes contact_steps in a row): home stays the pose where
    the field was sure, not the place the burst came."""
    cfg = dataclasses.replace(FIXED, lost_timeout=3.0, contact_steps=3)
    wf = WallFollower(cfg, PERIOD)
    sure = (1.0, 2.0, 0.0)
    for _ in range(20):
        wf.step(True, sure)
    outside = (1.3, 2.0, 0.0)
    for inside in [False] * 10 + [False] * round(4.0 / PERIOD):
        wf.step(inside, outside)
    assert wf.mode == Mode.RECOVER and wf.last_inside == sure
    burst = (2.5, 2.0, 0.0)
    means = []
    for inside in [True] * 5 + [False] * 3:
        wf.step(inside, burst)
        means.append(wf.mean)
    assert max(means) > 1.0 - cfg.contact_threshold  # the burst passed the level that records home ...
    assert wf.mode == Mode.RECOVER and wf.last_inside == sure  # ... but recovering, home stays put
    for _ in range(10):  # back over the field for sure: following again, and home is recorded again
        wf.step(True, burst)
    assert wf.mode == Mode.FOLLOW and wf.last_inside == burst


def test_the_recovery_spiral_widens_by_spiral_growth_per_loop():
    """An Archimedean spiral: each loop's radius of curvature is spiral_growth larger than the one before (a
    rate per second had made it triple every loop)."""
    cfg = dataclasses.replace(FIXED, lost_timeout=3.0)
    wf = _following(cfg)
    while wf.mode != Mode.RECOVER:
        command = wf.step(False)
    turned, radii = 0.0, []
    for _ in range(round(600.0 / PERIOD)):
        command = wf.step(False)
        turned += command.omega * PERIOD
        if turned >= 2.0 * math.pi * (len(radii) + 1):
            radii.append(command.v / command.omega)
        if len(radii) == 4:
            break
    assert len(radii) == 4
    np.testing.assert_allclose(np.diff(radii), cfg.spiral_growth, rtol=0.05)


def test_paper_never_gives_up_on_the_boundary():
    wf = WallFollower(WallFollowerConfig(), PERIOD)
    while wf.mode != Mode.FOLLOW:
        wf.step(False)
    for _ in range(5000):
        wf.step(True)
    assert wf.mode == Mode.FOLLOW and wf.losses == 0


def test_one_counter_clockwise_lap_with_the_boundary_on_the_right():
    """Noise-free square: from the centre the robot finds the boundary and laps it in vertex (CCW) order."""
    field = square()
    world = SimulatedWorld(
        field, [3.0, 3.0, 0.0], np.random.default_rng(1), WorldConfig(velocity_alphas=(0.0,) * 6, noise_factor=0.0)
    )
    robot = SimulatedRobot(world)
    wf = WallFollower(FIXED, PERIOD)
    ring = field.polygon.exterior
    progress, last, sensor_dist = 0.0, None, []
    for _ in range(int(600 / PERIOD)):
        sample = robot.next_sample()
        command = wf.step(sample.floor)
        robot.drive(command.v, command.omega)
        if wf.mode != Mode.FOLLOW:
            continue
        sensor = world.sensor_position(robot.sensor_offset)
        position = ring.project(shapely.Point(sensor))
        if last is not None:
            progress += (position - last + 12.0) % 24.0 - 12.0  # signed progress along the ring
        last = position
        sensor_dist.append(float(field.distance_to_boundary(sensor)))
        if progress >= field.circumference:
            break
    # Positive progress along the counter-clockwise ring = the field on the left, the boundary on the right.
    assert progress >= field.circumference, "the robot must lap the field counter-clockwise"
    assert max(sensor_dist) < 0.5 and np.mean(np.square(sensor_dist)) < 0.01
    assert wf.losses == 0


def test_leaving_turns_left_on_the_spot_blind_to_the_readings_then_searches_straight():
    wf = WallFollower(FIXED, PERIOD)
    for _ in range(4):
        wf.step(False)
    assert wf.mode == Mode.FOLLOW
    wf.leave(0.5 * math.pi)
    turn = 0.0
    while True:
        command = wf.step(False)  # the sensor sweeps back over the line: no contact while turning
        if command.omega == 0.0:
            break
        assert command == Command(0.0, FIXED.omega0) and wf.mode == Mode.SEARCH
        turn += command.omega * PERIOD
    assert turn == pytest.approx(0.5 * math.pi, abs=FIXED.omega0 * PERIOD)
    assert command == Command(FIXED.v0, 0.0)
    for _ in range(3):
        wf.step(False)
    assert wf.mode == Mode.FOLLOW and wf.episode == 2  # the next boundary
