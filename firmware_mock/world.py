"""The simulated world behind both the localization bench and the serial mock robot.

Ground truth moves with the paper's calibrated *velocity motion model* (Thrun et al., Probabilistic
Robotics, table 5.3): the commanded body velocities are corrupted by Gaussian noise whose standard
deviation grows linearly with |v| and |omega| (alphas measured on a Viking MI 422P mower), plus an
extra final rotation gamma. The noise is drawn afresh on a fixed 50 ms grid of robot time (the paper's
20 Hz), whatever step size the caller integrates with, so the mock streaming every 15 ms and the bench
stepping every 50 ms see statistically the same robot. A command acts at once, also between grid points
(the serial loop's ticks close on 15 ms frames, 45 or 60 ms apart): the period's standard-normal draws are
scaled by the current command. The bench commands on the grid points, where this is the paper's model;
holding a command to the next grid point instead made the robot move up to 50 ms on the old command while
its encoders already counted the new one, an odometry error the bench never had.

The wheel encoders count the *commanded* wheel travel, quantised to whole counts and wrapped to 16 bits
like a Create 2. Odometry integrated from them therefore drifts from the truth exactly by the motion
noise, which is what the localizer's odometry motion model has to absorb.

The boundary is marked by a change of floor or by tape (``marking``, localization.marking): the sensor sees
the floor's level over the field and the outside's level beyond a region boundary; with tape, the floor's
level everywhere except within width/2 of a ring, where it sees the tape (the config's ``outside_level``:
the boundary marking's level, darker than the floor as black tape is in near infrared).

This is the ``paper`` world profile. ``create2`` (firmware_mock.create2_world) has the same interface
and models a real Create 2 on a real lawn; firmware_mock.profiles builds either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from antnav.driver.odometry import ENCODER_MODULUS
from antnav.driver.robot_model import CREATE2, RobotModel
from antnav.firmware_mock.create2_world import Create2World, draw_create2
from antnav.firmware_mock.profiles import WorldProfile
from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.geometry import rotation, sensor_points, wrap_angle
from antnav.localization.marking import REGION, BoundaryMarking

if TYPE_CHECKING:
    from antnav.firmware_mock.sensors import CliffSensorConfig

SIGNAL_MAX = 4095

#: Velocity motion model alphas of the paper's table (alpha_1 .. alpha_6).
PAPER_VELOCITY_ALPHAS: tuple[float, float, float, float, float, float] = (
    0.0346,
    0.0316,
    0.0755,
    0.0566,
    0.0592,
    0.0678,
)
#: The paper simulated at 20 Hz; motion noise is drawn once per period.
NOISE_PERIOD = 0.05


class World(Protocol):
    """What the robots (in-process and serial mock) need from a world, whichever profile built it."""

    #: The true boundary on the ground (for the paper world: the map itself).
    boundary: BoundaryMap
    pose: NDArray[np.float64]
    start_pose: NDArray[np.float64]
    time: float
    command: tuple[float, float]
    lifted: bool

    def set_command(self, v: float, omega: float) -> None: ...

    def advance(self, dt: float) -> None: ...

    @property
    def encoder_counts(self) -> tuple[int, int]: ...

    def sensor_position(self, offset: ArrayLike) -> NDArray[np.float64]: ...

    def inside(self, offset: ArrayLike) -> bool: ...

    def reads_floor(self, offset: ArrayLike) -> bool: ...

    def binary_reading(self, offset: ArrayLike, noise_factor: float | None = None) -> bool: ...

    def cliff_signals(
        self, offsets: NDArray[np.float64], config: CliffSensorConfig, rng: np.random.Generator
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]: ...

    def drawn(self, sensor_offset: ArrayLike | None = None) -> dict[str, Any]: ...


@dataclass(frozen=True)
class WorldConfig:
    velocity_alphas: tuple[float, ...] = PAPER_VELOCITY_ALPHAS
    noise_period: float = NOISE_PERIOD
    #: Fraction of binary readings replaced by a fair coin flip (the paper's noise factor).
    noise_factor: float = 0.1


def random_start_pose(
    boundary: BoundaryMap, rng: np.random.Generator, margin: float = 0.5, max_tries: int = 100_000
) -> NDArray[np.float64]:
    """A pose uniformly distributed over the field at least ``margin`` metres from any boundary."""
    xmin, ymin, xmax, ymax = boundary.bounds
    for _ in range(max_tries):
        xy = rng.uniform([xmin, ymin], [xmax, ymax])
        if boundary.contains(xy) and float(boundary.distance_to_boundary(xy)) >= margin:
            return np.array([xy[0], xy[1], wrap_angle(rng.uniform(-math.pi, math.pi))])
    raise ValueError(f"map {boundary.name!r} has no point {margin} m away from its boundary")


class SimulatedWorld:
    """True pose, noisy motion and quantised wheel encoders of one simulated Create 2."""

    def __init__(
        self,
        boundary: BoundaryMap,
        start_pose: ArrayLike,
        rng: np.random.Generator,
        config: WorldConfig | None = None,
        model: RobotModel = CREATE2,
        marking: BoundaryMarking = REGION,
    ) -> None:
        self.boundary = boundary
        self.marking = marking
        self.config = config or WorldConfig()
        self.model = model
        # Separate streams, so that how often the sensor is read never changes the motion noise.
        self.motion_rng, self.sensor_rng = rng.spawn(2)
        self.pose = np.array(start_pose, dtype=float)
        self.start_pose = self.pose.copy()
        self.time = 0.0
        self.command = (0.0, 0.0)
        #: Set by fault injection: a lifted robot spins its wheels without moving.
        self.lifted = False
        self._encoder_float = [0.0, 0.0]  # accumulated counts, left and right, before quantisation
        #: Standard-normal draws of the current noise period (None: the robot stood still when it began).
        self._unit_noise: tuple[float, float, float] | None = None
        self._next_draw = 0.0

    # -- commands and time -------------------------------------------------------------------------
    def set_command(self, v: float, omega: float) -> None:
        """Commanded body velocities (m/s, rad/s); they act at once, with the current period's noise."""
        self.command = (float(v), float(omega))

    def advance(self, dt: float) -> None:
        """Integrate the world for ``dt`` seconds of robot time."""
        remaining = float(dt)
        while remaining > 1e-12:
            if self.time >= self._next_draw - 1e-12:
                self._draw_noise()
                self._next_draw += self.config.noise_period
            step = min(remaining, self._next_draw - self.time)
            self._integrate(step)
            self.time += step
            remaining -= step

    def _draw_noise(self) -> None:
        v, w = self.command
        self._unit_noise = self._standard_normals() if (v or w) else None

    def _standard_normals(self) -> tuple[float, float, float]:
        # Three scalar draws: rng.normal(0, s) is s times the next standard normal, so scaling them later
        # gives the paper model's noise bit for bit.
        rng = self.motion_rng
        return rng.standard_normal(), rng.standard_normal(), rng.standard_normal()

    def _noisy(self) -> tuple[float, float, float]:
        """(v, omega, gamma) of the current command with the current period's noise."""
        a1, a2, a3, a4, a5, a6 = self.config.velocity_alphas
        v, w = self.command
        av, aw = abs(v), abs(w)
        if not (av or aw):
            return v, w, 0.0
        if self._unit_noise is None:  # the robot starts moving within a noise period
            self._unit_noise = self._standard_normals()
        z_v, z_w, z_gamma = self._unit_noise
        nv = v + (a1 * av + a2 * aw) * z_v
        nw = w + (a3 * av + a4 * aw) * z_w
        gamma = (a5 * av + a6 * aw) * z_gamma
        if v >= 0.0:
            nv = max(nv, 0.0)  # noise never turns forward motion into reverse
        return nv, nw, gamma

    def _integrate(self, dt: float) -> None:
        v_cmd, w_cmd = self.command
        left, right = self.model.wheel_speeds(v_cmd, w_cmd)
        per_count = self.model.metres_per_count
        self._encoder_float[0] += left * dt / per_count
        self._encoder_float[1] += right * dt / per_count
        if self.lifted:
            return
        v, w, gamma = self._noisy()
        x, y, th = self.pose
        if abs(w) < 1e-9:
            x += v * dt * math.cos(th)
            y += v * dt * math.sin(th)
        else:
            r = v / w
            x += -r * math.sin(th) + r * math.sin(th + w * dt)
            y += r * math.cos(th) - r * math.cos(th + w * dt)
        th = th + w * dt + gamma * dt
        self.pose = np.array([x, y, wrap_angle(th)])

    # -- sensors -----------------------------------------------------------------------------------
    @property
    def encoder_counts(self) -> tuple[int, int]:
        """(left, right) encoder counts as the Create 2 reports them: unsigned, wrapping at 65536."""
        return tuple(math.floor(c) % ENCODER_MODULUS for c in self._encoder_float)  # type: ignore[return-value]

    def sensor_position(self, offset: ArrayLike) -> NDArray[np.float64]:
        """World position of a sensor mounted at ``offset`` (base_link, metres)."""
        return sensor_points(self.pose, offset)

    def inside(self, offset: ArrayLike) -> bool:
        """Noise-free truth: is the sensor at ``offset`` over the field?"""
        return bool(self.boundary.contains(self.sensor_position(offset)))

    def reads_floor(self, offset: ArrayLike) -> bool:
        """Noise-free reading: does the sensor at ``offset`` see the floor (True) or the boundary's marking
        (the outside surface, or the tape)? For a region boundary this is :meth:`inside`."""
        return bool(self.boundary.reads_floor(self.sensor_position(offset), self.marking.width))

    def binary_reading(self, offset: ArrayLike, noise_factor: float | None = None) -> bool:
        """A noisy reading: with probability ``noise_factor`` the truth is replaced by a coin flip."""
        n = self.config.noise_factor if noise_factor is None else noise_factor
        truth = self.reads_floor(offset)
        if n > 0.0 and self.sensor_rng.random() < n:
            return bool(self.sensor_rng.random() < 0.5)
        return truth

    def cliff_signals(
        self, offsets: NDArray[np.float64], config: CliffSensorConfig, rng: np.random.Generator
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Signals (0-4095) of sensors at ``offsets`` (k, 2) and the noise-free truth under them (floor or not).

        Two levels from ``config`` (its outside level is the tape's with a tape boundary), Gaussian noise, and
        a ``config.noise_factor`` of readings showing a fair coin's surface. Draws the same random numbers
        every time, whatever the outcome, so the stream never depends on the pose.
        """
        pose = self.pose
        # x_s = x_r + R(theta) offset for all sensors at once (sensor_position, vectorised)
        points = pose[:2] + offsets @ rotation(pose[2]).T
        inside = np.asarray(self.boundary.reads_floor(points, self.marking.width), dtype=bool)
        flip = rng.random(len(inside)) < config.noise_factor
        coin = rng.random(len(inside)) < 0.5
        noise = rng.normal(0.0, 1.0, len(inside)) * config.sigma
        seen_inside = np.where(flip, coin, inside)
        level = np.where(seen_inside, config.field_level, config.outside_level)
        return np.clip(np.rint(level + noise), 0, SIGNAL_MAX).astype(int), inside

    def drawn(self, sensor_offset: ArrayLike | None = None) -> dict[str, Any]:
        """Values drawn per run: the paper world has none."""
        return {}


def build_world(
    profile: WorldProfile,
    boundary: BoundaryMap,
    rng: np.random.Generator,
    noise_factor: float,
    start: ArrayLike | None = None,
    marking: BoundaryMarking = REGION,
) -> World:
    """The world of ``profile`` behind the map ``boundary`` marked by ``marking``, from one run's Generator.

    ``paper``: the start pose (unless given) is drawn from ``rng``, then :class:`SimulatedWorld` spawns its
    streams from it, exactly as before there were profiles. ``create2``: the run's systematic errors, true
    boundary and floor come from a child stream, the start pose from ``rng`` inside the *true* field.
    """
    if profile.name == "paper":
        pose = random_start_pose(boundary, rng) if start is None else start
        return SimulatedWorld(boundary, pose, rng, WorldConfig(noise_factor=noise_factor), marking=marking)
    draw_rng, motion_rng, sensor_rng = rng.spawn(3)
    truth = draw_create2(profile, boundary, draw_rng, marking)
    pose = random_start_pose(truth.boundary, rng) if start is None else start
    return Create2World(truth, pose, motion_rng, sensor_rng, noise_factor)
