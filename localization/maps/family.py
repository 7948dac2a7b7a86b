"""A family of boundary maps generated from seeds: the kinds of field users bring, for tests and benches.

Every member is a pure function of its kind, its seed and a few size parameters, and is valid by
construction (a simple outer ring, holes strictly inside it and apart from each other): gardens with
flower beds, combs and arcades whose teeth are narrower than the wall follower's turn, apartment-like
floor plans, notched and U shapes, smooth curved lawns with thousands of vertices, big fields and
rotationally symmetric shapes that no binary-sensor method can disambiguate.

A member is named ``KIND-SEED`` (``garden-3``), optionally with size parameters after a colon
(``curved-1:vertices=100000``); ``load_map("family:garden-3")`` and so every ``--map`` accepts that name.
Coordinates are metres in the ``map`` frame with the lower-left corner of the bounding box at the origin.

Each kind draws its size parameters first and then its outline and holes from separate random streams,
so overriding one parameter (``garden-3:beds=0``) does not reshuffle what the others draw.
"""

from __future__ import annotations

import math
import re
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import Polygon

from antnav.localization.boundary_map import (
    COLLINEAR_TOLERANCE,
    FAMILY_PREFIX,
    BoundaryMap,
    MapError,
    map_from_geojson,
    polygon_turning_angles,
)
from antnav.localization.geometry import rotation

#: The wall follower turns at up to 0.6 rad/s at 0.3 m/s: a circle of 0.5 m radius, 1 m across.
TURN_DIAMETER = 1.0
#: Curved boundaries bend no tighter than this radius (m): smooth lawns and hedges, no corners.
MIN_BEND_RADIUS = 1.0
#: Vertex counts of the ``curved`` members by seed (seed % 5), unless a ``vertices`` parameter is given.
CURVED_VERTEX_COUNTS = (200, 5000, 1000, 2400, 500)
#: Outlines of the ``curved`` members by seed (seed % 3).
CURVED_SHAPES = ("pond", "round lawn", "kidney")
#: Shapes of the ``symmetric`` members by seed (seed % 6) with their rotational symmetry order.
SYMMETRIC_SHAPES = (
    ("rectangle", 2),
    ("square", 4),
    ("regular hexagon", 6),
    ("plus sign", 4),
    ("Z shape", 2),
    ("truncated triangle", 3),
)
#: Flower beds "well inside" keep this far from the outer boundary (m) ...
BED_CLEARANCE = 2.0
#: ... and this far from each other (m): the robot passes between them.
BED_SPACING = 1.5

Points = NDArray[np.float64]


class FamilyError(MapError):
    """A family name or parameter that does not exist; the message lists what does."""


# -- members -------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Shape:
    """What a kind's generator returns: rings in metres, a description and the symmetry order."""

    outer: Points
    holes: tuple[Points, ...] = ()
    description: str = ""
    #: k when rotating by 2 pi / k about the centroid maps the field onto itself (1: no symmetry).
    symmetry_order: int = 1


@dataclass(frozen=True)
class Param:
    """A size parameter of a kind, settable in a member's name (``garden-3:beds=2``)."""

    name: str
    type: type
    low: float
    high: float

    def coerce(self, value: str | int | float, member: str) -> int | float:
        """The value (text from a name, or a number) as this parameter's type, checked against its range."""
        try:
            number = self.type(value)
            if self.type is int and number != float(value):
                raise ValueError
        except ValueError:
            what = "an integer" if self.type is int else "a number"
            raise FamilyError(f"family map {member!r}: {self.name}={value!r} is not {what}") from None
        if not self.low <= number <= self.high:
            raise FamilyError(
                f"family map {member!r}: {self.name}={value} is out of range; give {self.low:g} to {self.high:g}"
            )
        return number


@dataclass(frozen=True)
class Kind:
    """A kind of map: its generator (seed, **params) -> Shape, documented there, and its size parameters."""

    name: str
    build: Callable[..., Shape]
    params: tuple[Param, ...] = ()


@dataclass(frozen=True)
class FamilyMember:
    """One generated map with the metadata the benches and ``antnav maps --family`` report."""

    name: str
    kind: str
    seed: int
    params: tuple[tuple[str, int | float], ...]
    boundary: BoundaryMap = field(repr=False)
    description: str
    symmetry_order: int

    @property
    def symmetric(self) -> bool:
        return self.symmetry_order > 1

    @property
    def vertices(self) -> int:
        """Vertices of all rings (outer ring and holes)."""
        return len(self.boundary.vertices) + sum(len(h) for h in self.boundary.holes)

    def metadata(self) -> dict[str, Any]:
        """The family's facts about this member (GeoJSON properties, bench rows, ``--json`` listings)."""
        return {
            "name": self.name,
            "kind": self.kind,
            "seed": self.seed,
            "params": dict(self.params),
            "description": self.description,
            "circumference": self.boundary.circumference,
            "vertices": self.vertices,
            "outer_vertices": len(self.boundary.vertices),
            "holes": len(self.boundary.holes),
            "symmetric": self.symmetric,
            "symmetry_order": self.symmetry_order,
        }

    def geojson(self) -> dict[str, Any]:
        """The member as a GeoJSON FeatureCollection with its family metadata in the properties."""
        doc = self.boundary.to_geojson()
        props = doc["features"][0]["properties"]
        props["description"] = self.summary()
        props["family"] = {k: v for k, v in self.metadata().items() if k not in ("name", "description")}
        return doc

    def summary(self) -> str:
        """One line: what it is, circumference, vertices, holes, symmetry."""
        symmetry = f"symmetric (order {self.symmetry_order})" if self.symmetric else "no rotational symmetry"
        holes = len(self.boundary.holes)
        return (
            f"{self.description}; circumference {self.boundary.circumference:.1f} m, {self.vertices} vertices, "
            f"{holes} hole{'s' if holes != 1 else ''}, {symmetry}"
        )


def member_name(kind: str, seed: int, params: dict[str, int | float] | None = None) -> str:
    """The stable name of a member: ``KIND-SEED`` plus ``:key=value,...`` (sorted) for given parameters."""
    base = f"{kind}-{seed}"
    if not params:
        return base
    return base + ":" + ",".join(f"{k}={params[k]!r}" for k in sorted(params))


_NAME = re.compile(r"^(?P<kind>[a-z_]+)-(?P<seed>\d+)(?::(?P<params>.*))?$")


def parse_name(name: str) -> tuple[str, int, dict[str, int | float]]:
    """(kind, seed, parameters) of a member name; :class:`FamilyError` names what is wrong."""
    name = name.removeprefix(FAMILY_PREFIX)
    match = _NAME.match(name)
    kinds = ", ".join(KINDS)
    if match is None:
        raise FamilyError(f"family map {name!r}: names are KIND-SEED[:PARAM=VALUE,...] (e.g. garden-3); kinds: {kinds}")
    kind = match["kind"]
    if kind not in KINDS:
        raise FamilyError(f"family map {name!r}: no kind {kind!r}; kinds: {kinds} (see antnav maps --family)")
    params: dict[str, str] = {}
    for item in filter(None, (match["params"] or "").split(",")):
        key, sep, value = item.partition("=")
        if not sep:
            raise FamilyError(f"family map {name!r}: {item!r} is not PARAM=VALUE")
        params[key] = value
    return kind, int(match["seed"]), _checked_params(kind, params, name)


def _checked_params(kind: str, params: dict[str, Any], member: str) -> dict[str, int | float]:
    """The parameters of a kind, each known and of its type and range."""
    by_name = {p.name: p for p in KINDS[kind].params}
    unknown = sorted(set(params) - set(by_name))
    if unknown:
        takes = ", ".join(by_name) or "no parameters"
        raise FamilyError(f"family map {member!r}: {unknown[0]!r} is not a parameter of {kind} (it takes {takes})")
    return {key: by_name[key].coerce(value, member) for key, value in params.items()}


def generate(kind: str, seed: int, **params: int | float) -> FamilyMember:
    """The member (kind, seed, params), validated by :func:`map_from_geojson` like any user's map."""
    if kind not in KINDS:
        raise FamilyError(f"no family kind {kind!r}; kinds: {', '.join(KINDS)}")
    if seed < 0:
        raise FamilyError(f"family seeds are non-negative integers, not {seed}")
    params = _checked_params(kind, params, f"{kind}-{seed}")
    name = member_name(kind, seed, params)
    shape = KINDS[kind].build(seed, **params)
    offset = shape.outer.min(axis=0)  # the bounding box's lower-left corner at the map origin
    rings = [shape.outer - offset, *(h - offset for h in shape.holes)]
    doc = {
        "type": "Polygon",
        "coordinates": [[[float(x), float(y)] for x, y in np.vstack([r, r[:1]])] for r in rings],
    }
    boundary = map_from_geojson(doc, name=name)
    return FamilyMember(
        name, kind, seed, tuple(sorted(params.items())), boundary, shape.description, shape.symmetry_order
    )


def member(name: str) -> FamilyMember:
    """The member of that name (with or without the ``family:`` prefix)."""
    kind, seed, params = parse_name(name)
    return generate(kind, seed, **params)


def family_map(name: str) -> BoundaryMap:
    """The :class:`BoundaryMap` of a member name (what ``--map family:NAME`` loads)."""
    return member(name).boundary


def kinds_from_text(text: str | None) -> list[str]:
    """A comma-separated list of kinds (all kinds for None or empty), validated."""
    names = [k.strip() for k in (text or "").split(",") if k.strip()] or list(KINDS)
    bad = [k for k in names if k not in KINDS]
    if bad:
        raise FamilyError(f"no family kind {', '.join(bad)!s}; kinds: {', '.join(KINDS)}")
    return names


def family(kinds: Iterable[str] | None = None, per_kind: int = 3) -> list[FamilyMember]:
    """The default members: seeds 0 .. per_kind - 1 of every kind (all kinds by default), in kind order."""
    return [generate(kind, seed) for kind in (kinds or KINDS) for seed in range(per_kind)]


# -- random streams and geometry helpers -----------------------------------------------------------------------


def _streams(kind: str, seed: int, count: int) -> list[np.random.Generator]:
    """Independent generators for (kind, seed): parameters first, then outline, holes, ..."""
    sequence = np.random.SeedSequence([zlib.crc32(kind.encode()), seed])
    return [np.random.default_rng(s) for s in sequence.spawn(count)]


def _rotated(points: Points, angle: float, centre: Sequence[float] = (0.0, 0.0)) -> Points:
    c = np.asarray(centre, dtype=float)
    return (points - c) @ rotation(angle).T + c


def _ring(polygon: Polygon) -> Points:
    """The exterior of a shapely polygon without its closing vertex."""
    return np.asarray(polygon.exterior.coords, dtype=float)[:-1]


def _ellipse(centre: Points, a: float, b: float, angle: float, n: int) -> Points:
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return _rotated(np.column_stack([a * np.cos(t), b * np.sin(t)]), angle) + centre


def _star_polygon(rng: np.random.Generator, corners: int, radius: float) -> Points:
    """An irregular polygon, star-shaped about the origin (so simple), with distinct corners.

    Angles are spread with jitter, radii between 0.6 and 1 times ``radius``; drawn again until every corner
    turns by at least 0.2 rad (a corner the robot can notice), none is sharper than 50 degrees inside and
    every edge is at least a metre long.
    """
    for _ in range(10_000):
        gaps = rng.uniform(0.6, 1.4, corners)
        angles = np.cumsum(gaps / gaps.sum()) * 2.0 * math.pi + rng.uniform(0, 2.0 * math.pi)
        radii = radius * rng.uniform(0.6, 1.0, corners)
        ring = np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])
        turns = np.abs(polygon_turning_angles(ring))
        edges = np.hypot(*(np.roll(ring, -1, axis=0) - ring).T)
        if turns.min() >= 0.2 and turns.max() <= math.radians(130) and edges.min() >= 1.0:
            return ring
    raise AssertionError(f"no {corners}-corner polygon of radius {radius} found")  # sizes are chosen so it is


def _bed_outline(rng: np.random.Generator, size: float) -> Points:
    """A flower bed centred on the origin: an ellipse or a small irregular polygon, about ``size`` across."""
    if rng.uniform() < 0.5:
        a = size * rng.uniform(0.5, 0.7)
        return _ellipse(np.zeros(2), a, a * rng.uniform(0.5, 1.0), rng.uniform(0, math.pi), 32)
    corners = int(rng.integers(5, 8))
    gaps = rng.uniform(0.7, 1.3, corners)
    angles = np.cumsum(gaps / gaps.sum()) * 2.0 * math.pi
    radii = 0.5 * size * rng.uniform(0.7, 1.0, corners)
    return np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])


def _place_beds(
    rng: np.random.Generator, field: Polygon, count: int, size: float, placed: Sequence[Points] = ()
) -> list[Points]:
    """``count`` beds at least BED_CLEARANCE inside ``field`` and BED_SPACING from each other and ``placed``.

    Centres are drawn uniformly from the region where a bed fits (an inward buffer of the field minus
    outward buffers of the beds already there); a bed that finds no room is drawn again smaller.
    """
    beds = list(placed)
    for _ in range(count):
        outline = _bed_outline(rng, size)
        for _ in range(12):
            extent = float(np.hypot(*outline.T).max())
            room = field.buffer(-(BED_CLEARANCE + extent))
            for bed in beds:
                room = room.difference(Polygon(bed).buffer(BED_SPACING + extent))
            if not room.is_empty:
                x0, y0, x1, y1 = room.bounds
                candidates = rng.uniform([x0, y0], [x1, y1], size=(512, 2))
                inside = shapely.contains_xy(room, candidates[:, 0], candidates[:, 1])
                if inside.any():
                    beds.append(outline + candidates[np.argmax(inside)])
                    break
            outline = outline * 0.85
        else:
            raise AssertionError("no room for a flower bed")  # garden sizes grow with the bed count
    return beds[len(placed) :]


def _smooth_closed(curve: Callable[[Points], Points], vertices: int, what: str) -> Points:
    """``vertices`` points on the closed curve t -> curve(t), t in [0, 2 pi), at (almost) equal arc length.

    Points lie exactly on the curve (arc length is inverted on a dense sampling, then the curve is
    evaluated at the parameters found). A vertex on an inflection would turn by almost nothing and the map
    loader would drop it as collinear, so between consecutive inflections the vertices are spread evenly
    with each inflection half a spacing from its nearest vertices (where they turn most).
    """
    dense = max(8 * vertices, 8192)
    t = np.linspace(0.0, 2.0 * math.pi, dense + 1)
    xy = curve(t)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    d1 = np.gradient(xy, axis=0)
    d2 = np.gradient(d1, axis=0)
    bend = np.sign(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])[:-1]
    flips = np.flatnonzero(bend != np.roll(bend, 1))
    if len(flips) < 2:  # convex: one stretch around the whole curve
        targets = np.arange(vertices) * s[-1] / vertices
    else:
        starts = s[flips]
        lengths = np.diff(np.append(starts, starts[0] + s[-1]))
        share = lengths / s[-1] * vertices  # vertices per stretch, rounded by largest remainder
        counts = np.floor(share).astype(int)
        counts[np.argsort(counts - share)[: vertices - counts.sum()]] += 1
        targets = (
            np.concatenate(
                [
                    start + (np.arange(k) + 0.5) * length / k
                    for start, length, k in zip(starts, lengths, counts, strict=True)
                ]
            )
            % s[-1]
        )
    ring = curve(np.interp(np.sort(targets), s, t))
    if np.abs(polygon_turning_angles(ring)).min() < 2.0 * COLLINEAR_TOLERANCE:
        raise AssertionError(f"{what}: too many vertices for the curve to turn at every one")
    return ring


def _bend_radius(curve: Callable[[Points], Points]) -> float:
    """Smallest radius of curvature of a closed curve (finite differences on a fine sampling)."""
    t = np.linspace(0.0, 2.0 * math.pi, 20_001)[:-1]
    xy = curve(t)
    d1 = (np.roll(xy, -1, axis=0) - np.roll(xy, 1, axis=0)) / 2.0
    d2 = np.roll(xy, -1, axis=0) - 2.0 * xy + np.roll(xy, 1, axis=0)
    kappa = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.hypot(*d1.T) ** 3
    return float(1.0 / kappa.max())


def _gentle(make: Callable[[float], Callable[[Points], Points]]) -> Callable[[Points], Points]:
    """The curve make(amplitude) with the largest amplitude <= 1 that bends no tighter than MIN_BEND_RADIUS."""
    amplitude = 1.0
    while _bend_radius(make(amplitude)) < MIN_BEND_RADIUS:
        amplitude *= 0.8
    return make(amplitude)


def _harmonics(rng: np.random.Generator, orders: Sequence[int], low: float, high: float) -> Callable[[Points], Points]:
    """A smooth periodic perturbation sum_k c_k cos(k t + phi_k)."""
    coefficients = rng.uniform(low, high, len(orders))
    phases = rng.uniform(0.0, 2.0 * math.pi, len(orders))
    k = np.asarray(orders, dtype=float)

    def perturbation(t: Points) -> Points:
        return (coefficients[:, None] * np.cos(k[:, None] * t[None, :] + phases[:, None])).sum(axis=0)

    return perturbation


# -- the kinds -----------------------------------------------------------------------------------------------


def garden(seed: int, *, corners: int | None = None, beds: int | None = None, size: float | None = None) -> Shape:
    """An irregular polygon of 6-14 corners with 0-3 flower beds (ellipses or polygons) well inside."""
    p, outline, planting = _streams("garden", seed, 3)
    drawn = (int(p.integers(6, 15)), int(p.integers(0, 4)), float(p.uniform(1.4, 2.2)))
    corners = drawn[0] if corners is None else corners
    beds = drawn[1] if beds is None else beds
    size = drawn[2] if size is None else size
    radius = float(p.uniform(6.0, 10.0)) + 1.5 * beds + size
    outer = _star_polygon(outline, corners, radius)
    holes = _place_beds(planting, Polygon(outer), beds, size)
    return Shape(outer, tuple(holes), f"garden: {corners}-corner polygon with {beds} flower bed{'s' * (beds != 1)}")


def garden_edge(seed: int, *, corners: int | None = None, gap: float | None = None, beds: int | None = None) -> Shape:
    """A garden with a flower bed 1-2 m from the outer boundary (the robot may meet the bed first)."""
    p, outline, planting, edge_choice = _streams("garden_edge", seed, 4)
    drawn = (int(p.integers(6, 13)), float(p.uniform(1.0, 2.0)), int(p.integers(0, 2)))
    corners = drawn[0] if corners is None else corners
    gap = drawn[1] if gap is None else gap
    beds = drawn[2] if beds is None else beds
    outer = _star_polygon(outline, corners, float(p.uniform(8.0, 11.0)) + 1.5 * beds)
    field_polygon = Polygon(outer)
    a = float(edge_choice.uniform(0.8, 1.2))  # semi-axis along the edge
    b = float(edge_choice.uniform(0.5, 0.8))  # semi-axis towards the field
    bed = _bed_near_edge(outer, edge_choice, gap, a, b)
    holes = [bed, *_place_beds(planting, field_polygon, beds, 1.6, placed=[bed])]
    return Shape(
        outer,
        tuple(holes),
        f"garden_edge: {corners}-corner polygon, a flower bed {gap:.1f} m from the boundary"
        + (f" and {beds} more" if beds else ""),
    )


def _bed_near_edge(outer: Points, edge_choice: np.random.Generator, gap: float, a: float, b: float) -> Points:
    """An elliptic bed with semi-axes ``a`` along an edge and ``b`` towards the field, ``gap`` from that edge
    and from no other part of the boundary closer. Between concave corners of a many-cornered outline no
    edge may have room for the drawn bed: then it is made shorter along the edge (garden_edge seed 22, 12
    corners: no edge took a 2.3 m bed)."""
    field_polygon = Polygon(outer)
    ring = field_polygon.exterior
    edges = np.roll(outer, -1, axis=0) - outer
    lengths = np.hypot(*edges.T)
    for along in (a, 0.75 * a, 0.5 * a):
        for i in edge_choice.permutation(np.flatnonzero(lengths >= 2.0 * along + 2.0)):
            direction = edges[i] / lengths[i]
            inward = np.array([-direction[1], direction[0]])  # the field is on the left of a CCW ring
            foot = outer[i] + edges[i] * edge_choice.uniform(0.35, 0.65)
            bed = _ellipse(foot + inward * (gap + b), along, b, math.atan2(direction[1], direction[0]), 32)
            bed_polygon = Polygon(bed)
            # The gap must be the one to this edge: no other part of the boundary may come closer.
            if field_polygon.contains(bed_polygon) and ring.distance(bed_polygon) >= gap - 1e-9:
                return bed
    raise AssertionError("no edge for a bed near the boundary")  # none in garden_edge seeds 0-4999


def _comb_layout(p: np.random.Generator, teeth: int) -> tuple[Points, Points, Points, float, float]:
    """Teeth widths (one narrower than the follower's turn), gaps, lengths, base depth and end margin."""
    widths = p.uniform(0.6, 2.2, teeth)
    widths[p.integers(teeth)] = p.uniform(0.5, 0.9 * TURN_DIAMETER)
    gaps = p.uniform(0.7, 2.2, teeth - 1)
    lengths = p.uniform(1.5, 4.0, teeth)
    return widths, gaps, lengths, float(p.uniform(3.0, 5.0)), float(p.uniform(1.0, 2.0))


def _comb_outline(
    widths: Points, gaps: Points, lengths: Points, depth: float, margin: float, arc_vertices: int = 0
) -> Points:
    """The comb's outer ring, counter-clockwise: the base from (0, 0), then the teeth from right to left.

    With ``arc_vertices`` the teeth end in semicircles and the gaps between them in inverted semicircles
    (an arcade): tangent-continuous, so the top of the field has no corner at all.
    """
    width = 2.0 * margin + widths.sum() + gaps.sum()
    points = [np.array([0.0, 0.0]), np.array([width, 0.0]), np.array([width, depth])]
    right = width - margin
    arc = np.linspace(0.0, math.pi, arc_vertices + 2)[1:-1]
    for k in range(len(widths)):
        left = right - widths[k]
        top = depth + lengths[k]
        points += [np.array([right, depth]), np.array([right, top])]
        if arc_vertices:
            r = widths[k] / 2.0
            points += list(np.column_stack([left + r + r * np.cos(arc), top + r * np.sin(arc)]))
        points.append(np.array([left, top]))
        if k < len(gaps):
            points.append(np.array([left, depth]))
            if arc_vertices:
                r = gaps[k] / 2.0
                points += list(np.column_stack([left - r + r * np.cos(arc), depth - r * np.sin(arc)]))
            right = left - gaps[k]
    points += [np.array([right - widths[-1], depth]), np.array([0.0, depth])]
    # Consecutive duplicates (a gap's own corners with arcs) are dropped by the map loader.
    return np.array(points)


def comb(seed: int, *, teeth: int | None = None) -> Shape:
    """A rectangle with 3-7 teeth of 0.5-2.2 m (at least one narrower than the follower's 1 m turn)."""
    p = _streams("comb", seed, 1)[0]
    drawn = int(p.integers(3, 8))
    teeth = drawn if teeth is None else teeth
    widths, gaps, lengths, depth, margin = _comb_layout(p, teeth)
    narrow = int((widths < TURN_DIAMETER).sum())
    return Shape(
        _comb_outline(widths, gaps, lengths, depth, margin),
        description=f"comb: {teeth} teeth, {narrow} narrower than the follower's {TURN_DIAMETER:g} m turn",
    )


def arches(seed: int, *, teeth: int | None = None, arc_vertices: int | None = None) -> Shape:
    """A comb whose teeth end in semicircles and whose gaps end in arches: no corner along the teeth."""
    p = _streams("arches", seed, 1)[0]
    drawn = (int(p.integers(3, 7)), int(p.integers(8, 17)))
    teeth = drawn[0] if teeth is None else teeth
    arc_vertices = drawn[1] if arc_vertices is None else arc_vertices
    widths, gaps, lengths, depth, margin = _comb_layout(p, teeth)
    depth = max(depth, gaps.max() / 2.0 + 2.0)
    return Shape(
        _comb_outline(widths, gaps, lengths, depth, margin, arc_vertices),
        description=f"arches: comb of {teeth} round-tipped teeth with arched gaps ({arc_vertices} vertices per arc)",
    )


def _box(x0: float, y0: float, x1: float, y1: float) -> Polygon:
    return shapely.box(min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1))


def corridor(seed: int, *, rooms: int | None = None) -> Shape:
    """An apartment: rooms on both sides of a 1.0-1.5 m corridor through 0.8-1.0 m doors, a living room at
    one end (open to the corridor over its full width), walls 0.2-0.3 m thick between the rooms.

    Rooms touch only the corridor (through their doors), so the floor is one simple polygon without holes.
    """
    p, layout = _streams("corridor", seed, 2)
    drawn = int(p.integers(3, 7))
    rooms = drawn if rooms is None else rooms
    hall = float(p.uniform(1.0, 1.5))
    wall = float(p.uniform(0.2, 0.3))
    door = float(p.uniform(0.8, 1.0))
    above = int(layout.integers(1, rooms)) if rooms > 1 else 1
    parts = []
    row_ends = []
    for side, count in ((1, above), (-1, rooms - above)):
        x = 0.0
        near = hall + wall if side > 0 else -wall  # the room wall along the corridor
        jamb = (hall, hall + wall) if side > 0 else (-wall, 0.0)
        for _ in range(count):
            width, deep = float(layout.uniform(2.5, 4.5)), float(layout.uniform(2.5, 4.0))
            parts.append(_box(x, near, x + width, near + side * deep))
            d = float(layout.uniform(x + 0.2, x + width - 0.2 - door))
            parts.append(_box(d, jamb[0] - 0.05, d + door, jamb[1] + 0.05))  # the door through the wall
            x += width + wall
        row_ends.append(x - wall)
    living = float(layout.uniform(3.5, 5.5))
    parts.append(_box(-wall - living, -wall - layout.uniform(2.5, 4.0), -wall, hall + wall + layout.uniform(2.5, 4.0)))
    parts.append(_box(-wall - 0.5, 0.0, max(row_ends), hall))  # the corridor, reaching into the living room
    floor = shapely.union_all(parts)
    assert isinstance(floor, Polygon) and not floor.interiors  # rooms joined only through the corridor
    return Shape(
        _ring(shapely.set_precision(floor, 1e-6)),
        description=f"corridor: apartment of {rooms} rooms and a living room on a {hall:.1f} m corridor, "
        f"{door:.2f} m doors",
    )


def notched(seed: int, *, notches: int | None = None) -> Shape:
    """A rectangle with 0-6 rectangular notches cut into its sides, away from the corners.

    Notches are at most a quarter of the shorter side deep (those on opposite sides cannot meet) and keep
    that far plus half a metre from the corners (those on adjacent sides cannot meet either); a side takes
    as many as fit 1 m wide and 1 m apart.
    """
    p, layout = _streams("notched", seed, 2)
    drawn = int(p.integers(1, 5))
    notches = drawn if notches is None else notches
    width, height = float(p.uniform(9.0, 16.0)), float(p.uniform(7.0, 11.0))
    deepest = min(2.5, 0.25 * min(width, height))
    margin = deepest + 0.5
    corners = np.array([[0.0, 0.0], [width, 0.0], [width, height], [0.0, height]])
    usable = np.array([width, height, width, height]) - 2.0 * margin
    capacity = np.floor((usable + 1.0) / 2.0).astype(int)  # 1 m wide notches 1 m apart
    per_side = np.zeros(4, dtype=int)
    for _ in range(notches):
        room = np.where(per_side < capacity, usable, 0.0)
        per_side[layout.choice(4, p=room / room.sum())] += 1
    points = []
    for side in range(4):
        start, end = corners[side], corners[(side + 1) % 4]
        along = (end - start) / np.hypot(*(end - start))
        inward = np.array([-along[1], along[0]])
        count = int(per_side[side])
        widths = layout.uniform(1.0, 2.5, count)
        tight = usable[side] - (2 * count - 1)  # what is left for the widths beyond 1 m and the spaces
        if count and (widths - 1.0).sum() > tight:
            widths = 1.0 + (widths - 1.0) * tight / (widths - 1.0).sum()
        free = max(0.0, usable[side] - widths.sum() - 1.0 * max(count - 1, 0))
        spaces = np.diff(np.sort(np.concatenate([[0.0, free], layout.uniform(0.0, free, count)])))[:count]
        points.append(start)
        t = margin
        for w, space in zip(widths, spaces, strict=True):
            t += space
            d = float(layout.uniform(1.0, deepest))
            points += [start + t * along, start + t * along + d * inward]
            points += [start + (t + w) * along + d * inward, start + (t + w) * along]
            t += w + 1.0
    return Shape(
        np.array(points),
        description=f"notched: {width:.1f} x {height:.1f} m rectangle with {notches} notch{'es' * (notches != 1)}",
    )


def u_shape(seed: int) -> Shape:
    """A U: two arms of different widths and heights on a base, the opening 1.5-5 m wide."""
    p = _streams("u_shape", seed, 1)[0]
    left, right, gap, base = (float(v) for v in p.uniform([2.0, 2.0, 1.5, 2.0], [4.0, 4.0, 5.0, 4.0]))
    left_top, right_top = (base + float(v) for v in p.uniform(3.0, 8.0, 2))
    width = left + gap + right
    ring = np.array(
        [
            [0.0, 0.0],
            [width, 0.0],
            [width, right_top],
            [width - right, right_top],
            [width - right, base],
            [left, base],
            [left, left_top],
            [0.0, left_top],
        ]
    )
    return Shape(ring, description=f"u_shape: arms {left:.1f} and {right:.1f} m wide around a {gap:.1f} m opening")


def curved(seed: int, *, vertices: int | None = None) -> Shape:
    """A smooth lawn drawn with many vertices and no corner: a pond, a blobby round lawn or a kidney.

    The outline is star-shaped (a radius function of the angle, so simple) and bends no tighter than
    MIN_BEND_RADIUS; the vertices sit at equal arc length, so each turns by about its spacing over the
    local radius of curvature.
    """
    p, outline = _streams("curved", seed, 2)
    vertices = CURVED_VERTEX_COUNTS[seed % len(CURVED_VERTEX_COUNTS)] if vertices is None else vertices
    shape = CURVED_SHAPES[seed % len(CURVED_SHAPES)]
    scale = float(p.uniform(0.0, 1.0))
    if shape == "pond":
        a = 5.0 + 4.0 * scale
        b = a * float(outline.uniform(0.55, 0.8))
        bumps = _harmonics(outline, (2, 3, 4), 0.02, 0.07)

        def make(amplitude: float) -> Callable[[Points], Points]:
            return lambda t: np.column_stack([a * np.cos(t), b * np.sin(t)]) * (1.0 + amplitude * bumps(t))[:, None]

    else:
        radius = 4.0 + 4.0 * scale
        if shape == "round lawn":
            bumps = _harmonics(outline, (2, 3, 5), 0.03, 0.07)
        else:  # kidney: a smooth dent on one side (a von Mises bump subtracted from the radius)
            wobble = _harmonics(outline, (2,), 0.02, 0.05)
            depth, width, centre = (float(v) for v in outline.uniform([0.3, 1.5, 0.0], [0.4, 3.0, 2 * math.pi]))

            def bumps(t: Points) -> Points:
                return wobble(t) - depth * np.exp(width * (np.cos(t - centre) - 1.0))

        def make(amplitude: float) -> Callable[[Points], Points]:
            return lambda t: radius * np.column_stack([np.cos(t), np.sin(t)]) * (1.0 + amplitude * bumps(t))[:, None]

    ring = _smooth_closed(_gentle(make), vertices, f"curved-{seed}")
    return Shape(ring, description=f"curved: {shape} drawn with {vertices} vertices, no corner")


def wavy_hedge(seed: int, *, width: float = 40.0, depth: float = 25.0, wave_vertices: int | None = None) -> Shape:
    """A big field whose far side is a long hedge in waves (amplitude 0.5-1.2 m, wavelength 6-10 m)."""
    p, outline = _streams("wavy_hedge", seed, 2)
    drawn = int(p.integers(100, 200))
    wave_vertices = drawn if wave_vertices is None else wave_vertices
    amplitude, wavelength = (float(v) for v in outline.uniform([0.5, 6.0], [1.2, 10.0]))
    phase, second_phase = (float(v) for v in outline.uniform(0.0, 2.0 * math.pi, 2))
    second = 2.7 * wavelength  # a slow second wave: the hedge does not repeat every wavelength
    k1, k2 = 2.0 * math.pi / wavelength, 2.0 * math.pi / second
    # |y''| <= a1 k1^2 + a2 k2^2 bounds the curvature: keep the bends gentle.
    a1 = min(amplitude, 1.0 / (MIN_BEND_RADIUS * (k1**2 + 0.4 * k2**2)))
    x = np.linspace(width, 0.0, wave_vertices)
    y = depth + a1 * np.sin(k1 * x + phase) + 0.4 * a1 * np.sin(k2 * x + second_phase)
    ring = np.vstack([[[0.0, 0.0], [width, 0.0]], np.column_stack([x, y])])
    return Shape(
        ring,
        description=f"wavy_hedge: {width:g} x {depth:g} m field, one side a hedge of {a1:.1f} m waves "
        f"every {wavelength:.1f} m ({wave_vertices} vertices)",
    )


def big_field(seed: int, *, width: float | None = None, depth: float | None = None) -> Shape:
    """A field of 40 x 25 m to 55 x 40 m: corners off square, maybe a chamfer and a driveway notch.

    The four corners move by up to 2 m (a convex quadrilateral); a chamfer replaces one of the far corners by
    two points 4-8 m along its edges, a driveway cuts 2-4 m deep into the middle of the near edge.
    """
    p, outline = _streams("big_field", seed, 2)
    drawn = p.uniform(0.0, 1.0, 2)
    width = 40.0 + 15.0 * float(drawn[0]) if width is None else width
    deepest = max(25.0, min(40.0, 82.0 - width))  # the default fields stay under 200 m round
    depth = 25.0 + (deepest - 25.0) * float(drawn[1]) if depth is None else depth
    corners = np.array([[0.0, 0.0], [width, 0.0], [width, depth], [0.0, depth]])
    corners += outline.uniform(-2.0, 2.0, (4, 2))
    ring: list[Points] = list(corners)
    extras = []
    if outline.uniform() < 0.5:
        legs = outline.uniform(4.0, 8.0, 2)
        c = int(outline.integers(2, 4))  # a far corner: the driveway is in the near edge
        here = corners[c]
        towards = [corners[c - 1] - here, corners[(c + 1) % 4] - here]
        ring[c : c + 1] = [here + leg * v / np.hypot(*v) for leg, v in zip(legs, towards, strict=True)]
        extras.append("a chamfered corner")
    if outline.uniform() < 0.5:
        start, end = ring[0], ring[1]
        length = float(np.hypot(*(end - start)))
        along = (end - start) / length
        inward = np.array([-along[1], along[0]])
        w, d = (float(v) for v in outline.uniform([4.0, 2.0], [6.0, 4.0]))
        t = float(outline.uniform(0.3 * length, 0.7 * length - w))
        ring[1:1] = [start + t * along, start + t * along + d * inward]
        ring[3:3] = [start + (t + w) * along + d * inward, start + (t + w) * along]
        extras.append("a driveway notch")
    return Shape(
        np.array(ring),
        description=f"big_field: about {width:.0f} x {depth:.0f} m"
        + (f" with {' and '.join(extras)}" if extras else ""),
    )


def _rotational(template: Points, order: int) -> Points:
    """A ring made of ``order`` copies of ``template`` rotated by 2 pi / order about the origin."""
    return np.vstack([_rotated(template, 2.0 * math.pi * k / order) for k in range(order)])


def symmetric(seed: int, *, size: float | None = None) -> Shape:
    """A shape with rotational symmetry (order 2, 3, 4 or 6), built from a template rotated about the origin,
    so every vertex maps exactly onto another: no binary-sensor method can tell the copies apart."""
    p = _streams("symmetric", seed, 1)[0]
    shape, order = SYMMETRIC_SHAPES[seed % len(SYMMETRIC_SHAPES)]
    drawn = float(p.uniform(0.0, 1.0))
    size = drawn if size is None else size
    aspect = float(p.uniform(1.3, 2.0))
    if shape == "rectangle":
        half = 0.5 * (8.0 + 8.0 * size) * np.array([1.0, 1.0 / aspect])
        template = np.array([[half[0], -half[1]], [half[0], half[1]]])
    elif shape == "square":
        template = 0.5 * (6.0 + 6.0 * size) * np.array([[1.0, -1.0]])
    elif shape == "regular hexagon":
        template = np.array([[3.5 + 2.5 * size, 0.0]])
    elif shape == "plus sign":
        arm, reach = 1.0 + 1.0 * size, 4.0 + 3.0 * size  # half the arm's width, the arm's end
        template = np.array([[reach, -arm], [reach, arm], [arm, arm]])
    elif shape == "Z shape":  # the Z tetromino, stretched: 2-fold, without mirror symmetry
        unit = np.array([3.0 + 2.0 * size, (3.0 + 2.0 * size) / aspect])
        template = (np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [3.0, 1.0]]) - [1.5, 1.0]) * unit
    else:  # truncated triangle: an equilateral triangle with its corners cut
        side, cut = 9.0 + 6.0 * size, 1.5 + 1.5 * size
        apex = np.array([side / math.sqrt(3.0), 0.0])
        towards = [_rotated(apex, 2.0 * math.pi / 3.0) - apex, _rotated(apex, -2.0 * math.pi / 3.0) - apex]
        template = np.array([apex + cut * towards[1] / side, apex + cut * towards[0] / side])
    ring = _rotational(template, order)
    return Shape(
        _rotated(ring, float(p.uniform(0.0, 2.0 * math.pi))),
        description=f"symmetric: {shape}, {order}-fold rotational symmetry",
        symmetry_order=order,
    )


KINDS: dict[str, Kind] = {
    k.name: k
    for k in (
        Kind(
            "garden", garden, (Param("corners", int, 6, 14), Param("beds", int, 0, 3), Param("size", float, 1.0, 3.0))
        ),
        Kind(
            "garden_edge",
            garden_edge,
            (Param("corners", int, 6, 12), Param("gap", float, 1.0, 2.0), Param("beds", int, 0, 2)),
        ),
        Kind("comb", comb, (Param("teeth", int, 2, 8),)),
        Kind("arches", arches, (Param("teeth", int, 2, 8), Param("arc_vertices", int, 3, 64))),
        Kind("corridor", corridor, (Param("rooms", int, 1, 8),)),
        Kind("notched", notched, (Param("notches", int, 0, 6),)),
        Kind("u_shape", u_shape),
        Kind("curved", curved, (Param("vertices", int, 16, 100_000),)),
        Kind(
            "wavy_hedge",
            wavy_hedge,
            (
                Param("width", float, 10.0, 100.0),
                Param("depth", float, 10.0, 100.0),
                Param("wave_vertices", int, 8, 100_000),
            ),
        ),
        Kind("big_field", big_field, (Param("width", float, 20.0, 100.0), Param("depth", float, 20.0, 100.0))),
        Kind("symmetric", symmetric, (Param("size", float, 0.0, 1.0),)),
    )
}
