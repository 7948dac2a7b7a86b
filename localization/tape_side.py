"""Which side of a tape boundary the sensor is on: the wall follower's memory for ``--boundary line:WIDTH``.

Over a region boundary the binary reading says "field" or "outside" by itself. Over a tape it says only
"floor" or "tape": past the tape the floor reads like the field again, and a follower that trusted it would
turn away from the field for good. :class:`TapeSides` remembers which side the sensor left the tape on and
turns the raw readings into the region readings the wall follower understands: tape and floor *beyond* the
tape read "outside", floor on the field's side reads "field". The follower then keeps the tape's *inner
edge* on its right, as it keeps a region boundary, and after the sensor crossed the whole tape it turns back
over it instead of running away.

A *visit* to the tape runs from the first of ``debounce`` tape readings in a row to the first of
``debounce`` floor readings in a row (single flipped readings neither start nor end one). When it ends, the
sensor's odometry path over it decides whether it came back out where it went in (a *bounce*) or went
through to the other side (a *crossing*, which flips the side). A crossing needs all of:

* a chord (entry to exit) at least ``crossing_chord`` of the width long, less half the longest step
  between two readings (entry and exit are the first readings on and off the tape, each up to a step past
  an edge): going through takes the width, two noise readings in a row do not;
* a straight path, bulging less than ``bounce_depth`` of the width to the right of its chord: coming back
  out over the same edge needs a turn, and the follower turns left on the tape, so a bounce bulges right
  by the depth it reached;
* while following (for ``settle_time``, so that the direction means something), a displacement across the
  tape of at least ``crossing_across`` of the width (plus ``direction_error`` times the displacement along
  it), the tape's direction being the robot's heading averaged over ``direction_time`` seconds of following
  (the wiggle averages out). A long shallow visit along the edge is straight too, but runs along the tape.
  The follower turns on the tape, so a crossing while following may bulge up to ``following_bounce_depth``
  of the width.

Two checks on the follower's turning catch a misjudged visit that the next visits do not put right:

* believed over the field, the robot follows the tape's inner edge with the boundary on its right, around
  the field counter-clockwise (around a hole clockwise), so while following its heading never turns right
  by more than the map allows (:func:`least_turning`: the most negative turn along any stretch of a ring)
  plus ``turn_margin`` for the wiggle. Turning right by more, it is following the tape's *outer* edge the
  wrong way round (floor beyond the tape taken for the field): it is beyond;
* believed beyond, the follower turns left back over the tape; a whole ``spin_turn`` without a crossing
  back means it was over the field all along.

Measured on paper-map-1 and paper-map-2 (5 cm tape, 10 % noise, 16 runs of 250 s with the side fed from
the truth after every visit, so that the follower behaved as intended): of 1,215 visits, 75 crossed the
tape; these rules missed 20 of them and took 7 of the 1,140 bounces for crossings. The misses are mostly
at convex corners, where the robot runs straight over the next edge's tape just as it runs straight along
the edge in a long grazing visit. Once the filter's cloud is narrow, the localizer corrects the side from its
estimate (:meth:`TapeSides.set_beyond`), so a misjudged visit does not last then.

Pure code on plain floats, called once per reading (numpy only for the map's turning, once).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from antnav.localization.boundary_map import BoundaryMap, polygon_turning_angles


@dataclass(frozen=True)
class TapeSideConfig:
    """How visits to the tape are delimited and judged (see the module docstring)."""

    #: Tape width (m).
    width: float
    #: Consecutive readings that start (tape) or end (floor) a visit.
    debounce: int = 2
    #: Time constant (s) of the heading average that estimates the tape's direction while following.
    direction_time: float = 2.5
    #: Following for this long (s) before the heading average counts as the tape's direction.
    settle_time: float = 3.0
    #: A crossing's chord is at least this fraction of the width long ...
    crossing_chord: float = 0.9
    #: ... its path bulges less than this fraction of the width to the right of the chord (while following:
    #: the second) ...
    bounce_depth: float = 0.1
    following_bounce_depth: float = 0.2
    #: ... and, while following, it moved across the tape's direction by at least this fraction of the width,
    #: plus this much per metre along it (the heading average is a few degrees off the tape's direction, and
    #: a long visit along the edge drifts across it by as much).
    crossing_across: float = 0.4
    direction_error: float = 0.1
    #: The most negative turn (rad) along any stretch of the rings the follower follows (least_turning);
    #: -inf: no check.
    least_turning: float = -math.inf
    #: Allowance (rad) for the wiggle and odometry in that check.
    turn_margin: float = 0.75
    #: Believed beyond, turning left this much (rad) without crossing back means over the field.
    spin_turn: float = 2.0 * math.pi


class TapeSides:
    """Feed :meth:`step` every raw reading; it returns the reading the wall follower should get."""

    def __init__(self, config: TapeSideConfig, period: float) -> None:
        self.config = config
        self.period = float(period)
        #: True while the sensor is believed to be on the far side of the tape (outside the field).
        self.beyond = False
        #: True during a visit to the tape (debounced).
        self.on_tape = False
        #: Visits that crossed the tape (diagnostic).
        self.crossings = 0
        self._run = 0  # consecutive readings disagreeing with on_tape
        self._path: list[tuple[float, float]] = []  # sensor points of the current visit (odom frame)
        self._candidate: tuple[float, float] | None = None  # first point of the current disagreeing run
        self._entered_following = False
        self._direction = (1.0, 0.0)  # unit vector: the heading averaged while following
        self._following_for = 0.0
        #: Heading change (rad) while following since the side last changed, and the previous heading.
        self._turned = 0.0
        self._heading: float | None = None

    def set_beyond(self, beyond: bool) -> None:
        """Correct the side from outside knowledge (a narrow filter cloud's estimate)."""
        if self.beyond != bool(beyond):
            self._flip()

    def step(self, floor: bool, sensor: tuple[float, float], heading: float, following: bool) -> bool:
        """One raw reading (True: floor, False: tape), the sensor's odometry position, the robot's odometry
        heading and whether the wall follower follows; returns True when the sensor is over the field."""
        self._track_direction(heading, following)
        self._track_turning(heading, following)
        point = (float(sensor[0]), float(sensor[1]))
        sees_tape = not floor
        if sees_tape == self.on_tape:
            self._run = 0
            self._candidate = None
        else:
            if self._run == 0:
                self._candidate = point
            self._run += 1
        if self.on_tape:
            self._path.append(point)
        if self._run >= self.config.debounce:
            self._run = 0
            if self.on_tape:
                self._leave(self._candidate or point)
            else:
                self._enter(self._candidate or point, point, following)
            self._candidate = None
        if sees_tape:
            return False
        return not self.beyond

    def _track_direction(self, heading: float, following: bool) -> None:
        """The heading averaged over ``direction_time`` of following (restarting whenever following does)."""
        if not following:
            self._following_for = 0.0
            return
        gain = 1.0 if self._following_for == 0.0 else self.period / self.config.direction_time
        dx, dy = self._direction
        dx += gain * (math.cos(heading) - dx)
        dy += gain * (math.sin(heading) - dy)
        self._direction = _unit((dx, dy))
        self._following_for += self.period

    def _track_turning(self, heading: float, following: bool) -> None:
        """The turning checks of the module docstring."""
        previous, self._heading = self._heading, heading
        if not following or previous is None:
            self._turned = 0.0
            return
        self._turned += math.remainder(heading - previous, 2.0 * math.pi)
        cfg = self.config
        wrong_way = not self.beyond and self._turned < cfg.least_turning - cfg.turn_margin
        spun = self.beyond and self._turned > cfg.spin_turn
        if wrong_way or spun:
            self._flip()

    def _flip(self) -> None:
        self.beyond = not self.beyond
        self._turned = 0.0

    def _enter(self, point: tuple[float, float], current: tuple[float, float], following: bool) -> None:
        """A visit began at ``point``, the first of the tape readings in a row; ``current`` is the latest."""
        self.on_tape = True
        self._path = [point] if current == point else [point, current]
        self._entered_following = following and self._following_for >= self.config.settle_time

    def _leave(self, point: tuple[float, float]) -> None:
        self.on_tape = False
        path = self._path
        # the readings after the exit point (the first floor reading) were the floor's
        while len(path) > 1 and path[-1] != point:
            path.pop()
        if path[-1] != point:
            path.append(point)
        self._path = []
        if self._crossed(path):
            self._flip()
            self.crossings += 1

    def _crossed(self, path: list[tuple[float, float]]) -> bool:
        cfg = self.config
        (ex, ey), (xx, xy) = path[0], path[-1]
        chord = (xx - ex, xy - ey)
        step = max(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(path)) if len(path) > 1 else 0.0
        if math.hypot(*chord) < cfg.crossing_chord * cfg.width - 0.5 * step:
            return False
        bulge = _bulge(path)
        if not self._entered_following:
            return bulge < cfg.bounce_depth * cfg.width
        dx, dy = self._direction
        across = abs(chord[0] * dy - chord[1] * dx)
        along = abs(chord[0] * dx + chord[1] * dy)
        needed = cfg.crossing_across * cfg.width + cfg.direction_error * along
        return bulge < cfg.following_bounce_depth * cfg.width and across >= needed


def least_turning(boundary: BoundaryMap) -> float:
    """The most negative heading change (rad) along any stretch of a ring, in the direction the follower
    travels it (the outer ring counter-clockwise, holes clockwise: their stored orders). Vectorised: the
    minimum subarray sum of each ring's turning angles, cyclic (the complement of the maximum one)."""

    def least(angles: NDArray[np.float64]) -> float:
        prefix = np.concatenate([[0.0], np.cumsum(angles)])
        lowest = float(np.min(prefix[1:] - np.maximum.accumulate(prefix[:-1])))
        highest = float(np.max(prefix[1:] - np.minimum.accumulate(prefix[:-1])))
        return min(lowest, float(prefix[-1]) - highest)

    return min(least(polygon_turning_angles(ring)) for ring in (boundary.vertices, *boundary.holes))


def _unit(v: tuple[float, float]) -> tuple[float, float]:
    norm = math.hypot(*v)
    return (v[0] / norm, v[1] / norm) if norm > 0.0 else (0.0, -1.0)


def _bulge(path: list[tuple[float, float]]) -> float:
    """How far (m) the path reaches to the right of its chord: the depth a visit that went in and came back
    out over the same edge reached (the follower turns left on the tape, so such a path bulges right). A
    path that ends where it began bulges as far as it went from there."""
    (ex, ey), (xx, xy) = path[0], path[-1]
    if math.hypot(xx - ex, xy - ey) == 0.0:
        return max(math.hypot(px - ex, py - ey) for px, py in path)
    cx, cy = _unit((xx - ex, xy - ey))
    return max((px - ex) * cy - (py - ey) * cx for px, py in path)
