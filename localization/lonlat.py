"""Maps drawn in longitude/latitude: recognising them, and projecting them to a local metric frame.

Most tools export GeoJSON in WGS84 degrees (RFC 7946 makes it the only CRS of GeoJSON), while antnav's
``map`` frame is in metres. A garden 100 m across is about 0.001 degrees across: read as metres it would
be a field of a millimetre. So degrees are never used silently. They are projected when the file says
so (a legacy ``crs`` member naming a geographic CRS) or the user does (``--map-crs wgs84``); a map that
only looks like degrees (every coordinate within +-180 x +-90, and too small to be a field in metres) is
refused with a message saying how to load it.

The projection is the local tangent plane (east, north) of the WGS84 ellipsoid at the centre of the outer
ring's bounding box: over a field a few hundred metres across it keeps distances to well below a
millimetre, which is all a robot needs (no CRS library required). Which projection was applied, with its
origin, is kept with the map (:func:`projection_record`) and written into every log, so a run can be
traced back to the surveyed coordinates.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: How ``--map-crs`` reads a map's coordinates: ``auto`` follows the file (and refuses degrees it does not
#: declare), ``wgs84`` projects longitude/latitude degrees, ``metres`` takes them as metres as they are.
CRS_CHOICES: tuple[str, ...] = ("auto", "wgs84", "metres")
#: A map whose coordinates all lie within +-180 x +-90 and that is less than this many units across is
#: taken for degrees: as degrees it is up to 11 km across, as metres it would be a field smaller than the
#: robot (a Create 2 is 0.34 m across), so neither reading is plausible without the user saying which.
DEGREES_EXTENT_LIMIT = 0.1
#: EPSG codes of geographic (longitude/latitude) CRSs a legacy ``crs`` member may name. Their datums differ
#: from WGS84 by at most a few metres, a shift of the whole field that a local frame does not see.
GEOGRAPHIC_EPSG = frozenset({4326, 4258, 4269, 4283, 4167, 4490, 4674, 6668, 7844})
#: EPSG codes of Web Mercator, whose "metres" are 1/cos(latitude) ground metres (1.6 at latitude 50):
#: a field in it would come out far too large, so it is refused.
WEB_MERCATOR_EPSG = frozenset({3857, 3785, 900913, 102100, 102113})
#: WGS84 ellipsoid: semi-major axis (m) and flattening.
WGS84_A = 6_378_137.0
WGS84_F = 1.0 / 298.257223563

_EPSG_NAME = re.compile(r"EPSG:{1,2}(?:[\d.]*:)?(\d+)$", re.IGNORECASE)


class CrsError(ValueError):
    """Coordinates that cannot be read in the requested CRS; the message says what to do."""


def declared_crs(doc: Any) -> str | None:
    """``"wgs84"``, ``"web-mercator"`` or ``"projected"`` when a legacy GeoJSON ``crs`` member names one, else None.

    The 2008 GeoJSON spec's named CRS (``{"type": "name", "properties": {"name": "EPSG:32633"}}``,
    ``urn:ogc:def:crs:EPSG::4326``, ``urn:ogc:def:crs:OGC:1.3:CRS84``) and its ``EPSG`` form
    (``{"type": "EPSG", "properties": {"code": 4326}}``) are understood; anything else counts as undeclared.
    """
    crs = doc.get("crs") if isinstance(doc, Mapping) else None
    props = crs.get("properties") if isinstance(crs, Mapping) else None
    if not isinstance(props, Mapping):
        return None
    code: int | None = None
    name = props.get("name")
    if isinstance(name, str):
        if name.strip().upper().endswith("CRS84"):
            return "wgs84"
        match = _EPSG_NAME.search(name.strip())
        code = int(match.group(1)) if match else None
    elif isinstance(props.get("code"), int) and not isinstance(props.get("code"), bool):
        code = props["code"]
    if code is None:
        return None
    if code in GEOGRAPHIC_EPSG:
        return "wgs84"
    return "web-mercator" if code in WEB_MERCATOR_EPSG else "projected"


def looks_like_degrees(rings: Sequence[NDArray[np.float64]]) -> bool:
    """Every coordinate within +-180 x +-90 and the whole map less than :data:`DEGREES_EXTENT_LIMIT` across."""
    points = np.concatenate(rings)
    in_range = bool(np.all(np.abs(points[:, 0]) <= 180.0) and np.all(np.abs(points[:, 1]) <= 90.0))
    return in_range and float(np.ptp(points, axis=0).max()) < DEGREES_EXTENT_LIMIT


def degrees_hint(rings: Sequence[NDArray[np.float64]]) -> str:
    """How big the map is read as metres and as degrees (for the refusal message)."""
    points = np.concatenate(rings)
    extent = float(np.ptp(points, axis=0).max())
    lat = float(np.clip(points[:, 1].mean(), -90.0, 90.0))
    east, north = _local_tangent_plane(points, *origin_of(points[:, 0], points[:, 1]))
    metres = float(max(np.ptp(east), np.ptp(north)))
    return f"{extent:.3g} units across: {extent:.3g} m as metres, about {metres:.0f} m as degrees at latitude {lat:.1f}"


def origin_of(lon: NDArray[np.float64], lat: NDArray[np.float64]) -> tuple[float, float]:
    """The projection origin: the centre of the bounding box (longitudes already unwrapped)."""
    return float((lon.min() + lon.max()) / 2.0), float((lat.min() + lat.max()) / 2.0)


def _unwrap_longitudes(lon: NDArray[np.float64], reference: float) -> NDArray[np.float64]:
    """Longitudes within 180 degrees of ``reference``, so a field across the antimeridian stays one piece."""
    return (lon - reference + 180.0) % 360.0 - 180.0 + reference


def _local_tangent_plane(points: NDArray[np.float64], lon0: float, lat0: float) -> tuple[NDArray, NDArray]:
    """East and north (m) of lon/lat ``points`` (degrees, shape (n, 2)) in the tangent plane at the origin."""
    e2 = WGS84_F * (2.0 - WGS84_F)

    def ecef(lon: NDArray[np.float64], lat: NDArray[np.float64]) -> NDArray[np.float64]:
        lam, phi = np.radians(lon), np.radians(lat)
        n = WGS84_A / np.sqrt(1.0 - e2 * np.sin(phi) ** 2)
        return np.stack([n * np.cos(phi) * np.cos(lam), n * np.cos(phi) * np.sin(lam), n * (1.0 - e2) * np.sin(phi)])

    d = ecef(points[:, 0], points[:, 1]) - ecef(np.array([lon0]), np.array([lat0]))
    lam0, phi0 = np.radians(lon0), np.radians(lat0)
    east = -np.sin(lam0) * d[0] + np.cos(lam0) * d[1]
    north = -np.sin(phi0) * np.cos(lam0) * d[0] - np.sin(phi0) * np.sin(lam0) * d[1] + np.cos(phi0) * d[2]
    return east, north


def project_rings(rings: Sequence[NDArray[np.float64]], what: str) -> tuple[list[NDArray[np.float64]], dict[str, Any]]:
    """Project lon/lat rings (degrees, GeoJSON order) to metres; the first ring's box centre is the origin.

    Returns the rings in metres (east = x, north = y: REP 103's ENU ``map`` frame) and the record of the
    projection (see :func:`projection_record`).
    """
    for ring in rings:
        if not (np.all(np.abs(ring[:, 0]) <= 180.0) and np.all(np.abs(ring[:, 1]) <= 90.0)):
            raise CrsError(
                f"{what}: coordinates outside longitude -180..180 / latitude -90..90 are not WGS84 degrees; "
                "drop --map-crs wgs84 (or fix the file's crs member) for a map in metres"
            )
    reference = float(rings[0][0, 0])
    unwrapped = [np.column_stack([_unwrap_longitudes(r[:, 0], reference), r[:, 1]]) for r in rings]
    lon0, lat0 = origin_of(unwrapped[0][:, 0], unwrapped[0][:, 1])
    projected = [np.column_stack(_local_tangent_plane(r, lon0, lat0)) for r in unwrapped]
    return projected, projection_record(lon0, lat0)


def projection_record(lon0: float, lat0: float) -> dict[str, Any]:
    """What a projected map carries in its properties (and so in every log): enough to redo it."""
    return {
        "from": "WGS84 longitude/latitude (EPSG:4326)",
        "to": "local tangent plane: x east, y north, metres",
        "origin": {"lon": lon0, "lat": lat0},
    }
