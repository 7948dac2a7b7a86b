"""Which side of a tape boundary the sensor is on: the wall follower's memory for ``--boundary line:WIDTH``.

Over a region boundary the binary reading says "field" or "outside" by itself. Over a tape it says only
"floor" or "tape": past the tape the floor reads like the field again, and a follower that trusted it would
turn away from the field for good. :class:`TapeSides` remembers which side the sensor left the tape on and
turns the raw readings into the region readings the wall follower understands: tape and floor *beyond* the
tape read "outside", floor on the field's side reads "field". The follower then keeps the tape's *inner
edge* on its right, as it keeps a region boundary, and after the sensor crossed the whole tape it turns back
over it instead of running away.

A *visit* to the tape runs from the first of ``debounce`` tape readings in a row to the first of
``debounce`` floor readings in a row (single flipped readings neither start nor end one). One visit's
odometry path does not tell a bounce (back out where it went in) from a crossing while following: at a
corner the robot runs straight over the next edge's tape as it runs straight along an edge in a long
grazing visit (an earlier rule set on the path's chord, bulge and displacement across the averaged heading
missed 20 of 75 crossings and took 7 of 1,140 bounces for crossings; on the bench with the front-right
sensor its side was wrong 40-60 % of the following time). The follower's own turning tells them apart:

* searching, the robot drives straight, and a visit with a chord (entry to exit) at least
  ``crossing_chord`` of the width long, less half the longest step between two readings, and bulging less
  than ``bounce_depth`` of the width to the right of its chord (a contact on the tape turns it a little)
  is a crossing; so is one whose chord and tape readings both span ``search_chord`` of the width (a
  flipped reading at each end shortens a crossing's chord by two steps, and a search that missed the
  crossing drove away from the field for the rest of the run); two noise readings in a row are not;
* believed over the field, a visit while following or recovering is a bounce, and the follower turns right
  towards the tape again. After a bounce it meets the tape within the turn of the sharpest corner
  (``corner_turning``, :func:`least_turning` within :data:`CORNER_STRETCH`: a quarter turn on the paper
  maps); after a crossing it is turning away from the tape, and a right turn past ``corner_turning`` less
  ``corner_margin`` without meeting the tape flips the side. The follower is told where to home to: the
  robot's pose at that visit's first tape reading (``left_field_at``), the last pose over the field;
* believed beyond, every reading is "outside" and the follower turns left, back over the tape: a visit as
  long as the chord rule asks ends over the field. A whole ``spin_turn`` left without meeting the tape
  means the sensor was over the field all along;
* over a longer stretch, believed over the field, the follower may not turn right by more than the map ever
  does (``least_turning``: the most negative turn along any stretch of a ring) plus ``turn_margin``, or it is
  following the tape's *outer* edge the wrong way round (clockwise around the field).

Measured on paper-map-1 (the front-right sensor, 5 cm tape, 10 % noise): feeding the follower the true
side localizes 12 runs of 12 (median 176 s), so the side is what tape costs. The earlier rules flipped the
side right 142 times and wrong 81 times in 10 runs; these (before the localizer slowed the follower on
tape) 294 and 76 in 20 runs, most wrong ones visits that end a recovery. The localizer
adds a check the side memory cannot make: a path that fits the map also when read backwards may be the
outer edge traced clockwise (localization.localizer).

Pure code on plain floats, called once per reading (numpy only for the map's turning, once).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from antnav.localization.boundary_map import BoundaryMap, polygon_turning_angles
from antnav.localization.wall_follower import Mode


@dataclass(frozen=True)
class TapeSideConfig:
    """How visits to the tape are delimited and judged, and the turning checks (see the module docstring)."""

    #: Tape width (m).
    width: float
    #: Consecutive readings that start (tape) or end (floor) a visit.
    debounce: int = 2
    #: A crossing's chord is at least this fraction of the width long ...
    crossing_chord: float = 0.9
    #: ... and, searching, its path bulges less than this fraction of the width to the right of the chord.
    bounce_depth: float = 0.2
    #: Searching, a visit is also a crossing if both its chord and the extent of its tape readings (their
    #: count less one, times the mean step between two readings) are at least this fraction of the width: a
    #: flipped reading at either end of a crossing (the first tape reading late, the first floor one early)
    #: shortens its chord by a step or two, about once in four crossings at 10 % noise, while two noisy
    #: readings in a row span one step.
    search_chord: float = 0.5
    #: The most negative turn (rad) along any stretch of the rings at most :data:`CORNER_STRETCH` long
    #: (least_turning with ``within``): the most a corner makes the follower turn right between two visits;
    #: -inf: no check.
    corner_turning: float = -math.inf
    #: Allowance (rad) for the wiggle in that check.
    corner_margin: float = 0.35
    #: Believed beyond, turning left this much (rad) between two visits means over the field.
    spin_turn: float = 2.0 * math.pi
    #: The most negative turn (rad) along any stretch of the rings the follower follows (least_turning);
    #: -inf: no check.
    least_turning: float = -math.inf
    #: Allowance (rad) for the wiggle and odometry in that check.
    turn_margin: float = 1.2


#: The longest stretch of ring (m) whose turning the follower may turn between two visits to the tape: it
#: meets the tape again within a few decimetres of sensor travel after every bounce, also round a corner.
CORNER_STRETCH = 0.5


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
        self._entered_searching = False
        self._tape_readings = 0  # tape readings since the current visit began
        #: Heading change (rad) while following since the side last changed, and the previous heading.
        self._turned = 0.0
        self._peak = 0.0
        self._heading: float | None = None
        #: Heading change (rad) since the last visit ended or the side last changed, and whether a turning
        #: check already flipped the side since the last visit (it may once: a follower that meets no tape
        #: while turning either way is far from it, and flipping back and forth would keep it spinning).
        self._gap_turn = 0.0
        self._gap_flipped = False
        self._candidate_pose: tuple[float, float, float] | None = None
        self._entry_pose: tuple[float, float, float] | None = None  # robot pose at the visit's first tape reading
        #: The robot's odometry pose at the first tape reading of the latest visit long enough to be the tape,
        #: not two noisy readings (its tape readings span ``search_chord`` of the width; None before one).
        self.tape_pose: tuple[float, float, float] | None = None
        #: Set when a turning check finds that the last visit crossed the tape: the robot's odometry pose at
        #: that visit's first tape reading, where the sensor was last over the field (the wall follower homes
        #: there, localization.wall_follower); the caller takes it and sets it back to None.
        self.left_field_at: tuple[float, float, float] | None = None

    def set_beyond(self, beyond: bool) -> None:
        """Correct the side from outside knowledge (a narrow filter cloud's estimate)."""
        if self.beyond != bool(beyond):
            self._flip()

    def step(self, floor: bool, sensor: tuple[float, float], pose: tuple[float, float, float], mode: Mode) -> bool:
        """One raw reading (True: floor, False: tape), the sensor's and the robot's odometry positions and the
        wall follower's mode; returns True when the sensor is over the field."""
        self._track_turning(pose[2], mode == Mode.FOLLOW)
        point = (float(sensor[0]), float(sensor[1]))
        sees_tape = not floor
        if sees_tape == self.on_tape:
            self._run = 0
            self._candidate = None
        else:
            if self._run == 0:
                self._candidate = point
                self._candidate_pose = (float(pose[0]), float(pose[1]), float(pose[2]))
            self._run += 1
        if self.on_tape:
            self._path.append(point)
            self._tape_readings += sees_tape
        if self._run >= self.config.debounce:
            self._run = 0
            if self.on_tape:
                self._leave(self._candidate or point)
            else:
                self._entry_pose = self._candidate_pose
                self._enter(self._candidate or point, point, mode == Mode.SEARCH)
            self._candidate = None
        if sees_tape:
            return False
        return not self.beyond

    def _track_turning(self, heading: float, following: bool) -> None:
        """The turning checks of the module docstring."""
        previous, self._heading = self._heading, heading
        turn = 0.0 if previous is None else math.remainder(heading - previous, 2.0 * math.pi)
        if not following:
            self._turned = self._peak = 0.0
            return
        self._turned += turn
        cfg = self.config
        if not self.on_tape:
            self._gap_turn += turn
            rounded_no_corner = not self.beyond and self._gap_turn < cfg.corner_turning - cfg.corner_margin
            spun = self.beyond and self._gap_turn > cfg.spin_turn
            if (rounded_no_corner or spun) and not self._gap_flipped:
                if rounded_no_corner:
                    self.left_field_at = self._entry_pose
                self._flip()
                self._gap_flipped = True
                return
        self._peak = max(self._peak, self._turned)
        if not self.beyond and self._turned - self._peak < cfg.least_turning - cfg.turn_margin:
            self._flip()

    def _flip(self) -> None:
        self.beyond = not self.beyond
        self._turned = self._peak = 0.0
        self._gap_turn = 0.0

    def _enter(self, point: tuple[float, float], current: tuple[float, float], searching: bool) -> None:
        """A visit began at ``point``, the first of the tape readings in a row; ``current`` is the latest."""
        self.on_tape = True
        self._path = [point] if current == point else [point, current]
        self._entered_searching = searching
        self._tape_readings = self.config.debounce

    def _leave(self, point: tuple[float, float]) -> None:
        self.on_tape = False
        path = self._path
        # the readings after the exit point (the first floor reading) were the floor's
        while len(path) > 1 and path[-1] != point:
            path.pop()
        if path[-1] != point:
            path.append(point)
        self._path = []
        self._gap_turn = 0.0
        self._gap_flipped = False
        steps = [math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(path)]
        through = sum(steps) / max(len(steps), 1) * (self._tape_readings - 1)  # the tape readings' extent (m)
        if through >= self.config.search_chord * self.config.width:
            self.tape_pose = self._entry_pose
        if self._crossed(path, max(steps, default=0.0), through):
            self._flip()
            self.crossings += 1

    def _crossed(self, path: list[tuple[float, float]], step: float, through: float) -> bool:
        """Searching: a long straight visit; otherwise: believed beyond, a visit as long as the width (the
        follower turns left over the tape, back towards the field), never while believed over the field.
        ``step`` is the longest step between two readings, ``through`` the tape readings' extent (m)."""
        cfg = self.config
        (ex, ey), (xx, xy) = path[0], path[-1]
        chord = math.hypot(xx - ex, xy - ey)
        if self._entered_searching:
            noisy_ends = chord >= cfg.search_chord * cfg.width and through >= cfg.search_chord * cfg.width
            long_enough = chord >= cfg.crossing_chord * cfg.width - 0.5 * step or noisy_ends
            return long_enough and _bulge(path) < cfg.bounce_depth * cfg.width
        if chord < cfg.crossing_chord * cfg.width - 0.5 * step:
            return False
        return self.beyond


def least_turning(boundary: BoundaryMap, within: float = math.inf) -> float:
    """The most negative heading change (rad) along any stretch of a ring, in the direction the follower
    travels it (the outer ring counter-clockwise, holes clockwise: their stored orders); with ``within``
    (m), along stretches whose first and last corners are at most that far apart. Vectorised: the minimum
    subarray sum of each ring's turning angles, cyclic (the complement of the maximum one); within a
    length, each stretch's end against the highest prefix sum in its window (a sparse table of maxima)."""

    def least(ring: NDArray[np.float64]) -> float:
        angles = polygon_turning_angles(ring)
        if math.isinf(within):
            prefix = np.concatenate([[0.0], np.cumsum(angles)])
            lowest = float(np.min(prefix[1:] - np.maximum.accumulate(prefix[:-1])))
            highest = float(np.max(prefix[1:] - np.minimum.accumulate(prefix[:-1])))
            return min(lowest, float(prefix[-1]) - highest)
        return _least_within(angles, ring, within)

    return min(least(ring) for ring in (boundary.vertices, *boundary.holes))


def _least_within(angles: NDArray[np.float64], ring: NDArray[np.float64], within: float) -> float:
    """Most negative sum of consecutive turning angles whose vertices lie within ``within`` of arc."""
    n = len(angles)
    edges = np.linalg.norm(np.roll(ring, -1, axis=0) - ring, axis=1)
    at = np.concatenate([[0.0], np.cumsum(edges)[:-1]])
    at = np.concatenate([at, at + edges.sum()])  # the ring twice: stretches across vertex 0
    prefix = np.concatenate([[0.0], np.cumsum(np.concatenate([angles, angles]))])
    ends = np.arange(2 * n)
    starts = np.maximum(np.searchsorted(at, at - within, side="left"), ends - n + 1)
    table = [prefix[:-1]]  # table[k][i]: the highest prefix[i .. i + 2**k - 1]
    while 2 ** len(table) <= n:
        half = 2 ** (len(table) - 1)
        previous = table[-1]
        table.append(np.maximum(previous, np.concatenate([previous[half:], np.full(half, -np.inf)])))
    levels = np.stack(table)
    k = np.floor(np.log2(ends - starts + 1)).astype(int)
    highest = np.maximum(levels[k, starts], levels[k, ends - 2**k + 1])
    return float(np.min(prefix[1:] - highest))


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
