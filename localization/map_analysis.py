"""Know a map before driving it: how much boundary must be seen before a place is unique, and which
places never are.

The *information floor* of a place s is the shortest stretch of boundary L, seen backwards from s, whose
turning function (the heading relative to the heading at s) differs from the turning function behind
every other place by more than ``threshold`` (1 rad m: the integral of the absolute difference). Places
closer than ``exclude`` (0.5 m) count as the same place. It is a property of the map alone: no matcher,
however good, can tell s from its closest look-alike with less boundary than that. A place whose
look-alike never differs by that much within a whole lap lies on a symmetric map (a rectangle, a
circle, two identical beds): it is *ambiguous*.

The driving time to localize is roughly the time to reach the boundary, plus the floor at the wall
follower's speed, plus the particle filter's convergence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.place_matcher import PlaceMatchConfig, find_twins
from antnav.localization.turning import Ring, make_ring

#: Cell length (m) of the analysis: a place every cell, turning functions averaged over it.
ANALYSIS_CELL = 0.1
#: Mean speed along the boundary of antnav's wall follower at the paper's sensor noise (m/s), from
#: ``antnav bench wall-follower --method antnav --a-mu 0.7 --a-v 0.7 --noise 0.1``: 0.09 m/s.
FOLLOW_SPEED = 0.09
#: Typical time (s) from a start in the field to the first contact, plus the dominant points' start delay,
#: and from the first match to "localized" (the filter's convergence), measured on the paper's maps.
CONTACT_TIME = 20.0
CONVERGENCE_TIME = 25.0
#: A map whose median expected time to localize exceeds this (s) gets a warning.
SLOW_MAP = 300.0


@dataclass(frozen=True)
class MapAnalysis:
    name: str
    circumference: float
    vertices: int
    holes: int
    #: Information floor (m) of every analysed place, per ring; inf where the place is ambiguous.
    floors: tuple[NDArray[np.float64], ...]
    #: Pairs of indistinguishable places: (ring, arc) and (ring, arc) (empty for an asymmetric map).
    twins: tuple[tuple[tuple[int, float], tuple[int, float]], ...] = ()
    warnings: tuple[str, ...] = field(default=())

    @property
    def symmetric(self) -> bool:
        return bool(self.twins)

    def floor_percentile(self, q: float) -> float:
        values = np.concatenate(self.floors)
        return float(np.percentile(values, q, method="higher")) if len(values) else math.nan

    def expected_time(self, floor: float) -> float:
        """Rough robot seconds to localize from a random start when the place needs ``floor`` metres."""
        return CONTACT_TIME + floor / FOLLOW_SPEED + CONVERGENCE_TIME

    def as_dict(self) -> dict[str, object]:
        median, p95 = self.floor_percentile(50), self.floor_percentile(95)
        finite = [f for f in np.concatenate(self.floors) if math.isfinite(f)]

        def number(value: float) -> float | None:
            return round(value, 2) if math.isfinite(value) else None

        return {
            "map": self.name,
            "circumference": round(self.circumference, 3),
            "vertices": self.vertices,
            "holes": self.holes,
            "symmetric": self.symmetric,
            "ambiguous": self.symmetric,
            "ambiguous_places": [
                {"place": {"ring": a[0], "arc": round(a[1], 2)}, "looks_like": {"ring": b[0], "arc": round(b[1], 2)}}
                for a, b in self.twins
            ],
            "information_floor": {
                "median": number(median),
                "p95": number(p95),
                "max": number(float(max(finite))) if finite else None,
                "unit": "m of boundary",
            },
            "expected_time_to_localize": {
                "median": number(self.expected_time(median)),
                "p95": number(self.expected_time(p95)),
                "follow_speed": FOLLOW_SPEED,
                "unit": "s",
            },
            "warnings": list(self.warnings),
        }


def place_floors(
    ring: Ring,
    rings: list[Ring],
    threshold: float = 1.0,
    exclude: float = 0.5,
    block: int = 32,
    chunk: int = 64,
) -> NDArray[np.float64]:
    """The information floor (m) of each cell of ``ring`` against every place of every ring.

    For place i the backward relative turning function over cells j is theta[i-1-j] - theta[i-1]; against a
    rival k its absolute difference is summed cell by cell (times the cell length) until it passes
    ``threshold``. The place's floor is the longest such length over its rivals: until then some rival
    still looks like it. Places are taken ``block`` at a time and backward cells ``chunk`` at a time, and
    a block stops as soon as every rival of every place in it has passed, so the work grows with the
    floors, not with the lap. Rings are compared cell by cell (their cell lengths differ by a fraction of
    a percent, from rounding each circumference to whole cells).
    """
    h = ring.step
    headings = _headings(ring)
    floors = np.full(ring.cells, np.inf)
    for first in range(0, ring.cells, block):
        places = np.arange(first, min(first + block, ring.cells))
        worst = np.zeros(len(places))
        for other in rings:
            worst = np.maximum(
                worst, _floors_against(headings, places, other, ring.index, threshold, exclude, chunk, h)
            )
        floors[places] = worst
    return floors


def _floors_against(
    headings: NDArray[np.float64],
    places: NDArray[np.intp],
    other: Ring,
    ring_index: int,
    threshold: float,
    exclude: float,
    chunk: int,
    h: float,
) -> NDArray[np.float64]:
    """For each place, the boundary length after which every place of ``other`` differs from it."""
    n, m = len(headings), other.cells
    theta = _headings(other)
    rivals = np.arange(m)
    total = np.zeros((len(places), m))
    reached = np.full((len(places), m), np.inf)
    if other.index == ring_index:  # the place itself and its neighbours are no rivals
        gap = np.abs((rivals[None, :] - places[:, None] + m // 2) % m - m // 2) * h
        reached[gap <= exclude] = 0.0
    own_reference = headings[(places - 1) % n]
    for start in range(0, min(n, m), chunk):
        active = np.flatnonzero(np.isinf(reached).any(axis=0))  # rivals some place still confuses
        if not len(active):
            break
        k = rivals[active]
        j = np.arange(start, min(start + chunk, n, m))
        own = headings[(places[:, None] - 1 - j[None, :]) % n] - own_reference[:, None]  # (P, J)
        rival = theta[(k[:, None] - 1 - j[None, :]) % m] - theta[(k - 1) % m][:, None]  # (R, J)
        cumulative = total[:, active, None] + np.cumsum(np.abs(own[:, None, :] - rival[None, :, :]) * h, axis=2)
        open_ = np.isinf(reached[:, active])
        passing = open_ & (cumulative[:, :, -1] > threshold)
        first_cell = np.argmax(cumulative > threshold, axis=2)
        block = reached[:, active]
        block[passing] = (j[first_cell[passing]] + 1) * h
        reached[:, active] = block
        total[:, active] = cumulative[:, :, -1]
    return reached.max(axis=1)


def _headings(ring: Ring) -> NDArray[np.float64]:
    """The ring's cell headings (unwrapped along one lap), from its periodic residual and mean turn rate."""
    centres = (np.arange(ring.cells) + 0.5) * ring.step
    return ring.residual + ring.turn_rate * centres


def analyze_map(boundary: BoundaryMap, cell: float = ANALYSIS_CELL) -> MapAnalysis:
    """The information floor of every place of the map, its symmetry, and warnings for a robot owner."""
    outlines = [boundary.vertices, *boundary.holes]
    rings = [make_ring(v, i, 1 if i == 0 else -1, cell) for i, v in enumerate(outlines)]
    floors = [place_floors(r, rings) for r in rings]
    # Symmetry, as the place matcher sees it (its smoothed rings, sub-cell shifts and twin cost): those rings
    # are ambiguous everywhere, whatever a cell-by-cell comparison says about shifts that fall between
    # cells, and so are places whose laps differ by less than a decision needs (a nearly symmetric pond).
    places = PlaceMatchConfig()
    smooth = [make_ring(v, i, 1 if i == 0 else -1, cell, blur=places.blur) for i, v in enumerate(outlines)]
    found = find_twins(smooth, tolerance=places.twin_cost, exclude=places.place_radius)
    for twin in found:
        floors[twin.ring][:] = np.inf
    twins = tuple(((t.ring, 0.0), (t.other, round(t.shift, 3))) for t in found)
    analysis = MapAnalysis(
        name=boundary.name,
        circumference=sum(r.circumference for r in rings),
        vertices=len(boundary.vertices) + sum(len(h) for h in boundary.holes),
        holes=len(boundary.holes),
        floors=tuple(floors),
        twins=twins,
    )
    return MapAnalysis(**{**analysis.__dict__, "warnings": tuple(_warnings(analysis))})


def _warnings(analysis: MapAnalysis) -> list[str]:
    out = []
    outer = any(a[0] == 0 or b[0] == 0 for a, b in analysis.twins)
    if outer:
        out.append(
            "the map is symmetric: some places of the outer boundary look like others all the way round "
            "(exactly, or too nearly for a lap of boundary to tell apart), and antnav reports them as "
            "ambiguous instead of guessing; break the symmetry with a feature or a different boundary"
        )
    elif analysis.symmetric:
        beds = sorted({ring for pair in analysis.twins for ring, _ in pair})
        out.append(
            f"holes {', '.join(map(str, beds))} look the same all round (a symmetric bed, or congruent ones): a "
            "robot that meets one first cannot localize on it and leaves it for another boundary"
        )
    median = analysis.floor_percentile(50)
    if math.isfinite(median) and analysis.expected_time(median) > SLOW_MAP:
        out.append(
            f"slow to localize: half the places need more than {median:.0f} m of boundary to be unique "
            f"(about {analysis.expected_time(median):.0f} s of driving)"
        )
    return out
