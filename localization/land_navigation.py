"""Land navigation: find where on the boundary the robot is by comparing shapes (paper, section 2.3).

Both the map and the dominant-point (DP) path become *orientation functions*: the heading of the
polyline as a step function of the arc length measured backwards from its newest point, unwrapped turn by
turn and zero on the newest segment. The path's function is compared with the map's function ending at
every vertex (the correlation error); the vertex whose function fits best is where the newest DP is.

Decision rule (``match``): the path must be long enough (U_min of the circumference), the best error below
c_min, and better than the second best by a margin. The ``antnav`` method derives those gates from the map
itself, because a user's own garden was never trained on: the map's vertices are compared with each
other (self-similarity), so the path is accepted as soon as it is long enough to tell the best vertex from
its closest look-alike, and a map whose shape repeats (a rectangle, a square: rotational symmetry) is
reported as ambiguous instead of guessed.

Pose estimate: the paper puts the sensor on the matched vertex with the heading of its incoming edge;
the DP, however, is detected only after the sensor has passed the corner and the robot is mid-turn, so
that estimate lags (the paper's 0.55 rad). The ``rigid`` estimator fits a rigid transform (odometry frame
-> map frame) between the DP chain and the boundary ending at the matched vertex (arc-length
correspondences, then closest-point iterations), refines it on the raw trace of odometry sensor points
(which wiggles symmetrically about the boundary, unlike the DPs that sit past the corners), and maps the
*current* odometry pose through it.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.geometry import rotation, wrap_angle


class Metric(StrEnum):
    """How orientation differences are averaged into a correlation error."""

    ABSOLUTE = "absolute"  # the paper's formula: mean |dtheta| (rad)
    SQUARED = "squared"  # the authors' code: mean dtheta^2 (rad^2); the paper's table was trained on it


class Estimator(StrEnum):
    VERTEX = "vertex"  # the paper: sensor on the matched vertex, heading of its incoming edge
    RIGID = "rigid"  # antnav: rigid fit of the DP chain to the matched boundary, current pose mapped


class MatchStatus(StrEnum):
    TOO_SHORT = "too_short"  # the path is not long enough yet to be compared
    NO_MATCH = "no_match"  # no vertex fits well enough, or the best is not clearly the best
    AMBIGUOUS = "ambiguous"  # several vertices fit equally well and no length of path can separate them
    MULTIPLE = "multiple"  # a few vertices fit almost equally well: hypotheses for the particle filter
    MATCHED = "matched"


@dataclass(frozen=True)
class LandNavigationConfig:
    """Gates and options of the shape comparison (defaults: the authors' paper-era code)."""

    #: Correlation metric (see :class:`Metric`); c_min and margin are in its units.
    metric: Metric = Metric.SQUARED
    #: Samples of arc length per comparison (the code: 1000).
    n_samples: int = 1000
    #: Compare only once the DP path is longer than u_min * circumference (ignored with ``auto``).
    u_min: float = 0.5
    #: Accept the best vertex only when its correlation error is below c_min (ignored with ``auto``).
    c_min: float = 0.3
    #: ... and when the second best is worse by at least this much (ignored with ``auto``).
    margin: float = 0.1
    #: Derive the gates from the map's self-similarity instead (see :meth:`LandNavigator.match`).
    auto: bool = False
    #: With ``auto``: compare only paths longer than this fraction of the circumference (a few metres
    #: always fit somewhere by chance).
    min_length_fraction: float = 0.15
    #: With ``auto``: the best vertex's function must differ from every other vertex's function (over the
    #: path's length) by this many times the measured error, so the measurement is clearly closer to it.
    separation: float = 3.0
    #: With ``auto``: the second best measured error must be this many times the best one.
    ratio: float = 2.0
    #: With ``auto``: errors below this floor (metric units) count as this floor in the two ratios, so a
    #: near-perfect fit of a short path cannot make every ratio pass.
    error_floor: float = 0.03
    #: With ``auto``: c_min is this fraction of the median distance of a vertex to its closest look-alike
    #: over the whole circumference (how different the map's corners are from each other).
    c_min_fraction: float = 0.5
    #: Vertices whose error is within this factor of the best one are hypotheses (0 disables them).
    hypothesis_ratio: float = 0.0
    #: At most this many hypotheses are handed to the particle filter.
    max_hypotheses: int = 3
    #: Two vertices whose functions over the whole circumference differ by less than this (metric
    #: units) are indistinguishable: the map is rotationally symmetric.
    symmetry_tolerance: float = 0.02
    #: Pose estimator (see :class:`Estimator`).
    estimator: Estimator = Estimator.VERTEX
    #: Rigid fit of the DP chain: a point s metres back from the newest DP weighs exp(-s / dp_decay).
    dp_decay: float = 20.0
    #: Rigid fit refined on the odometry sensor trace, weighted exp(-s / trace_decay): odometry drift makes
    #: old points less telling about the current pose, but the fit needs a corner or two.
    trace_decay: float = 5.0
    #: Trace points farther than this from the boundary after the coarse fit are outliers (m).
    trace_outlier: float = 0.5
    #: Closest-point iterations of each fit, and the arc-length spacing of the fitted DP-chain points.
    fit_iterations: int = 8
    fit_spacing: float = 0.2


@dataclass(frozen=True)
class OrientationFunction:
    """A polyline's heading as a step function of the arc length s measured back from its newest point.

    Segment k (k = 0 the newest) covers s in (ends[k-1], ends[k]] and has relative heading headings[k].
    """

    ends: NDArray[np.float64]
    headings: NDArray[np.float64]

    @property
    def length(self) -> float:
        return float(self.ends[-1]) if len(self.ends) else 0.0

    def __call__(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        k = np.searchsorted(self.ends, s, side="left")
        return self.headings[np.minimum(k, len(self.headings) - 1)]


def _unwrapped_headings(segments: NDArray[np.float64]) -> NDArray[np.float64]:
    """Segment headings unwrapped turn by turn (each turn wrapped into (-pi, pi])."""
    heading = np.arctan2(segments[:, 1], segments[:, 0])
    turns = wrap_angle(np.diff(heading))
    return heading[0] + np.concatenate([[0.0], np.cumsum(turns)])


def orientation_function(points: NDArray[np.float64]) -> OrientationFunction:
    """The backward orientation function of a polyline given oldest point first, shape (m, 2)."""
    p = np.asarray(points, dtype=float)
    segments = np.diff(p, axis=0)
    lengths = np.hypot(segments[:, 0], segments[:, 1])
    keep = lengths > 1e-9  # a zero-length segment has no heading
    segments, lengths = segments[keep], lengths[keep]
    if len(segments) == 0:
        return OrientationFunction(np.zeros(0), np.zeros(0))
    phi = _unwrapped_headings(segments)
    return OrientationFunction(np.cumsum(lengths[::-1]), (phi - phi[-1])[::-1])


class MapShape:
    """The map's orientation function ending at each vertex, over up to one circumference.

    The vertex list is doubled (x_1..x_n, x_1..x_n, as in the paper) so that every vertex has one full
    circumference of boundary behind it.
    """

    def __init__(self, boundary: BoundaryMap) -> None:
        self.boundary = boundary
        v = boundary.vertices
        n = len(v)
        self.n = n
        edges = boundary.edges
        lengths = boundary.edge_lengths
        phi = _unwrapped_headings(np.vstack([edges, edges]))  # 2n extended edges
        self._phi = phi
        self._starts = np.concatenate([[0.0], np.cumsum(np.tile(lengths, 2))])  # 2n + 1 positions
        self._vertex_pos = self._starts[n : 2 * n]  # vertex j = end of extended edge n + j - 1
        self._incoming = phi[n - 1 : 2 * n - 1]
        self.circumference = boundary.circumference
        self._edge_start = v
        self._edge = edges
        self._inv_len2 = 1.0 / lengths**2
        self._unit_edges = edges / lengths[:, None]

    def _edges_back(self, q: NDArray[np.float64], incoming: NDArray[np.intp]) -> NDArray[np.intp]:
        """Extended edge under forward positions q; a corner belongs to the newer edge (as in
        :class:`OrientationFunction`) except the matched vertex itself, which ends its incoming edge."""
        return np.minimum(np.searchsorted(self._starts, q, side="right") - 1, incoming)

    def functions(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """theta_b,j(s) for every vertex j (rows) at backward arc lengths s (columns), s <= circumference."""
        q = self._vertex_pos[:, None] - np.asarray(s, dtype=float)[None, :]
        incoming = np.arange(self.n - 1, 2 * self.n - 1)[:, None]
        return self._phi[self._edges_back(q, incoming)] - self._incoming[:, None]

    def points_back(self, j: int, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """Boundary points at backward arc lengths s from vertex j, shape (len(s), 2)."""
        v = self.boundary.vertices
        n = self.n
        q = self._vertex_pos[j] - np.asarray(s, dtype=float)
        edge = self._edges_back(q, np.intp(n + j - 1))
        t = q - self._starts[edge]
        return v[edge % n] + t[:, None] * self._unit_edges[edge % n]

    def closest_points(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """For each point (M, 2) the closest point on the outer ring, vectorised over points and edges.

        Works on (M, n) arrays of x and y separately: a few microseconds per operation instead of the
        (M, n, 2) temporaries of the obvious formulation (this runs in every closest-point iteration).
        """
        start, edge = self._edge_start, self._edge
        dx = points[:, 0, None] - start[None, :, 0]
        dy = points[:, 1, None] - start[None, :, 1]
        t = np.clip((dx * edge[:, 0] + dy * edge[:, 1]) * self._inv_len2, 0.0, 1.0)
        rx = dx - t * edge[:, 0]
        ry = dy - t * edge[:, 1]
        k = np.argmin(rx * rx + ry * ry, axis=1)
        tk = t[np.arange(len(points)), k]
        return start[k] + tk[:, None] * edge[k]

    def self_distances(self, metric: Metric, length: float, n_samples: int) -> NDArray[np.float64]:
        """Pairwise correlation error between the vertices' functions over ``length`` of boundary, (n, n)."""
        s = np.linspace(0.0, min(length, self.circumference), n_samples)
        b = self.functions(s)
        return _aggregate(b[:, None, :] - b[None, :, :], metric)


def _aggregate(diff: NDArray[np.float64], metric: Metric) -> NDArray[np.float64]:
    return np.mean(np.abs(diff), axis=-1) if metric == Metric.ABSOLUTE else np.mean(diff * diff, axis=-1)


def correlation_errors(
    shape: MapShape, path: OrientationFunction, metric: Metric, n_samples: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Correlation error c_j of the path against every vertex j, and the map functions used, (n,), (n, N)."""
    length = min(path.length, shape.circumference)
    s = np.linspace(0.0, length, n_samples)
    b = shape.functions(s)
    return _aggregate(b - path(s)[None, :], metric), b


def vertex_pose(boundary: BoundaryMap, j: int, sensor_offset: tuple[float, float]) -> NDArray[np.float64]:
    """The paper's estimate: the sensor on vertex j, heading along the edge that arrives at j."""
    v = boundary.vertices
    incoming = v[j] - v[j - 1]
    heading = float(np.arctan2(incoming[1], incoming[0]))
    xy = v[j] - rotation(heading) @ np.asarray(sensor_offset, dtype=float)
    return np.array([xy[0], xy[1], heading])


#: A closest-point iteration that moves the fit by less than this (rad or m) ends the refinement.
FIT_TOLERANCE = 1e-4


def weighted_rigid_transform(
    source: NDArray[np.float64], target: NDArray[np.float64], weights: NDArray[np.float64]
) -> tuple[float, NDArray[np.float64]]:
    """Rotation angle and translation minimising sum w |R source + t - target|^2 (2-D Kabsch)."""
    w = weights / weights.sum()
    mu_s = w @ source
    mu_t = w @ target
    a = source - mu_s
    b = target - mu_t
    cross = float(w @ (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    dot = float(w @ (a * b).sum(axis=1))
    angle = float(np.arctan2(cross, dot))
    return angle, mu_t - rotation(angle) @ mu_s


def points_back_along(points: NDArray[np.float64], s: NDArray[np.float64]) -> NDArray[np.float64]:
    """Points of a polyline (oldest first) at arc lengths s measured back from its newest point."""
    rev = np.asarray(points, dtype=float)[::-1]
    seg = np.diff(rev, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    ends = np.cumsum(lengths)
    k = np.minimum(np.searchsorted(ends, s, side="left"), len(lengths) - 1)
    safe = np.where(lengths[k] > 0, lengths[k], 1.0)
    t = np.clip((s - (ends[k] - lengths[k])) / safe, 0.0, 1.0)
    return rev[k] + t[:, None] * seg[k]


def _arc_back(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Arc length of each polyline point measured back from the newest (last) point."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    return np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])


def _closest_point_fit(
    shape: MapShape,
    source: NDArray[np.float64],
    weights: NDArray[np.float64],
    angle: float,
    translation: NDArray[np.float64],
    iterations: int,
    outlier: float = np.inf,
) -> tuple[float, NDArray[np.float64], float]:
    """Iterate rigid fits of ``source`` to its closest boundary points; returns the weighted RMS residual.

    Stops early once an iteration moves the fit by less than FIT_TOLERANCE (radians or metres).
    """
    for _ in range(iterations):
        moved = source @ rotation(angle).T + translation
        target = shape.closest_points(moved)
        w = weights * (np.hypot(*(moved - target).T) < outlier)
        if w.sum() <= 0.0:
            break
        new_angle, new_translation = weighted_rigid_transform(source, target, w)
        step = max(abs(new_angle - angle), float(np.abs(new_translation - translation).max()))
        angle, translation = new_angle, new_translation
        if step < FIT_TOLERANCE:
            break
    moved = source @ rotation(angle).T + translation
    d2 = ((moved - shape.closest_points(moved)) ** 2).sum(axis=1)
    return angle, translation, float(np.sqrt(weights @ d2 / weights.sum()))


def rigid_fit(
    shape: MapShape,
    dp_points: NDArray[np.float64],
    j: int,
    config: LandNavigationConfig,
    trace: NDArray[np.float64] | None = None,
) -> tuple[float, NDArray[np.float64], float]:
    """Rigid transform odometry -> map that lays the robot's path onto the boundary ending at vertex j.

    The DP chain gives the coarse fit: the point s metres back along it belongs to the boundary point s
    metres back from vertex j, then closest-point iterations remove the newest DP's lag behind the
    corner. The raw odometry ``trace`` of sensor points (oldest first, up to now), if given, refines it:
    it straddles the boundary evenly, while the DPs sit a little past each corner and would bias the fit
    along the track. Returns (angle, translation, weighted RMS distance of the fitted points to the map).
    """
    length = min(orientation_function(dp_points).length, shape.circumference)
    s = np.arange(0.0, length, config.fit_spacing)
    source = points_back_along(dp_points, s)
    weights = np.exp(-s / config.dp_decay)
    angle, translation = weighted_rigid_transform(source, shape.points_back(j, s), weights)
    angle, translation, residual = _closest_point_fit(shape, source, weights, angle, translation, config.fit_iterations)
    if trace is not None and len(trace) >= 3:
        arc = _arc_back(trace)
        # Thin the trace to one point per fit_spacing of arc (newest first), within the DP path's length.
        wanted = np.arange(0.0, min(length, float(arc[0])), config.fit_spacing)
        pick = np.unique(len(arc) - 1 - np.searchsorted(arc[::-1], wanted, side="left"))
        points, arc = trace[pick], arc[pick]
        angle, translation, residual = _closest_point_fit(
            shape,
            points,
            np.exp(-arc / config.trace_decay),
            angle,
            translation,
            config.fit_iterations,
            config.trace_outlier,
        )
    return angle, translation, residual


def map_pose(angle: float, translation: NDArray[np.float64], odom_pose: NDArray[np.float64]) -> NDArray[np.float64]:
    """An odometry-frame pose expressed in the map frame through the transform (angle, translation)."""
    xy = rotation(angle) @ np.asarray(odom_pose[:2], dtype=float) + translation
    return np.array([xy[0], xy[1], wrap_angle(odom_pose[2] + angle)])


@dataclass(frozen=True)
class Match:
    """Outcome of one comparison of the DP path with the map (also the matching diagnostics)."""

    status: MatchStatus
    #: Correlation error per vertex (metric units); empty while the path has no segment.
    errors: NDArray[np.float64]
    #: Best and second best vertex (-1 when undefined).
    best: int = -1
    second: int = -1
    #: Length of the compared path, metres.
    path_length: float = 0.0
    #: Vertices the robot may be at: one when matched, several when ``multiple`` or ``ambiguous``.
    candidates: tuple[int, ...] = ()


class LandNavigator:
    """Compares DP paths with one map; holds what can be precomputed from the map alone."""

    def __init__(self, boundary: BoundaryMap, config: LandNavigationConfig, sensor_offset: tuple[float, float]) -> None:
        self.boundary = boundary
        self.config = config
        self.sensor_offset = sensor_offset
        self.shape = MapShape(boundary)
        full = self.shape.self_distances(config.metric, boundary.circumference, config.n_samples)
        n = self.shape.n
        #: twins[j, k]: vertices j != k that no path can tell apart (the map repeats itself).
        self.twins = (full < config.symmetry_tolerance) & ~np.eye(n, dtype=bool)
        rival = np.where(self.twins | np.eye(n, dtype=bool), np.inf, full).min(axis=1)
        finite = rival[np.isfinite(rival)]
        if config.auto and len(finite):
            self.c_min = float(config.c_min_fraction * np.median(finite))
        else:
            self.c_min = float(config.c_min)

    @property
    def symmetric(self) -> bool:
        """True when the map is rotationally symmetric: some answers stay ambiguous for ever."""
        return bool(self.twins.any())

    def match(self, dp_points: NDArray[np.float64]) -> Match:
        """Compare the DP path (oldest first, sensor points in the odometry frame) with every vertex."""
        cfg = self.config
        path = orientation_function(dp_points)
        if len(path.headings) == 0:
            return Match(MatchStatus.TOO_SHORT, np.zeros(0))
        errors, functions = correlation_errors(self.shape, path, cfg.metric, cfg.n_samples)
        order = np.argsort(errors, kind="stable")
        best = int(order[0])
        second = int(order[1]) if len(order) > 1 else -1
        twins = tuple(int(k) for k in np.flatnonzero(self.twins[best]))
        rivals = np.ones(len(errors), dtype=bool)
        rivals[best] = False
        rivals[list(twins)] = False

        def result(status: MatchStatus, candidates: tuple[int, ...] = ()) -> Match:
            return Match(status, errors, best, second, path.length, candidates)

        gate = cfg.min_length_fraction if cfg.auto else cfg.u_min
        if path.length < gate * self.shape.circumference:
            return result(MatchStatus.TOO_SHORT)
        if errors[best] >= self.c_min:
            return result(MatchStatus.NO_MATCH)
        if not rivals.any():  # every vertex is a twin of the best (a regular polygon)
            return result(MatchStatus.AMBIGUOUS, (best, *twins))
        rival_error = float(errors[rivals].min())
        if cfg.auto:
            floor = max(float(errors[best]), cfg.error_floor)
            look_alike = _aggregate(functions[rivals] - functions[best][None, :], cfg.metric).min()
            unique = look_alike >= cfg.separation * floor and rival_error >= cfg.ratio * floor
        else:
            floor = float(errors[best])
            unique = rival_error - floor > cfg.margin
        if unique:
            return result(MatchStatus.AMBIGUOUS, (best, *twins)) if twins else result(MatchStatus.MATCHED, (best,))
        if twins:
            return result(MatchStatus.NO_MATCH)
        if cfg.hypothesis_ratio > 0.0:
            close = [int(k) for k in order if errors[k] <= cfg.hypothesis_ratio * floor]
            others = np.setdiff1d(np.arange(len(errors)), close)
            separated = len(others) == 0 or errors[others].min() >= cfg.ratio * floor
            if 2 <= len(close) <= cfg.max_hypotheses and separated:
                return result(MatchStatus.MULTIPLE, tuple(close))
        return result(MatchStatus.NO_MATCH)

    def estimate(
        self,
        dp_points: NDArray[np.float64],
        vertex: int,
        odom_pose: NDArray[np.float64],
        trace: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.float64], float]:
        """Current robot pose in the map if the newest DP is at ``vertex``, and the fit residual (m)."""
        if self.config.estimator == Estimator.VERTEX:
            return vertex_pose(self.boundary, vertex, self.sensor_offset), float("nan")
        angle, translation, residual = rigid_fit(self.shape, dp_points, vertex, self.config, trace)
        return map_pose(angle, translation, odom_pose), residual
