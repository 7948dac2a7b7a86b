"""Dominant points (Algorithm 2 of the paper): the odometry path as a polyline of its corners.

The points fed in are *sensor* positions computed from the odometry pose (x_s = x_r + R(phi_r) * offset),
so the polyline traces the boundary the sensor wiggles across, not the robot's own path 0.3 m inside it.
The first dominant point (DP) is the first boundary contact.

A new DP is placed at the previous point as soon as the points since the last DP no longer fit a straight
line: ``errorLineFit`` is the *mean squared* perpendicular distance of the interior points to the chord
from the first to the newest point (m^2, like the authors' code, so e_max = 0.01 allows 0.1 m RMS of
wiggle). DPs are never closer than L_min to the previous one. The fit error is kept as running sums, so a
step costs O(1) however long the straight edge is.
"""

from __future__ import annotations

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


class DominantPoints:
    """Builds the DP polyline from a stream of sensor points; call :meth:`add` once per step."""

    def __init__(self, config: DominantPointConfig) -> None:
        self.config = config
        self._dps: list[tuple[float, float]] = []
        self._clear_run(None)

    @property
    def points(self) -> NDArray[np.float64]:
        """The DPs, oldest first, shape (m, 2) (m = 0 before the first contact)."""
        return np.array(self._dps, dtype=float).reshape(-1, 2)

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
        self._clear_run(None)

    def _clear_run(self, start: tuple[float, float] | None) -> None:
        """Start the run S of points that should lie on one line at ``start``."""
        self._start = start
        self._last: tuple[float, float] | None = start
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

    def add(self, point: NDArray[np.float64] | tuple[float, float]) -> bool:
        """Feed the next sensor point; True when it made a new DP (the previous point)."""
        x, y = float(point[0]), float(point[1])
        if self._start is None:
            self._dps.append((x, y))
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
        self._dps.append(corner)
        self._clear_run(corner)
        self._append_to_run(x, y)
        return True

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
        return excess
