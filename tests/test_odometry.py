"""Encoder wrap, wheel increments, and the pose + covariance integrator with jump rejection."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from antnav.driver.odometry import OdometryIntegrator, encoder_delta, wheel_increment
from antnav.driver.robot_model import CREATE2

MPC = CREATE2.metres_per_count  # pi * 72 mm / 508.8 = 0.4446 mm
B = CREATE2.wheel_base
FRAME = 0.015


def test_one_count_is_0_4446_mm():
    per_count = CREATE2.metres_per_count
    assert per_count == pytest.approx(0.0004446, abs=1e-7)


@pytest.mark.parametrize(
    ("previous", "current", "delta"),
    [
        (65530, 5, 11),  # forwards through 65535 -> 0
        (5, 65530, -11),  # backwards through 0 -> 65535 (libcreate #71 gives +65526 here)
        (32767, -32768, 1),  # the same wrap in signed form (packets 43/44 are signed)
        (-32768, 32767, -1),
        (65535, 0, 1),
        (0, 65535, -1),
        (100, 100, 0),
        (1000, 1017, 17),
        (-5, 5, 10),  # signed and unsigned views of the same counter mix
    ],
)
def test_encoder_delta_wraps_both_ways(previous, current, delta):
    assert encoder_delta(previous, current) == delta


@given(st.integers(0, 65535), st.integers(-32768, 32767))
def test_encoder_delta_inverts_any_signed_step(start, step):
    assert encoder_delta(start, (start + step) % 65536) == step


def _drive(integrator, left_steps, right_steps, start=(65500, 65500)):
    """Feed per-frame count steps starting from ``start`` (near the wrap), one frame of 15 ms each."""
    left, right = start
    integrator.update(left, right, FRAME)
    for dl, dr in zip(left_steps, right_steps, strict=True):
        left, right = (left + dl) % 65536, (right + dr) % 65536
        integrator.update(left, right, FRAME)


def test_straight_line_forwards_through_the_wrap():
    odo = OdometryIntegrator()
    _drive(odo, [10] * 100, [10] * 100)
    assert odo.pose == pytest.approx([1000 * MPC, 0.0, 0.0], abs=1e-12)
    assert odo.rejected_jumps == 0


def test_straight_line_backwards_through_the_wrap():
    odo = OdometryIntegrator()
    _drive(odo, [-10] * 100, [-10] * 100, start=(30, 30))
    assert odo.pose == pytest.approx([-1000 * MPC, 0.0, 0.0], abs=1e-12)


def test_pure_rotation():
    odo = OdometryIntegrator()
    _drive(odo, [-5] * 60, [5] * 60)
    expected_theta = 2 * 300 * MPC / B  # (d_right - d_left) / b
    assert odo.pose[:2] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert odo.pose[2] == pytest.approx(expected_theta, abs=1e-12)


def test_heading_wraps_to_minus_pi_pi():
    odo = OdometryIntegrator()
    quarter_turn = round(math.pi / 2 * B / 2 / MPC)  # counts per wheel for about 90 degrees
    _drive(odo, [-10] * (3 * quarter_turn // 10), [10] * (3 * quarter_turn // 10))
    assert -math.pi < odo.pose[2] < 0.0  # about 270 degrees ccw is about -90 degrees


def test_arc_matches_the_circle_in_one_step_or_many():
    # left 6, right 10 counts a frame for 200 frames: a circle of radius R = (b/2)(dl+dr)/(dr-dl)
    d_left, d_right = 6 * 200 * MPC, 10 * 200 * MPC
    radius = 0.5 * B * (d_left + d_right) / (d_right - d_left)
    theta = (d_right - d_left) / B
    expected = [radius * math.sin(theta), radius * (1 - math.cos(theta)), theta]
    many = OdometryIntegrator()
    _drive(many, [6] * 200, [10] * 200)
    assert many.pose == pytest.approx(expected, abs=1e-9)
    one = OdometryIntegrator()
    one.update(0, 0, 0.0)
    one.update(1200, 2000, 3.0)
    assert one.pose == pytest.approx(expected, abs=1e-12)
    assert wheel_increment(1200, 2000) == pytest.approx(tuple(expected), abs=1e-12)


def test_covariance_of_one_straight_step_by_hand():
    odo = OdometryIntegrator(k_r=0.01, k_l=0.01)
    odo.update(0, 0, FRAME)
    odo.update(20, 20, FRAME)
    d = 20 * MPC
    # Siegwart: P = F_rl diag(k d, k d) F_rl^T at heading 0 with ds = d:
    # F_rl = [[1/2, 1/2], [d/(2b), -d/(2b)], [1/b, -1/b]]
    kd = 0.01 * d
    expected = np.array(
        [
            [kd / 2, 0.0, 0.0],
            [0.0, 2 * kd * (d / (2 * B)) ** 2, kd * d / B**2],
            [0.0, kd * d / B**2, 2 * kd / B**2],
        ]
    )
    assert odo.covariance == pytest.approx(expected, rel=1e-12, abs=1e-18)


def test_covariance_grows_and_stays_symmetric_positive_semidefinite():
    odo = OdometryIntegrator()
    _drive(odo, [6] * 300, [10] * 300)
    cov = odo.covariance
    assert np.allclose(cov, cov.T)
    assert np.all(np.linalg.eigvalsh(cov) >= -1e-15)
    assert cov[0, 0] > 0 and cov[1, 1] > 0 and cov[2, 2] > 0
    later = OdometryIntegrator()
    _drive(later, [6] * 600, [10] * 600)
    assert np.trace(later.covariance) > np.trace(cov)


def test_standing_still_adds_no_uncertainty():
    odo = OdometryIntegrator()
    _drive(odo, [0] * 50, [0] * 50)
    assert np.all(odo.covariance == 0.0)


def test_implausible_jump_is_rejected_counted_and_reseeds():
    odo = OdometryIntegrator()
    odo.update(100, 100, FRAME)
    # 500 mm/s for 15 ms is about 17 counts; 2x margin + 2 counts slack allows 35.7; 1000 is a jump
    assert odo.update(1100, 1100, FRAME) == (0.0, 0.0, 0.0)
    assert odo.rejected_jumps == 1
    assert np.all(odo.pose == 0.0)
    step = odo.update(1110, 1110, FRAME)  # the jump's counts are the new reference
    assert step[0] == pytest.approx(10 * MPC)
    assert odo.rejected_jumps == 1


def test_jump_limit_scales_with_elapsed_time():
    odo = OdometryIntegrator()
    odo.update(0, 0, FRAME)
    odo.update(35, 35, FRAME)  # just inside 35.7
    assert odo.rejected_jumps == 0
    odo.update(35 + 37, 35, FRAME)  # one wheel beyond
    assert odo.rejected_jumps == 1
    odo.update(72 + 600, 35 + 600, 0.5)  # 600 counts in 0.5 s is 267 mm/s: fine
    assert odo.rejected_jumps == 1


def test_reseed_after_a_reconnect():
    odo = OdometryIntegrator()
    odo.update(0, 0, FRAME)
    odo.update(10, 10, FRAME)
    odo.reseed()
    assert odo.update(40000, 40000, FRAME) == (0.0, 0.0, 0.0)  # new reference, not a jump
    assert odo.rejected_jumps == 0
    assert odo.pose[0] == pytest.approx(10 * MPC)
