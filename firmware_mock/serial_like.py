"""The in-process robot "as the loop sees it": the serial path's ingredients without a serial port.

:class:`~antnav.firmware_mock.sim_robot.SimulatedRobot` hands the localizer exactly what the paper's
simulation did: one sample per 50 ms step, a binary reading, commands acting at once. A Create 2 behind
the serial driver differs, and :class:`SerialLikeRobot` has each difference, each switchable
(``--backend serial-like --backend-set KEY=VALUE``, :data:`SERIAL_LIKE_SETTINGS`):

- ``period``: a sample every 15 ms of robot time (the OI stream). Driven by the real
  :class:`antnav.hil.loop.Loop`, whose 50 ms tick grid then closes on frames 45 or 60 ms apart.
- ``floor=learned``: the floor bit comes from the cliff *signal* through driver.floor_signal's online
  threshold with hysteresis and debounce (``debounce`` frames), as `antnav run` does by default;
  ``floor=binary`` takes the world's binary reading every frame instead.
- ``latency``: a command takes effect this many 15 ms slots after the sample it answers (0: the very
  next slot, like SimulatedRobot); ``late``: each command is one more slot late with this probability
  (repeatedly, a geometric number of slots: a loop descheduled now and then).
- ``stalls`` per robot minute of stream stalls, ``stall_time`` long on average (exponential): the stream
  sends nothing while the robot keeps driving; after ``stall_stop`` robot seconds :meth:`next_sample`
  raises :class:`RobotTimeout` once, so the loop stops the wheels, as it does with a real robot. Robot
  time counts the frames received, as the serial driver does, so a stall does not advance it.

The defaults are what the serial path showed in `antnav bench loop --speed 20` on the
2-core development machine: the loop's latency p50 well under a slot but p99 several slots (``late``
0.05), and the loop's stall watchdog fired about 5 times in 1200 robot seconds (``stalls`` 0.25).
Deterministic for a seed: everything random comes from the Generator given.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Iterable
from types import TracebackType

import numpy as np
from numpy.typing import NDArray

from antnav.driver.floor_signal import CLIFF_SIGNAL_PACKETS, CliffFloorSignal
from antnav.driver.interface import RobotSample, RobotTimeout
from antnav.driver.oi.spec import STREAM_PERIOD
from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS
from antnav.firmware_mock.sensors import CliffSensorConfig
from antnav.firmware_mock.settings import Setting, Settings, resolve
from antnav.firmware_mock.world import World

OPTION = "--backend-set"
SERIAL_LIKE_SETTINGS: tuple[Setting, ...] = (
    Setting("period", STREAM_PERIOD, 0.005, 0.05, "sample period, s (the Create 2 streams every 15 ms)"),
    Setting(
        "floor",
        "learned",
        help="floor bit from the cliff signal's learned threshold, or binary readings",
        choices=("learned", "binary"),
    ),
    Setting("debounce", 2, 1, 20, "frames in a row the learned threshold needs to change side", True),
    Setting("latency", 1, 0, 20, "slots after its sample before a command acts", True),
    Setting("late", 0.05, 0.0, 0.9, "probability of each further slot of command latency", False),
    Setting("stalls", 0.25, 0.0, 60.0, "stream stalls per robot minute"),
    Setting("stall_time", 0.5, 0.015, 10.0, "mean stall duration, robot s"),
    Setting("stall_stop", 0.2, 0.015, 5.0, "robot s of silence after which the loop stops the wheels"),
)
BACKEND_SETTINGS: dict[str, tuple[Setting, ...]] = {"sim": (), "serial-like": SERIAL_LIKE_SETTINGS}
BACKENDS: tuple[str, ...] = tuple(BACKEND_SETTINGS)


def backend_settings(name: str, assignments: Iterable[str] = ()) -> Settings:
    """Resolve ``--backend NAME --backend-set KEY=VALUE ...`` (SettingError, one line, on bad input)."""
    return resolve("backend", name, BACKEND_SETTINGS, assignments, OPTION)


def cliff_sensor_name(offset: tuple[float, float]) -> str | None:
    """The cliff sensor mounted at ``offset``, or None (e.g. the paper's sensor 0.3 m ahead)."""
    for name, position in CLIFF_SENSOR_POSITIONS.items():
        if np.allclose(position, offset):
            return name
    return None


class SerialLikeRobot:
    """A :class:`antnav.driver.interface.Robot` over a world, with the serial path's ingredients."""

    #: Samples are made on demand, in robot time (see :attr:`antnav.driver.interface.Robot.real_time`).
    real_time = False

    def __init__(
        self,
        world: World,
        sensor_offset: tuple[float, float],
        rng: np.random.Generator,
        settings: Settings,
        noise_factor: float = 0.1,
        field: str = "bright",
    ) -> None:
        self.world = world
        self.sensor_offset = (float(sensor_offset[0]), float(sensor_offset[1]))
        self.settings = settings
        self.period = settings.number("period")
        self.latency = settings.count("latency")
        self.late = settings.number("late")
        self.stall_stop = settings.number("stall_stop")
        self._stall_rate = settings.number("stalls") / 60.0
        self._stall_mean = settings.number("stall_time")
        self.noise_factor = float(noise_factor)
        self.command_rng, self.stall_rng, self.cliff_rng = rng.spawn(3)
        self._offsets: NDArray[np.float64] = np.array([self.sensor_offset])
        self._cliff_config = CliffSensorConfig(noise_factor=self.noise_factor)
        self.floor = None
        if settings["floor"] == "learned":
            # The packet id only names the signal; the world reads it at the robot's own sensor offset.
            name = cliff_sensor_name(self.sensor_offset) or "right"
            self.floor = CliffFloorSignal(name, field=field, debounce=settings.count("debounce"))
            self._packet = CLIFF_SIGNAL_PACKETS[name]
        self._slots = 0  # slots of robot time simulated
        self._frames = 0  # frames delivered (the driver's robot time)
        self._pending: collections.deque[tuple[int, float, float]] = collections.deque()  # (slot, v, omega)
        self._last_effect = 0
        self._next_stall = self._stall_gap()
        self._stall_start = self._stall_end = -math.inf
        self._stall_reported = True
        #: Counters for reports and tests.
        self.stalls = 0
        self.late_commands = 0

    @property
    def truth(self) -> NDArray[np.float64]:
        """Ground-truth pose (x, y, theta) in the map frame; never available to the localizer."""
        return self.world.pose.copy()

    # -- the stream ---------------------------------------------------------------------------------------
    def next_sample(self, timeout: float = 0.0) -> RobotSample:
        """The next frame; ``timeout`` is ignored (robot time, not wall time, decides everything here)."""
        while True:
            self._apply_commands(self._slots + 1)
            self.world.advance(self.period)
            self._slots += 1
            now = self._slots * self.period
            if self._stalled(now):
                if not self._stall_reported and now - self._stall_start >= self.stall_stop - 1e-9:
                    self._stall_reported = True
                    raise RobotTimeout(f"simulated stream stall at {now:.2f} s robot time")
                continue
            self._frames += 1
            left, right = self.world.encoder_counts
            robot_time = self._frames * self.period
            return RobotSample(
                robot_time=robot_time,
                wall_time=robot_time,
                left_counts=left,
                right_counts=right,
                floor=self._floor(robot_time),
                frames_good=self._frames,
            )

    def _floor(self, robot_time: float) -> bool:
        if self.floor is None:
            return self.world.binary_reading(self.sensor_offset, self.noise_factor)
        signals, _ = self.world.cliff_signals(self._offsets, self._cliff_config, self.cliff_rng)
        return self.floor.update({self._packet: int(signals[0])}, robot_time)

    def _stall_gap(self) -> float:
        """Robot seconds from the end of one stall to the start of the next (a Poisson process)."""
        return self.stall_rng.exponential(1.0 / self._stall_rate) if self._stall_rate > 0.0 else math.inf

    def _stalled(self, now: float) -> bool:
        if now >= self._next_stall:
            self._stall_start = now
            self._stall_end = now + self.stall_rng.exponential(self._stall_mean)
            self._stall_reported = False
            self._next_stall = self._stall_end + self._stall_gap()
            self.stalls += 1
        return now < self._stall_end

    # -- commands -----------------------------------------------------------------------------------------
    def _queue(self, v: float, omega: float) -> None:
        delay = self.latency
        while self.late > 0.0 and self.command_rng.random() < self.late:
            delay += 1
        if delay > self.latency:
            self.late_commands += 1
        # Bytes on a serial line arrive in order: a command never overtakes the one before it.
        effect = max(self._slots + 1 + delay, self._last_effect)
        self._last_effect = effect
        self._pending.append((effect, v, omega))

    def _apply_commands(self, slot: int) -> None:
        while self._pending and self._pending[0][0] <= slot:
            _, v, omega = self._pending.popleft()
            self.world.set_command(v, omega)

    def drive(self, v: float, omega: float) -> None:
        self._queue(float(v), float(omega))

    def stop(self) -> None:
        self._queue(0.0, 0.0)

    def close(self) -> None:
        self._pending.clear()
        self.world.set_command(0.0, 0.0)

    def __enter__(self) -> SerialLikeRobot:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
