"""The in-process simulated robot: the :class:`antnav.driver.interface.Robot` backend the bench uses.

It skips the serial protocol entirely but shares the world, the encoder quantisation and the odometry
code with the serial mock, so the localizer sees the same kind of data through either backend.
"""

from __future__ import annotations

from types import TracebackType

import numpy as np
from numpy.typing import NDArray

from antnav.driver.interface import RobotSample
from antnav.firmware_mock.world import SimulatedWorld

#: The paper's sensor: 0.3 m ahead of the odometry frame.
PAPER_SENSOR_OFFSET = (0.3, 0.0)


class SimulatedRobot:
    """A robot whose samples come from a :class:`SimulatedWorld` every ``period`` seconds of robot time."""

    #: Samples are made on demand, as fast as the CPU goes (see :attr:`antnav.driver.interface.Robot.real_time`).
    real_time = False

    def __init__(
        self,
        world: SimulatedWorld,
        sensor_offset: tuple[float, float] = PAPER_SENSOR_OFFSET,
        period: float = 0.05,
        noise_factor: float | None = None,
    ) -> None:
        self.world = world
        self.sensor_offset = (float(sensor_offset[0]), float(sensor_offset[1]))
        self.period = float(period)
        self.noise_factor = noise_factor
        self._samples = 0

    @property
    def truth(self) -> NDArray[np.float64]:
        """Ground-truth pose (x, y, theta) in the map frame; never available to the localizer."""
        return self.world.pose.copy()

    def next_sample(self, timeout: float = 0.0) -> RobotSample:
        self.world.advance(self.period)
        self._samples += 1
        left, right = self.world.encoder_counts
        return RobotSample(
            robot_time=self.world.time,
            wall_time=self.world.time,
            left_counts=left,
            right_counts=right,
            floor=self.world.binary_reading(self.sensor_offset, self.noise_factor),
            frames_good=self._samples,
        )

    def drive(self, v: float, omega: float) -> None:
        self.world.set_command(v, omega)

    def stop(self) -> None:
        self.world.set_command(0.0, 0.0)

    def close(self) -> None:
        self.stop()

    def __enter__(self) -> SimulatedRobot:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
