"""Wheel odometry from Create 2 encoder counts (packets 43/44), never from packets 19/20.

Pure code: the serial driver and the in-process simulator both feed raw 16-bit counts through it, so the
two backends cannot disagree about odometry. :class:`OdometryIntegrator` adds the pose in the odom frame,
its covariance and the rejection of implausible jumps on top of the two functions.
"""

from __future__ import annotations

import math

import numpy as np

from antnav.driver.robot_model import CREATE2, RobotModel
from antnav.localization.geometry import wrap_angle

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


#: Siegwart's error constants k_r, k_l (Introduction to Autonomous Mobile Robots, 2004, sec. 5.2.4): the
#: variance of each wheel's travel grows by k * |travel|. 1e-3 m means a wheel's travel is uncertain by
#: about 3 cm (1 sigma) after 1 m. libcreate uses an untuned 1 (sigma 1 m after 1 m); ours is a modest
#: carpet/tile figure for the Create 2, to be tuned with `antnav replay` on real logs.
DEFAULT_K = 1e-3
#: A wheel may move this many times what max_wheel_speed allows in the elapsed time before the delta
#: counts as a jump (counter reset, back-driven wheel, misaligned bytes) ...
JUMP_MARGIN = 2.0
#: ... plus this many counts of quantisation slack.
JUMP_SLACK_COUNTS = 2


class OdometryIntegrator:
    """Pose (x, y, theta) in the odom frame and its 3x3 covariance, integrated from raw encoder counts.

    The mean follows :func:`wheel_increment` (an exact arc per step, like the simulator); the covariance
    follows Siegwart's propagation P <- F_p P F_p^T + F_rl Sigma F_rl^T with Sigma = diag(k_r |ds_r|,
    k_l |ds_l|) and the Jacobians at the mid-step heading. A step whose counts moved further than the
    robot can drive in the elapsed time is rejected: counted in ``rejected_jumps``, not integrated, and
    its counts become the new reference (so a counter reset costs one step, not the rest of the run).
    """

    def __init__(
        self,
        model: RobotModel = CREATE2,
        k_r: float = DEFAULT_K,
        k_l: float = DEFAULT_K,
        jump_margin: float = JUMP_MARGIN,
    ) -> None:
        self.model = model
        self.k_r = float(k_r)
        self.k_l = float(k_l)
        self.jump_margin = float(jump_margin)
        self.pose = np.zeros(3)
        self.covariance = np.zeros((3, 3))
        self.rejected_jumps = 0
        self._reference: tuple[int, int] | None = None

    def reseed(self, left_counts: int | None = None, right_counts: int | None = None) -> None:
        """Take these counts (or the next ones seen) as the reference, e.g. after a reconnect or Reset."""
        self._reference = None if left_counts is None or right_counts is None else (left_counts, right_counts)

    def _plausible(self, d_left: int, d_right: int, elapsed: float) -> bool:
        reach = self.model.max_wheel_speed * max(elapsed, 0.0) * self.jump_margin / self.model.metres_per_count
        limit = reach + JUMP_SLACK_COUNTS
        return abs(d_left) <= limit and abs(d_right) <= limit

    def update(self, left_counts: int, right_counts: int, elapsed: float) -> tuple[float, float, float]:
        """Integrate the counts of a new sample taken ``elapsed`` robot seconds after the previous one.

        Returns the accepted increment (dx, dy, dtheta) in the robot frame of the previous pose; zero for
        the first sample (it sets the reference) and for a rejected jump.
        """
        reference, self._reference = self._reference, (left_counts, right_counts)
        if reference is None:
            return 0.0, 0.0, 0.0
        d_left = encoder_delta(reference[0], left_counts)
        d_right = encoder_delta(reference[1], right_counts)
        if not self._plausible(d_left, d_right, elapsed):
            self.rejected_jumps += 1
            return 0.0, 0.0, 0.0
        increment = wheel_increment(d_left, d_right, self.model)
        self._propagate_covariance(d_left * self.model.metres_per_count, d_right * self.model.metres_per_count)
        x, y, theta = self.pose
        dx, dy, dtheta = increment
        cos_t, sin_t = math.cos(theta), math.sin(theta)
        self.pose = np.array([x + cos_t * dx - sin_t * dy, y + sin_t * dx + cos_t * dy, wrap_angle(theta + dtheta)])
        return increment

    def _propagate_covariance(self, d_left: float, d_right: float) -> None:
        base = self.model.wheel_base
        distance = 0.5 * (d_left + d_right)
        heading = self.pose[2] + 0.5 * (d_right - d_left) / base
        cos_h, sin_h = math.cos(heading), math.sin(heading)
        f_pose = np.array([[1.0, 0.0, -distance * sin_h], [0.0, 1.0, distance * cos_h], [0.0, 0.0, 1.0]])
        half_over_b = distance / (2.0 * base)
        f_wheels = np.array(  # columns: right wheel, left wheel
            [
                [0.5 * cos_h - half_over_b * sin_h, 0.5 * cos_h + half_over_b * sin_h],
                [0.5 * sin_h + half_over_b * cos_h, 0.5 * sin_h - half_over_b * cos_h],
                [1.0 / base, -1.0 / base],
            ]
        )
        wheel_cov = np.diag([self.k_r * abs(d_right), self.k_l * abs(d_left)])
        self.covariance = f_pose @ self.covariance @ f_pose.T + f_wheels @ wheel_cov @ f_wheels.T
