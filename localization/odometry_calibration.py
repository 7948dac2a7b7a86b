"""Odometry self-calibration: learn a robot's systematic odometry errors from the boundary it follows.

On a differential-drive robot the two systematic errors that dominate (UMBmark, Borenstein & Feng 1996)
are the wheel-base error and the left/right wheel-radius ratio. With encoders integrated on the nominal
geometry, a turn of true angle dtheta reads ``wheel_base_scale * dtheta`` and a straight metre drifts
the heading by ``(wheel_ratio - 1) / wheel_base`` radians. Both leave a clear trace in the boundary's
shape: the map's corners have known angles, its straight edges are straight. Each time the localizer
knows where it is on the boundary, the place matcher fits the odometry path onto the map there with
(almost) free drift and turn scale (:func:`antnav.localization.turning.fit_at`), and those residual
errors update the calibration, which corrects every later odometry increment before the localizer uses
it. A calibration saved by one run (``antnav run --save-calibration``) is where the next one starts.

The fits use the path as the *uncorrected* odometry saw it (its own dominant-point chain, kept next to
the localizer's): fitting the corrected path would measure only what the latest correction missed, and
the same residual, taken in at every update along a path built before the update, would be applied
again and again.

Evidence accumulates over disjoint windows of path. Slip random-walks the raw heading (about 0.03 rad per
square-root metre on a Create 2 lawn), so one 20 m window knows the turn scale to a few percent, and fits
whose paths overlap repeat the same error: averaging them never gets better than one window. Each window
(``min_path`` to ``max_window`` m of one boundary contact) contributes its latest accepted fit once, when the
contact ends or the window is full, and the next window starts at the newest corner; the estimate is the
mean of the windows weighted by their turning content (the map's turning along the path, squared, per
metre: a straight edge says nothing about the turn scale), so its error shrinks as 1 / sqrt(windows). The
window being filled counts at once, at its weight, so that the odometry is corrected from the first fit on.

The mean wheel radius (a distance scale) is not learned: it does not bend the path, and the particle
filter's motion noise absorbs a percent of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from antnav.localization.dominant_points import DominantPointConfig, DominantPoints
from antnav.localization.geometry import body_point

#: Fits are compared with the estimate (``max_step``) once this many windows make it: one window is only
#: good to a few percent, and a gate around a first window that was off would turn the right ones away.
GATED_AFTER = 3


@dataclass(frozen=True)
class OdometryConfig:
    """The robot's nominal geometry, where the calibration starts and how it learns."""

    #: Nominal wheel base (m) the encoder increments were integrated with (Create 2: 0.235).
    wheel_base: float = 0.235
    #: Starting calibration: true wheel base / nominal, and left / right wheel radius.
    wheel_base_scale: float = 1.0
    wheel_ratio: float = 1.0
    #: Learn the calibration online from the boundary (the ``antnav`` method).
    learn: bool = False
    #: Fit only paths at least this long (m, or the whole circumference if shorter): a short path holds
    #: too few corners to tell a turn-scale error from noise.
    min_path: float = 20.0
    #: A window of path is complete at this length (m): its fit joins the estimate and the next window
    #: starts at the newest corner (fits of one window share their path: their errors are one error).
    max_window: float = 40.0
    #: A fit asking for more than this relative error (either quantity) from the estimate so far is not a
    #: calibration but a wrong place or a slip; it is ignored.
    max_step: float = 0.05
    #: The calibration stays within these bounds of nominal (a Create 2 with 20 % error is broken).
    max_error: float = 0.15
    #: Learn only from fits that cost at most this per metre of path (rad^2 m / m): a path that fits its
    #: place worse than an ordinary stretch of boundary (a slip, a detour around an obstacle, a corner the
    #: follower cut) would explain its misfit with a wrong turn scale.
    max_cost_rate: float = 0.01

    def __post_init__(self) -> None:
        # Ranges are checked with every other parameter's (localization.config.FIELD_RULES); this is the one
        # check that needs two fields.
        for name in ("wheel_base_scale", "wheel_ratio"):
            value = getattr(self, name)
            if not abs(value - 1.0) <= self.max_error:
                raise ValueError(f"{name} {value} is more than {self.max_error:.0%} from 1; is this the right robot?")


class OdometryCalibration:
    """The current estimate, the correction it applies to odometry increments, and the raw path it learns from.

    Internally: ``turn_scale`` k (odometry turns k times the truth) and ``drift`` kappa (rad of heading
    per metre of straight travel); a corrected increment turns (dtheta - kappa * dx) / k.
    """

    def __init__(self, config: OdometryConfig, dominant_points: DominantPointConfig) -> None:
        self.config = config
        self.turn_scale = config.wheel_base_scale
        self.drift = ratio_to_drift(config.wheel_ratio, config.wheel_base)
        #: Number of fits taken in so far.
        self.updates = 0
        #: Completed windows: their weights' sum, the weighted sums of their turn scales and drifts, and the
        #: sum of the drifts' weights (path length).
        self.windows = 0
        self._weight = 0.0
        self._scale_sum = 0.0
        self._drift_weight = 0.0
        self._drift_sum = 0.0
        #: The latest accepted fit of the window being filled: (turn scale, drift, weight, length), or None.
        self._pending: tuple[float, float, float, float] | None = None
        self._raw_pose = [0.0, 0.0, 0.0]
        self.raw_path = DominantPoints(dominant_points)
        self._raw_sensor = (0.0, 0.0)

    @property
    def raw_pose(self) -> tuple[float, float, float]:
        """The pose integrated from the uncorrected increments (odom frame, heading not wrapped)."""
        x, y, th = self._raw_pose
        return x, y, th

    @property
    def wheel_base_scale(self) -> float:
        return self.turn_scale

    @property
    def wheel_ratio(self) -> float:
        return drift_to_ratio(self.drift, self.config.wheel_base)

    def correct(self, dx: float, dy: float, dtheta: float) -> tuple[float, float, float]:
        """An odometry increment (previous robot frame) with the calibration applied; the raw one is
        integrated too, for the raw path and for comparing the raw odometry with the truth."""
        x, y, th = self._raw_pose
        c, s = math.cos(th), math.sin(th)
        self._raw_pose = [x + c * dx - s * dy, y + s * dx + c * dy, th + dtheta]
        if self.turn_scale == 1.0 and self.drift == 0.0:
            return dx, dy, dtheta
        return dx, dy, (dtheta - self.drift * dx) / self.turn_scale

    def observe_sensor(self, offset: tuple[float, float]) -> None:
        """The sensor point of the raw odometry pose joins the raw path (called while following)."""
        self._raw_sensor = body_point(*self._raw_pose, offset)
        self.raw_path.add(self._raw_sensor)

    def forget_path(self) -> None:
        """The boundary contact ended: its window's fit joins the estimate and the path starts anew."""
        self._complete_window()
        self.raw_path.reset()

    def raw_points(self) -> NDArray[np.float64]:
        """The raw path for a fit, ending at the current sensor point (fits are taken only while the robot
        runs straight on from its newest corner, when that point lies on the boundary's last edge)."""
        return np.vstack([self.raw_path.points, [self._raw_sensor]])

    def update(
        self, scale_error: float, backward_drift: float, information: float, length: float
    ) -> tuple[float, float] | None:
        """Take in a fit of the raw odometry path of the current window: its turns were (1 + scale_error)
        times the map's and its heading drifted by ``backward_drift`` rad per metre of backward arc;
        ``information`` is the map's turning content along the path (rad^2 m, see :func:`turning_content`)
        and ``length`` the path's (m).

        Returns how the correction of *corrected* increments changed (drift in rad/m of the corrected
        odometry, relative turn scale), or None when the fit was ignored.
        """
        cfg = self.config
        if not all(math.isfinite(v) for v in (scale_error, backward_drift, information, length)):
            return None
        if information <= 0.0 or length <= 0.0:
            return None
        turn_scale = 1.0 + scale_error
        drift = -backward_drift  # the raw heading gains kappa per forward metre: -kappa per backward metre
        limit = cfg.max_error
        limit_drift = ratio_to_drift(1.0 + limit, cfg.wheel_base)
        if abs(turn_scale - 1.0) > limit or abs(drift) > limit_drift:
            return None
        if self.windows >= GATED_AFTER and (
            abs(turn_scale - self.turn_scale) > cfg.max_step or abs(drift - self.drift) * cfg.wheel_base > cfg.max_step
        ):
            return None  # far from what the boundary said so far: a slip or a wrong place, not the robot
        old_scale, old_drift = self.turn_scale, self.drift
        # Weight: turning content per metre. The heading error a window's fit must explain grows with its
        # length (a random walk) as its information about the turn scale grows with the corners it holds.
        self._pending = (turn_scale, drift, information / length, length)
        self.updates += 1
        self._estimate()
        if length >= cfg.max_window:
            self.next_window()
        return (self.drift - old_drift) / old_scale, self.turn_scale / old_scale - 1.0

    def next_window(self) -> None:
        """The window is full (or its path too long to fit the boundary any more): its latest accepted fit,
        if any, joins the completed ones and the next window starts at the newest corner."""
        self._complete_window()
        self.raw_path.drop_oldest(0.0)

    def _complete_window(self) -> None:
        if self._pending is None:
            return
        turn_scale, drift, weight, length = self._pending
        self.windows += 1
        self._weight += weight
        self._scale_sum += weight * turn_scale
        self._drift_weight += length
        self._drift_sum += length * drift
        self._pending = None
        self._estimate()

    def _estimate(self) -> None:
        """The weighted mean of the completed windows and the one being filled."""
        weight, scale_sum = self._weight, self._scale_sum
        drift_weight, drift_sum = self._drift_weight, self._drift_sum
        if self._pending is not None:
            turn_scale, drift, w, length = self._pending
            weight, scale_sum = weight + w, scale_sum + w * turn_scale
            drift_weight, drift_sum = drift_weight + length, drift_sum + length * drift
        if weight > 0.0:
            self.turn_scale = scale_sum / weight
            self.drift = drift_sum / drift_weight

    def as_dict(self) -> dict[str, Any]:
        """The fields of ``odometry_calibration`` in state messages, run JSON and logs."""
        return {
            "wheel_base_scale": self.wheel_base_scale,
            "wheel_ratio": self.wheel_ratio,
            "updates": self.updates,
            "windows": self.windows,
        }


def ratio_to_drift(ratio: float, wheel_base: float) -> float:
    """Heading drift (rad/m) of odometry on a robot whose left/right wheel radius ratio is ``ratio``.

    Both wheels turning alike, the left one covers (1 + e/2) and the right one (1 - e/2) of the nominal
    distance with e = 2 (ratio - 1) / (ratio + 1): the truth turns right by e / wheel_base per metre
    while the odometry goes straight, so the odometry heading gains e / wheel_base per metre on the truth.
    """
    return 2.0 * (ratio - 1.0) / (ratio + 1.0) / wheel_base


def drift_to_ratio(drift: float, wheel_base: float) -> float:
    """The inverse of :func:`ratio_to_drift`."""
    e = drift * wheel_base
    return (2.0 + e) / (2.0 - e)


def turning_content(residual: NDArray[np.float64], arcs: NDArray[np.float64], step: float) -> float:
    """How much a path says about the turn scale (rad^2 m): the map's heading along it (``residual``, the
    detrended heading at each path cell, backward arc ``arcs``) with a constant and a linear drift taken
    out, squared and summed over the cells of ``step`` m. It is the scale's precision in the fit up to the
    heading noise: a straight edge has none, every corner adds its angle squared times the arc it is
    seen over."""
    design = np.column_stack([np.ones_like(arcs), arcs])
    coefficients, *_ = np.linalg.lstsq(design, residual, rcond=None)
    left = residual - design @ coefficients
    return float(step * (left @ left))
