"""A closed lap of traced boundary made into the map: a simple polygon of few vertices, as GeoJSON.

The lap holds a point every 5 cm, wiggling a few centimetres about the boundary as the wall follower sweeps
its sensor across it. Douglas-Peucker (shapely's ``simplify``) with ``tolerance`` finds the points the lap
bends at and drops the wiggle. Its vertices are points of the lap, the extremes of the wiggle; so each edge
is then fitted again, a total-least-squares line through the lap's points between its two vertices (less
``corner_trim`` at either end, where the follower turns), and each vertex moved to where the lines of its two
edges meet, as the dominant points refine their corners (:mod:`antnav.localization.dominant_points`): a
vertex whose edges meet at less than ``corner_min_angle``, or would move more than ``corner_max_shift``,
stays. Where the lap touches or crosses itself (a few centimetres of wiggle where its start meets its end,
a gap bridged across a corner), the valid polygon of largest area is kept. The result goes through
:func:`antnav.localization.boundary_map.map_from_geojson`, the same validation every ``--map`` gets, so
what is written is what ``--map`` accepts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon

from antnav.localization.boundary_map import BoundaryMap, MapError, map_from_geojson
from antnav.localization.dominant_points import fitted_line, line_intersection


@dataclass(frozen=True)
class PolygonConfig:
    """How a lap becomes a polygon."""

    #: Douglas-Peucker tolerance (m): no point of the lap lies farther than this from the polygon's edges. The
    #: wall follower overshoots a convex corner and cuts a concave one by 0.2-0.5 m: a tolerance of about half
    #: that keeps the field's corners without making a vertex of each excursion.
    tolerance: float = 0.25
    #: Refit each edge as a line, leaving out this much (m) of the lap at either end (the follower's turns).
    corner_trim: float = 0.5
    #: Move a vertex to where its edges' lines meet only if they meet at this angle at least (rad) ...
    corner_min_angle: float = 0.3
    #: ... and the vertex moves by at most this much (m).
    corner_max_shift: float = 0.5
    #: Of two vertices closer than this (m), the one whose triangle with its neighbours is smaller goes, and the
    #: refit puts the other where the edges meet: the follower's overshoot at a convex corner (a loop 0.3-0.5 m
    #: out) gives Douglas-Peucker two vertices for one corner, and the follower (a 1 m turn) cannot trace an
    #: edge this short anyway.
    min_edge: float = 0.5


def simplify_lap(points: NDArray[np.float64], config: PolygonConfig) -> NDArray[np.float64]:
    """The polygon's vertices (no closing vertex) for a closed lap of points (the last not repeating the first)."""
    polygon = Polygon(points)
    if not polygon.is_valid:
        repaired = shapely.make_valid(polygon)
        # A collection may hold a MultiPolygon (a loop where the overshoot touched the lap) and lines.
        parts = [g for g in shapely.get_parts(shapely.get_parts(repaired)) if isinstance(g, Polygon)]
        if not parts:
            raise MapError("the traced lap encloses no area; record it again")
        polygon = max(parts, key=lambda g: g.area)
    ring = np.asarray(polygon.exterior.coords, dtype=float)[:-1]
    # Douglas-Peucker keeps a line's ends: start the ring at its point farthest from the centroid, a corner.
    first = int(np.argmax(((ring - ring.mean(axis=0)) ** 2).sum(axis=1)))
    ring = np.roll(ring, -first, axis=0)
    line = shapely.LineString(np.vstack([ring, ring[:1]]))
    simple = np.asarray(line.simplify(config.tolerance, preserve_topology=True).coords, dtype=float)[:-1]
    if len(simple) < 3 or not Polygon(simple).is_valid:  # the closed line crossed itself: the polygon's own way
        simple = np.asarray(polygon.simplify(config.tolerance).exterior.coords, dtype=float)[:-1]
    simple = merge_short_edges(simple, config.min_edge)
    refined = refit_edges(ring, simple, config)
    # Douglas-Peucker kept its vertices against chords between wiggle extremes; between the refitted corners
    # one may lie on a straight edge (a pentagon recorded with a sixth vertex 0.01 m off its edge, about one
    # lap in ten through the serial mock). Its own criterion on the refined polygon drops such a vertex.
    straight = _within_tolerance_of_neighbours(refined, config.tolerance)
    while straight.any() and len(refined) - int(straight.sum()) >= 3:
        simple = simple[~straight]
        refined = refit_edges(ring, simple, config)
        straight = _within_tolerance_of_neighbours(refined, config.tolerance)
    return refined if Polygon(refined).is_valid else simple


def _within_tolerance_of_neighbours(vertices: NDArray[np.float64], tolerance: float) -> NDArray[np.bool_]:
    """Which vertices lie within ``tolerance`` of the line through their two neighbours; of a run of such
    vertices only the first (dropping two neighbours at once could take a corner with them)."""
    before, after = np.roll(vertices, 1, axis=0), np.roll(vertices, -1, axis=0)
    chord = after - before
    offset = vertices - before
    length = np.maximum(np.hypot(*chord.T), 1e-12)
    distance = np.abs(chord[:, 0] * offset[:, 1] - chord[:, 1] * offset[:, 0]) / length
    near = distance < tolerance
    return near & ~np.roll(near, 1)


def merge_short_edges(vertices: NDArray[np.float64], min_edge: float) -> NDArray[np.float64]:
    """The polygon with one vertex of each edge shorter than ``min_edge`` dropped (shortest edge first; of its two
    ends the one whose triangle with its neighbours is smaller)."""
    out = vertices
    while len(out) > 3:
        after = np.roll(out, -1, axis=0)
        lengths = np.hypot(*(after - out).T)
        shortest = int(np.argmin(lengths))
        if lengths[shortest] >= min_edge:
            break
        ends = np.array([shortest, (shortest + 1) % len(out)])
        a, b = out[ends - 1] - out[ends], out[(ends + 1) % len(out)] - out[ends]
        areas = np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
        out = np.delete(out, ends[int(np.argmin(areas))], axis=0)
    return out


def refit_edges(ring: NDArray[np.float64], vertices: NDArray[np.float64], config: PolygonConfig) -> NDArray[np.float64]:
    """Each vertex (a point of ``ring``) moved to where the lines fitted to its two edges' stretches of ring meet."""
    # Douglas-Peucker keeps points of the ring: find each one's index, in ring order.
    d2 = ((vertices[:, None, :] - ring[None, :, :]) ** 2).sum(axis=2)
    index = np.sort(np.argmin(d2, axis=1))
    n = len(ring)
    lines = []
    for start, stop in zip(index, np.roll(index, -1), strict=True):
        stretch = ring[np.arange(start, stop + (n if stop <= start else 0) + 1) % n]
        lines.append(fitted_line(stretch, config.corner_trim))
    out = ring[index].copy()
    for k in range(len(index)):
        before, after = lines[k - 1], lines[k]
        if before is None or after is None:
            continue
        corner = line_intersection(before, after, config.corner_min_angle)
        if corner is not None and float(np.hypot(*(corner - out[k]))) <= config.corner_max_shift:
            out[k] = corner
    return out


def recorded_map(
    points: NDArray[np.float64], config: PolygonConfig, name: str, properties: dict[str, Any] | None = None
) -> BoundaryMap:
    """The map of a closed lap, validated like any ``--map`` (MapError when the lap is no simple polygon)."""
    vertices = simplify_lap(points, config)
    ring = [[float(x), float(y)] for x, y in np.vstack([vertices, vertices[:1]])]
    props = {"name": name, "units": "m", "frame": "map", **(properties or {})}
    doc = {
        "type": "FeatureCollection",
        "features": [{"type": "Feature", "properties": props, "geometry": {"type": "Polygon", "coordinates": [ring]}}],
    }
    return map_from_geojson(doc, name=name, crs="metres")
