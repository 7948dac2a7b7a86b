"""The boundary map: one polygon (with optional holes) in metres, in the ``map`` frame.

Everything downstream relies on the invariants established here: the outer ring is counter-clockwise
(so the wall follower, which keeps the boundary on the robot's right, travels along it in vertex order),
has no repeated closing vertex, no duplicate or collinear vertices, and at least three corners.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import Polygon
from shapely.validation import explain_validity

#: Angle (radians) below which a vertex counts as collinear with its neighbours and is dropped.
COLLINEAR_TOLERANCE = 1e-9
#: Distance (metres) below which two consecutive vertices count as the same vertex.
DUPLICATE_TOLERANCE = 1e-9


class MapError(ValueError):
    """A map that cannot be used; the message names the problem and how to fix it."""


@dataclass(frozen=True)
class BoundaryMap:
    """A validated boundary polygon.

    ``vertices`` is the outer ring, counter-clockwise, shape (n, 2) with n >= 3, without the closing
    vertex. ``holes`` are inner rings (flower beds, trees) that count as outside the field.
    """

    name: str
    vertices: NDArray[np.float64]
    holes: tuple[NDArray[np.float64], ...] = ()
    geojson: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    polygon: Polygon = field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        poly = Polygon(self.vertices, [h for h in self.holes])
        shapely.prepare(poly)
        object.__setattr__(self, "polygon", poly)

    @property
    def edges(self) -> NDArray[np.float64]:
        """Edge vectors v_i = x_{i+1} - x_i of the outer ring (the last one closes the ring)."""
        return np.roll(self.vertices, -1, axis=0) - self.vertices

    @property
    def edge_lengths(self) -> NDArray[np.float64]:
        return np.hypot(*self.edges.T)

    @property
    def circumference(self) -> float:
        """Length of the outer ring in metres (the path the wall follower drives)."""
        return float(self.edge_lengths.sum())

    @property
    def area(self) -> float:
        return float(self.polygon.area)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return tuple(self.polygon.bounds)  # type: ignore[return-value]

    def copy(self) -> BoundaryMap:
        """The same map with its own shapely polygon, for use from another thread.

        GEOS prepared geometries are not thread-safe (libgeos/geos#825) and shapely releases the GIL, so
        the mock's simulation thread and the localizer must not share one polygon: doing so occasionally
        gave wrong ``contains`` answers, which made a run irreproducible by replay.
        """
        return BoundaryMap(self.name, self.vertices.copy(), tuple(h.copy() for h in self.holes), self.geojson)

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Vectorised "is this point inside the field" for points of shape (..., 2).

        Points in a hole are outside; points exactly on the boundary count as outside.
        """
        p = np.asarray(points, dtype=float)
        return shapely.contains_xy(self.polygon, p[..., 0], p[..., 1])

    def distance_to_boundary(self, points: ArrayLike) -> NDArray[np.float64]:
        """Distance of each point (..., 2) to the nearest boundary (outer ring or a hole), in metres."""
        p = np.asarray(points, dtype=float)
        pts = shapely.points(p[..., 0], p[..., 1])
        return shapely.distance(self.polygon.boundary, pts)

    def to_geojson(self) -> dict[str, Any]:
        """The normalised map as a GeoJSON FeatureCollection (what antnav serves and records)."""
        rings = [self.vertices, *self.holes]
        coords = [[[float(x), float(y)] for x, y in np.vstack([r, r[:1]])] for r in rings]
        return {
            "type": "FeatureCollection",
            "features": [
                {
                    "type": "Feature",
                    "properties": {"name": self.name, "units": "m", "frame": "map"},
                    "geometry": {"type": "Polygon", "coordinates": coords},
                }
            ],
        }


def _first_self_intersection(ring: NDArray[np.float64]) -> tuple[float, float] | None:
    """A point where the closed ring crosses or touches itself, or None for a simple ring."""
    if shapely.LinearRing(ring).is_simple:
        return None
    n = len(ring)
    segments = shapely.linestrings(np.stack([ring, np.roll(ring, -1, axis=0)], axis=1))
    left, right = shapely.STRtree(segments).query(segments, predicate="intersects")
    gap = (right - left) % n
    crossing = (left < right) & (gap != 1) & (gap != n - 1)  # neighbours always share a vertex
    if crossing.any():
        i, j = left[crossing][0], right[crossing][0]
        point = shapely.intersection(segments[i], segments[j]).representative_point()
        return float(point.x), float(point.y)
    x, y = ring[0]  # an edge folding back onto its neighbour: report where the ring starts
    return float(x), float(y)


def _clean_ring(raw: Any, what: str, ccw: bool) -> NDArray[np.float64]:
    """Validate one ring's numbers, drop closure, duplicates and collinear vertices, fix orientation."""
    try:
        ring = np.asarray(raw, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MapError(f"{what}: coordinates are not numbers ({exc}); write each vertex as [x, y] in metres") from None
    if ring.ndim != 2 or ring.shape[0] == 0 or ring.shape[1] < 2:
        raise MapError(f"{what}: expected a list of [x, y] vertices, got an array of shape {ring.shape}")
    ring = ring[:, :2]
    if not np.all(np.isfinite(ring)):
        bad = int(np.argwhere(~np.isfinite(ring))[0, 0])
        raise MapError(f"{what}: vertex {bad} has a non-finite coordinate {ring[bad].tolist()}; use finite metres")
    # Drop consecutive duplicates, then the GeoJSON closing vertex; the first vertex stays first.
    keep = np.ones(len(ring), dtype=bool)
    keep[1:] = np.hypot(*np.diff(ring, axis=0).T) > DUPLICATE_TOLERANCE
    ring = ring[keep]
    if len(ring) > 1 and np.hypot(*(ring[-1] - ring[0])) <= DUPLICATE_TOLERANCE:
        ring = ring[:-1]
    # Drop collinear vertices until none is left (removing one can make its neighbour collinear).
    while len(ring) >= 3:
        prev_edge = ring - np.roll(ring, 1, axis=0)
        next_edge = np.roll(ring, -1, axis=0) - ring
        cross = prev_edge[:, 0] * next_edge[:, 1] - prev_edge[:, 1] * next_edge[:, 0]
        dot = (prev_edge * next_edge).sum(axis=1)
        turn = np.abs(np.arctan2(cross, dot))
        straight = turn < COLLINEAR_TOLERANCE
        if not straight.any():
            break
        ring = ring[~straight]
    if len(ring) < 3:
        raise MapError(f"{what}: fewer than 3 distinct, non-collinear vertices; a field needs at least a triangle")
    crossing = _first_self_intersection(ring)
    if crossing is not None:
        raise MapError(
            f"{what}: edges cross each other near ({crossing[0]:.3f}, {crossing[1]:.3f}); "
            "a field boundary must be a simple polygon (not a figure eight)"
        )
    area2 = float(np.sum(ring[:, 0] * np.roll(ring[:, 1], -1) - np.roll(ring[:, 0], -1) * ring[:, 1]))
    if abs(area2) < 1e-12:
        raise MapError(f"{what}: the polygon has zero area; check the vertex order and units")
    if (area2 > 0) != ccw:
        ring = ring[::-1].copy()
    return ring


def _extract_polygon(doc: Any) -> tuple[list[Any], dict[str, Any]]:
    """Find the single polygon in a GeoJSON document; return its rings and the feature properties."""
    if not isinstance(doc, dict) or "type" not in doc:
        raise MapError("not a GeoJSON object (no 'type'); expected a Polygon, Feature or FeatureCollection")
    kind = doc["type"]
    if kind == "FeatureCollection":
        feats = [f for f in doc.get("features") or [] if isinstance(f, dict) and f.get("geometry")]
        polys = [f for f in feats if f["geometry"].get("type") in ("Polygon", "MultiPolygon")]
        if not polys:
            raise MapError("the FeatureCollection holds no Polygon feature; add one Polygon for the field")
        if len(polys) > 1:
            raise MapError(
                f"the FeatureCollection holds {len(polys)} polygons; antnav needs exactly one field "
                "(put flower beds and trees in as holes of that polygon)"
            )
        rings, _ = _extract_polygon(polys[0]["geometry"])
        return rings, dict(polys[0].get("properties") or {})
    if kind == "Feature":
        geom = doc.get("geometry")
        if not geom:
            raise MapError("the Feature has no geometry; give it a Polygon geometry")
        rings, _ = _extract_polygon(geom)
        return rings, dict(doc.get("properties") or {})
    if kind == "Polygon":
        rings = doc.get("coordinates")
        if not isinstance(rings, list) or not rings:
            raise MapError("the Polygon has no coordinates; give it an outer ring of [x, y] vertices")
        return rings, {}
    if kind == "MultiPolygon":
        polys = doc.get("coordinates") or []
        if len(polys) != 1:
            raise MapError(f"the MultiPolygon holds {len(polys)} polygons; antnav needs exactly one field")
        return polys[0], {}
    raise MapError(f"GeoJSON type {kind!r} is not a field; use a Polygon (metres, map frame)")


def map_from_geojson(doc: Any, name: str = "map") -> BoundaryMap:
    """Build and validate a :class:`BoundaryMap` from a parsed GeoJSON document."""
    rings, props = _extract_polygon(doc)
    name = str(props.get("name") or name)
    outer = _clean_ring(rings[0], f"map {name!r}: outer ring", ccw=True)
    holes = tuple(_clean_ring(r, f"map {name!r}: hole {i + 1}", ccw=False) for i, r in enumerate(rings[1:]))
    poly = Polygon(outer, list(holes))
    if not poly.is_valid:
        reason = explain_validity(poly)
        raise MapError(
            f"map {name!r} is not a simple polygon ({reason}); edges must not cross and holes must lie "
            "inside the field without touching each other"
        )
    return BoundaryMap(name=name, vertices=outer, holes=holes, geojson=doc)


def map_from_text(text: str, name: str = "map") -> BoundaryMap:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MapError(f"map {name!r} is not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    return map_from_geojson(doc, name=name)


def shipped_maps() -> dict[str, str]:
    """Names of the maps that ship with antnav, with their descriptions."""
    out: dict[str, str] = {}
    for entry in sorted(resources.files("antnav.localization.maps").iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".geojson"):
            doc = json.loads(entry.read_text())
            props = (doc.get("features") or [{}])[0].get("properties") or {}
            out[entry.name.removesuffix(".geojson")] = str(props.get("description", ""))
    return out


#: ``family:garden-3`` names a map of the generated family (antnav.evaluation.map_family).
FAMILY_PREFIX = "family:"


def load_map(spec: str | Path) -> BoundaryMap:
    """Load a shipped map by name (``paper-map-1``), a family member (``family:garden-3``) or a GeoJSON file."""
    spec_str = str(spec)
    if spec_str.startswith(FAMILY_PREFIX):
        # Imported here: the family generator is an evaluation tool, not part of the localizer.
        from antnav.evaluation.map_family import family_map

        return family_map(spec_str)
    shipped = shipped_maps()
    if spec_str in shipped:
        text = (resources.files("antnav.localization.maps") / f"{spec_str}.geojson").read_text()
        return map_from_text(text, name=spec_str)
    path = Path(spec_str).expanduser()
    if not path.exists():
        names = ", ".join(shipped)
        raise MapError(
            f"no map named {spec_str!r} and no such file; shipped maps: {names} (or give a GeoJSON path, "
            "or family:KIND-SEED from antnav maps --family)"
        )
    if path.is_dir():
        raise MapError(f"{spec_str!r} is a directory; give the path of a GeoJSON file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"cannot read map file {spec_str!r}: {exc}") from None
    return map_from_text(text, name=path.stem)


def polygon_turning_angles(vertices: NDArray[np.float64]) -> NDArray[np.float64]:
    """Signed exterior angle at each vertex (turn from the incoming to the outgoing edge), radians."""
    incoming = vertices - np.roll(vertices, 1, axis=0)
    outgoing = np.roll(vertices, -1, axis=0) - vertices
    cross = incoming[:, 0] * outgoing[:, 1] - incoming[:, 1] * outgoing[:, 0]
    return np.arctan2(cross, (incoming * outgoing).sum(axis=1))
