"""Dominant points (Algorithm 2 of the paper): the odometry path as a polyline of its corners.

The points fed in are *sensor* positions computed from the odometry pose (x_s = x_r + R(phi_r) * offset),
so the polyline traces the boundary the sensor wiggles across, not the robot's own path 0.3 m inside it.
The first dominant point (DP) is the first boundary contact.

A new DP is placed at the previous point as soon as the points since the last DP no longer fit a straight
line: ``errorLineFit`` is the *mean squared* perpendicular distance of the interior points to the chord
from the first to the newest point (m^2, like the authors' code, so e_max = 0.01 allows 0.1 m RMS of
wiggle). DPs are never closer than L_min to the previous one. The fit error is kept as running sums, so a
step costs O(1) however long the straight edge is.

A DP found this way lags its corner: the fit fails only some way past it, and the chord from the previous
DP cuts the corner. With ``refine_corners`` (antnav) each DP is moved, once the run after it is complete,
to where the straight lines fitted to the runs before and after it intersect: the corner itself. The
detection (where runs start and end) is unchanged; only the published points move.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class DominantPointConfig:
    """Parameters of Algorithm 2 (the paper's table: the same for both maps)."""

    #: No new DP closer than this to the previous DP, metres.
    l_min: float = 0.5
    #: Largest mean squared distance (m^2) of the points to their chord that still counts as a line.
    e_max: float = 0.01
    #: Seconds after a boundary contact before the first DP (the localizer applies it; paper: 0). Right
    #: after the contact the robot is still turning onto the boundary, and that curve makes fake corners.
    start_delay: float = 0.0
    #: Move each DP to the intersection of the lines fitted to the runs on either side of it (see above).
    refine_corners: bool = False
    #: A refined corner needs the two lines to meet at this angle at least (rad) ...
    corner_min_angle: float = 0.3
    #: ... and may move the DP by at most this much (m).
    corner_max_shift: float = 1.0
    #: The line of a run is fitted without its first and last this many metres (the turns into and out of it).
    corner_trim: float = 0.3


class DominantPoints:
    """Builds the DP polyline from a stream of sensor points; call :meth:`add` once per step."""

    def __init__(self, config: DominantPointConfig) -> None:
        self.config = config
        self._dps: list[tuple[float, float]] = []
        #: The published DPs: the detected ones, or their refined corners (same length as ``_dps``).
        self._published: list[tuple[float, float]] = []
        #: (centroid, direction) of the line fitted to each finished run; run k goes from DP k to DP k+1.
        self._lines: list[tuple[NDArray[np.float64], NDArray[np.float64]] | None] = []
        self._run_points: list[tuple[float, float]] = []
        self._clear_run(None)

    @property
    def points(self) -> NDArray[np.float64]:
        """The DPs, oldest first, shape (m, 2) (m = 0 before the first contact)."""
        return np.array(self._published, dtype=float).reshape(-1, 2)

    @property
    def length(self) -> float:
        """Length of the DP polyline in metres."""
        p = self.points
        return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0

    def __len__(self) -> int:
        return len(self._dps)

    def reset(self) -> None:
        """Forget everything (e.g. the contact turned out to be fake); the next point starts anew."""
        self._dps.clear()
        self._published.clear()
        self._lines.clear()
        self._clear_run(None)

    def _clear_run(self, start: tuple[float, float] | None) -> None:
        """Start the run S of points that should lie on one line at ``start``."""
        self._start = start
        self._last: tuple[float, float] | None = start
        self._run_points = [] if start is None else [start]
        # Running sums over the run's points after the first, relative to the first point.
        self._count = 0
        self._sxx = self._syy = self._sxy = 0.0

    def _append_to_run(self, x: float, y: float) -> None:
        assert self._start is not None
        dx, dy = x - self._start[0], y - self._start[1]
        self._count += 1
        self._sxx += dx * dx
        self._syy += dy * dy
        self._sxy += dx * dy
        self._last = (x, y)
        if self.config.refine_corners:
            self._run_points.append((x, y))

    def _line_fit_error(self, x: float, y: float) -> float:
        """errorLineFit of the run extended by (x, y): mean squared distance of its interior points.

        The interior points are the run's points after the first; their squared distances to the chord
        u = (x, y) - start are (u x (p - start))^2 / |u|^2, summed from the running second moments.
        """
        assert self._start is not None
        if self._count == 0:
            return 0.0  # two points always lie on a line (the reference code's NaN forced a DP here)
        ux, uy = x - self._start[0], y - self._start[1]
        norm2 = ux * ux + uy * uy
        if norm2 == 0.0:
            return float("inf")
        cross2 = uy * uy * self._sxx - 2.0 * ux * uy * self._sxy + ux * ux * self._syy
        return cross2 / norm2 / self._count

    @property
    def tail_error(self) -> float:
        """errorLineFit (m^2) of the points since the newest DP against the chord to the newest point: small
        while the robot still runs straight on from the newest DP, growing as it turns a corner not yet
        marked by a DP (the chord then cuts the corner)."""
        if self._start is None or self._last is None or self._last == self._start:
            return 0.0
        return self._line_fit_error(*self._last)

    def add(self, point: NDArray[np.float64] | tuple[float, float]) -> bool:
        """Feed the next sensor point; True when it made a new DP (the previous point)."""
        x, y = float(point[0]), float(point[1])
        if self._start is None:
            self._dps.append((x, y))
            self._published.append((x, y))
            self._clear_run((x, y))
            return False
        last_dp = self._dps[-1]
        if (x - last_dp[0]) ** 2 + (y - last_dp[1]) ** 2 < self.config.l_min**2:
            self._append_to_run(x, y)
            return False
        if self._line_fit_error(x, y) < self.config.e_max:
            self._append_to_run(x, y)
            return False
        assert self._last is not None
        corner = self._last
        if self.config.refine_corners:
            self._finish_run()
        self._dps.append(corner)
        self._published.append(corner)
        self._clear_run(corner)
        self._append_to_run(x, y)
        return True

    def _finish_run(self) -> None:
        """Fit the line of the run that just ended and move the DP at its start onto the corner."""
        self._lines.append(fitted_line(np.array(self._run_points), self.config.corner_trim))
        if len(self._lines) < 2 or self._lines[-1] is None or self._lines[-2] is None:
            return
        k = len(self._lines) - 1  # the finished run starts at DP k
        corner = line_intersection(self._lines[-2], self._lines[-1], self.config.corner_min_angle)
        if corner is not None and math.dist(corner, self._dps[k]) <= self.config.corner_max_shift:
            self._published[k] = (float(corner[0]), float(corner[1]))

    def drop_oldest(self, max_length: float, all_excess: bool = True) -> int:
        """Keep the polyline within ``max_length`` by dropping its oldest DPs; returns how many went.

        ``all_excess=False`` drops at most one, like the reference code (which let the path grow
        when DPs came faster than one per drop).
        """
        p = self.points
        if len(p) < 2:
            return 0
        seg = np.hypot(*np.diff(p, axis=0).T)
        # remaining[i]: length of the polyline that starts at DP i.
        remaining = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
        excess = int(np.count_nonzero(remaining > max_length))
        if not all_excess:
            excess = min(excess, 1)
        del self._dps[:excess]
        del self._published[:excess]
        del self._lines[:excess]
        return excess


def fitted_line(points: NDArray[np.float64], trim: float) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Centroid and unit direction of the total-least-squares line through a run, its ends trimmed."""
    if len(points) < 3:
        return None
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
    if arc[-1] > 3.0 * trim:
        points = points[(arc >= trim) & (arc <= arc[-1] - trim)]
    if len(points) < 3:
        return None
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    direction = vt[0]
    if direction @ (points[-1] - points[0]) < 0.0:
        direction = -direction
    return centroid, direction


def line_intersection(
    a: tuple[NDArray[np.float64], NDArray[np.float64]],
    b: tuple[NDArray[np.float64], NDArray[np.float64]],
    min_angle: float,
) -> NDArray[np.float64] | None:
    """Where two lines meet, or None when they are closer to parallel than ``min_angle``."""
    (p, u), (q, v) = a, b
    cross = float(u[0] * v[1] - u[1] * v[0])
    if abs(cross) < math.sin(min_angle):
        return None
    t = float((q - p)[0] * v[1] - (q - p)[1] * v[0]) / cross
    return p + t * u
