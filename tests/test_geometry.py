"""Angle wrapping and pose algebra."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from antnav.localization.geometry import compose, relative, sensor_points, wrap_angle

angles = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)


@given(angles)
def test_wrap_angle_range_and_equivalence(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-6)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-6)


def test_wrap_angle_edges():
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(3 * math.pi / 2) == -math.pi / 2
    np.testing.assert_allclose(wrap_angle(np.array([0.0, 2 * math.pi, -3 * math.pi])), [0.0, 0.0, math.pi])


poses = st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-3.1, 3.1))


@given(poses, poses)
def test_relative_inverts_compose(a, b):
    delta = relative(a, b)
    np.testing.assert_allclose(compose(a, delta)[:2], b[:2], atol=1e-9)
    assert math.isclose(math.cos(compose(a, delta)[2] - b[2]), 1.0, abs_tol=1e-9)


def test_sensor_point_of_rotated_robot():
    pts = sensor_points(np.array([[1.0, 2.0, math.pi / 2]]), (0.3, 0.0))
    np.testing.assert_allclose(pts, [[1.0, 2.3]], atol=1e-12)
