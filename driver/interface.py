"""The one robot interface the onboard loop talks to.

Two backends implement it: the serial Create 2 driver (:mod:`antnav.driver.create2`) and the in-process
simulated robot the bench uses (:mod:`antnav.firmware_mock.sim_robot`). The loop never knows which one it has.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import Protocol, runtime_checkable


class RobotError(RuntimeError):
    """A problem a robot owner can act on; the message is one line that names it and the likely fix."""


class RobotTimeout(RobotError):
    """No valid sensor data arrived in time (stream lost, robot not answering)."""


class SafetyStop(RobotError):
    """The robot must not drive on (wheel drop, bump, unrequested mode change, low battery, lost stream).

    The backend has already stopped the wheels when this is raised.
    """


@dataclass(frozen=True)
class RobotSample:
    """One sensor reading of the robot, as the loop consumes it.

    ``robot_time`` is the robot's own clock in seconds (for the Create 2: stream slots of 15 ms counted
    since the stream started), so a mock running N times faster than real time clocks the loop N times
    faster and a slow laptop never changes the maths. ``wall_time`` is ``time.monotonic()`` at reception
    (the simulator uses its robot time).
    """

    robot_time: float
    wall_time: float
    left_counts: int  # raw encoder counts, unsigned 16-bit, wrapping
    right_counts: int
    floor: bool  # binary floor signal: True when the boundary sensor is over the field
    packets: Mapping[int, int] = field(default_factory=dict)  # decoded sensor packets by id
    frames_good: int = 0
    frames_bad: int = 0
    raw: bytes = b""  # the serial bytes this sample was decoded from (empty in simulation), for logs


@runtime_checkable
class Robot(Protocol):
    """What the onboard loop needs from a robot."""

    #: Position (x, y) in base_link, metres, of the sensor that gives the binary floor signal.
    sensor_offset: tuple[float, float]
    #: True when samples come on the robot's own clock (a Create 2 streams every 15 ms, whatever the laptop
    #: does), so a loop that falls behind loses real time; False for a simulator that makes the next sample
    #: when asked, as fast as the CPU goes: nothing is late there, and the log waits for the disk instead of
    #: dropping records.
    real_time: bool

    def next_sample(self, timeout: float) -> RobotSample:
        """Block until the next sensor reading (at most ``timeout`` wall seconds).

        Raises :class:`RobotTimeout` when none arrives and :class:`SafetyStop` when driving must end.
        """
        ...

    def drive(self, v: float, omega: float) -> None:
        """Command body velocities in SI units (m/s, rad/s, REP 103: x forward, counter-clockwise +)."""
        ...

    def stop(self) -> None:
        """Stop the wheels now."""
        ...

    def close(self) -> None:
        """Stop the wheels and release the robot (the Create 2 is left in Passive so it charges)."""
        ...

    def __enter__(self) -> Robot: ...

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None: ...
