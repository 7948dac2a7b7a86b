"""The paper's land navigation: orientation functions, correlation errors, its decision rule, the vertex pose."""

from __future__ import annotations

import math

import numpy as np
import pytest

from antnav.localization.boundary_map import load_map, map_from_geojson
from antnav.localization.geometry import rotation
from antnav.localization.land_navigation import (
    MAX_VERTICES,
    LandNavigationConfig,
    LandNavigator,
    MapShape,
    MatchStatus,
    Metric,
    orientation_function,
    vertex_pose,
)

HALF_PI = math.pi / 2
OFFSET = (0.3, 0.0)
PAPER = LandNavigationConfig(metric=Metric.ABSOLUTE, u_min=0.4, c_min=0.3)


def polygon(ring):
    return map_from_geojson({"type": "Polygon", "coordinates": [[*ring, ring[0]]]}, name="test")


RECTANGLE = polygon([[0, 0], [4, 0], [4, 2], [0, 2]])


def to_odom(points, angle=0.7, shift=(3.0, -2.0)):
    """The same path seen in an odometry frame rotated and shifted against the map."""
    return np.asarray(points, dtype=float) @ rotation(angle).T + np.asarray(shift)


def test_orientation_function_of_a_rectangle_lap():
    """East 4 m, north 2 m, west 4 m, south 2 m: back from the newest point the relative heading is
    0 (south), -pi/2 (west), -pi (north), -3pi/2 (east), with steps at 2, 6 and 8 m."""
    f = orientation_function(to_odom([[0, 0], [4, 0], [4, 2], [0, 2], [0, 0]]))
    np.testing.assert_allclose(f.ends, [2, 6, 8, 12])
    s = np.array([0.0, 1.0, 2.0, 3.0, 6.0, 7.0, 11.0, 12.0])
    np.testing.assert_allclose(f(s), [0, 0, 0, -HALF_PI, -HALF_PI, -math.pi, -3 * HALF_PI, -3 * HALF_PI])


def test_map_function_of_a_rectangle_vertex():
    """Arriving at vertex 2 (4, 2) from the south: before that edge (2 m) comes the bottom edge heading
    east, a left turn earlier: relative heading -pi/2 for s in (2, 6]; a corner belongs to the newer edge."""
    b = MapShape(RECTANGLE).functions(np.array([0.0, 1.9, 2.0, 5.9, 6.1, 7.9, 8.1, 12.0]))
    np.testing.assert_allclose(b[2], [0, 0, 0, -HALF_PI, -math.pi, -math.pi, -3 * HALF_PI, -3 * HALF_PI])
    # Vertex 1 (4, 0) arrives along the 4 m bottom edge; before it the west edge (2 m), then the top.
    np.testing.assert_allclose(b[1], [0, 0, 0, -HALF_PI, -math.pi, -math.pi, -math.pi, -3 * HALF_PI])


def test_correlation_minimum_at_the_right_vertex():
    """paper-map-1 walked from vertex 4 to vertex 3 (the only concave corner last): vertex 3 fits exactly."""
    field = load_map("paper-map-1")
    v = field.vertices
    path = to_odom(np.vstack([v[4:], v[:4]]))
    navigator = LandNavigator(field, PAPER, OFFSET)
    match = navigator.match(path)
    assert match.best == 3 and match.errors[3] == pytest.approx(0.0, abs=1e-12)
    assert match.errors[np.arange(6) != 3].min() > 0.3
    assert match.status == MatchStatus.MATCHED and match.candidates == (3,)


def test_paper_gate_waits_for_u_min_of_the_circumference():
    field = load_map("paper-map-1")
    v = field.vertices
    navigator = LandNavigator(field, LandNavigationConfig(u_min=0.5, c_min=0.2), OFFSET)
    short = navigator.match(to_odom(v[[4, 5, 0]]))  # 16 m of 40 m
    assert short.status == MatchStatus.TOO_SHORT
    long = navigator.match(to_odom(v[[3, 4, 5, 0, 1]]))  # 26 m
    assert long.status == MatchStatus.MATCHED and long.best == 1


def test_a_rectangle_is_ambiguous():
    navigator = LandNavigator(RECTANGLE, LandNavigationConfig(), OFFSET)
    assert navigator.symmetric
    v = RECTANGLE.vertices
    match = navigator.match(to_odom(np.vstack([v[3:], v, v[:1]])))  # more than a lap, ends at vertex 0
    assert match.status == MatchStatus.AMBIGUOUS
    assert set(match.candidates) == {0, 2}


def test_an_l_shape_is_not_symmetric():
    assert not LandNavigator(load_map("paper-map-1"), PAPER, OFFSET).symmetric


def test_maps_with_too_many_vertices_are_refused_with_a_way_out():
    circle = polygon([[10 * math.cos(a), 10 * math.sin(a)] for a in np.linspace(0, 2 * math.pi, MAX_VERTICES + 2)[:-1]])
    with pytest.raises(ValueError, match="use the antnav method"):
        LandNavigator(circle, PAPER, OFFSET)


def test_vertex_pose_hand_computed():
    pose = vertex_pose(load_map("paper-map-1"), 1, OFFSET)  # (10, 0), arriving heading east
    np.testing.assert_allclose(pose, [9.7, 0.0, 0.0], atol=1e-12)
    pose = vertex_pose(load_map("paper-map-1"), 2, OFFSET)  # (10, 4), arriving heading north
    np.testing.assert_allclose(pose, [10.0, 3.7, HALF_PI], atol=1e-12)


def test_the_estimate_is_the_vertex_pose():
    navigator = LandNavigator(load_map("paper-map-1"), PAPER, OFFSET)
    np.testing.assert_allclose(navigator.estimate(2), [10.0, 3.7, HALF_PI], atol=1e-12)
