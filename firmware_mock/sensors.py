"""Sensor models of the mock Create 2: the four cliff sensors and an optional external CAN line sensor.

The cliff sensors are the robot's view of the boundary: each one looks at the floor under its own point
(driver.robot_model.CLIFF_SENSOR_POSITIONS) and sees one of two reflectances, the field's or the
outside's. A cliff bit (packets 9-12) is set when the signal (packets 28-31) is below the cliff threshold,
as on the real robot where a dark floor (or no floor) returns little light. Which of the two surfaces is
brighter is configurable, because a lawn edge can be either way round.

Noise is the paper's model plus sensor noise: Gaussian noise on the signal, and a fraction
``noise_factor`` of readings replaced by a fair coin flip between the two levels. That is the paper
world's floor; the create2 world has a floor of its own (firmware_mock.floor) and takes only the noise
factor from :class:`CliffSensorConfig`. The cliff bits always come from the config's fixed threshold.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS
from antnav.firmware_mock.world import SIGNAL_MAX, World

if TYPE_CHECKING:
    import can

#: Order of the cliff sensors in packets 9-12 and 28-31 (spec p.23-29).
CLIFF_ORDER: tuple[str, ...] = ("left", "front-left", "front-right", "right")


@dataclass(frozen=True)
class CliffSensorConfig:
    """Reflectance levels (0-4095) seen over the field and outside it (or over the tape), and their noise."""

    field_level: float = 2600.0
    outside_level: float = 700.0
    #: Standard deviation of the Gaussian signal noise.
    sigma: float = 60.0
    #: Fraction of readings replaced by a coin flip between the two levels (the paper's noise factor).
    noise_factor: float = 0.1
    #: A signal below this is a cliff; ``None`` = halfway between the two levels.
    threshold: float | None = None

    def __post_init__(self) -> None:
        for name in ("field_level", "outside_level"):
            level = getattr(self, name)
            if not 0.0 <= level <= SIGNAL_MAX:
                raise ValueError(f"cliff {name} {level} is outside the sensor range 0-{SIGNAL_MAX}")
        if self.field_level == self.outside_level:
            raise ValueError("cliff field_level and outside_level must differ, or the boundary is invisible")
        if not 0.0 <= self.noise_factor <= 1.0:
            raise ValueError(f"noise factor {self.noise_factor} must be within 0..1")
        if self.sigma < 0.0:
            raise ValueError(f"cliff signal sigma {self.sigma} must not be negative")

    @property
    def cliff_threshold(self) -> float:
        if self.threshold is not None:
            return self.threshold
        return 0.5 * (self.field_level + self.outside_level)


@dataclass(frozen=True)
class CliffReading:
    """One 15 ms sample of the four cliff sensors, in :data:`CLIFF_ORDER`."""

    signals: tuple[int, int, int, int]
    cliffs: tuple[bool, bool, bool, bool]
    #: Noise-free truth of each sensor point: over the floor (True) or the boundary's marking, the outside or
    #: a tape (localization.marking's convention; for tests and evaluation only).
    inside: tuple[bool, bool, bool, bool]


class CliffSensors:
    """Samples the four cliff sensors of a world (either profile) with its own random stream."""

    def __init__(self, config: CliffSensorConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.offsets: NDArray[np.float64] = np.array([CLIFF_SENSOR_POSITIONS[name] for name in CLIFF_ORDER])

    def read(self, world: World) -> CliffReading:
        """One sample: the world decides what each sensor sees, the cliff bit is the robot's fixed threshold."""
        signals, inside = world.cliff_signals(self.offsets, self.config, self.rng)
        cliffs = signals < self.config.cliff_threshold
        return CliffReading(
            signals=tuple(int(s) for s in signals),  # type: ignore[arg-type]
            cliffs=tuple(bool(c) for c in cliffs),  # type: ignore[arg-type]
            inside=tuple(bool(i) for i in inside),  # type: ignore[arg-type]
        )


@dataclass(frozen=True)
class CanLineSensorConfig:
    """An external binary line sensor that reports on a CAN bus (python-can), like a small MCU node.

    Every ``1 / rate_hz`` seconds of robot time it sends an 8-byte frame with id ``arbitration_id``
    whose bit ``bit`` of byte ``byte`` is 1 when the sensor at ``offset`` (base_link, m) sees the field.
    """

    interface: str = "virtual"
    channel: str = "antnav"
    arbitration_id: int = 0x120
    byte: int = 0
    bit: int = 0
    offset: tuple[float, float] = (0.3, 0.0)
    rate_hz: float = 50.0
    #: The paper's noise factor for this sensor; ``None`` = the mock's noise setting.
    noise_factor: float | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.byte <= 7:
            raise ValueError(f"CAN line sensor byte {self.byte} must be 0-7 (frames have 8 data bytes)")
        if not 0 <= self.bit <= 7:
            raise ValueError(f"CAN line sensor bit {self.bit} must be 0-7")
        if not 0 <= self.arbitration_id <= 0x7FF:
            raise ValueError(f"CAN line sensor id {self.arbitration_id:#x} must be an 11-bit standard id")
        if self.rate_hz <= 0.0:
            raise ValueError(f"CAN line sensor rate {self.rate_hz} Hz must be positive")

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    def payload(self, inside: bool) -> bytes:
        """The 8 data bytes of one frame."""
        data = bytearray(8)
        if inside:
            data[self.byte] |= 1 << self.bit
        return bytes(data)


class CanLineSensor:
    """Sends the binary "inside" reading of :class:`CanLineSensorConfig` on an open python-can bus."""

    def __init__(self, config: CanLineSensorConfig, bus: can.BusABC, noise_factor: float) -> None:
        self.config = config
        self.bus = bus
        self.noise_factor = noise_factor if config.noise_factor is None else config.noise_factor

    def sample(self, world: World) -> None:
        """Send one frame with the sensor's current (noisy) reading."""
        import can  # only when a CAN sensor is configured: python-can is slow to import

        inside = world.binary_reading(self.config.offset, self.noise_factor)
        message = can.Message(
            arbitration_id=self.config.arbitration_id,
            data=self.config.payload(inside),
            is_extended_id=False,
        )
        self.bus.send(message)
