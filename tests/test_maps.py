"""Boundary map loading and validation."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from antnav.localization.boundary_map import MapError, load_map, map_from_geojson, shipped_maps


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
