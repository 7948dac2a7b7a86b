"""The paper's land navigation: compare the dominant-point path with the map at its vertices (section 2.3).

Both the map and the dominant-point (DP) path become *orientation functions*: the heading of the
polyline as a step function of the arc length measured backwards from its newest point, unwrapped turn by
turn and zero on the newest segment. The path's function is compared with the map's function ending at
every vertex (the correlation error); the vertex whose function fits best is where the newest DP is.

Decision rule (``match``): the path must be long enough (U_min of the circumference), the best error below
c_min, and better than the second best by a margin; a map whose shape repeats (rotational symmetry) is
reported as ambiguous. The pose estimate puts the sensor on the matched vertex with the heading of its
incoming edge. This is the ``paper`` method, kept to reproduce the paper; it compares every vertex with
every other, so it is refused on maps with more than :data:`MAX_VERTICES` vertices. antnav's own land
navigation, which scales with the circumference and copes with odometry bias, curves and holes, is
:mod:`antnav.localization.place_matcher`.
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


class MatchStatus(StrEnum):
    TOO_SHORT = "too_short"  # the path is not long enough yet to be compared
    NO_MATCH = "no_match"  # no vertex fits well enough, or the best is not clearly the best
    AMBIGUOUS = "ambiguous"  # several vertices fit equally well and no length of path can separate them
    MULTIPLE = "multiple"  # a few vertices fit almost equally well: hypotheses for the particle filter
    MATCHED = "matched"


@dataclass(frozen=True)
class LandNavigationConfig:
    """Gates and options of the paper's shape comparison (defaults: the authors' paper-era code)."""

    #: Correlation metric (see :class:`Metric`); c_min and margin are in its units.
    metric: Metric = Metric.SQUARED
    #: Samples of arc length per comparison (the code: 1000).
    n_samples: int = 1000
    #: Compare only once the DP path is longer than u_min * circumference.
    u_min: float = 0.5
    #: Accept the best vertex only when its correlation error is below c_min ...
    c_min: float = 0.3
    #: ... and when the second best is worse by at least this much.
    margin: float = 0.1
    #: Two vertices whose functions over the whole circumference differ by less than this (metric
    #: units) are indistinguishable: the map is rotationally symmetric.
    symmetry_tolerance: float = 0.02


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

    def _edges_back(self, q: NDArray[np.float64], incoming: NDArray[np.intp]) -> NDArray[np.intp]:
        """Extended edge under forward positions q; a corner belongs to the newer edge (as in
        :class:`OrientationFunction`) except the matched vertex itself, which ends its incoming edge."""
        return np.minimum(np.searchsorted(self._starts, q, side="right") - 1, incoming)

    def functions(self, s: NDArray[np.float64]) -> NDArray[np.float64]:
        """theta_b,j(s) for every vertex j (rows) at backward arc lengths s (columns), s <= circumference."""
        q = self._vertex_pos[:, None] - np.asarray(s, dtype=float)[None, :]
        incoming = np.arange(self.n - 1, 2 * self.n - 1)[:, None]
        return self._phi[self._edges_back(q, incoming)] - self._incoming[:, None]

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


#: The paper's matcher compares every vertex with every other over n_samples points: memory grows with
#: the square of the vertex count (300 vertices already take 0.7 GB).
MAX_VERTICES = 300


class LandNavigator:
    """The paper's vertex matcher for one map; holds what can be precomputed from the map alone."""

    def __init__(self, boundary: BoundaryMap, config: LandNavigationConfig, sensor_offset: tuple[float, float]) -> None:
        n = len(boundary.vertices)
        if n > MAX_VERTICES:
            raise ValueError(
                f"the paper method compares every pair of the map's {n} vertices (at most {MAX_VERTICES}); "
                "use the antnav method for this map"
            )
        self.boundary = boundary
        self.config = config
        self.sensor_offset = sensor_offset
        self.shape = MapShape(boundary)
        full = self.shape.self_distances(config.metric, boundary.circumference, config.n_samples)
        #: twins[j, k]: vertices j != k that no path can tell apart (the map repeats itself).
        self.twins = (full < config.symmetry_tolerance) & ~np.eye(n, dtype=bool)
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
        errors, _ = correlation_errors(self.shape, path, cfg.metric, cfg.n_samples)
        order = np.argsort(errors, kind="stable")
        best = int(order[0])
        second = int(order[1]) if len(order) > 1 else -1
        twins = tuple(int(k) for k in np.flatnonzero(self.twins[best]))
        rivals = np.ones(len(errors), dtype=bool)
        rivals[best] = False
        rivals[list(twins)] = False

        def result(status: MatchStatus, candidates: tuple[int, ...] = ()) -> Match:
            return Match(status, errors, best, second, path.length, candidates)

        if path.length < cfg.u_min * self.shape.circumference:
            return result(MatchStatus.TOO_SHORT)
        if errors[best] >= self.c_min:
            return result(MatchStatus.NO_MATCH)
        if not rivals.any():  # every vertex is a twin of the best (a regular polygon)
            return result(MatchStatus.AMBIGUOUS, (best, *twins))
        if float(errors[rivals].min()) - float(errors[best]) > cfg.margin:
            return result(MatchStatus.AMBIGUOUS, (best, *twins)) if twins else result(MatchStatus.MATCHED, (best,))
        return result(MatchStatus.NO_MATCH)

    def estimate(self, vertex: int) -> NDArray[np.float64]:
        """The paper's pose estimate if the newest DP is at ``vertex``."""
        return vertex_pose(self.boundary, vertex, self.sensor_offset)
