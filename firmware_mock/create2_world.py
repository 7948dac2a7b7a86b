"""The create2 world: a physical model of a real Create 2 on a real lawn (``--world create2``).

It has the interface of :class:`antnav.firmware_mock.world.SimulatedWorld` (pose, time, commands,
encoders, binary readings, cliff signals), so the bench, the in-process robots and the serial mock
use either without knowing which. What it adds, each drawn once per run from the run's seed
(:func:`draw_create2`) or set with ``--world-set`` (firmware_mock.profiles):

- wheels (firmware_mock.wheels): systematic wheel-base and wheel-radius errors, slip, encoders that
  count the wheels' real turning;
- sensor mounting: every sensor's true position differs from its nominal one by up to
  ``sensor_mount_error`` (uniform over a disc); the localizer keeps the nominal offset;
- survey (firmware_mock.survey): the true boundary differs smoothly from the map by up to ``survey_error``;
- floor (firmware_mock.floor): disturbances near the boundary, varying reflectance, bursty noise.

With a tape boundary (``--boundary line:W``) the floor is the field's surface on both sides of the true
boundary, and the tape (``tape_level``, darker than the floor: black vinyl reflects a few per cent of near
infrared) covers width/2 either side of it; the same disturbances, reflectance variation and bursty noise
apply, a bare patch showing the other surface (the floor on the tape, the tape colour off it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from antnav.driver.odometry import ENCODER_MODULUS
from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS, CREATE2, RobotModel
from antnav.firmware_mock.floor import (
    BurstyFlips,
    Disturbances,
    Floor,
    ReflectancePattern,
    SignalLevels,
    draw_disturbances,
)
from antnav.firmware_mock.profiles import WorldProfile
from antnav.firmware_mock.survey import true_boundary
from antnav.firmware_mock.wheels import NOISE_PERIOD, Create2Wheels, SlipConfig, WheelErrors
from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.geometry import rotation, wrap_angle
from antnav.localization.marking import REGION, BoundaryMarking

if TYPE_CHECKING:
    from antnav.firmware_mock.sensors import CliffSensorConfig

#: Sensors with a mounting error of their own: the four cliff sensors (in the order of packets 28-31),
#: then any other sensor offset (an external line sensor).
MOUNTED_SENSORS: tuple[tuple[float, float], ...] = (
    CLIFF_SENSOR_POSITIONS["left"],
    CLIFF_SENSOR_POSITIONS["front-left"],
    CLIFF_SENSOR_POSITIONS["front-right"],
    CLIFF_SENSOR_POSITIONS["right"],
)
EXTERNAL_SENSOR = len(MOUNTED_SENSORS)


def sensor_channel(offset: ArrayLike) -> int:
    """Which mounted sensor a nominal offset is: a cliff sensor's index, else the external sensor."""
    x, y = (float(v) for v in np.asarray(offset, dtype=float))
    for i, (cx, cy) in enumerate(MOUNTED_SENSORS):
        if math.isclose(x, cx, abs_tol=1e-9) and math.isclose(y, cy, abs_tol=1e-9):
            return i
    return EXTERNAL_SENSOR


@dataclass(frozen=True)
class Create2Truth:
    """Everything drawn for one create2 run: what the world is, and what no localizer may be told."""

    profile: WorldProfile
    boundary: BoundaryMap  # the true boundary on the ground
    wheel_errors: WheelErrors
    #: (EXTERNAL_SENSOR + 1, 2): true - nominal position of each sensor (base_link, m).
    mount_errors: NDArray[np.float64]
    disturbances: Disturbances
    levels: SignalLevels
    survey_max: float
    marking: BoundaryMarking = REGION

    def summary(self, sensor_offset: ArrayLike | None = None) -> dict[str, float]:
        """The drawn values as plain numbers (for the bench JSON); the mounting error of ``sensor_offset``."""
        out: dict[str, float] = {
            "wheel_base_scale": self.wheel_errors.wheel_base_scale,
            "wheel_ratio": self.wheel_errors.wheel_ratio,
            "wheel_scale": self.wheel_errors.wheel_scale,
            "survey_error_max": self.survey_max,
            **{k: float(v) for k, v in self.disturbances.counts.items()},
        }
        if sensor_offset is not None:
            dx, dy = self.mount_errors[sensor_channel(sensor_offset)]
            out.update(sensor_dx=float(dx), sensor_dy=float(dy), sensor_mount_error=float(math.hypot(dx, dy)))
        return out


def _systematic(profile: WorldProfile, fixed: str, bound: str, rng: np.random.Generator) -> float:
    """A systematic factor: the fixed value if set, else 1 + uniform(-bound, bound). Always draws."""
    drawn = 1.0 + rng.uniform(-1.0, 1.0) * profile.number(bound)
    value = profile[fixed]
    return drawn if value is None else value


def draw_create2(
    profile: WorldProfile, surveyed: BoundaryMap, rng: np.random.Generator, marking: BoundaryMarking = REGION
) -> Create2Truth:
    """One run's world behind the map ``surveyed``. Draws the same amount of randomness whatever is fixed
    (and whatever the marking: a tape only changes which level the boundary's surface has)."""
    p = profile
    wheels = WheelErrors(
        wheel_base_scale=_systematic(p, "wheel_base_scale", "wheel_base_error", rng),
        wheel_ratio=_systematic(p, "wheel_ratio", "wheel_radius_error", rng),
        wheel_scale=_systematic(p, "wheel_scale", "wheel_diameter_error", rng),
    )
    radius = p.number("sensor_mount_error") * np.sqrt(rng.uniform(0.0, 1.0, EXTERNAL_SENSOR + 1))
    angle = rng.uniform(-math.pi, math.pi, EXTERNAL_SENSOR + 1)
    mount = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    if p["sensor_dx"] is not None:
        mount[:] = (p.number("sensor_dx"), p.number("sensor_dy"))
    survey_rng, floor_rng, pattern_rng = rng.spawn(3)
    boundary = true_boundary(surveyed, p.number("survey_error"), p.number("survey_wavelength"), survey_rng)
    disturbances = draw_disturbances(
        boundary,
        floor_rng,
        patches=p.count("patches"),
        patch_radius=p.number("patch_radius"),
        shadows=p.count("shadows"),
        shadow_radius=p.number("shadow_radius"),
        shadow_depth=p.number("shadow_depth"),
        wet_stripes=p.count("wet_stripes"),
        wet_length=p.number("wet_length"),
        wet_width=p.number("wet_width"),
        wet_depth=p.number("wet_depth"),
        spread=p.number("disturbance_spread"),
    )
    levels = SignalLevels(
        field_level=p.number("field_level"),
        outside_level=marking_level(p, marking),
        variation=p.number("reflectance_variation"),
        sigma=p.number("signal_sigma"),
        pattern=ReflectancePattern.draw(p.number("reflectance_wavelength"), pattern_rng),
    )
    survey_max = _largest_distance(surveyed, boundary)
    return Create2Truth(p, boundary, wheels, mount, disturbances, levels, survey_max, marking)


def marking_level(profile: WorldProfile, marking: BoundaryMarking) -> float:
    """Mean cliff signal over the boundary's marking: the outside's surface, or the tape."""
    return profile.number("tape_level" if marking.tape else "outside_level")


def _largest_distance(surveyed: BoundaryMap, boundary: BoundaryMap) -> float:
    return float(surveyed.polygon.boundary.hausdorff_distance(boundary.polygon.boundary))


class Create2World:
    """True pose, wheels, encoders and floor of one simulated Create 2 (see the module docstring)."""

    def __init__(
        self,
        truth: Create2Truth,
        start_pose: ArrayLike,
        motion_rng: np.random.Generator,
        sensor_rng: np.random.Generator,
        noise_factor: float = 0.1,
        model: RobotModel = CREATE2,
    ) -> None:
        p = truth.profile
        self.truth = truth
        self.boundary = truth.boundary
        self.model = model
        self.noise_factor = float(noise_factor)
        self.sensor_rng = sensor_rng
        self.wheels = Create2Wheels(
            truth.wheel_errors,
            SlipConfig(
                slip=p.number("slip"),
                slip_time=p.number("slip_time"),
                turn_slip=p.number("turn_slip"),
                speed_noise=p.number("speed_noise"),
                speed_noise_time=p.number("speed_noise_time"),
            ),
            motion_rng,
            model,
        )
        self.floor = Floor(truth.boundary, truth.disturbances, truth.levels, EXTERNAL_SENSOR + 1, truth.marking)
        self._burst = (p.number("burst_share"), p.number("burst_fraction"), p.number("burst_time"))
        self._flips: dict[float, BurstyFlips] = {}
        self._channel_cache: dict[bytes, NDArray[np.intp]] = {}
        self.pose = np.array(start_pose, dtype=float)
        self.start_pose = self.pose.copy()
        self.time = 0.0
        self.command = (0.0, 0.0)
        #: Set by fault injection: a lifted robot spins its wheels without moving.
        self.lifted = False
        self._next_draw = 0.0

    # -- commands and time -------------------------------------------------------------------------
    def set_command(self, v: float, omega: float) -> None:
        """Commanded body velocities; the wheels get them as Drive Direct does (whole mm/s, +-0.5 m/s)."""
        self.command = (float(v), float(omega))
        self.wheels.set_command(v, omega)

    def advance(self, dt: float) -> None:
        """Integrate the world for ``dt`` seconds of robot time (slip drawn on a fixed 50 ms grid)."""
        remaining = float(dt)
        while remaining > 1e-12:
            if self.time >= self._next_draw - 1e-12:
                self.wheels.draw()
                self._next_draw += NOISE_PERIOD
            step = min(remaining, self._next_draw - self.time)
            self._integrate(*self.wheels.step(step, on_ground=not self.lifted))
            self.time += step
            remaining -= step

    def _integrate(self, d_left: float, d_right: float) -> None:
        """Exact arc for wheels that travelled d_left and d_right on the ground, on the true wheel base."""
        distance = 0.5 * (d_left + d_right)
        dtheta = (d_right - d_left) / self.wheels.wheel_base
        x, y, th = self.pose
        if abs(dtheta) < 1e-12:
            x += distance * math.cos(th)
            y += distance * math.sin(th)
        else:
            r = distance / dtheta
            x += r * (math.sin(th + dtheta) - math.sin(th))
            y += r * (math.cos(th) - math.cos(th + dtheta))
        self.pose = np.array([x, y, wrap_angle(th + dtheta)])

    # -- sensors -----------------------------------------------------------------------------------
    @property
    def encoder_counts(self) -> tuple[int, int]:
        """(left, right) encoder counts as the Create 2 reports them: unsigned, wrapping at 65536."""
        return tuple(math.floor(c) % ENCODER_MODULUS for c in self.wheels.encoder_float)  # type: ignore[return-value]

    def sensor_position(self, offset: ArrayLike) -> NDArray[np.float64]:
        """World position of the sensor mounted at nominal ``offset`` (its mounting error included)."""
        return self._points(np.asarray(offset, dtype=float).reshape(1, 2))[0]

    def _channels(self, offsets: NDArray[np.float64]) -> NDArray[np.intp]:
        key = offsets.tobytes()
        if key not in self._channel_cache:
            self._channel_cache[key] = np.array([sensor_channel(o) for o in offsets], dtype=np.intp)
        return self._channel_cache[key]

    def _points(self, offsets: NDArray[np.float64]) -> NDArray[np.float64]:
        true_offsets = offsets + self.truth.mount_errors[self._channels(offsets)]
        return self.pose[:2] + true_offsets @ rotation(self.pose[2]).T

    def inside(self, offset: ArrayLike) -> bool:
        """Noise-free truth: is the sensor at nominal ``offset`` over the true field?"""
        return bool(self.boundary.contains(self.sensor_position(offset)))

    def reads_floor(self, offset: ArrayLike) -> bool:
        """Noise-free reading: does the sensor at nominal ``offset`` see the floor (not the marking)?"""
        return bool(self.boundary.reads_floor(self.sensor_position(offset), self.truth.marking.width))

    def flips(self, noise_factor: float) -> BurstyFlips:
        if noise_factor not in self._flips:
            self._flips[noise_factor] = BurstyFlips.split(noise_factor, *self._burst)
        return self._flips[noise_factor]

    def binary_reading(self, offset: ArrayLike, noise_factor: float | None = None) -> bool:
        """The sensor's signal split by a well-calibrated fixed threshold (halfway between the mean levels)."""
        n = self.noise_factor if noise_factor is None else noise_factor
        offsets = np.asarray(offset, dtype=float).reshape(1, 2)
        points = self._points(offsets)
        signals, _ = self.floor.sense(points, self._channels(offsets), self.time, self.flips(n), self.sensor_rng)
        return bool(self.floor.over_field(signals)[0])

    def cliff_signals(
        self, offsets: NDArray[np.float64], config: CliffSensorConfig, rng: np.random.Generator
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Signals (0-4095) of sensors at nominal ``offsets`` (k, 2) and the noise-free truth (floor) under them.

        The floor has its own levels; of ``config`` only the noise factor is used."""
        offsets = np.asarray(offsets, dtype=float)
        points = self._points(offsets)
        return self.floor.sense(points, self._channels(offsets), self.time, self.flips(config.noise_factor), rng)

    def drawn(self, sensor_offset: ArrayLike | None = None) -> dict[str, Any]:
        return self.truth.summary(sensor_offset)
