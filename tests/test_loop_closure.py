"""Loop closure and the map made of a closed lap, on synthetic traced paths (no simulator).

A traced path here is a polygon's boundary walked counter-clockwise, sampled every 5 cm, with the wall
follower's wiggle (a sine across the boundary) and an odometry heading drift (a wheel-radius ratio: the
heading gains a constant amount per metre), as the recorder's trace would be.

The calibration a closed lap implies is tested on odometry increments of a robot driving such a path, biased
as a Create 2's odometry is: every turn scaled by ``turn_scale`` (a wheel base off, the tyres' slip on the
spot), the heading drifting by ``drift`` rad per metre (a wheel-radius ratio). The sensor is at the robot's
centre there, so the trace is the integrated odometry, one point per increment.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from antnav.evaluation.map_record_bench import boundary_hausdorff
from antnav.localization.boundary_map import load_map, map_from_geojson
from antnav.localization.geometry import rotation
from antnav.localization.place_matcher import closest_point_fit
from antnav.localization.turning import points_at_arc
from antnav.mapping.lap_calibration import LapCalibration, OdometrySummary, calibrated_lap, integrate, sensor_trace
from antnav.mapping.loop_closure import LoopClosureConfig, close_loop, find_closure, find_closures
from antnav.mapping.polygon import PolygonConfig, recorded_map, simplify_lap

L_SHAPE = load_map("paper-map-1").vertices  # 40 m, corners of right angles only: every corner looks alike
#: The heading gate of a robot that drifts at most 0.01 rad/m: the detection alone tells the lap. The default
#: gate (a Create 2's drift) lets wrong lap lengths through, which the calibration then refuses
#: (tests/test_lap_calibration.py).
CONFIG = LoopClosureConfig(max_heading_drift=0.01)
DEFAULT = LoopClosureConfig()


def traced(
    vertices: np.ndarray,
    laps: float,
    drift: float = 0.0,
    wiggle: float = 0.02,
    start: float = 3.0,
    seed: int = 0,
) -> np.ndarray:
    """``laps`` laps of the ring from forward arc ``start``, every 5 cm, wiggling across it by ``wiggle`` m,
    integrated by an odometry whose heading gains ``drift`` rad per metre."""
    ring = np.vstack([vertices, vertices[:1]])
    circumference = float(np.hypot(*np.diff(ring, axis=0).T).sum())
    arcs = start + np.arange(0.0, laps * circumference, 0.05)
    true = points_at_arc(ring, np.mod(arcs, circumference))
    rng = np.random.default_rng(seed)
    steps = np.diff(true, axis=0)
    normals = np.stack([-steps[:, 1], steps[:, 0]], axis=1) / np.hypot(*steps.T)[:, None]
    phase = rng.uniform(0, 2 * math.pi)
    sway = wiggle * np.sin(2 * math.pi * (arcs[1:] - arcs[0]) / 1.1 + phase)
    true[1:] += normals * sway[:, None]
    steps = np.diff(true, axis=0)
    turn = drift * np.cumsum(np.hypot(*steps.T))
    c, s = np.cos(turn), np.sin(turn)
    bent = np.stack([c * steps[:, 0] - s * steps[:, 1], s * steps[:, 0] + c * steps[:, 1]], axis=1)
    return np.vstack([true[:1], true[:1] + np.cumsum(bent, axis=0)])


def first_closure(path: np.ndarray, every: float = 0.5, config: LoopClosureConfig = CONFIG):
    """Check the growing path every ``every`` metres, as the recorder does: (metres traced, first closure)."""
    arcs = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    for end in np.arange(every, arcs[-1], every):
        closure = find_closure(path[: int(np.searchsorted(arcs, end)) + 1], config)
        if closure is not None:
            return float(end), closure
    return float(arcs[-1]), None


# -- detection --------------------------------------------------------------------------------------------------
def test_a_path_back_at_its_beginning_closes_with_the_lap_length_of_the_boundary():
    traced_m, closure = first_closure(traced(L_SHAPE, 1.55))
    assert closure is not None and closure.winding == 1
    assert closure.lap_length == pytest.approx(40.0, abs=0.3)  # the wiggle lengthens the path a little
    # Tried once the path is confirm_fraction of the lap longer than it, not before; the lap ends where the
    # repeated part (a quarter of the lap: a corner alone fits any other corner) begins.
    assert closure.overlap >= CONFIG.overlap_fraction * closure.lap_length - CONFIG.cell
    lower = (1.0 + CONFIG.confirm_fraction) * 40.0
    assert lower < traced_m < lower + 3.0
    assert closure.end_arc == pytest.approx(traced_m, abs=1.0)


def test_no_closure_short_of_a_lap_however_alike_the_corners():
    # Round a field of right angles, a few metres round one corner look like any other corner.
    assert first_closure(traced(L_SHAPE, 1.2))[1] is None


def test_with_a_create2_heading_gate_three_corners_pass_for_a_lap_until_the_path_goes_on():
    # With room for a Create 2's drift (0.06 rad/m), three right-angle corners (3 pi / 2) pass the heading gate,
    # and a quarter of such a lap repeats: tried as soon as its quarter has repeated, a lap three corners short.
    eager = LoopClosureConfig(confirm_fraction=0.0)
    _, closure = first_closure(traced(L_SHAPE, 1.55), config=eager)
    assert closure is not None and closure.lap_length < 35.0


def test_a_drifting_odometry_still_closes_and_a_wrong_turn_does_not():
    # A wheel ratio 0.3 % off (0.013 rad/m, half a radian over the lap): the same lap length.
    _, closure = first_closure(traced(L_SHAPE, 1.55, drift=0.013))
    assert closure is not None and closure.lap_length == pytest.approx(40.0, abs=0.3)
    # Drift that turns the lap by more than half a right angle (a wrong corner is likelier) is no closure.
    assert first_closure(traced(L_SHAPE, 1.55, drift=0.03))[1] is None


def test_a_path_round_a_hole_closes_clockwise():
    bed = np.array([[0.0, 0.0], [0.0, 3.0], [4.0, 3.0], [5.0, 0.0]])  # clockwise: how the follower circles a hole
    _, closure = first_closure(traced(bed, 1.6, start=1.0))
    assert closure is not None and closure.winding == -1
    assert closure.lap_length == pytest.approx(3.0 + 4.0 + math.hypot(1.0, 3.0) + 5.0, abs=0.3)


def test_a_lap_that_is_mostly_a_bridged_gap_is_no_lap():
    path = traced(L_SHAPE, 1.45)
    bridged = np.zeros(len(path) - 1, dtype=bool)
    assert find_closure(path, CONFIG, bridged) is not None
    arcs = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    bridged[(arcs[1:] > 10.0) & (arcs[1:] < 15.0)] = True  # 5 m of a 40 m lap were not followed
    assert find_closure(path, CONFIG, bridged) is None


# -- correction -------------------------------------------------------------------------------------------------
def _hausdorff_to(vertices: np.ndarray, points: np.ndarray) -> float:
    """Hausdorff distance of a lap to the ring after the best rigid fit (the lap's frame is the odometry's where
    the lap began, already a little drifted)."""
    ring = np.vstack([vertices, vertices[:1]])
    angle, translation, _ = closest_point_fit(ring, points, np.ones(len(points)), 0.0, np.zeros(2), 50)
    return boundary_hausdorff(vertices, points @ rotation(angle).T + translation)


def test_closing_the_loop_removes_a_linear_heading_drift():
    drift = 0.012  # rad per metre
    path = traced(L_SHAPE, 1.55, drift=drift, wiggle=0.0, start=0.0)
    _, closure = first_closure(path)
    assert closure is not None
    lap = close_loop(path, closure, CONFIG)
    assert lap.heading_error == pytest.approx(drift * 40.0, rel=0.05)
    assert lap.position_error > 2.0  # the raw lap ends metres from where it started
    raw = points_at_arc(path, np.arange(closure.start_arc, closure.start_arc + closure.lap_length, 0.05))
    assert _hausdorff_to(L_SHAPE, raw) > 1.0
    assert _hausdorff_to(L_SHAPE, lap.points) < 0.03


def test_closing_the_loop_removes_a_linear_position_drift():
    # Every metre of odometry a little too far to the left (a constant translation error per metre).
    path = traced(L_SHAPE, 1.55, wiggle=0.0, start=0.0)
    arcs = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    drifted = path + np.outer(arcs, [0.0, 0.01])
    _, closure = first_closure(drifted)
    assert closure is not None
    lap = close_loop(drifted, closure, CONFIG)
    assert lap.position_error == pytest.approx(0.4, abs=0.05) and abs(lap.heading_error) < 0.01
    assert _hausdorff_to(L_SHAPE, lap.points) < 0.03


# -- the calibration a closure implies -----------------------------------------------------------------------
CENTRE = (0.0, 0.0)


def odometry(path: np.ndarray, turn_scale: float, drift: float) -> np.ndarray:
    """Increments (dx, dy, dtheta) of a robot driving the polyline ``path``, as its biased odometry counts them:
    the first turns it onto the first segment, each later one drives a segment and turns onto the next."""
    segments = np.diff(path, axis=0)
    lengths = np.hypot(*segments.T)
    headings = np.unwrap(np.arctan2(segments[:, 1], segments[:, 0]))
    turns = np.diff(np.concatenate([[0.0], headings]))
    travel = np.concatenate([[0.0], lengths[:-1]])
    return np.stack([travel, np.zeros_like(travel), turn_scale * turns + drift * travel], axis=1)


def record(increments: np.ndarray, every: float = 0.5):
    """The recorder's closure on a growing trace: every ``every`` metres, the candidates best first, the first
    whose calibration closes the lap. Returns (metres traced, closure, closed lap, calibration) or None."""
    points = sensor_trace(integrate(increments, LapCalibration()), np.arange(1, len(increments) + 1), CENTRE)
    arcs = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
    for end in np.arange(every, arcs[-1], every):
        n = int(np.searchsorted(arcs, end)) + 1
        for closure in find_closures(points[:n], DEFAULT):
            closed = calibrated_lap(points[:n], closure, increments[:n], np.arange(1, n + 1), CENTRE, DEFAULT)
            if closed is not None:
                return float(end), closure, *closed
    return None


def test_a_create2_with_a_wheel_base_3_percent_off_and_a_drifting_heading_closes_and_is_calibrated():
    # A wheel base 3 % off and radii 0.9 % apart (0.04 rad/m): the lap turns 1.8 rad too far.
    increments = odometry(traced(L_SHAPE, 1.7), turn_scale=1.03, drift=0.04)
    found = record(increments)
    assert found is not None
    traced_m, closure, lap, calibration = found
    assert closure.lap_length == pytest.approx(40.0, abs=0.3)
    assert traced_m < (1.0 + DEFAULT.confirm_fraction) * 40.0 + 3.0
    # The drift is well told by one closure; the turn scale less so (its errors are small steps at the corners)
    # and its prior holds it nearer nominal.
    assert calibration.drift == pytest.approx(0.04, abs=0.003)
    assert 1.005 < calibration.turn_scale < 1.035
    assert _hausdorff_to(L_SHAPE, lap.points) < 0.15  # the target: 0.25 m


def test_an_unbiased_robot_keeps_a_nominal_calibration():
    found = record(odometry(traced(L_SHAPE, 1.7), turn_scale=1.0, drift=0.0))
    assert found is not None
    _, closure, lap, calibration = found
    assert closure.lap_length == pytest.approx(40.0, abs=0.3)
    assert abs(calibration.turn_scale - 1.0) < 0.005 and abs(calibration.drift) < 0.002
    assert _hausdorff_to(L_SHAPE, lap.points) < 0.1


def test_the_summarised_odometry_integrates_again_as_the_increments_do():
    # A wiggling lap in increments of a control period (a Create 2 at 0.07 m/s: 3.3 mm), a trace point every
    # 5 cm but for a long stretch without any (the follower searching for the boundary).
    rng = np.random.default_rng(2)
    increments = np.repeat(odometry(traced(L_SHAPE, 1.2), turn_scale=1.0, drift=0.0) / 15.0, 15, axis=0)
    increments[:, 2] += rng.normal(0.0, 0.02, len(increments))
    steps = np.concatenate([np.arange(15, 4500, 15), np.arange(9000, len(increments) + 1, 15)])
    summary = OdometrySummary.of(increments, steps)
    for calibration in (LapCalibration(), LapCalibration(1.03, 0.04), LapCalibration(0.95, -0.045)):
        exact = sensor_trace(integrate(increments, calibration), steps, (0.15, -0.04))
        assert np.abs(summary.trace_with(calibration, (0.15, -0.04)) - exact).max() < 0.005


def test_calibrations_compose_as_the_odometry_applies_them():
    rng = np.random.default_rng(1)
    increments = rng.normal(0.0, 0.05, (50, 3))
    first, second = LapCalibration(1.02, 0.03), LapCalibration(0.99, -0.01)
    twice = first.then(second)
    once = LapCalibration(1.0, 0.0)
    corrected = increments.copy()
    corrected[:, 2] = first.corrected_turns(increments)
    corrected[:, 2] = second.corrected_turns(corrected)
    assert np.allclose(integrate(corrected, once), integrate(increments, twice))


# -- the polygon ------------------------------------------------------------------------------------------------
def test_a_wiggling_lap_becomes_the_polygon_of_its_corners():
    path = traced(L_SHAPE, 1.0, wiggle=0.04, start=1.0)[:-1]
    vertices = simplify_lap(path, PolygonConfig())
    assert len(vertices) == len(L_SHAPE)
    # The edges are fitted through the wiggle: the corners come out within a centimetre or two.
    nearest = np.min(np.hypot(*(vertices[:, None, :] - L_SHAPE[None, :, :]).transpose(2, 0, 1)), axis=0)
    assert nearest.max() < 0.03


def test_the_followers_overshoot_at_a_convex_corner_is_no_corner_of_the_field():
    # At the convex corner (10, 4) the follower runs on 0.35 m past the corner, up the line of the edge it
    # leaves, and comes back onto the next edge 0.1 m on: Douglas-Peucker keeps the tip and a point of the
    # next edge, a short edge apart.
    path = traced(L_SHAPE, 1.0, wiggle=0.04, start=1.0)[:-1]
    corner = int(np.argmin(np.hypot(*(path - [10.0, 4.0]).T)))
    join = int(np.argmin(np.hypot(*(path - [9.9, 4.0]).T)))
    t = np.linspace(0.0, 1.0, 30)[1:-1]
    tip = np.stack([10.0 + 0.05 * np.sin(np.pi * t) - 0.1 * t**2, 4.0 + 0.35 * np.sin(np.pi * t)], axis=1)
    path = np.vstack([path[:corner], tip, path[join:]])

    def off(vertices: np.ndarray) -> float:
        return float(np.min(np.hypot(*(vertices[:, None, :] - L_SHAPE[None, :, :]).transpose(2, 0, 1)), 0).max())

    douglas_peucker = np.asarray(shapely.LineString(path).simplify(PolygonConfig().tolerance).coords)
    assert off(douglas_peucker) > 0.1  # the tip is kept: what the polygon's later steps must take out
    vertices = simplify_lap(path, PolygonConfig())
    assert len(vertices) == len(L_SHAPE) and off(vertices) < 0.03


def test_an_excursion_off_a_straight_edge_leaves_no_vertex_on_it():
    # 3 m along the L's 10 m bottom edge the follower loops 0.3 m out and back over 0.2 m: Douglas-Peucker
    # keeps the loop's tip and its feet, the short-edge merge drops the tip, and the feet stayed as vertices
    # on the straight edge (a pentagon recorded through the serial mock with a sixth vertex 0.01 m off its
    # edge, about one lap in ten; here two more vertices before the change).
    path = traced(L_SHAPE, 1.0, wiggle=0.04, start=1.0)[:-1]
    on_bottom = np.abs(path[:, 1]) < 0.1
    across = np.abs(path[:, 0] - 3.0)
    path[:, 1] -= np.where(on_bottom & (across < 0.1), 0.3 * (1.0 - across / 0.1), 0.0)
    vertices = simplify_lap(path, PolygonConfig())
    assert len(vertices) == len(L_SHAPE)
    nearest = np.min(np.hypot(*(vertices[:, None, :] - L_SHAPE[None, :, :]).transpose(2, 0, 1)), axis=0)
    assert nearest.max() < 0.03


def test_the_recorded_map_validates_as_any_map_does():
    path = traced(L_SHAPE, 1.0, wiggle=0.04, start=1.0)[:-1]
    boundary = recorded_map(path, PolygonConfig(), "garden")
    again = map_from_geojson(boundary.to_geojson())
    assert again.name == "garden" and np.allclose(again.vertices, boundary.vertices)
    assert again.area == pytest.approx(76.0, rel=0.01)
