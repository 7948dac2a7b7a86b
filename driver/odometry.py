"""Wheel odometry from Create 2 encoder counts (packets 43/44), never from packets 19/20.

Pure functions: the serial driver and the in-process simulator both feed raw 16-bit counts through them,
so the two backends cannot disagree about odometry.
"""

from __future__ import annotations

import math

from driver.robot_model import CREATE2, RobotModel

ENCODER_MODULUS = 65536
_HALF = ENCODER_MODULUS // 2


def encoder_delta(previous: int, current: int) -> int:
    """Signed count difference across the 16-bit wrap, in both directions.

    65530 -> 5 is +11 and 5 -> 65530 is -11 (the libcreate bug #71 gives +65526 for the latter).
    Accepts raw values as unsigned (0..65535) or signed (-32768..32767) 16-bit numbers.
    """
    return ((current - previous + _HALF) % ENCODER_MODULUS) - _HALF


def wheel_increment(d_left_counts: int, d_right_counts: int, model: RobotModel = CREATE2) -> tuple[float, float, float]:
    """Pose increment (dx, dy, dtheta) in the robot frame at the start of the motion.

    The wheels are assumed to have turned at constant speeds, so the robot moved on a circular arc.
    """
    d_left = d_left_counts * model.metres_per_count
    d_right = d_right_counts * model.metres_per_count
    distance = 0.5 * (d_left + d_right)
    dtheta = (d_right - d_left) / model.wheel_base
    if abs(dtheta) < 1e-9:
        return distance, 0.0, dtheta
    radius = distance / dtheta
    return radius * math.sin(dtheta), radius * (1.0 - math.cos(dtheta)), dtheta
