"""Land navigation: orientation functions, correlation errors, the decision rule, pose estimators."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from antnav.localization.boundary_map import load_map, map_from_geojson
from antnav.localization.geometry import rotation, wrap_angle
from antnav.localization.land_navigation import (
    Estimator,
    LandNavigationConfig,
    LandNavigator,
    MapShape,
    MatchStatus,
    Metric,
    orientation_function,
    rigid_fit,
    vertex_pose,
)

HALF_PI = math.pi / 2
OFFSET = (0.3, 0.0)
ANTNAV = LandNavigationConfig(metric=Metric.ABSOLUTE, auto=True, estimator=Estimator.RIGID)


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
    navigator = LandNavigator(field, ANTNAV, OFFSET)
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


def test_auto_gate_accepts_once_the_path_tells_the_vertex_from_its_look_alikes():
    """4 m of path: too short to compare. One convex corner looks like any other: not yet. Passing the
    concave one settles it."""
    field = load_map("paper-map-1")
    v = field.vertices
    navigator = LandNavigator(field, ANTNAV, OFFSET)
    assert navigator.match(to_odom([[8.0, 0.0], v[1], [10.0, 2.0]])).status == MatchStatus.TOO_SHORT
    assert navigator.match(to_odom([[10.0, 2.0], v[2], v[3], [6.0, 6.0]])).status == MatchStatus.NO_MATCH
    settled = navigator.match(to_odom([v[1], v[2], v[3], v[4]]))
    assert settled.status == MatchStatus.MATCHED and settled.best == 4


@pytest.mark.parametrize("config", [LandNavigationConfig(), ANTNAV], ids=["paper", "antnav"])
def test_a_rectangle_is_ambiguous(config):
    navigator = LandNavigator(RECTANGLE, config, OFFSET)
    assert navigator.symmetric
    v = RECTANGLE.vertices
    match = navigator.match(to_odom(np.vstack([v[3:], v, v[:1]])))  # more than a lap, ends at vertex 0
    assert match.status == MatchStatus.AMBIGUOUS
    assert set(match.candidates) == {0, 2}


def test_an_l_shape_is_not_symmetric_and_derives_its_own_c_min():
    navigator = LandNavigator(load_map("paper-map-1"), ANTNAV, OFFSET)
    assert not navigator.symmetric
    assert 0.1 < navigator.c_min < 1.0


def test_multiple_hypotheses_when_two_vertices_fit_equally_well():
    """2 m east, a left turn, 4 m north: vertices 2 and 3 both end a 4 m edge after a left turn."""
    field = load_map("paper-map-1")
    path = to_odom([[8.0, 0.0], [10.0, 0.0], [10.0, 4.0]])
    config = LandNavigationConfig(metric=Metric.ABSOLUTE, auto=True, hypothesis_ratio=1.5)
    match = LandNavigator(field, config, OFFSET).match(path)
    assert match.status == MatchStatus.MULTIPLE and match.candidates == (2, 3)
    assert LandNavigator(field, ANTNAV, OFFSET).match(path).status == MatchStatus.NO_MATCH  # hypotheses off


def test_vertex_pose_hand_computed():
    pose = vertex_pose(load_map("paper-map-1"), 1, OFFSET)  # (10, 0), arriving heading east
    np.testing.assert_allclose(pose, [9.7, 0.0, 0.0], atol=1e-12)
    pose = vertex_pose(load_map("paper-map-1"), 2, OFFSET)  # (10, 4), arriving heading north
    np.testing.assert_allclose(pose, [10.0, 3.7, HALF_PI], atol=1e-12)


def test_rigid_fit_recovers_the_odometry_to_map_transform():
    field = load_map("paper-map-2")
    shape = MapShape(field)
    v = field.vertices
    # The DP chain and a dense trace along the boundary from vertex 9 round to vertex 4, in the odometry
    # frame; every DP after the first sits 0.15 m past its corner along the outgoing edge, like real ones.
    chain = np.vstack([v[9:], v[:5]])
    outgoing = np.roll(v, -1, axis=0) - v
    outgoing /= np.linalg.norm(outgoing, axis=1)[:, None]
    lagged = chain.copy()
    lagged[1:] += 0.15 * outgoing[[*range(10, 16), *range(5)]]
    trace = np.vstack([np.linspace(a, b, 40, endpoint=False) for a, b in itertools.pairwise(chain)])
    angle, shift = -0.4, np.array([1.5, 2.5])
    odom = lambda p: (np.asarray(p) - shift) @ rotation(-angle).T  # noqa: E731 - map = R odom + shift
    fit_angle, fit_shift, residual = rigid_fit(shape, odom(lagged), 4, ANTNAV, odom(trace))
    assert wrap_angle(fit_angle - angle) == pytest.approx(0.0, abs=2e-3)
    np.testing.assert_allclose(fit_shift, shift, atol=0.02)
    assert residual < 0.02
    navigator = LandNavigator(field, ANTNAV, OFFSET)
    true_pose = np.array([5.0, 0.2, 0.3])
    odom_pose = np.array([*odom(true_pose[:2]), true_pose[2] - angle])
    estimate, _ = navigator.estimate(odom(lagged), 4, odom_pose, odom(trace))
    np.testing.assert_allclose(estimate[:2], true_pose[:2], atol=0.03)
    assert wrap_angle(estimate[2] - true_pose[2]) == pytest.approx(0.0, abs=3e-3)
