"""Small planar-geometry helpers shared by every stage (SI units, radians, REP 103 frames)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

TWO_PI = 2.0 * np.pi


def wrap_angle(angle: ArrayLike) -> NDArray[np.float64] | float:
    """Wrap angles to the half-open interval (-pi, pi].

    ``-pi`` maps to ``+pi`` so that every heading has exactly one representation.
    """
    a = np.asarray(angle, dtype=float)
    wrapped = np.pi - np.mod(np.pi - a, TWO_PI)
    if wrapped.ndim == 0:
        return float(wrapped)
    return wrapped


def rotation(theta: float) -> NDArray[np.float64]:
    """2x2 rotation matrix R(theta) taking robot-frame vectors into the world frame."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def sensor_points(poses: NDArray[np.float64], offset: ArrayLike) -> NDArray[np.float64]:
    """Sensor positions x_s = x_r + R(phi_r) * offset for one pose (3,) or many poses (N, 3)."""
    p = np.asarray(poses, dtype=float)
    ox, oy = np.asarray(offset, dtype=float)
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    return np.stack([p[..., 0] + c * ox - s * oy, p[..., 1] + s * ox + c * oy], axis=-1)


def body_point(x: float, y: float, theta: float, offset: tuple[float, float]) -> tuple[float, float]:
    """:func:`sensor_points` for one pose on plain floats: the localizer calls it every 20 Hz step, where a
    numpy call costs microseconds."""
    c, s = math.cos(theta), math.sin(theta)
    return x + c * offset[0] - s * offset[1], y + s * offset[0] + c * offset[1]


def compose(pose: ArrayLike, delta: ArrayLike) -> NDArray[np.float64]:
    """Apply an increment (dx, dy, dtheta) given in the frame of ``pose``; heading wrapped."""
    x, y, th = np.asarray(pose, dtype=float)
    dx, dy, dth = np.asarray(delta, dtype=float)
    c, s = np.cos(th), np.sin(th)
    return np.array([x + c * dx - s * dy, y + s * dx + c * dy, wrap_angle(th + dth)])


def relative(pose_from: ArrayLike, pose_to: ArrayLike) -> NDArray[np.float64]:
    """The increment (dx, dy, dtheta) in the frame of ``pose_from`` that leads to ``pose_to``."""
    x0, y0, th0 = np.asarray(pose_from, dtype=float)
    x1, y1, th1 = np.asarray(pose_to, dtype=float)
    c, s = np.cos(th0), np.sin(th0)
    ddx, ddy = x1 - x0, y1 - y0
    return np.array([c * ddx + s * ddy, -s * ddx + c * ddy, wrap_angle(th1 - th0)])
