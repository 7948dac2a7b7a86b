"""Physical constants of the iRobot Create 2 (OI spec p.5 and the public create_description model)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

#: Cliff sensor positions in base_link (metres), from the create_description model of the Create 2.
CLIFF_SENSOR_POSITIONS: dict[str, tuple[float, float]] = {
    "left": (0.07, 0.14),
    "front-left": (0.15, 0.04),
    "front-right": (0.15, -0.04),
    "right": (0.07, -0.14),
}


@dataclass(frozen=True)
class RobotModel:
    """Differential-drive geometry and encoder resolution."""

    counts_per_revolution: float = 508.8
    wheel_diameter: float = 0.072
    wheel_base: float = 0.235
    body_diameter: float = 0.3485
    max_wheel_speed: float = 0.5  # m/s, Drive Direct limit (500 mm/s)
    cliff_sensors: dict[str, tuple[float, float]] = field(default_factory=lambda: dict(CLIFF_SENSOR_POSITIONS))

    @property
    def metres_per_count(self) -> float:
        return math.pi * self.wheel_diameter / self.counts_per_revolution

    def wheel_speeds(self, v: float, omega: float) -> tuple[float, float]:
        """(left, right) wheel speeds in m/s for body velocities v (m/s) and omega (rad/s)."""
        half = 0.5 * self.wheel_base
        return v - half * omega, v + half * omega

    def drive_direct_mm(self, v: float, omega: float) -> tuple[int, int]:
        """(left, right) whole mm/s for Drive Direct (145): both scaled down together beyond the wheel speed
        limit, so the curvature stays, then rounded (the OI takes integers) and clamped to +-500."""
        left, right = self.wheel_speeds(v, omega)
        peak = max(abs(left), abs(right))
        if peak > self.max_wheel_speed:
            scale = self.max_wheel_speed / peak
            left, right = left * scale, right * scale
        limit = round(self.max_wheel_speed * 1000.0)
        return max(-limit, min(limit, round(left * 1000.0))), max(-limit, min(limit, round(right * 1000.0)))

    def body_velocity(self, left: float, right: float) -> tuple[float, float]:
        """(v, omega) from (left, right) wheel speeds in m/s."""
        return 0.5 * (left + right), (right - left) / self.wheel_base


CREATE2 = RobotModel()
