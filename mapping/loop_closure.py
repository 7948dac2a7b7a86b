"""Loop closure of a traced boundary: notice that the path is back where it was a lap ago, take out the drift.

The path is the sensor trace the wall follower left along the boundary, in the odometry frame, oldest point
first. Going round the field once more, the newest part of the path has the shape the path had one lap earlier:

* **Detection.** The path's turning function (its heading against arc length, on cells of ``cell`` metres,
  smoothed like land navigation's, :mod:`antnav.localization.turning`) over its newest part is compared
  with the same length of path one lap earlier, for every lap length at once. One lap back, the headings
  are those of the newest part less a constant: 2 pi for a counter-clockwise lap (the field's outer
  boundary; -2 pi round a hole, which the wall follower circles clockwise) plus whatever heading the
  odometry gained over the lap. The fit is a least-squares one with that constant free: both laps were
  driven by the same robot with the same wheel errors, so apart from the constant the two shapes differ
  only by noise. A lap length qualifies when the newest ``min_overlap`` metres fit (``max_cost_rate``),
  then when the newest ``overlap_fraction`` of the lap fits too (round a field of right angles a few
  metres round one corner fit any other corner), when the constant is within ``max_heading_error`` +
  ``max_heading_drift`` x lap of a whole turn, when the lap, its heading error spread along it, ends where
  it began give or take the rest of a lap's odometry error (``position_tolerance`` +
  ``position_tolerance_rate`` x lap), and when at most ``max_gap_fraction`` of it was bridged across
  stretches the follower did not follow. The newest part must have a shape (``min_shape``: a corner or a
  bend): along a straight edge any lap length fits. The smoothing flattens the first and last cells of the
  turning function: they take no part. Of the qualifying lengths the most likely is the lap (the fit, its
  cells' squared differences against ``heading_noise``, with the lap's end and its heading error as
  priors: round a circle every length fits alike and the least drift decides); it is declared only once a
  longer length has been tried, and a length is tried only once the path is ``confirm_fraction`` of it
  longer than it. The lap is the one ending where the repeated part begins. The candidates come best first
  (:func:`find_closures`): the recorder takes the first whose calibration closes it with the path outside
  it lying on it (:mod:`antnav.mapping.lap_calibration`).
* **Correction.** (The recorder integrates the path again with the calibration the closure implies first;
  what follows takes out the rest.) The closure error is the rigid transform that lays the repeated part onto
  the stretch it repeats (a weighted Kabsch fit of arc-corresponding points, place_matcher's, which averages out the
  wall follower's wiggle). The heading error is spread linearly in arc length (a wheel-radius ratio, the
  Create 2's largest odometry error over a lap, drifts the heading in proportion to distance): every
  segment of the lap is turned by its share, and the lap is integrated again from its first point. What
  remains of the position error is spread linearly in arc length too, so that the lap ends where it began.

Pure functions on numpy arrays; vectorised over cells, lap lengths and points.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from antnav.localization.geometry import rotation
from antnav.localization.place_matcher import path_length, weighted_rigid_transform
from antnav.localization.turning import cell_headings, gaussian_blur, points_at_arc

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class LoopClosureConfig:
    """When the traced path counts as back where it was one lap earlier, and what a lap is."""

    #: Cell length (m) of the turning functions, and the resolution of the lap length.
    cell: float = 0.1
    #: Gaussian smoothing (m) of the turning function, as land navigation's (corners a few cm off cost little).
    blur: float = 0.25
    #: The newest part of the path that must repeat the path one lap earlier is at least this long (m) ...
    min_overlap: float = 4.0
    #: ... and this fraction of the lap: on a field of right angles a few metres round one corner fit any
    #: other corner; a quarter of the lap holds the sequence of edge lengths that tells the corners apart.
    overlap_fraction: float = 0.25
    #: A lap length is tried only once the path is this fraction of it longer than the lap: with room for a
    #: Create 2's drift, three corners of a field of right angles (3 pi / 2, bent round) pass for four, and a
    #: lap that skips a quarter of the field repeats its beginning for a while. The path beyond such a lap
    #: reaches the part it skipped, which does not lie on it (the recorder checks where the path outside the
    #: lap lies: :func:`antnav.mapping.lap_calibration.calibrated_lap`).
    confirm_fraction: float = 0.4
    #: The shortest boundary (m) a lap may have (shorter: a wiggle matching itself).
    min_lap: float = 8.0
    #: Largest mean squared heading difference (rad^2) between the newest part and the path a lap earlier:
    #: a lap of the paper world's odometry noise makes 0.001-0.02, a wrong lap length 0.07 and more.
    max_cost_rate: float = 0.04
    #: The variance (rad^2) of that difference per cell, which weighs the fit against the priors on the lap's
    #: end and its drift when the best lap length is chosen.
    heading_noise: float = 0.01
    #: The newest part's headings must spread by at least this much (rad, standard deviation): along a
    #: straight edge any lap length fits.
    min_shape: float = 0.2
    #: The heading gained over the lap may differ from a whole turn by at most this much (rad) plus this much
    #: per metre of lap: a lap of the paper world's noise drifts by up to 0.25 rad, a Create 2 whose wheel
    #: radii differ by 1 % by 0.043 rad per metre (and a wheel base 3 % off turns a lap 0.2 rad too far). This
    #: much room lets laps of the wrong length through too (round a field of right angles three corners bent
    #: round by the drift look like four): the recorder takes the candidates best first and keeps the first
    #: whose calibration is a Create 2's and whose trace outside the lap lies on it
    #: (:mod:`antnav.mapping.lap_calibration`).
    max_heading_error: float = 0.25
    max_heading_drift: float = 0.06
    #: With its heading error spread along it, the lap must end within this distance (m) plus this fraction
    #: of the lap from where it began: the rest of a lap's odometry error (the paper world leaves 0.1-1 m
    #: over 40-56 m). A lap length that fits the shape but not the place (another corner) ends metres away.
    position_tolerance: float = 0.5
    position_tolerance_rate: float = 0.05
    #: A lap may hold at most this fraction of straight lines across stretches of boundary that were not
    #: followed (the follower lost the boundary there): more, and it is no lap of the boundary.
    max_gap_fraction: float = 0.1
    #: Point spacing (m) of the closed lap.
    spacing: float = 0.05


@dataclass(frozen=True)
class Closure:
    """The path's newest ``overlap`` metres repeat the stretch ``lap_length`` metres before them: the lap is the
    path from forward arc ``start_arc`` to ``start_arc + lap_length``, and the repeated part follows it."""

    start_arc: float
    lap_length: float
    overlap: float
    #: +1: counter-clockwise, the field's outer boundary; -1: clockwise, round a hole (an obstacle in the field).
    winding: int
    #: Mean squared heading difference of the repeated part and the stretch it repeats (rad^2).
    cost_rate: float

    @property
    def end_arc(self) -> float:
        """Forward arc of the newest point of the path when the closure was found."""
        return self.start_arc + self.lap_length + self.overlap


@dataclass(frozen=True)
class ClosedLap:
    """The lap with its drift taken out (odometry frame of the path), and the error it had before."""

    #: (K, 2) points, counter-clockwise for the outer boundary, the last one not repeating the first.
    points: NDArray[np.float64]
    #: How far (m) odometry put the end of the lap from its start, and the heading (rad) it gained beyond
    #: a whole turn, before the correction.
    position_error: float
    heading_error: float
    length: float


def turning_function(points: NDArray[np.float64], cell: float, blur: float) -> NDArray[np.float64]:
    """Mean unwrapped heading of the path over forward cells of ``cell`` metres from its first point, smoothed."""
    length = path_length(points)
    cells = int(length // cell)
    if cells == 0:
        return np.zeros(0)
    headings = cell_headings(points, np.arange(cells + 1) * cell)
    return gaussian_blur(headings, blur / cell)


def _compare(
    headings: NDArray[np.float64], lags: NDArray[np.intp], lengths: NDArray[np.intp], end: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Mean and mean squared deviation of headings[j] - headings[j - lag] over the ``length`` cells j before
    cell ``end``, for each (lag, length) pair (vectorised: a (pairs, longest) array, the rest masked)."""
    n = end
    back = np.arange(int(lengths.max()))
    use = back[None, :] < lengths[:, None]
    newest = headings[n - 1 - back]
    earlier = headings[np.maximum(n - 1 - back[None, :] - lags[:, None], 0)]
    difference = np.where(use, newest[None, :] - earlier, 0.0)
    mean = difference.sum(axis=1) / lengths
    deviation = np.where(use, difference - mean[:, None], 0.0)
    return mean, (deviation * deviation).sum(axis=1) / lengths


def find_closure(
    points: NDArray[np.float64], config: LoopClosureConfig, bridged: NDArray[np.bool_] | None = None
) -> Closure | None:
    """The lap length with which the path's newest part repeats the path one lap earlier (None: it does not):
    the most likely of :func:`find_closures`."""
    closures = find_closures(points, config, bridged)
    return closures[0] if closures else None


def find_closures(
    points: NDArray[np.float64], config: LoopClosureConfig, bridged: NDArray[np.bool_] | None = None
) -> list[Closure]:
    """The lap lengths with which the path's newest part repeats the path one lap earlier, most likely first
    (empty: it does not, or the most likely is the longest tried yet).

    Every lap length is first tried on the newest ``min_overlap`` metres; the few that pass every gate are
    tried again on their whole overlap (``overlap_fraction`` of the lap), and those are ranked by how likely
    they are; of neighbouring lengths (within ``min_overlap``) only the most likely is kept.
    ``bridged`` (one per segment of the path): True where the segment is a line across a gap in the trace.
    """
    cfg = config
    gap_at = _gap_function(points, bridged)
    headings = turning_function(points, cfg.cell, cfg.blur)
    # The smoothing flattens the turning function's first and last cells: they take no part.
    edge = math.ceil(3.0 * cfg.blur / cfg.cell)
    end = len(headings) - edge
    short = round(cfg.min_overlap / cfg.cell)
    lags = np.arange(math.ceil(cfg.min_lap / cfg.cell), end - short + 1)
    lengths = np.maximum(short, np.rint(cfg.overlap_fraction * lags).astype(np.intp))
    fits = (lags + lengths <= end - edge) & (lags * (1.0 + cfg.confirm_fraction) <= end - edge)
    lags, lengths = lags[fits], lengths[fits]
    if not len(lags) or float(headings[end - short : end].std()) < cfg.min_shape:
        return []
    longest = int(lags[-1])
    candidates, _, _, _ = _passing(points, headings, lags, np.full(len(lags), short), end, cfg)
    if not candidates.any():
        return []
    lags, lengths = lags[candidates], lengths[candidates]
    passing, offset, cost_rate, residual = _passing(points, headings, lags, lengths, end, cfg, closes=True)
    lap_end = (end - lengths) * cfg.cell
    gaps = gap_at(lap_end) - gap_at(lap_end - lags * cfg.cell)
    passing &= gaps <= cfg.max_gap_fraction * lags * cfg.cell
    if not passing.any():
        return []
    # The most likely lap: the fit over the overlap (its cells' squared differences against heading_noise)
    # with priors on where the lap ends and how far the heading drifted. Round a field of corners the fit
    # decides; along a smooth curve every lap length near the right one fits alike and ends where it began
    # (the heading error spread along the lap closes any arc of a circle), and the smallest drift decides.
    laps = lags * cfg.cell
    heading_error = np.abs(offset - TWO_PI * np.rint(offset / TWO_PI))
    score = (
        lengths * cost_rate / cfg.heading_noise
        + (residual / (cfg.position_tolerance + cfg.position_tolerance_rate * laps)) ** 2
        + (heading_error / (cfg.max_heading_error + cfg.max_heading_drift * laps)) ** 2
    )
    ranked = np.flatnonzero(passing)[np.argsort(score[passing], kind="stable")]
    if int(lags[ranked[0]]) == longest:  # the best so far is the longest lap tried yet: a longer one may fit better
        return []
    closures: list[Closure] = []
    taken: list[int] = []
    for best in ranked:
        lag, length = int(lags[best]), int(lengths[best])
        if any(abs(lag - other) * cfg.cell < cfg.min_overlap for other in taken):
            continue
        if lag == longest or float(headings[end - length : end].std()) < cfg.min_shape:
            continue
        taken.append(lag)
        _, around = _compare(headings, np.array([lag - 1, lag, lag + 1]), np.full(3, length), end)
        lap = (lag + _parabola_minimum(around, 1)) * cfg.cell
        overlap = length * cfg.cell
        closures.append(
            Closure(
                start_arc=end * cfg.cell - overlap - lap,
                lap_length=float(lap),
                overlap=overlap,
                winding=int(np.rint(offset[best] / TWO_PI)),
                cost_rate=float(cost_rate[best]),
            )
        )
    return closures


def _gap_function(
    points: NDArray[np.float64], bridged: NDArray[np.bool_] | None
) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """Metres of bridged segments between the path's first point and forward arc a, as a function of a."""
    lengths = np.hypot(*np.diff(points, axis=0).T) if len(points) > 1 else np.zeros(0)
    arcs = np.concatenate([[0.0], np.cumsum(lengths)])
    gaps = np.concatenate([[0.0], np.cumsum(lengths * bridged)]) if bridged is not None else np.zeros(len(arcs))
    return lambda arc: np.interp(arc, arcs, gaps)


def _passing(
    points: NDArray[np.float64],
    headings: NDArray[np.float64],
    lags: NDArray[np.intp],
    lengths: NDArray[np.intp],
    end: int,
    cfg: LoopClosureConfig,
    closes: bool = False,
) -> tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Which (lag, length) pairs fit and turn by about a whole turn; with ``closes``, also which laps end where
    they began once their heading error is spread along them (the lap's end is the newest part's start).
    Returns the verdicts, the heading offsets, the fits' costs and (with ``closes``) the laps' residuals."""
    offset, cost_rate = _compare(headings, lags, lengths, end)
    winding = np.rint(offset / TWO_PI)
    laps = lags * cfg.cell
    ok = (
        (np.abs(winding) == 1)
        & (np.abs(offset - TWO_PI * winding) <= cfg.max_heading_error + cfg.max_heading_drift * laps)
        & (cost_rate <= cfg.max_cost_rate)
    )
    residual = np.full(len(lags), np.inf)
    if closes and ok.any():
        starts = end - lengths - lags
        residual[ok] = _closing_residual(points, cfg.cell, starts[ok], lags[ok], (offset - TWO_PI * winding)[ok])
        ok &= residual <= cfg.position_tolerance + cfg.position_tolerance_rate * laps
    return ok, offset, cost_rate, residual


def _closing_residual(
    points: NDArray[np.float64],
    cell: float,
    starts: NDArray[np.intp],
    lags: NDArray[np.intp],
    heading_error: NDArray[np.float64],
) -> NDArray[np.float64]:
    """For laps of ``lags`` cells from cell ``starts``: how far (m) the lap's end lies from its start once its
    segments (one per cell) are turned back by their share of ``heading_error``, linearly in arc length."""
    cells = points_at_arc(points, np.arange(int((starts + lags).max()) + 1) * cell)
    segments = np.diff(cells, axis=0)
    k = np.arange(int(lags.max()))
    inside = k[None, :] < lags[:, None]
    index = np.where(inside, starts[:, None] + k[None, :], 0)
    turn = -heading_error[:, None] * (k[None, :] + 0.5) / lags[:, None]
    c, s = np.cos(turn), np.sin(turn)
    dx, dy = segments[index, 0], segments[index, 1]
    x = np.where(inside, c * dx - s * dy, 0.0).sum(axis=1)
    y = np.where(inside, s * dx + c * dy, 0.0).sum(axis=1)
    return np.hypot(x, y)


def _parabola_minimum(values: NDArray[np.float64], i: int) -> float:
    """Sub-cell offset (-0.5..0.5) of the minimum of a parabola through values[i - 1 .. i + 1]."""
    left, mid, right = values[i - 1], values[i], values[i + 1]
    curvature = left - 2.0 * mid + right
    return float(np.clip(0.5 * (left - right) / curvature, -0.5, 0.5)) if curvature > 1e-15 else 0.0


def closure_transform(
    points: NDArray[np.float64], closure: Closure, config: LoopClosureConfig
) -> tuple[float, NDArray[np.float64]]:
    """Rotation angle and translation laying the repeated part of the path onto the stretch it repeats."""
    arcs = closure.start_arc + np.arange(0.0, closure.overlap + 1e-9, config.cell)
    repeated = points_at_arc(points, closure.lap_length + arcs)
    earlier = points_at_arc(points, arcs)
    return weighted_rigid_transform(repeated, earlier, np.ones(len(arcs)))


def close_loop(points: NDArray[np.float64], closure: Closure, config: LoopClosureConfig) -> ClosedLap:
    """The lap with its drift spread along it in proportion to arc length (see the module docstring)."""
    angle, translation = closure_transform(points, closure, config)
    steps = max(3, math.ceil(closure.lap_length / config.spacing))
    lap = points_at_arc(points, np.linspace(closure.start_arc, closure.start_arc + closure.lap_length, steps + 1))
    end = lap[-1]
    position_error = float(np.hypot(*(end - (rotation(angle) @ end + translation))))
    segments = np.diff(lap, axis=0)
    lengths = np.hypot(segments[:, 0], segments[:, 1])
    along = np.cumsum(lengths)
    total = float(along[-1])
    # Segment i turns by its share of the lap's heading error (angle: what lays the end onto the start).
    turn = angle * (along - 0.5 * lengths) / total
    c, s = np.cos(turn), np.sin(turn)
    turned = np.stack([c * segments[:, 0] - s * segments[:, 1], s * segments[:, 0] + c * segments[:, 1]], axis=1)
    rebuilt = lap[0] + np.vstack([[0.0, 0.0], np.cumsum(turned, axis=0)])
    fraction = np.concatenate([[0.0], along / total])
    closed = rebuilt + (lap[0] - rebuilt[-1]) * fraction[:, None]
    return ClosedLap(closed[:-1], position_error, float(-angle), total)
