"""What a downward-looking infrared sensor sees on a real lawn: the create2 world's floor.

The cliff sensors of a Create 2 send infrared light down and measure what comes back (0-4095). A real
field is not two perfect levels split by the boundary line:

- **Reflectance varies across the floor**: patches of brighter and darker grass, soil and paving. Each
  surface's level is its mean times ``1 + variation * g(x, y)``, ``g`` a smooth random field of unit
  variance (a sum of plane waves with wavelengths around ``reflectance_wavelength``), so the learned
  threshold of driver.floor_signal has two broad clusters to split, not two spikes.
- **Disturbances read wrong in runs**, drawn per run near and across the boundary: bare patches and
  fallen leaves (discs that show the *other* surface), shadows (discs that dim the signal) and wet
  stripes (long strips that dim it; water absorbs near infrared). A sensor driving over one sees a run
  of wrong readings, correlated in space, not independent coin flips.
- **Bursty noise in time**: a two-state Gilbert-Elliott channel per sensor. The ``--noise`` fraction of
  readings replaced by a fair coin flip (the paper's model) is split: ``1 - burst_share`` of it falls
  evenly, ``burst_share`` of it in bursts that cover ``burst_fraction`` of the time and last
  ``burst_time`` on average (a blade of grass over the lens, sunlight, a bump); the average stays the
  ``--noise``. The chain runs in continuous time, so a sensor read every 15 ms and one read every 50 ms
  see the same statistics.
- Gaussian noise of ``signal_sigma`` on every reading.

Pure code over numpy arrays; the caller passes the random stream, and every call draws the same amount
of randomness whatever the readings, so the stream never depends on where the robot is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from antnav.firmware_mock.survey import ring_samples
from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.marking import REGION, BoundaryMarking

SIGNAL_MAX = 4095
#: Plane waves per reflectance field (enough for a patchy look, few enough to be cheap per reading).
REFLECTANCE_WAVES = 8


@dataclass(frozen=True)
class Disturbances:
    """Bare patches, leaves, shadows and wet stripes drawn for one run, all as capsules.

    A capsule is the set of points within ``radii`` of a segment from ``starts`` along ``axes`` for
    ``lengths``: a disc has length 0, a wet stripe is a long thin capsule (a strip with round ends).
    One shape keeps the per-reading test a handful of numpy operations.
    """

    starts: NDArray[np.float64]  # (n, 2)
    axes: NDArray[np.float64]  # (n, 2) unit vectors
    lengths: NDArray[np.float64]  # (n,)
    radii: NDArray[np.float64]  # (n,)
    #: True: shows the other surface (bare patch, leaves); False: dims the signal by ``gains``.
    inverts: NDArray[np.bool_]
    gains: NDArray[np.float64]  # (n,) signal factor (1 for an inverting one)
    kinds: tuple[str, ...]  # "patch", "shadow" or "wet_stripe" per capsule

    def effect(self, points: NDArray[np.float64]) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
        """At points (k, 2): shown the other surface (under an odd number of patches), and the signal factor."""
        rel = points[:, None, :] - self.starts[None, :, :]
        along = np.clip((rel * self.axes).sum(axis=2), 0.0, self.lengths)
        off = rel - along[..., None] * self.axes
        covered = (off * off).sum(axis=2) <= self.radii**2
        inverted = (covered & self.inverts).sum(axis=1) % 2 == 1
        return inverted, np.where(covered, self.gains, 1.0).prod(axis=1)

    @property
    def counts(self) -> dict[str, int]:
        return {
            "patches": self.kinds.count("patch"),
            "shadows": self.kinds.count("shadow"),
            "wet_stripes": self.kinds.count("wet_stripe"),
        }


def near_boundary(boundary: BoundaryMap, n: int, spread: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """``n`` points uniform along the outer ring, each moved up to ``spread`` m across it (either side)."""
    points, _, normals = ring_samples(boundary.vertices)
    picks = rng.integers(0, len(points), n)
    offsets = rng.uniform(-spread, spread, n)
    return (points[picks] + offsets[:, None] * normals[picks]).reshape(n, 2)


def draw_disturbances(
    boundary: BoundaryMap,
    rng: np.random.Generator,
    *,
    patches: int,
    patch_radius: float,
    shadows: int,
    shadow_radius: float,
    shadow_depth: float,
    wet_stripes: int,
    wet_length: float,
    wet_width: float,
    wet_depth: float,
    spread: float,
) -> Disturbances:
    """One run's disturbances: sizes uniform in 1/3..1 of their largest, centres near the boundary, stripes
    at any angle to it (across it, along it, or in between)."""
    n = patches + shadows + wet_stripes
    kinds = ("patch",) * patches + ("shadow",) * shadows + ("wet_stripe",) * wet_stripes
    centres = near_boundary(boundary, n, spread, rng)
    size = rng.uniform(1.0 / 3.0, 1.0, (2, n))
    stripe = np.arange(n) >= patches + shadows
    largest_radius = np.concatenate([np.full(patches, patch_radius), np.full(shadows, shadow_radius)])
    radii = np.where(stripe, 0.5 * wet_width, np.pad(largest_radius, (0, wet_stripes))) * size[0]
    lengths = np.where(stripe, wet_length * size[1], 0.0)
    angles = rng.uniform(0.0, math.pi, n)
    axes = np.stack([np.cos(angles), np.sin(angles)], axis=1).reshape(n, 2)
    inverts = np.arange(n) < patches
    gains = np.where(inverts, 1.0, np.where(stripe, 1.0 - wet_depth, 1.0 - shadow_depth))
    return Disturbances(centres - 0.5 * lengths[:, None] * axes, axes, lengths, radii, inverts, gains, kinds)


@dataclass(frozen=True)
class ReflectancePattern:
    """Two smooth random fields g(x, y) of zero mean and unit variance, one per surface: plane waves."""

    wave_vectors: NDArray[np.float64]  # (2 * waves, 2) rad/m: the field's waves, then the outside's
    phases: NDArray[np.float64]

    @classmethod
    def draw(cls, wavelength: float, rng: np.random.Generator, waves: int = REFLECTANCE_WAVES) -> ReflectancePattern:
        directions = rng.uniform(0.0, 2.0 * math.pi, 2 * waves)
        lengths = wavelength * rng.uniform(0.5, 1.5, 2 * waves)
        k = (2.0 * math.pi / lengths)[:, None] * np.stack([np.cos(directions), np.sin(directions)], axis=1)
        return cls(k, rng.uniform(0.0, 2.0 * math.pi, 2 * waves))

    def __call__(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """(k, 2) values: column 0 the field's pattern, column 1 the outside's."""
        waves = np.cos(points @ self.wave_vectors.T + self.phases).reshape(len(points), 2, -1)
        return math.sqrt(2.0 / waves.shape[2]) * waves.sum(axis=2)


@dataclass(frozen=True)
class SignalLevels:
    """Mean cliff signal of each surface and how it varies over the floor."""

    field_level: float
    outside_level: float
    variation: float
    sigma: float
    pattern: ReflectancePattern

    @property
    def threshold(self) -> float:
        """Halfway between the mean levels: what a well-calibrated fixed threshold would be."""
        return 0.5 * (self.field_level + self.outside_level)

    @property
    def field_bright(self) -> bool:
        return self.field_level > self.outside_level

    def mean(self, points: NDArray[np.float64], field: NDArray[np.bool_]) -> NDArray[np.float64]:
        """Noise-free signal at points showing the field (True) or the outside (False)."""
        levels = np.array([self.field_level, self.outside_level]) * (1.0 + self.variation * self.pattern(points))
        return np.maximum(np.where(field, levels[:, 0], levels[:, 1]), 0.0)


@dataclass(frozen=True)
class BurstyFlips:
    """Gilbert-Elliott coin flips: probability ``good`` per reading out of a burst, ``bad`` within one."""

    good: float
    bad: float
    burst_fraction: float
    burst_time: float

    @classmethod
    def split(cls, noise: float, share: float, burst_fraction: float, burst_time: float) -> BurstyFlips:
        """``noise`` flips per reading on average, ``share`` of them in bursts. A burst holds at most a flip
        per reading; what does not fit falls outside the bursts, so the average stays ``noise``."""
        bad = min(1.0, (1.0 - share) * noise + share * noise / burst_fraction)
        good = max(0.0, (noise - burst_fraction * bad) / (1.0 - burst_fraction))
        return cls(good, bad, burst_fraction, burst_time)

    def stay_bad(self, dt: NDArray[np.float64]) -> NDArray[np.float64]:
        """P(in a burst at t + dt | in a burst at t), and below, P(... | not in one): the exact two-state chain."""
        f = self.burst_fraction
        decay = np.exp(-dt / (self.burst_time * (1.0 - f)))  # total rate 1/burst_time + f/(burst_time (1-f))
        return f + (1.0 - f) * decay

    def become_bad(self, dt: NDArray[np.float64]) -> NDArray[np.float64]:
        f = self.burst_fraction
        return f * (1.0 - np.exp(-dt / (self.burst_time * (1.0 - f))))


class Floor:
    """The floor under the sensors: true boundary, disturbances, reflectance and per-sensor bursty noise.

    The levels' "outside" surface is the boundary's marking: the outside of a region, or the tape (then the
    field's surface shows on both sides of it)."""

    def __init__(
        self,
        boundary: BoundaryMap,
        disturbances: Disturbances,
        levels: SignalLevels,
        channels: int,
        marking: BoundaryMarking = REGION,
    ) -> None:
        self.boundary = boundary
        self.marking = marking
        self.disturbances = disturbances
        self.levels = levels
        self._in_burst = np.zeros(channels, dtype=bool)
        self._last_read = np.full(channels, np.nan)

    def sense(
        self,
        points: NDArray[np.float64],
        channels: NDArray[np.intp],
        time: float,
        flips: BurstyFlips,
        rng: np.random.Generator,
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Signals (0-4095) of the sensors ``channels`` at ``points`` (k, 2), and the noise-free truth (floor)."""
        k = len(points)
        u = rng.random((3, k))
        gauss = rng.normal(0.0, 1.0, k)
        inside = np.asarray(self.boundary.reads_floor(points, self.marking.width), dtype=bool)
        inverted, gain = self.disturbances.effect(points)
        burst = self._advance_bursts(channels, time, u[0], flips)
        flip = u[1] < np.where(burst, flips.bad, flips.good)
        shows_field = np.where(flip, u[2] < 0.5, inside ^ inverted)
        level = self.levels.mean(points, shows_field) * gain
        signals = np.clip(np.rint(level + self.levels.sigma * gauss), 0, SIGNAL_MAX).astype(np.int64)
        return signals, inside

    def over_field(self, signals: NDArray[np.int64]) -> NDArray[np.bool_]:
        """The binary reading of a well-calibrated fixed threshold (halfway between the mean levels)."""
        if self.levels.field_bright:
            return signals > self.levels.threshold
        return signals < self.levels.threshold

    def _advance_bursts(
        self, channels: NDArray[np.intp], time: float, u: NDArray[np.float64], flips: BurstyFlips
    ) -> NDArray[np.bool_]:
        last = self._last_read[channels]
        dt = np.where(np.isnan(last), np.inf, time - last)
        p_bad = np.where(self._in_burst[channels], flips.stay_bad(dt), flips.become_bad(dt))
        state = u < p_bad
        self._in_burst[channels] = state
        self._last_read[channels] = time
        return state
