"""Particle filter for the systematic search and for tracking (paper section "Systematic Search").

The state of a particle is a robot pose (x, y, theta) in the ``map`` frame. The filter knows only two
things about the world: odometry increments (propagated with Thrun's odometry motion model and the paper's
alphas) and one binary reading per step ("is the floor sensor over the field?"). Each particle predicts
that reading for *its own* sensor point and is weighted ``w_hat`` when it agrees, ``1 - w_hat`` when not.

Where this departs from the authors' paper-era code (see reference-implementation.md), and why:

* Weights accumulate across steps (Bayes filter) instead of being overwritten; a single binary reading
  carries little information, only the product over many readings separates hypotheses.
  ``accumulate_weights=False`` restores the paper-era behaviour for the ``paper`` method.
* Heading statistics are circular (mean of unit vectors), so a cloud straddling +-pi is not averaged to 0.
* The filter tracks how well it predicts the readings it actually receives (``agreement``), so the caller
  can detect a confidently wrong filter and fall back to land navigation.
* A small roughening after resampling keeps duplicates from collapsing (see ``ParticleFilterConfig``).

Pure numpy + shapely: no I/O, no clocks, all randomness from the numpy Generator passed in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.geometry import TWO_PI, sensor_points, wrap_angle

#: Odometry motion model alphas of the paper's table (Thrun's rot1-trans-rot2 decomposition).
PAPER_ODOMETRY_ALPHAS: tuple[float, float, float, float] = (0.0849, 0.0412, 0.0316, 0.0173)

#: Below this translation (m) the direction of travel (rot1) is meaningless: encoder quantisation during
#: a turn on the spot leaves a sub-millimetre translation in an arbitrary direction, and attributing a
#: rotation of up to pi to it would inject a large, spurious heading noise (a1 * |rot1|).
MIN_TRANSLATION_FOR_ROT1 = 1e-3


#: More particles than this (240 MB of poses, seconds per step) is a typo, not a setting.
MAX_PARTICLES = 10_000_000


@dataclass(frozen=True)
class ParticleFilterConfig:
    """Parameters of the particle filter; defaults are the paper's values where the paper has one."""

    #: Number of particles used by ``seed_gaussian`` / ``seed_uniform`` unless they are given another n.
    n_particles: int = 1000
    #: Odometry motion model alphas (a1..a4), paper table; standard deviations grow linearly with them.
    odometry_alphas: tuple[float, float, float, float] = PAPER_ODOMETRY_ALPHAS
    #: Factor on the motion-model standard deviations; the authors doubled the odometry noise in the filter
    #: so that it covers the unmodelled part of the true motion (velocity model, encoder quantisation).
    alpha_scale: float = 2.0
    #: Likelihood of a particle whose predicted reading agrees with the measurement; 1 - w_hat otherwise.
    w_hat: float = 0.8
    #: Each reading's likelihood is raised to this power (tempering). The paper's model takes readings as
    #: independent coin flips; a real floor errs in runs (a bare patch, a shadow, a wet stripe give dozens
    #: of wrong readings in a row), and counted as independent they collapse the cloud onto a wrong place
    #: within half a second. 1: the paper's independent readings.
    likelihood_exponent: float = 1.0
    #: True: Bayesian accumulation of weights. False: paper-era behaviour, weights overwritten each step.
    accumulate_weights: bool = True
    #: Low-variance resampling when the effective sample size drops below this fraction of N (paper era: 0.9).
    resample_ess_fraction: float = 0.5
    #: Exponential smoothing factor of ``agreement`` (0.98 at 20 Hz: time constant of about 2.5 s).
    agreement_smoothing: float = 0.98
    #: Roughening after resampling (m, rad). Resampling copies particles; the odometry noise, proportional
    #: to the motion, separates the copies again only while the robot moves, and a binary sensor far from
    #: the boundary cannot tell them apart anyway. Without roughening, a slow or stationary robot near the
    #: boundary collapses the cloud onto a few identical poses: overconfident, and unable to absorb a small
    #: bias. A jitter well below the target accuracy (0.1 m, 0.04 rad) keeps the cloud alive. 0 disables.
    min_position_sigma: float = 0.003
    min_heading_sigma: float = 0.002
    #: Each particle carries its own guess of the odometry's remaining systematic error: a heading drift
    #: (rad per metre driven) and a turn scale error, drawn at seeding with these spreads around the given
    #: means (0: off, the paper). A robot whose odometry drifts 0.04 rad/m (a 1 % wheel-radius ratio) outruns
    #: any zero-mean motion noise between two boundary contacts; particles whose drift is right keep
    #: predicting the readings and survive resampling, so the filter tracks the bias it does not know yet.
    drift_sigma: float = 0.0
    scale_sigma: float = 0.0
    #: ... and a distance error: odometry lengths are (1 + length) times the truth (wheel radius, slip).
    length_sigma: float = 0.0
    #: Jitter of the per-particle drift (rad/m), scale and length after resampling, so that they keep exploring.
    drift_roughening: float = 0.0005
    scale_roughening: float = 0.0005
    length_roughening: float = 0.0005

    def __post_init__(self) -> None:
        if not 1 <= self.n_particles <= MAX_PARTICLES:
            raise ValueError(f"n_particles must be within 1-{MAX_PARTICLES}, got {self.n_particles}")
        if len(self.odometry_alphas) != 4 or any(not a >= 0.0 for a in self.odometry_alphas):
            raise ValueError(f"odometry_alphas must be four non-negative numbers, got {self.odometry_alphas}")
        if not self.alpha_scale >= 0.0:
            raise ValueError(f"alpha_scale must be non-negative, got {self.alpha_scale}")
        if not 0.5 < self.w_hat < 1.0:
            raise ValueError(f"w_hat must lie strictly between 0.5 and 1 (paper: 0.8), got {self.w_hat}")
        if not 0.0 < self.likelihood_exponent <= 1.0:
            raise ValueError(f"likelihood_exponent must lie in (0, 1], got {self.likelihood_exponent}")
        if not 0.0 <= self.resample_ess_fraction <= 1.0:
            raise ValueError(f"resample_ess_fraction must lie in [0, 1], got {self.resample_ess_fraction}")
        if not 0.0 <= self.agreement_smoothing < 1.0:
            raise ValueError(f"agreement_smoothing must lie in [0, 1), got {self.agreement_smoothing}")
        if not (self.min_position_sigma >= 0.0 and self.min_heading_sigma >= 0.0):
            raise ValueError("min_position_sigma and min_heading_sigma must be non-negative (0 disables roughening)")
        odometry = (
            self.drift_sigma,
            self.scale_sigma,
            self.length_sigma,
            self.drift_roughening,
            self.scale_roughening,
            self.length_roughening,
        )
        if not all(0.0 <= v < 0.5 for v in odometry):
            raise ValueError("drift_sigma, scale_sigma, length_sigma and their roughening must lie in [0, 0.5)")

    @property
    def tracks_odometry_error(self) -> bool:
        return self.drift_sigma > 0.0 or self.scale_sigma > 0.0 or self.length_sigma > 0.0

    @property
    def scaled_alphas(self) -> tuple[float, float, float, float]:
        """The alphas the filter actually samples with (``alpha_scale`` applied)."""
        return tuple(self.alpha_scale * a for a in self.odometry_alphas)  # type: ignore[return-value]


# -- pure building blocks --------------------------------------------------------------------------------


def low_variance_resample(weights: ArrayLike, rng: np.random.Generator, n: int | None = None) -> NDArray[np.intp]:
    """Indices of ``n`` (default: as many as weights) particles drawn by low-variance (systematic) resampling.

    One uniform offset and n equally spaced pointers into the cumulative weights: every particle with
    weight w is copied floor(n*w) or ceil(n*w) times, so the copies follow the weights with the least
    possible sampling noise, and uniform weights return every particle exactly once.
    """
    w = np.asarray(weights, dtype=float)
    total = w.sum()
    if w.ndim != 1 or w.size == 0 or not np.isfinite(total) or total <= 0.0 or (w < 0.0).any():
        raise ValueError("weights must be a non-empty 1-d array of non-negative finite numbers with a positive sum")
    count = w.size if n is None else int(n)
    if count < 1:
        raise ValueError(f"the number of resampled particles must be at least 1, got {count}")
    # Pointer k sits at (u + k) / count; particle i receives the pointers below its cumulative weight C_i,
    # i.e. those with k < count * C_i - u. Counting them per particle beats a search per pointer.
    ends = np.minimum(np.ceil(count * np.cumsum(w / total) - rng.random()).astype(np.intp), count)
    ends[-1] = count  # rounding can leave C_n a hair below 1: the last pointers still belong to the last particle
    return np.repeat(np.arange(w.size), np.diff(ends, prepend=0))


def _resultant(angles: ArrayLike, weights: ArrayLike | None) -> tuple[float, float]:
    """Weighted mean of the unit vectors (cos, sin) of the angles."""
    a = np.asarray(angles, dtype=float)
    if weights is None:
        return float(np.cos(a).mean()), float(np.sin(a).mean())
    w = np.asarray(weights, dtype=float)
    w = w / w.sum()
    return float(np.dot(w, np.cos(a))), float(np.dot(w, np.sin(a)))


def circular_mean(angles: ArrayLike, weights: ArrayLike | None = None) -> float:
    """Direction of the (weighted) mean unit vector, wrapped to (-pi, pi].

    3.1 and -3.1 average to pi, not to 0. Undefined when the unit vectors cancel; 0 is returned then.
    """
    c, s = _resultant(angles, weights)
    return float(wrap_angle(math.atan2(s, c)))


def circular_std(angles: ArrayLike, weights: ArrayLike | None = None) -> float:
    """Circular standard deviation sqrt(-2 ln R) (R = length of the mean unit vector), in radians.

    Equals the ordinary standard deviation for a narrow wrapped normal distribution and grows to
    infinity as the angles spread uniformly around the circle.
    """
    return _std_from_resultant(*_resultant(angles, weights))


def _std_from_resultant(c: float, s: float) -> float:
    r = min(math.hypot(c, s), 1.0)
    return math.inf if r <= 0.0 else math.sqrt(-2.0 * math.log(r))


def odometry_decomposition(delta: ArrayLike) -> tuple[float, float, float]:
    """(rot1, trans, rot2) of an odometry increment (dx, dy, dtheta) given in the previous robot frame.

    Backwards motion gets a negative ``trans`` and the rotations of the forward-facing robot, so that
    reversing does not look like a half turn. Below ``MIN_TRANSLATION_FOR_ROT1`` the motion is a turn
    on the spot: rot1 = 0, the whole rotation goes into rot2, and the sub-millimetre translation keeps
    only its sign (forward or back along the heading).
    """
    dx, dy, dtheta = (float(v) for v in np.asarray(delta, dtype=float).reshape(3))
    trans = math.hypot(dx, dy)
    if trans < MIN_TRANSLATION_FOR_ROT1:
        return 0.0, math.copysign(trans, dx), float(wrap_angle(dtheta))
    if dx < 0.0:
        trans = -trans
        rot1 = math.atan2(-dy, -dx)
    else:
        rot1 = math.atan2(dy, dx)
    return rot1, trans, float(wrap_angle(dtheta - rot1))


def sample_odometry_motion(
    particles: NDArray[np.float64],
    delta: ArrayLike,
    alphas: tuple[float, float, float, float],
    rng: np.random.Generator,
    trans_scale: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Thrun's ``sample_motion_model_odometry`` for all particles at once; returns new (N, 3) poses.

    Standard deviations (alphas used as given, any scaling is the caller's):
    sigma_rot1 = a1|rot1| + a2|trans|, sigma_trans = a3|trans| + a4(|rot1| + |rot2|),
    sigma_rot2 = a1|rot2| + a2|trans|. A zero increment leaves the particles unchanged and draws nothing.
    """
    p = np.asarray(particles, dtype=float)
    rot1, trans, rot2 = odometry_decomposition(delta)
    if rot1 == trans == rot2 == 0.0:
        return p.copy(order="F")
    a1, a2, a3, a4 = alphas
    abs_trans = abs(trans)
    sigmas = np.array(
        [
            a1 * abs(rot1) + a2 * abs_trans,
            a3 * abs_trans + a4 * (abs(rot1) + abs(rot2)),
            a1 * abs(rot2) + a2 * abs_trans,
        ]
    )
    n = p.shape[0]
    if sigmas.any():
        noise = rng.standard_normal((3, n)) * sigmas[:, None]
        rot1_hat, trans_hat, rot2_hat = rot1 + noise[0], trans + noise[1], rot2 + noise[2]
    else:
        rot1_hat, trans_hat, rot2_hat = np.full(n, rot1), np.full(n, trans), np.full(n, rot2)
    if trans_scale is not None:  # each particle's own guess of the odometry's distance error
        trans_hat = trans_hat * trans_scale
    direction = p[:, 2] + rot1_hat
    out = np.empty(p.shape, order="F")  # column-major: every per-coordinate operation runs on contiguous memory
    out[:, 0] = p[:, 0] + trans_hat * np.cos(direction)
    out[:, 1] = p[:, 1] + trans_hat * np.sin(direction)
    out[:, 2] = wrap_angle(direction + rot2_hat)
    return out


# -- the filter ------------------------------------------------------------------------------------------


class ParticleFilter:
    """Weighted particle set over robot poses with a binary "sensor over the field" likelihood (with a
    tape boundary: "sensor off the tape", see ``tape_width``).

    Usage per 20 Hz step: ``predict(odometry_delta)`` then ``update(reading)``; read ``estimate()``,
    ``position_std``, ``heading_std`` for convergence and ``agreement`` for divergence.
    """

    def __init__(
        self,
        boundary: BoundaryMap,
        sensor_offset: tuple[float, float],
        config: ParticleFilterConfig | None,
        rng: np.random.Generator,
        tape_width: float = 0.0,
    ) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError("ParticleFilter needs a numpy Generator (np.random.default_rng(seed)) for determinism")
        self.boundary = boundary
        self.sensor_offset = (float(sensor_offset[0]), float(sensor_offset[1]))
        self.config = config or ParticleFilterConfig()
        self.rng = rng
        # shapely's prepared-polygon test is what BoundaryMap.contains uses; calling it directly on the
        # coordinate arrays skips the stacking. It beat a vectorised numpy even-odd test (see the benchmark).
        self._polygon = boundary.polygon
        #: With a tape boundary the reading is "floor" off the tape: the prepared strip within width/2 of a
        #: ring (BoundaryMap.tape_strip), tested the same indexed way as the polygon.
        self.tape_width = float(tape_width)
        self._strip = boundary.tape_strip(self.tape_width) if self.tape_width > 0.0 else None
        self._alphas = self.config.scaled_alphas
        self._particles: NDArray[np.float64] = np.zeros((0, 3))
        self._weights: NDArray[np.float64] = np.zeros(0)
        #: Per-particle odometry error guesses (see ParticleFilterConfig.drift_sigma); zeros when off.
        self._drift: NDArray[np.float64] = np.zeros(0)
        self._scale: NDArray[np.float64] = np.zeros(0)
        self._length: NDArray[np.float64] = np.zeros(0)
        #: Which hypothesis of the last mixture seeding each particle descends from (resampled with it).
        self._hypothesis: NDArray[np.intp] = np.zeros(0, dtype=np.intp)
        #: (mean pose, covariance, heading std) of the current particles and weights, computed on demand.
        self._stats: tuple[NDArray[np.float64], NDArray[np.float64], float] | None = None
        #: Smoothed predictive probability of the received readings (see ``agreement``).
        self._agreement = self.config.w_hat
        #: Smoothed log-likelihood ratio of the readings, filter against the reading rate (see ``evidence``) ...
        self._evidence = 0.0
        #: ... and that rate: the smoothed fraction of "inside" readings. A property of the readings, not of
        #: the particles: seeding keeps it.
        self._inside_rate = 0.5
        #: Updates since the last seeding; lets the caller wait until ``agreement`` means something.
        self.updates_since_seed = 0
        #: Resampling steps since the last seeding (diagnostic).
        self.resample_count = 0

    # -- state ---------------------------------------------------------------------------------------------
    @property
    def particles(self) -> NDArray[np.float64]:
        """(N, 3) poses x, y, theta in the map frame, theta wrapped to (-pi, pi].

        Read-only (the statistics are cached per state); assign a new array to replace the particles.
        """
        return self._particles

    @particles.setter
    def particles(self, poses: ArrayLike) -> None:
        p = np.array(poses, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) != len(self._weights) or not np.isfinite(p).all():
            raise ValueError(f"particles must be finite poses of shape ({len(self._weights)}, 3), got {p.shape}")
        p[:, 2] = wrap_angle(p[:, 2])
        self._set_state(p, self._weights)

    @property
    def weights(self) -> NDArray[np.float64]:
        """(N,) normalised weights (sum 1); read-only, assign a new array (it is normalised) to replace."""
        return self._weights

    @weights.setter
    def weights(self, weights: ArrayLike) -> None:
        w = np.array(weights, dtype=float)
        total = w.sum()
        if w.shape != self._weights.shape or (w < 0.0).any() or not (np.isfinite(total) and total > 0.0):
            raise ValueError(f"weights must be {len(self._weights)} non-negative numbers with a positive sum")
        self._set_state(self._particles, w / total)

    def _set_state(self, particles: NDArray[np.float64], weights: NDArray[np.float64]) -> None:
        # Stored column-major: x, y and theta are each contiguous, which halves the cost of the
        # trigonometry and arithmetic per coordinate (no copy when the array is column-major already).
        particles = np.asfortranarray(particles)
        particles.flags.writeable = False
        weights.flags.writeable = False
        self._particles, self._weights = particles, weights
        self._stats = None

    # -- seeding ---------------------------------------------------------------------------------------
    def seed_gaussian(
        self,
        means: ArrayLike,
        sigma: ArrayLike,
        mixture_weights: ArrayLike | None = None,
        n: int | None = None,
        drift: ArrayLike = 0.0,
        scale: ArrayLike = 0.0,
        length: ArrayLike = 0.0,
    ) -> None:
        """Particles ~ N(mean, diag(sigma^2)) around one pose (3,) or a mixture of K poses (K, 3).

        ``sigma`` is (3,) (std of x, y, theta; shared) or (K, 3). The K hypotheses share the particles in
        proportion to ``mixture_weights`` (default equal), allocated systematically so that a hypothesis
        of weight w gets floor or ceil of n*w particles. Weights start uniform. ``drift``, ``scale`` and
        ``length`` (scalars or one per hypothesis) centre the per-particle odometry error guesses, when enabled.
        """
        mu = np.atleast_2d(np.asarray(means, dtype=float))
        if mu.ndim != 2 or mu.shape[1] != 3 or not np.isfinite(mu).all():
            raise ValueError(f"means must be a finite pose (3,) or poses (K, 3), got shape {np.shape(means)}")
        k = mu.shape[0]
        sig = np.asarray(sigma, dtype=float)
        if sig.shape not in ((3,), (k, 3)) or not (np.isfinite(sig).all() and (sig >= 0.0).all()):
            raise ValueError(f"sigma must be non-negative finite stds of shape (3,) or ({k}, 3), got {sigma!r}")
        sig = np.broadcast_to(sig, (k, 3))
        count = self._particle_count(n)
        mix = np.ones(k) if mixture_weights is None else np.asarray(mixture_weights, dtype=float)
        if mix.shape != (k,):
            raise ValueError(f"mixture_weights must have one weight per hypothesis ({k}), got shape {mix.shape}")
        component = np.sort(low_variance_resample(mix, self.rng, count))
        poses = mu[component] + sig[component] * self.rng.standard_normal((count, 3))
        poses[:, 2] = wrap_angle(poses[:, 2])
        centres = [np.broadcast_to(np.asarray(v, float), (k,))[component] for v in (drift, scale, length)]
        self._reset(poses, *centres)
        self._hypothesis = component

    def seed_uniform(self, n: int | None = None) -> None:
        """Global localization: positions uniform over the field (inside the outer ring, outside every
        hole), headings uniform. Rejection sampling in the bounding box, vectorised in batches."""
        count = self._particle_count(n)
        xmin, ymin, xmax, ymax = self.boundary.bounds
        acceptance = max(self.boundary.area / ((xmax - xmin) * (ymax - ymin)), 1e-3)
        kept: list[NDArray[np.float64]] = []
        have = 0
        for _ in range(1000):
            batch = int(1.2 * (count - have) / acceptance) + 16
            xy = self.rng.uniform((xmin, ymin), (xmax, ymax), size=(batch, 2))
            xy = xy[shapely.contains_xy(self._polygon, xy[:, 0], xy[:, 1])]
            kept.append(xy)
            have += len(xy)
            if have >= count:
                break
        else:
            raise ValueError(f"map {self.boundary.name!r}: could not place particles inside the field")
        xy = np.concatenate(kept)[:count]
        theta = wrap_angle(self.rng.uniform(-math.pi, math.pi, size=count))
        self._reset(np.column_stack([xy, theta]))

    def _particle_count(self, n: int | None) -> int:
        count = self.config.n_particles if n is None else int(n)
        if count < 1:
            raise ValueError(f"the number of particles must be at least 1, got {count}")
        return count

    def _require_particles(self) -> None:
        if not len(self._weights):
            raise RuntimeError("the particle filter has no particles yet; call seed_gaussian or seed_uniform first")

    def _reset(
        self, poses: NDArray[np.float64], drift: ArrayLike = 0.0, scale: ArrayLike = 0.0, length: ArrayLike = 0.0
    ) -> None:
        n = len(poses)
        cfg = self.config
        if cfg.tracks_odometry_error:

            def draw(centre: ArrayLike, sigma: float) -> NDArray[np.float64]:
                return np.broadcast_to(np.asarray(centre, float), (n,)) + sigma * self.rng.standard_normal(n)

            self._drift = draw(drift, cfg.drift_sigma)
            self._scale = draw(scale, cfg.scale_sigma)
            self._length = draw(length, cfg.length_sigma)
        self._hypothesis = np.zeros(n, dtype=np.intp)
        self._set_state(poses, np.full(n, 1.0 / n))
        self._agreement = self.config.w_hat
        self._evidence = 0.0
        self.updates_since_seed = 0
        self.resample_count = 0

    # -- the two filter steps --------------------------------------------------------------------------
    def predict(self, delta: ArrayLike) -> None:
        """Move every particle by the odometry increment (dx, dy, dtheta) (robot frame of the previous
        odometry pose), sampling the odometry motion model with the scaled alphas. A standing robot
        (zero increment) changes nothing."""
        if not np.any(delta):
            return
        tracks = self.config.tracks_odometry_error
        trans_scale = 1.0 / (1.0 + self._length) if tracks else None
        moved = sample_odometry_motion(self._particles, delta, self._alphas, self.rng, trans_scale)
        if tracks:
            dx, _, dtheta = (float(v) for v in np.asarray(delta, dtype=float).reshape(3))
            # each particle's own correction of the heading increment: (dtheta - drift dx) / (1 + scale)
            moved[:, 2] = wrap_angle(moved[:, 2] + (dtheta - self._drift * dx) / (1.0 + self._scale) - dtheta)
        self._set_state(moved, self._weights)

    def sensor_reads_floor(self) -> NDArray[np.bool_]:
        """For each particle: the noise-free reading its sensor point would give (localization.marking's
        convention). A region: over the field (holes and boundary are outside). A tape: off the tape, i.e.
        farther than width/2 from every ring, on either side."""
        s = sensor_points(self._particles, self.sensor_offset)
        if self._strip is not None:
            return ~shapely.contains_xy(self._strip, s[:, 0], s[:, 1])
        return shapely.contains_xy(self._polygon, s[:, 0], s[:, 1])

    def update(self, measurement: bool) -> None:
        """Weight the particles by the binary reading (True: floor, localization.marking), track
        ``agreement``, resample when ESS is low. A particle whose predicted reading agrees gets w_hat."""
        cfg = self.config
        self._require_particles()
        agrees = self.sensor_reads_floor() == bool(measurement)
        likelihood = np.where(agrees, cfg.w_hat, 1.0 - cfg.w_hat)
        predictive = float(np.dot(self._weights, likelihood))  # p(z | z_1:t-1) under the filter
        s = cfg.agreement_smoothing
        self._agreement = s * self._agreement + (1.0 - s) * predictive
        rate = min(max(self._inside_rate, 1.0 - cfg.w_hat), cfg.w_hat)
        blind = rate if measurement else 1.0 - rate
        self._evidence = s * self._evidence + (1.0 - s) * math.log(predictive / blind)
        self._inside_rate = s * self._inside_rate + (1.0 - s) * float(bool(measurement))
        self.updates_since_seed += 1
        # Accumulating, the normaliser is the predictive probability itself, >= 1 - w_hat > 0: the weights
        # can never all vanish. Single weights may underflow to 0 after hundreds of disagreements; that
        # particle is then simply never resampled again. The paper-era variant overwrites them instead.
        prior = self._weights if cfg.accumulate_weights else 1.0
        weights = prior * (likelihood if cfg.likelihood_exponent == 1.0 else likelihood**cfg.likelihood_exponent)
        self._set_state(self._particles, weights / weights.sum())
        if self.ess < cfg.resample_ess_fraction * len(weights):
            self.resample()

    def resample(self) -> None:
        """Low-variance resampling to uniform weights, followed by the roughening jitter."""
        cfg = self.config
        n = len(self._weights)
        chosen = low_variance_resample(self._weights, self.rng)
        poses = self._particles[chosen]
        self._hypothesis = self._hypothesis[chosen]
        if cfg.tracks_odometry_error:
            self._drift = self._drift[chosen] + cfg.drift_roughening * self.rng.standard_normal(n)
            self._scale = self._scale[chosen] + cfg.scale_roughening * self.rng.standard_normal(n)
            self._length = self._length[chosen] + cfg.length_roughening * self.rng.standard_normal(n)
        if cfg.min_position_sigma > 0.0 or cfg.min_heading_sigma > 0.0:
            jitter = np.array([cfg.min_position_sigma, cfg.min_position_sigma, cfg.min_heading_sigma])
            poses = poses + self.rng.standard_normal((n, 3)) * jitter
            poses[:, 2] = wrap_angle(poses[:, 2])
        self._set_state(poses, np.full(n, 1.0 / n))
        self.resample_count += 1

    # -- statistics ------------------------------------------------------------------------------------
    def estimate(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Weighted mean pose (circular mean heading) and its 3x3 weighted covariance.

        Heading deviations are taken around the circular mean and wrapped, so a cloud across +-pi has a
        small heading variance. The covariance is the weighted second moment sum_i w_i d_i d_i^T.
        """
        mean, cov, _ = self._statistics()
        return mean.copy(), cov.copy()

    def _statistics(self) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """Mean, covariance and circular heading std, computed once per state: a localizer reads all
        of them every step, and they share the weighted sums."""
        if self._stats is None:
            self._require_particles()
            w, p = self._weights, self._particles
            c, s = _resultant(p[:, 2], w)
            mean = w @ p
            mean[2] = wrap_angle(math.atan2(s, c))
            dev = p - mean
            dev[:, 2] -= TWO_PI * np.round(dev[:, 2] / TWO_PI)  # nearest representative of each deviation
            cov = (dev.T * w) @ dev
            self._stats = (mean, cov, _std_from_resultant(c, s))
        return self._stats

    def hypothesis_weights(self, count: int) -> NDArray[np.float64]:
        """The weight of the particles descending from each of the last seeding's ``count`` hypotheses."""
        return np.bincount(self._hypothesis, weights=self._weights, minlength=count)

    @property
    def n_particles(self) -> int:
        return len(self._weights)

    @property
    def ess(self) -> float:
        """Effective sample size 1 / sum(w_i^2): N for uniform weights, 1 when one particle holds all."""
        return float(1.0 / np.dot(self._weights, self._weights))

    @property
    def position_std(self) -> float:
        """sqrt(var_x + var_y) (m): the RMS distance of the particles from their weighted mean position."""
        cov = self._statistics()[1]
        return math.sqrt(max(float(cov[0, 0] + cov[1, 1]), 0.0))

    @property
    def heading_std(self) -> float:
        """Weighted circular standard deviation of the headings (rad)."""
        return self._statistics()[2]

    @property
    def agreement(self) -> float:
        """Smoothed probability, under the filter, of the readings actually received.

        Each update contributes sum_i w_i p(z | x_i) computed *before* the update, exponentially smoothed
        (``agreement_smoothing``), starting at ``w_hat`` after seeding (innocent until proven wrong, so one
        early noisy reading does not signal divergence). With a sensor noise factor n it settles near
        w_hat - n(w_hat - 0.5) (0.77 for the paper's 0.8 and 0.1) when the filter tracks well, and near 0.5
        or below when the particles put the boundary in the wrong place. Far from the boundary every
        hypothesis predicts "inside", so the value discriminates only while the robot is on the boundary.
        """
        return self._agreement

    @property
    def evidence(self) -> float:
        """Smoothed log-likelihood ratio of the readings actually received: the filter's predictive
        probability of each (as ``agreement``) against a predictor that knows no map, only how often the
        sensor read "inside" lately (the smoothed rate, held within [1 - w_hat, w_hat] like the filter's
        own predictions). Smoothed like ``agreement``, starting at 0 after seeding.

        ``agreement`` alone cannot tell a lost filter from a noisy one: a correct cloud straddling the
        boundary the robot follows predicts each reading with about 0.5 as well, and spends a tenth of its
        time below 0.6 on a real floor. Here that cloud scores about as well as the reading rate (0); a
        filter that knows where the boundary is scores above it; one whose boundary is not where the
        sensor meets it (lifted and set down elsewhere, slid along an edge) scores below, the more so the
        more readings it gets wrong that the rate alone would have got right.
        """
        return self._evidence

    def odometry_error(self) -> tuple[float, float]:
        """Weighted mean of the particles' odometry drift (rad/m) and turn scale error guesses."""
        if not self.config.tracks_odometry_error or not len(self._weights):
            return 0.0, 0.0
        return float(self._weights @ self._drift), float(self._weights @ self._scale)

    def shift_odometry_error(self, drift: float, scale: float) -> None:
        """The odometry fed in was re-calibrated by this much: every particle's guess moves the other way."""
        if self.config.tracks_odometry_error and len(self._weights):
            self._drift = self._drift - drift
            self._scale = (1.0 + self._scale) / (1.0 + scale) - 1.0

    def predicted_floor_fraction(self) -> float:
        """Weighted fraction of particles whose sensor point would read the floor (diagnostic)."""
        return float(np.dot(self._weights, self.sensor_reads_floor()))
