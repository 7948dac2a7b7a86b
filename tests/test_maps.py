"""Boundary map loading and validation."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from antnav.localization.boundary_map import (
    MAX_MAP_BYTES,
    MAX_VERTICES,
    MapError,
    load_map,
    map_from_geojson,
    map_from_text,
    shipped_maps,
)
from antnav.localization.lonlat import CRS_CHOICES


def polygon(coords, holes=()):
    return {"type": "Polygon", "coordinates": [coords, *holes]}


def test_shipped_maps_load_with_paper_circumferences():
    assert set(shipped_maps()) >= {"paper-map-1", "paper-map-2"}
    m1 = load_map("paper-map-1")
    m2 = load_map("paper-map-2")
    assert m1.circumference == pytest.approx(40.0)
    assert m2.circumference == pytest.approx(53.236, abs=1e-3)
    assert len(m1.vertices) == 6 and len(m2.vertices) == 16


def test_clockwise_ring_is_normalised_and_closure_and_collinear_vertices_dropped():
    cw = [[0, 0], [0, 2], [1, 2], [2, 2], [2, 0], [2, 0], [0, 0]]
    m = map_from_geojson(polygon(cw))
    assert len(m.vertices) == 4  # (1, 2) is collinear, duplicate and closing vertices dropped
    x, y = m.vertices.T
    signed_area2 = np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert signed_area2 > 0  # counter-clockwise
    assert m.circumference == pytest.approx(8.0)


def test_hole_counts_as_outside():
    outer = [[0, 0], [10, 0], [10, 10], [0, 10]]
    hole = [[4, 4], [6, 4], [6, 6], [4, 6]]
    m = map_from_geojson(polygon(outer, [hole]))
    inside = m.contains(np.array([[1.0, 1.0], [5.0, 5.0], [11.0, 5.0]]))
    assert inside.tolist() == [True, False, False]


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        (polygon([[0, 0], [1, 0], [0, 0]]), "fewer than 3"),
        (polygon([[0, 0], [1, 0], [2, 0], [3, 0]]), "fewer than 3"),
        (polygon([[0, 0], [1, 0], [float("nan"), 1]]), "non-finite"),
        (polygon([[0, 0], [2, 2], [2, 0], [0, 2]]), "edges cross"),
        (
            {
                "type": "FeatureCollection",
                "features": [
                    {"type": "Feature", "geometry": polygon([[0, 0], [1, 0], [0, 1]])},
                    {"type": "Feature", "geometry": polygon([[5, 5], [6, 5], [5, 6]])},
                ],
            },
            "2 polygons",
        ),
        ({"type": "Point", "coordinates": [0, 0]}, "not a field"),
        ([1, 2, 3], "not a GeoJSON object"),
    ],
)
def test_invalid_maps_are_explained(doc, message):
    with pytest.raises(MapError, match=message):
        map_from_geojson(doc)


def test_unknown_name_lists_shipped_maps(tmp_path):
    with pytest.raises(MapError, match="paper-map-1"):
        load_map("no-such-map")
    bad = tmp_path / "bad.geojson"
    bad.write_text("{not json")
    with pytest.raises(MapError, match="not valid JSON"):
        load_map(bad)


def test_geojson_roundtrip(tmp_path):
    m = load_map("paper-map-2")
    path = tmp_path / "m.geojson"
    path.write_text(json.dumps(m.to_geojson()))
    again = load_map(path)
    np.testing.assert_allclose(again.vertices, m.vertices)


coordinate = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)


@settings(deadline=None)
@given(st.lists(st.tuples(coordinate, coordinate), min_size=0, max_size=8))
def test_any_ring_either_loads_valid_or_raises_map_error(points):
    try:
        m = map_from_geojson(polygon([list(p) for p in points]))
    except MapError:
        return
    assert len(m.vertices) >= 3
    assert m.polygon.is_valid and m.area > 0
    x, y = m.vertices.T
    assert np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


def test_copy_has_its_own_polygon_and_the_same_geometry():
    m = load_map("paper-map-2")
    c = m.copy()
    assert c.polygon is not m.polygon
    assert c.name == m.name and np.array_equal(c.vertices, m.vertices)
    pts = np.random.default_rng(0).uniform(-7, 7, size=(500, 2))
    assert np.array_equal(c.contains(pts), m.contains(pts))


# -- malformed documents and files ---------------------------------------------------------------------------

SQUARE = [[0, 0], [10, 0], [10, 10], [0, 10], [0, 0]]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"type": "FeatureCollection", "features": 5}', "'features' is not a list"),
        ('{"type": "Feature", "geometry": "x"}', "no geometry object"),
        (
            json.dumps({"type": "Feature", "properties": 5, "geometry": polygon(SQUARE)}),
            "'properties' is a int; it must be an object",
        ),
        ('{"type": "Polygon", "coordinates": [[[0, 0], [1' + "0" * 400 + ", 0], [0, 1]]]}", "not numbers"),
        ('{"type": "Polygon", "coordinates": [[[0, 0], [1' + "0" * 5000 + ", 0], [0, 1]]]}", "not usable JSON"),
        ("[" * 100_000 + "]" * 100_000, "nests its JSON too deeply"),
        ('{"type": "Polygon", "coordinates": 7}', "has no coordinates"),
        ('{"type": "Polygon", "coordinates": [5]}', "every ring must be a list"),
        ('{"type": "MultiPolygon", "coordinates": "ab"}', "holds 0 polygons"),
        ('{"type": {"a": 1}}', "not a GeoJSON object"),
        ('{"type": "Feature", "geometry": {"type": "Feature", "geometry": {}}}', "'Feature' is not a field"),
        ('{"type": "Polygon", "coordinates": [[[0, 0], [1e9, 0], [0, 1e9]]]}', r"more than 1e\+08 m"),
    ],
)
def test_malformed_documents_are_one_clear_map_error(text, message):
    with pytest.raises(MapError, match=message) as info:
        map_from_text(text)
    assert "\n" not in str(info.value)


def test_too_many_vertices_are_refused_before_any_work():
    n = MAX_VERTICES + 1
    ring = np.c_[np.cos(np.linspace(0, 6.28, n)), np.sin(np.linspace(0, 6.28, n))].tolist()
    with pytest.raises(MapError, match=rf"has {n} vertices; antnav handles at most {MAX_VERTICES}: simplify"):
        map_from_geojson(polygon(ring))


def test_devices_pipes_and_huge_files_are_not_read(tmp_path):
    with pytest.raises(MapError, match="not a regular file"):
        load_map("/dev/zero")
    fifo = tmp_path / "pipe.geojson"
    os.mkfifo(fifo)
    with pytest.raises(MapError, match="not a regular file"):
        load_map(fifo)  # opening a FIFO with no writer would block forever
    huge = tmp_path / "huge.geojson"
    with open(huge, "wb") as f:
        f.truncate(MAX_MAP_BYTES + 1)  # sparse: no disk used
    with pytest.raises(MapError, match="larger than 33,554,432 bytes"):
        load_map(huge)
    with pytest.raises(MapError, match="is a directory"):
        load_map(tmp_path)
    latin1 = tmp_path / "latin1.geojson"
    latin1.write_bytes(json.dumps({"type": "Feature", "properties": {"name": "x"}}).encode().replace(b"x", b"\xe9"))
    with pytest.raises(MapError, match="not UTF-8 text"):
        load_map(latin1)


# -- maps in degrees -----------------------------------------------------------------------------------------

#: A garden 40 m east-west, 30 m north-south (ground metres), south-west corner at (LON0, LAT0).
LON0, LAT0 = 8.5417, 47.3769


def _degrees_per_metre(lat):
    """Textbook radii of curvature of the WGS84 ellipsoid (independent of the projection code)."""
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    s2 = np.sin(np.radians(lat)) ** 2
    meridian = a * (1 - e2) / (1 - e2 * s2) ** 1.5  # north-south
    normal = a / np.sqrt(1 - e2 * s2)  # east-west: along the parallel, radius normal * cos(lat)
    return np.degrees(1 / (normal * np.cos(np.radians(lat)))), np.degrees(1 / meridian)


def garden(east=40.0, north=30.0, lon0=LON0, lat0=LAT0, **extra):
    dlon, dlat = _degrees_per_metre(lat0)
    lon1, lat1 = lon0 + east * dlon, lat0 + north * dlat
    ring = [[lon0, lat0], [lon1, lat0], [lon1, lat1], [lon0, lat1], [lon0, lat0]]
    return {"type": "Feature", "properties": {"name": "garden"}, "geometry": polygon(ring), **extra}


def test_a_lon_lat_garden_is_refused_with_the_way_to_load_it():
    with pytest.raises(MapError) as info:
        map_from_geojson(garden())
    message = str(info.value)
    assert "looks like longitude/latitude degrees" in message and "--map-crs wgs84" in message
    assert "about 40 m as degrees" in message


def test_a_lon_lat_garden_is_projected_on_request_to_ground_metres():
    m = map_from_geojson(garden(), crs="wgs84")
    # The south edge runs 40 m along the parallel of LAT0, the west and east edges 30 m along meridians; the
    # north edge's parallel, 30 m closer to the pole, is shorter (by 0.2 mm: cos(lat) shrinks).
    south, east, north, west = m.edge_lengths  # counter-clockwise from the south-west corner
    assert (south, east, north, west) == pytest.approx((40.0, 30.0, 40.0, 30.0), abs=1e-3)
    assert north < south
    assert m.area == pytest.approx(40 * 30, rel=1e-4)
    origin = m.projection["origin"]
    assert origin["lon"] == pytest.approx(LON0 + 20 * _degrees_per_metre(LAT0)[0], abs=1e-6)
    assert origin["lat"] == pytest.approx(LAT0 + 15 * _degrees_per_metre(LAT0)[1], abs=1e-9)
    assert np.allclose(m.vertices.mean(axis=0), 0.0, atol=0.01)  # the frame's origin is the field's middle


def test_a_declared_geographic_crs_is_projected_and_a_projected_one_taken_as_metres():
    for name in ("urn:ogc:def:crs:OGC:1.3:CRS84", "EPSG:4326", "urn:ogc:def:crs:EPSG::4326"):
        doc = garden(crs={"type": "name", "properties": {"name": name}})
        assert map_from_geojson(doc).area == pytest.approx(1200, rel=1e-4)
    utm = polygon([[500000, 5240000], [500040, 5240000], [500040, 5240030], [500000, 5240030]])
    utm["crs"] = {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::32632"}}
    assert map_from_geojson(utm).area == pytest.approx(1200) and map_from_geojson(utm).projection is None
    mercator = {**garden(), "crs": {"type": "name", "properties": {"name": "EPSG:3857"}}}
    with pytest.raises(MapError, match="Web Mercator"):
        map_from_geojson(mercator)


def test_the_projection_travels_with_the_map_into_its_geojson():
    m = map_from_geojson(garden(), crs="wgs84")
    again = map_from_geojson(json.loads(json.dumps(m.to_geojson())))  # what a log or a viewer gets
    assert again.projection == m.projection and np.array_equal(again.vertices, m.vertices)
    assert m.copy().projection == m.projection


def test_units_property_and_the_metres_option_override_the_guess():
    tiny = polygon([[0, 0], [0.05, 0], [0.05, 0.05], [0, 0.05]])
    with pytest.raises(MapError, match="looks like longitude/latitude"):
        map_from_geojson(tiny)
    assert map_from_geojson(tiny, crs="metres").area == pytest.approx(0.0025)
    declared = {"type": "Feature", "properties": {"units": "m"}, "geometry": tiny}
    assert map_from_geojson(declared).area == pytest.approx(0.0025)
    in_degrees = garden()
    in_degrees["properties"]["units"] = "degrees"
    assert map_from_geojson(in_degrees).area == pytest.approx(1200, rel=1e-4)


def test_a_garden_across_the_antimeridian_stays_one_piece():
    doc = garden(lon0=179.9997, lat0=-16.8)  # Fiji
    ring = doc["geometry"]["coordinates"][0]
    for vertex in ring:
        vertex[0] = (vertex[0] + 180) % 360 - 180
    m = map_from_geojson(doc, crs="wgs84")
    assert m.area == pytest.approx(1200, rel=1e-4)


def test_metres_outside_the_degree_range_are_not_degrees():
    with pytest.raises(MapError, match="not WGS84 degrees"):
        map_from_geojson(polygon([[0, 0], [400, 0], [0, 300]]), crs="wgs84")


# -- fuzzing: a map or a MapError, never another exception ---------------------------------------------------

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=8), children, max_size=5),
    max_leaves=30,
)
geojson_keys = st.sampled_from(["type", "features", "geometry", "properties", "coordinates", "crs", "name", "units"])
geojson_types = st.sampled_from(["FeatureCollection", "Feature", "Polygon", "MultiPolygon", "Point", "name"])
geojsonish = st.recursive(
    st.none() | st.integers() | st.floats() | geojson_types | st.sampled_from(["EPSG:4326", "m", "deg"]),
    lambda children: st.lists(children, max_size=6) | st.dictionaries(geojson_keys, children, max_size=5),
    max_leaves=60,
)
FUZZ = settings(deadline=None, max_examples=200)


def _map_or_map_error(load):
    try:
        m = load()
    except MapError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert len(m.vertices) >= 3 and m.polygon.is_valid and m.area > 0


@FUZZ
@given(st.one_of(json_values, geojsonish), st.sampled_from(CRS_CHOICES))
def test_fuzz_any_document_gives_a_map_or_a_map_error(doc, crs):
    _map_or_map_error(lambda: map_from_geojson(doc, crs=crs))


@FUZZ
@given(st.one_of(st.text(max_size=200), geojsonish.map(json.dumps)))
def test_fuzz_any_text_gives_a_map_or_a_map_error(text):
    _map_or_map_error(lambda: map_from_text(text))


@FUZZ
@given(st.binary(max_size=200))
def test_fuzz_any_file_gives_a_map_or_a_map_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("fuzz") / "map.geojson"
    path.write_bytes(data)
    _map_or_map_error(lambda: load_map(path))
