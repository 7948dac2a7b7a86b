"""The wheels of a real Create 2: speed control on the encoders, systematic errors, slip.

How the robot moves (create2 world):

- Drive Direct (145) takes whole mm/s per wheel, at most 500 mm/s: the command is quantised and limited
  like the serial driver does it (:meth:`antnav.driver.robot_model.RobotModel.drive_direct_mm`).
- The firmware regulates each wheel's speed from its own encoder, using the *nominal* wheel radius. So
  the encoders count (about) the commanded rotation, plus the controller's tracking error (relative
  ``speed_noise``, correlated over ``speed_noise_time``); the encoders count whatever the wheel really
  turned, quantised and wrapped at 16 bits.
- On the ground each wheel travels its rotation x its *true* radius x (1 - slip). The systematic errors
  dominate on unmodified differential-drive robots (UMBmark, Borenstein & Feng 1996): a wheel base that
  differs from the nominal (true = nominal x (1 + e_b)) and unequal wheel radii (ratio right/left). Both
  are drawn once per run. Slip is each wheel's own positive random fraction of its travel, mean ``slip``,
  correlated over ``slip_time`` (the square of a unit Ornstein-Uhlenbeck process), larger while turning:
  turning on the spot scrubs the tyres' contact patches sideways and drags the caster, so the slip scale
  grows by ``turn_slip`` x the share of the wheels' speeds that is turning.

Odometry from these encoders with the nominal model (driver.odometry) is therefore biased, not only noisy:
a turn on the spot of true angle a is counted as a x (1 + e_b), and a straight line bends by the radius ratio.
Random numbers are drawn on a fixed 50 ms grid of robot time, whatever step the caller integrates with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from antnav.driver.robot_model import CREATE2, RobotModel

#: Slip and tracking noise are drawn once per this much robot time (the paper's 20 Hz).
NOISE_PERIOD = 0.05
#: A wheel never loses more than this fraction of its travel to slip (more would be a stuck robot).
MAX_SLIP = 0.5


@dataclass(frozen=True)
class WheelErrors:
    """The systematic errors of one robot, drawn once per run (or set)."""

    #: True / nominal wheel base.
    wheel_base_scale: float = 1.0
    #: True right / left wheel radius.
    wheel_ratio: float = 1.0
    #: True / nominal mean wheel radius.
    wheel_scale: float = 1.0

    @property
    def radius_scales(self) -> tuple[float, float]:
        """(left, right) true / nominal radius: their mean is ``wheel_scale``, their ratio ``wheel_ratio``."""
        left = 2.0 * self.wheel_scale / (1.0 + self.wheel_ratio)
        return left, left * self.wheel_ratio


@dataclass(frozen=True)
class SlipConfig:
    slip: float = 0.02
    slip_time: float = 0.3
    turn_slip: float = 1.0
    speed_noise: float = 0.01
    speed_noise_time: float = 0.1


def _ou_factor(correlation_time: float, period: float = NOISE_PERIOD) -> tuple[float, float]:
    """(a, b) of the exact discrete Ornstein-Uhlenbeck step x <- a x + b n of unit stationary variance."""
    a = math.exp(-period / correlation_time)
    return a, math.sqrt(1.0 - a * a)


class Create2Wheels:
    """Commanded wheel speeds -> encoder counts and true ground travel of each wheel."""

    def __init__(
        self, errors: WheelErrors, slip: SlipConfig, rng: np.random.Generator, model: RobotModel = CREATE2
    ) -> None:
        self.errors = errors
        self.config = slip
        self.model = model
        self.rng = rng
        self.command_mm = (0, 0)  # (left, right) as Drive Direct holds them
        self.wheel_base = model.wheel_base * errors.wheel_base_scale
        self._radius = errors.radius_scales
        self._slip_ou = _ou_factor(slip.slip_time)
        self._speed_ou = _ou_factor(slip.speed_noise_time)
        # Stationary start, so the first seconds are not special.
        self._slip_state = rng.normal(0.0, 1.0, 2)
        self._speed_state = rng.normal(0.0, 1.0, 2)
        self.encoder_float = [0.0, 0.0]

    def set_command(self, v: float, omega: float) -> None:
        self.command_mm = self.model.drive_direct_mm(v, omega)

    def draw(self) -> None:
        """New slip and tracking-error values for the next noise period."""
        n = self.rng.normal(0.0, 1.0, 4)
        a, b = self._slip_ou
        self._slip_state = a * self._slip_state + b * n[:2]
        a, b = self._speed_ou
        self._speed_state = a * self._speed_state + b * n[2:]

    def slip_fractions(self) -> tuple[float, float]:
        """Each wheel's current slip: scale x (1 + turn_slip x turning share) x (OU state)^2."""
        left, right = self.command_mm
        total = abs(left) + abs(right)
        turning = abs(right - left) / total if total else 0.0  # 1 on the spot, 0 straight ahead
        scale = self.config.slip * (1.0 + self.config.turn_slip * turning)
        s = np.minimum(scale * self._slip_state**2, MAX_SLIP)
        return float(s[0]), float(s[1])

    def step(self, dt: float, on_ground: bool = True) -> tuple[float, float]:
        """Turn the wheels for ``dt`` s: encoders count the rotation; returns each wheel's ground travel (m)."""
        left_mm, right_mm = self.command_mm
        tracking = 1.0 + self.config.speed_noise * self._speed_state
        # Rotation as the encoders see it, in metres of nominal wheel circumference.
        turned_left = left_mm / 1000.0 * float(tracking[0]) * dt
        turned_right = right_mm / 1000.0 * float(tracking[1]) * dt
        per_count = self.model.metres_per_count
        self.encoder_float[0] += turned_left / per_count
        self.encoder_float[1] += turned_right / per_count
        if not on_ground:
            return 0.0, 0.0
        slip_left, slip_right = self.slip_fractions()
        return (
            turned_left * self._radius[0] * (1.0 - slip_left),
            turned_right * self._radius[1] * (1.0 - slip_right),
        )
