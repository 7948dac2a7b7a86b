"""The boundary map: one polygon (with optional holes) in metres, in the ``map`` frame.

Everything downstream relies on the invariants established here: the outer ring is counter-clockwise
(so the wall follower, which keeps the boundary on the robot's right, travels along it in vertex order),
has no repeated closing vertex, no duplicate or collinear vertices, and at least three corners.

Whatever a file holds, loading it gives a map or a :class:`MapError` naming the problem and the fix:
only regular files up to :data:`MAX_MAP_BYTES` are read (a device or a pipe could be endless), and a map
of more than :data:`MAX_VERTICES` vertices is refused. Maps in longitude/latitude degrees are projected
to metres or refused (see :mod:`antnav.localization.lonlat`).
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

from antnav.inputs import InputFileError, read_text_file
from antnav.localization.lonlat import (
    CRS_CHOICES,
    CrsError,
    declared_crs,
    degrees_hint,
    looks_like_degrees,
    project_rings,
)

#: Angle (radians) below which a vertex counts as collinear with its neighbours and is dropped.
COLLINEAR_TOLERANCE = 1e-9
#: Distance (metres) below which two consecutive vertices count as the same vertex.
DUPLICATE_TOLERANCE = 1e-9
#: Most vertices (outer ring and holes together) a map may have. Loading and validating 100,000 takes
#: about a second; the land navigation's shape matcher is what has to keep up with the map beyond that.
MAX_VERTICES = 100_000
#: Largest map file read (bytes): 100,000 vertices take about 4 MB of compact GeoJSON, 15 MB indented.
MAX_MAP_BYTES = 32 * 2**20
#: Largest coordinate (m) from the map frame's origin: 100,000 km is no place on Earth in any projected
#: CRS (a UTM northing is at most 10,000 km), so such numbers are garbage, not a field.
MAX_COORDINATE = 1e8
#: Property values of ``units`` that declare a map in metres or in degrees.
METRE_UNITS = frozenset({"m", "metre", "metres", "meter", "meters"})
DEGREE_UNITS = frozenset({"deg", "degree", "degrees"})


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
    #: How the file's coordinates were turned into metres (None: they were metres), kept with the map
    #: and written into its GeoJSON so that a log records where the field is on Earth.
    projection: dict[str, Any] | None = field(default=None, compare=False)
    polygon: Polygon = field(init=False, compare=False, repr=False)
    #: Prepared tape strips by width (see :meth:`tape_strip`), built on first use.
    _strips: dict[float, Any] = field(init=False, compare=False, repr=False, default_factory=dict)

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
        holes = tuple(h.copy() for h in self.holes)
        return BoundaryMap(self.name, self.vertices.copy(), holes, self.geojson, self.projection)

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

    def tape_strip(self, width: float) -> Any:
        """The (prepared) area covered by a tape ``width`` metres wide centred on every ring.

        A point is on the tape iff it lies within width/2 of a ring: the rings buffered by width/2, a
        polygon with holes whose prepared point-in-polygon test costs O(log n) per point like
        :meth:`contains` (an indexed test, so the cost grows with the boundary, not with its square).
        Round joins (8 segments per quarter circle) are within 0.1 mm of the true disc at 5 cm width.
        """
        strip = self._strips.get(width)
        if strip is None:
            strip = self.polygon.boundary.buffer(0.5 * width, quad_segs=8)
            shapely.prepare(strip)
            self._strips[width] = strip
        return strip

    def on_tape(self, points: ArrayLike, width: float) -> NDArray[np.bool_]:
        """Vectorised "is this point within width/2 of the boundary (a ring)" for points of shape (..., 2)."""
        p = np.asarray(points, dtype=float)
        return shapely.contains_xy(self.tape_strip(width), p[..., 0], p[..., 1])

    def reads_floor(self, points: ArrayLike, tape_width: float = 0.0) -> NDArray[np.bool_]:
        """The noise-free binary reading at points (..., 2) (localization.marking's convention): True over
        the floor surface. ``tape_width`` 0 (a region boundary): over the field; > 0: off the tape."""
        if tape_width > 0.0:
            return ~self.on_tape(points, tape_width)
        return self.contains(points)

    def to_geojson(self) -> dict[str, Any]:
        """The normalised map as a GeoJSON FeatureCollection (what antnav serves and records)."""
        rings = [self.vertices, *self.holes]
        coords = [[[float(x), float(y)] for x, y in np.vstack([r, r[:1]])] for r in rings]
        properties: dict[str, Any] = {"name": self.name, "units": "m", "frame": "map"}
        if self.projection is not None:
            properties["projection"] = self.projection
        return {
            "type": "FeatureCollection",
            "features": [
                {
                    "type": "Feature",
                    "properties": properties,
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


def _ring_array(raw: Any, what: str) -> NDArray[np.float64]:
    """One ring's coordinates as an (n, 2) array of finite numbers (a third coordinate, altitude, is dropped)."""
    try:
        ring = np.asarray(raw, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise MapError(f"{what}: coordinates are not numbers ({reason}); write each vertex as [x, y]") from None
    if ring.ndim != 2 or ring.shape[0] == 0 or ring.shape[1] < 2:
        raise MapError(f"{what}: expected a list of [x, y] vertices, got an array of shape {ring.shape}")
    ring = ring[:, :2]
    if not np.all(np.isfinite(ring)):
        bad = int(np.argwhere(~np.isfinite(ring))[0, 0])
        raise MapError(f"{what}: vertex {bad} has a non-finite coordinate {ring[bad].tolist()}; use finite numbers")
    return ring


def _clean_ring(ring: NDArray[np.float64], what: str, ccw: bool) -> NDArray[np.float64]:
    """Drop closure, duplicate and collinear vertices of a ring in metres, check it is simple, fix orientation."""
    if np.abs(ring).max() > MAX_COORDINATE:
        bad = int(np.argwhere(np.abs(ring) > MAX_COORDINATE)[0, 0])
        raise MapError(
            f"{what}: vertex {bad} {ring[bad].tolist()} lies more than {MAX_COORDINATE:.0e} m from the origin; "
            "give the field in metres of a local or projected frame"
        )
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


_FIELD_TYPES = ("Polygon", "MultiPolygon")


def _geometry_rings(geom: Any, where: str) -> list[Any]:
    """The rings of a Polygon or single-polygon MultiPolygon geometry object."""
    if not isinstance(geom, dict):
        raise MapError(f"{where} has no geometry object; give it a Polygon geometry")
    kind = geom.get("type")
    coords = geom.get("coordinates")
    if kind == "Polygon":
        if not isinstance(coords, list) or not coords:
            raise MapError("the Polygon has no coordinates; give it an outer ring of [x, y] vertices")
        return coords
    if kind == "MultiPolygon":
        if not isinstance(coords, list) or len(coords) != 1:
            count = len(coords) if isinstance(coords, list) else 0
            raise MapError(f"the MultiPolygon holds {count} polygons; antnav needs exactly one field")
        if not isinstance(coords[0], list) or not coords[0]:
            raise MapError("the MultiPolygon's polygon has no coordinates; give it an outer ring of [x, y] vertices")
        return coords[0]
    shown = kind if isinstance(kind, str) else type(kind).__name__
    raise MapError(f"GeoJSON type {shown!r} is not a field; use a Polygon")


def _feature(feature: dict[str, Any], where: str) -> tuple[list[Any], dict[str, Any]]:
    props = feature.get("properties")
    if props is None:
        props = {}
    if not isinstance(props, dict):
        raise MapError(f"{where}'s 'properties' is a {type(props).__name__}; it must be an object (or null)")
    return _geometry_rings(feature.get("geometry"), where), props


def _extract_polygon(doc: Any) -> tuple[list[Any], dict[str, Any]]:
    """Find the single polygon in a GeoJSON document; return its rings and the feature properties."""
    if not isinstance(doc, dict) or not isinstance(doc.get("type"), str):
        raise MapError("not a GeoJSON object (no 'type'); expected a Polygon, Feature or FeatureCollection")
    kind = doc["type"]
    if kind == "FeatureCollection":
        features = doc.get("features")
        if not isinstance(features, list):
            raise MapError("the FeatureCollection's 'features' is not a list; make it a list of Feature objects")
        polys = [
            f
            for f in features
            if isinstance(f, dict) and isinstance(f.get("geometry"), dict) and f["geometry"].get("type") in _FIELD_TYPES
        ]
        if not polys:
            raise MapError("the FeatureCollection holds no Polygon feature; add one Polygon for the field")
        if len(polys) > 1:
            raise MapError(
                f"the FeatureCollection holds {len(polys)} polygons; antnav needs exactly one field "
                "(put flower beds and trees in as holes of that polygon)"
            )
        return _feature(polys[0], "the Polygon feature")
    if kind == "Feature":
        return _feature(doc, "the Feature")
    return _geometry_rings(doc, "the document"), {}


def _in_metres(
    doc: Any, rings: list[NDArray[np.float64]], props: dict[str, Any], crs: str, what: str
) -> tuple[list[NDArray[np.float64]], dict[str, Any] | None]:
    """The rings in metres and the projection applied (None: none), following ``crs`` (see lonlat)."""
    if crs not in CRS_CHOICES:
        raise MapError(f"unknown map CRS {crs!r}; choose one of {', '.join(CRS_CHOICES)}")
    units = props.get("units")
    units = units.strip().lower() if isinstance(units, str) else None
    declared = declared_crs(doc)
    if declared == "web-mercator" and crs != "metres":
        raise MapError(
            f"{what} is in Web Mercator (EPSG:3857), whose units are not ground metres; export it in WGS84 "
            "longitude/latitude (EPSG:4326) or in the UTM zone of the field"
        )
    if crs == "auto":
        if declared == "wgs84" or units in DEGREE_UNITS:
            crs = "wgs84"
        elif units not in METRE_UNITS and looks_like_degrees(rings):
            raise MapError(
                f"{what} looks like longitude/latitude degrees (all coordinates within +-180/+-90, "
                f"{degrees_hint(rings)}): pass --map-crs wgs84 to project it to metres, or --map-crs metres "
                '(or the property "units": "m") if it really is in metres'
            )
    if crs == "wgs84":
        try:
            return project_rings(rings, what)
        except CrsError as exc:
            raise MapError(str(exc)) from None
    recorded = props.get("projection")  # a map projected earlier, read back from a log or a viewer
    return rings, recorded if isinstance(recorded, dict) else None


def map_from_geojson(doc: Any, name: str = "map", crs: str = "auto") -> BoundaryMap:
    """Build and validate a :class:`BoundaryMap` from a parsed GeoJSON document.

    ``crs`` says how to read the coordinates: ``auto`` (metres, or degrees when the document declares a
    geographic CRS; degrees it does not declare are refused), ``wgs84`` (longitude/latitude degrees,
    projected to metres) or ``metres``.
    """
    raw_rings, props = _extract_polygon(doc)
    if isinstance(props.get("name"), str) and props["name"]:
        name = props["name"]
    what = f"map {name!r}"
    if not all(isinstance(r, list) for r in raw_rings):
        raise MapError(f"{what}: every ring must be a list of [x, y] vertices")
    vertices = sum(len(r) - (len(r) > 1 and r[0] == r[-1]) for r in raw_rings)  # a closing vertex is no vertex
    if vertices > MAX_VERTICES:
        raise MapError(
            f"{what} has {vertices} vertices; antnav handles at most {MAX_VERTICES}: simplify the boundary "
            "(e.g. shapely's simplify or QGIS's Simplify with a tolerance of a few centimetres)"
        )
    whats = [f"{what}: outer ring", *(f"{what}: hole {i}" for i in range(1, len(raw_rings)))]
    rings = [_ring_array(r, w) for r, w in zip(raw_rings, whats, strict=True)]
    rings, projection = _in_metres(doc, rings, props, crs, what)
    outer = _clean_ring(rings[0], whats[0], ccw=True)
    holes = tuple(_clean_ring(r, w, ccw=False) for r, w in zip(rings[1:], whats[1:], strict=True))
    poly = Polygon(outer, list(holes))
    if not poly.is_valid:
        reason = explain_validity(poly)
        raise MapError(
            f"{what} is not a simple polygon ({reason}); edges must not cross and holes must lie "
            "inside the field without touching each other"
        )
    return BoundaryMap(name=name, vertices=outer, holes=holes, geojson=doc, projection=projection)


def map_from_text(text: str, name: str = "map", crs: str = "auto") -> BoundaryMap:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MapError(f"map {name!r} is not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise MapError(f"map {name!r} is not usable JSON ({str(exc).splitlines()[0]})") from None
    except RecursionError:
        raise MapError(f"map {name!r} nests its JSON too deeply to be GeoJSON") from None
    return map_from_geojson(doc, name=name, crs=crs)


def shipped_maps() -> dict[str, str]:
    """Names of the maps that ship with antnav, with their descriptions."""
    out: dict[str, str] = {}
    for entry in sorted(resources.files("antnav.localization.maps").iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".geojson"):
            doc = json.loads(entry.read_text())
            props = (doc.get("features") or [{}])[0].get("properties") or {}
            out[entry.name.removesuffix(".geojson")] = str(props.get("description", ""))
    return out


#: ``family:garden-3`` names a map of the generated family (antnav.localization.maps.family).
FAMILY_PREFIX = "family:"


def load_map(spec: str | Path, crs: str = "auto") -> BoundaryMap:
    """Load a shipped map by name (``paper-map-1``), a family member (``family:garden-3``) or any GeoJSON
    file by path (``crs``: see map_from_geojson)."""
    spec_str = str(spec)
    if spec_str.startswith(FAMILY_PREFIX):
        # Imported here: generating the family needs more than loading a file, and most runs never ask.
        from antnav.localization.maps.family import family_map

        return family_map(spec_str)
    shipped = shipped_maps()
    if spec_str in shipped:
        text = (resources.files("antnav.localization.maps") / f"{spec_str}.geojson").read_text()
        return map_from_text(text, name=spec_str, crs=crs)
    path = Path(spec_str).expanduser()
    if not path.exists():
        names = ", ".join(shipped)
        raise MapError(
            f"no map named {spec_str!r} and no such file; shipped maps: {names} (or give a GeoJSON path, "
            "or family:KIND-SEED from antnav maps --family)"
        )
    try:
        text = read_text_file(path, MAX_MAP_BYTES, "map file", "a GeoJSON file")
    except InputFileError as exc:
        raise MapError(str(exc)) from None
    return map_from_text(text, name=path.stem, crs=crs)


def polygon_turning_angles(vertices: NDArray[np.float64]) -> NDArray[np.float64]:
    """Signed exterior angle at each vertex (turn from the incoming to the outgoing edge), radians."""
    incoming = vertices - np.roll(vertices, 1, axis=0)
    outgoing = np.roll(vertices, -1, axis=0) - vertices
    cross = incoming[:, 0] * outgoing[:, 1] - incoming[:, 1] * outgoing[:, 0]
    return np.arctan2(cross, (incoming * outgoing).sum(axis=1))
