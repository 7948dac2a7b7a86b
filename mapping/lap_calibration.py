"""The odometry calibration a closed lap implies: the wheel-base scale and wheel-radius ratio that close it.

A Create 2's odometry is biased, not only noisy (UMBmark, Borenstein & Feng 1996): a wheel-base error (and the
tyres' slip while turning on the spot) scales every turn by ``k``, a wheel-radius ratio drifts the heading by
``kappa`` rad per metre. Integrated over a lap, that bends the whole trace: with ``kappa`` = 0.04 rad/m a lap of
45 m gains 1.8 rad, and a wheel base 3 % off turns the field's corners 3 % too far. Spreading the closure error
linearly along the lap undoes a pure drift only approximately, and a turn-scale error not at all (its heading
error grows at each corner, not with distance).

But a lap of the boundary is a strong constraint: once the robot is back where it was, the repeated part of the
trace must lie on the stretch it repeats, with no rotation and no translation. Both laps were integrated from the
same increments, so the constraint fixes the calibration: the odometry increments (kept raw, one per control
period) are integrated again with the corrected heading increments ``(dtheta - kappa dx) / k`` and the two
parameters moved (Gauss-Newton) until the repeated part lies on the earlier stretch: three residuals (the rigid
transform between them) for two unknowns. The heading is linear in (1/k, kappa/k); the positions are not, but
two or three iterations converge from the nominal robot.

The fit also tells a lap of the wrong length (round a field of right angles, three corners bent round by the
drift look like four): its calibration is no Create 2's, or the trace outside the lap, integrated with it, lies
off the lap (the part of the field the lap skipped). :func:`calibrated_lap` does all of it for one closure.

The fitted calibration is what ``antnav run --config`` reads as ``[odometry]``. Pure functions on numpy arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray

from antnav.localization.place_matcher import weighted_rigid_transform
from antnav.mapping.loop_closure import ClosedLap, Closure, LoopClosureConfig, close_loop


@dataclass(frozen=True)
class LapCalibration:
    """A turn scale ``k`` (odometry turns k times the truth) and a drift ``kappa`` (rad per metre of travel):
    the corrected heading increment is (dtheta - kappa dx) / k, as :class:`OdometryCalibration` applies it."""

    turn_scale: float = 1.0
    drift: float = 0.0

    def corrected_turns(self, increments: NDArray[np.float64]) -> NDArray[np.float64]:
        return (increments[:, 2] - self.drift * increments[:, 0]) / self.turn_scale

    def then(self, other: LapCalibration) -> LapCalibration:
        """This calibration followed by ``other`` (applied to the increments this one corrected)."""
        return LapCalibration(self.turn_scale * other.turn_scale, self.drift + self.turn_scale * other.drift)


@dataclass(frozen=True)
class CalibrationFitConfig:
    #: Gauss-Newton iterations (the fit converges in two or three from the nominal robot).
    iterations: int = 6
    #: Finite-difference steps of the two parameters.
    step: float = 1e-4
    #: What one lap's closure tells: its residual (m) is the odometry's random walk within the lap (on the
    #: create2 world's lawn the slip walks the heading by about 0.35 rad per lap: metres of closure error),
    #: weighed against Gaussian priors on the calibration (a Create 2's wheel base is within a few percent,
    #: its radius ratio within a percent: 0.04 rad/m). The drift bends the whole lap and is well told; the
    #: turn scale shows only in small steps at the corners, and the prior keeps it near nominal instead of
    #: fitting the walk.
    closure_noise: float = 1.0
    turn_scale_prior: float = 0.05
    drift_prior: float = 0.05
    #: A fit beyond these bounds is no Create 2: the lap is of the wrong length, or the robot needs repair. Its
    #: odometry turns ``turn_scale`` times the truth: a wheel base a few percent off either way, and the tyres'
    #: slip, which only ever makes a turn on the spot shorter than the encoders counted (a few percent more).
    #: Its radius ratio is within about a percent (0.045 rad/m: 1.06 %; a robot beyond it records with its
    #: ``[odometry]`` calibration, on top of which this applies). A lap three corners short of a field of right
    #: angles, on an unbiased robot, closes only with turns 6 % short or a drift of 0.048-0.05 rad/m.
    min_turn_scale: float = 0.95
    max_turn_scale: float = 1.08
    max_drift: float = 0.045
    #: The trace outside the lap (before it, and after it: what repeats it) must lie within this distance (m)
    #: plus this fraction of its arc from the lap's end of the closed lap (``outside_quantile`` % of its points):
    #: the odometry's random walk moves it by a few tenths of a metre over 20 m; a lap of the wrong length
    #: leaves the part of the field it skipped metres away.
    outside_tolerance: float = 1.0
    outside_tolerance_rate: float = 0.05
    outside_quantile: float = 90.0


#: Increments between two nodes of an :class:`OdometrySummary` (1 s at 20 Hz).
NODE_STEPS = 20


def integrate(increments: NDArray[np.float64], calibration: LapCalibration) -> NDArray[np.float64]:
    """Poses (N + 1, 3) after each odometry increment (dx, dy, dtheta in the previous robot frame), from the
    origin, with ``calibration`` applied: the recorder's composition, vectorised."""
    turns = calibration.corrected_turns(increments)
    theta = np.concatenate([[0.0], np.cumsum(turns)])
    c, s = np.cos(theta[:-1]), np.sin(theta[:-1])
    dx, dy = increments[:, 0], increments[:, 1]
    x = np.concatenate([[0.0], np.cumsum(c * dx - s * dy)])
    y = np.concatenate([[0.0], np.cumsum(s * dx + c * dy)])
    return np.stack([x, y, theta], axis=1)


def sensor_trace(
    poses: NDArray[np.float64], steps: NDArray[np.intp], offset: tuple[float, float]
) -> NDArray[np.float64]:
    """The sensor point (odometry frame) at the poses ``steps`` (indices into ``poses``)."""
    p = poses[steps]
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    return np.stack([p[:, 0] + c * offset[0] - s * offset[1], p[:, 1] + s * offset[0] + c * offset[1]], axis=1)


@dataclass(frozen=True)
class OdometrySummary:
    """The raw odometry at a few nodes (every trace point's pose and one per ``NODE_STEPS`` increments), enough to
    integrate it again with any calibration near nominal: the heading is linear in the summed turns and travel;
    between two nodes the raw displacement is turned by the calibration's heading change at their middle (the
    change varies by hundredths of a radian over a node, so this is exact to millimetres). Integrating an hour
    of increments (72,000) for every Gauss-Newton step took 0.1-0.25 s inside the control loop; this 5-20 ms."""

    poses: NDArray[np.float64]
    turned: NDArray[np.float64]
    travelled: NDArray[np.float64]
    #: Node of each trace point.
    trace: NDArray[np.intp]

    @staticmethod
    def of(increments: NDArray[np.float64], steps: NDArray[np.intp]) -> OdometrySummary:
        grid = np.arange(0, len(increments) + 1, NODE_STEPS)
        nodes, index = np.unique(np.concatenate([grid, steps]), return_inverse=True)
        turned = np.concatenate([[0.0], np.cumsum(increments[:, 2])])
        travelled = np.concatenate([[0.0], np.cumsum(increments[:, 0])])
        poses = integrate(increments, LapCalibration())
        return OdometrySummary(poses[nodes], turned[nodes], travelled[nodes], index[len(grid) :].astype(np.intp))

    def poses_with(self, calibration: LapCalibration) -> NDArray[np.float64]:
        """The poses at the nodes, integrated again with ``calibration``."""
        theta = (self.turned - calibration.drift * self.travelled) / calibration.turn_scale
        change = theta - self.turned
        middle = 0.5 * (change[1:] + change[:-1])
        c, s = np.cos(middle), np.sin(middle)
        d = np.diff(self.poses[:, :2], axis=0)
        x = np.concatenate([[0.0], np.cumsum(c * d[:, 0] - s * d[:, 1])])
        y = np.concatenate([[0.0], np.cumsum(s * d[:, 0] + c * d[:, 1])])
        return np.stack([x, y, theta], axis=1)

    def trace_with(self, calibration: LapCalibration, offset: tuple[float, float]) -> NDArray[np.float64]:
        """The sensor trace, integrated again with ``calibration``."""
        return sensor_trace(self.poses_with(calibration), self.trace, offset)


def fit_lap_calibration(
    increments: NDArray[np.float64] | OdometrySummary,
    steps: NDArray[np.intp],
    offset: tuple[float, float],
    earlier: NDArray[np.intp],
    repeated: NDArray[np.intp],
    lap_length: float,
    config: CalibrationFitConfig | None = None,
) -> LapCalibration:
    """The calibration with which trace points ``repeated`` (indices into the trace, whose points were taken
    at poses ``steps``) lie on the ``earlier`` points they repeat one lap before.

    ``increments`` are the raw odometry increments, one per control period (or their summary); the residual's
    rotation is weighed as its displacement at the lap's radius (``lap_length`` / 2 pi)."""
    cfg = config or CalibrationFitConfig()
    radius = lap_length / (2.0 * math.pi)
    params = np.array([1.0, 0.0])  # (1 / k, kappa / k): the heading is linear in them
    odometry = increments if isinstance(increments, OdometrySummary) else OdometrySummary.of(increments, steps)

    def residual(p: NDArray[np.float64]) -> NDArray[np.float64]:
        """The rigid motion laying the repeated points onto the earlier ones: (angle x radius, dx, dy), metres."""
        points = odometry.trace_with(LapCalibration(1.0 / p[0], p[1] / p[0]), offset)
        a, b = points[repeated], points[earlier]
        angle, _ = weighted_rigid_transform(a - a.mean(axis=0), b - b.mean(axis=0), np.ones(len(a)))
        shift = b.mean(axis=0) - a.mean(axis=0)
        return np.array([angle * radius, shift[0], shift[1]])

    nominal = params.copy()
    prior = np.array([1.0 / cfg.turn_scale_prior, 1.0 / cfg.drift_prior])
    scales = np.array([cfg.step, cfg.step])
    for _ in range(cfg.iterations):
        r = residual(params)
        jacobian = np.stack([(residual(params + d) - r) / h for d, h in zip(np.diag(scales), scales, strict=True)], 1)
        stacked = np.vstack([jacobian / cfg.closure_noise, np.diag(prior)])
        target = -np.concatenate([r / cfg.closure_noise, prior * (params - nominal)])
        delta = np.linalg.lstsq(stacked, target, rcond=None)[0]
        params = params + delta
        if float(np.abs(delta).max()) < 1e-7:
            break
    return LapCalibration(1.0 / params[0], params[1] / params[0])


def plausible(calibration: LapCalibration, config: CalibrationFitConfig | None = None) -> bool:
    """Whether a fitted calibration is one a Create 2 can have (within the config's bounds)."""
    cfg = config or CalibrationFitConfig()
    return (
        cfg.min_turn_scale <= calibration.turn_scale <= cfg.max_turn_scale and abs(calibration.drift) <= cfg.max_drift
    )


def _arcs(points: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])


def calibrated_lap(
    points: NDArray[np.float64],
    closure: Closure,
    increments: NDArray[np.float64],
    steps: NDArray[np.intp],
    offset: tuple[float, float],
    config: LoopClosureConfig,
    fit: CalibrationFitConfig | None = None,
) -> tuple[ClosedLap, LapCalibration] | None:
    """The lap of ``closure`` (found on the trace ``points``, taken at poses ``steps`` of the odometry
    ``increments``) integrated again with the calibration its closure implies, and closed; None when that
    calibration is no Create 2's or the trace outside the lap does not lie on the lap (a wrong lap length)."""
    cfg = fit or CalibrationFitConfig()
    arcs = _arcs(points)
    last = len(points) - 1
    stretch = closure.start_arc + np.arange(0.0, closure.overlap, config.cell)
    earlier = np.minimum(np.searchsorted(arcs, stretch), last)
    repeated = np.minimum(np.searchsorted(arcs, stretch + closure.lap_length), last)
    odometry = OdometrySummary.of(increments, steps)
    calibration = fit_lap_calibration(odometry, steps, offset, earlier, repeated, closure.lap_length, cfg)
    if not plausible(calibration, cfg):
        return None
    calibrated = odometry.trace_with(calibration, offset)
    new_arcs = _arcs(calibrated)
    first, end = np.minimum(np.searchsorted(arcs, [closure.start_arc, closure.start_arc + closure.lap_length]), last)
    start, stop = float(new_arcs[first]), float(new_arcs[end])
    moved = Closure(start, stop - start, float(new_arcs[-1]) - stop, closure.winding, closure.cost_rate)
    lap = close_loop(calibrated, moved, config)
    # Arc of each trace point outside the lap from the lap's nearer end: the tolerance grows with it.
    outside = np.concatenate([start - new_arcs[:first], new_arcs[end + 1 :] - stop])
    if len(outside):
        points_outside = np.vstack([calibrated[:first], calibrated[end + 1 :]])
        distance = shapely.distance(shapely.LinearRing(lap.points), shapely.points(points_outside))
        excess = distance - (cfg.outside_tolerance + cfg.outside_tolerance_rate * outside)
        if float(np.percentile(excess, cfg.outside_quantile)) > 0.0:
            return None
    return lap, calibration
