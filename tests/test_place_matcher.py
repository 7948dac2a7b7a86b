"""antnav's land navigation: turning functions on a grid, the FFT fit at every offset, the posterior over
places, twins, holes, curved maps, the rigid fit of a distorted path, and the odometry calibration."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from antnav.localization.boundary_map import load_map, map_from_geojson
from antnav.localization.dominant_points import DominantPointConfig
from antnav.localization.geometry import rotation, wrap_angle
from antnav.localization.land_navigation import MatchStatus
from antnav.localization.odometry_calibration import (
    GATED_AFTER,
    OdometryCalibration,
    OdometryConfig,
    drift_to_ratio,
    ratio_to_drift,
    turning_content,
)
from antnav.localization.place_matcher import (
    PlaceMatchConfig,
    PlaceMatcher,
    closest_point_fit,
    newest_part,
    path_length,
    point_to_line_fit,
    undistort,
)
from antnav.localization.turning import (
    Priors,
    cell_headings,
    fit_at,
    fit_ring,
    make_ring,
    path_cells,
    self_match_cost,
)

OFFSET = (0.3, 0.0)
FREE = Priors(drift_sigma=1.0, scale_sigma=1.0, temperature=0.05)


def polygon(outer, holes=()):
    rings = [[*r, r[0]] for r in (outer, *holes)]
    return map_from_geojson({"type": "Polygon", "coordinates": rings}, name="test")


def circle(radius, n, centre=(0.0, 0.0)):
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=1).tolist()


def ring_points(ring, arcs):
    """Exact points of the map ring (corners included) at forward arcs: the ring's own grid interpolation
    would cut every corner by a few centimetres."""
    vertices = RINGS[id(ring)]
    closed = np.vstack([vertices, vertices[:1]])
    knots = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(closed, axis=0).T))])
    a = np.mod(arcs, knots[-1])
    return np.stack([np.interp(a, knots, closed[:, 0]), np.interp(a, knots, closed[:, 1])], axis=1)


def odometry_path(ring, start, stop, drift=0.0, scale=0.0, angle=0.7, shift=(3.0, -2.0), spacing=0.05):
    """The ring from forward arc ``start`` to ``stop`` as a distorted odometry would trace it.

    Relative to the newest point, a point u metres back has turned (1 + scale) times the truth and drifted
    by drift * u (in forward terms: the odometry gains -drift rad per metre); then a rigid transform.
    """
    vertices = RINGS[id(ring)]
    closed = np.vstack([vertices, vertices[:1]])
    corners = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(closed, axis=0).T))])
    period = corners[-1]
    laps = np.arange(math.floor(start / period), math.ceil(stop / period) + 1)
    corner_arcs = (corners[None, :] + period * laps[:, None]).ravel()
    s = np.unique(np.concatenate([np.arange(start, stop, spacing), [stop], corner_arcs]))
    s = s[(s >= start) & (s <= stop)]
    truth = ring_points(ring, s)
    seg = np.diff(truth, axis=0)
    lengths = np.hypot(*seg.T)
    keep = lengths > 1e-9
    seg, lengths, mid = seg[keep], lengths[keep], (0.5 * (s[1:] + s[:-1]))[keep]
    heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    u = s[-1] - mid  # backward arc of each segment
    distorted = heading[-1] + (1.0 + scale) * (heading - heading[-1]) + drift * u
    steps = np.stack([np.cos(distorted), np.sin(distorted)], axis=1) * lengths[:, None]
    points = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])
    return points @ rotation(angle).T + np.asarray(shift)


#: The vertices each test ring was made from (keyed by the ring object), for exact paths along it.
RINGS: dict[int, np.ndarray] = {}


def test_cell_headings_average_the_step_function():
    # east 1 m then north 1 m: cells of 0.5 m see 0, 0, pi/2, pi/2; a cell across the corner sees the mean
    path = [[0, 0], [1, 0], [1, 1]]
    np.testing.assert_allclose(cell_headings(path, [0, 0.5, 1.0, 1.5, 2.0]), [0, 0, math.pi / 2, math.pi / 2])
    np.testing.assert_allclose(cell_headings(path, [0.75, 1.25]), [math.pi / 4])


def test_a_ring_residual_is_periodic_with_zero_mean():
    ring = make_ring(load_map("paper-map-1").vertices, 0, 1, 0.1)
    assert ring.cells == 400 and ring.step == pytest.approx(0.1)
    assert abs(ring.residual.mean()) < 1e-12
    assert ring.turn_rate == pytest.approx(2 * math.pi / 40)
    np.testing.assert_allclose(ring.point_at([0.0, 10.0, 40.0, 45.0]), [[0, 0], [10, 0], [0, 0], [5, 0]], atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(
    end=st.floats(0.0, 53.2),
    length=st.floats(20.0, 40.0),
    drift=st.floats(-0.05, 0.05),
    scale=st.floats(-0.04, 0.04),
)
def test_any_stretch_of_boundary_is_found_whatever_the_odometry_distortion(end, length, drift, scale):
    """20-40 m of paper-map-2, a wheel-radius ratio up to 1.2 % and a wheel-base error up to 4 %."""
    nav = matcher(load_map("paper-map-2"))
    match = nav.match(odometry_path(nav.rings[0], end - length, end, drift, scale))
    assert match.status == MatchStatus.MATCHED
    circumference = nav.rings[0].circumference
    error = (match.best.arc - end + 0.5 * circumference) % circumference - 0.5 * circumference
    assert abs(error) <= 0.3


def test_a_turn_scale_is_measured_where_corners_turn_both_ways():
    """paper-map-2's notches turn left and right: there the wheel-base error cannot pass for a drift."""
    nav = matcher(load_map("paper-map-2"))
    ring = nav.rings[0]
    for drift, scale in ((0.0, 0.03), (0.04, -0.03), (-0.02, 0.0)):
        fit = nav.fit(odometry_path(ring, 0.0, 36.0, drift, scale), ring, FREE)
        best = int(np.argmin(fit.cost))
        assert fit.scale[best] == pytest.approx(scale, abs=0.005)
        assert fit.drift[best] == pytest.approx(drift, abs=0.004)


def test_fit_at_one_offset_equals_the_fft_fit_at_that_offset():
    ring = plain_ring(load_map("paper-map-1"))
    path = path_cells(odometry_path(ring, 3.0, 25.0, 0.02, -0.01), ring.step)
    priors = Priors(0.05, 0.03, 0.05)
    everywhere = fit_ring(path, ring, priors)
    for arc in (25.0, 7.3, 31.9):
        one = fit_at(path, ring, arc, priors)
        k = round(arc / ring.step) % ring.cells
        for name in ("cost", "drift", "scale", "log_evidence"):
            assert getattr(one, name)[0] == pytest.approx(getattr(everywhere, name)[k], rel=1e-7, abs=1e-9)


def test_a_path_longer_than_the_ring_is_folded_onto_it():
    ring = plain_ring(load_map("paper-map-1"))
    path = path_cells(odometry_path(ring, 5.0, 5.0 + 1.5 * ring.circumference), ring.step)
    fit = fit_ring(path, ring, FREE)
    assert int(np.argmin(fit.cost)) * ring.step == pytest.approx(25.0, abs=0.11)


def test_self_match_finds_the_symmetry_of_a_rectangle_and_none_of_an_l():
    rectangle = make_ring([[0, 0], [4, 0], [4, 2], [0, 2]], 0, 1, 0.1)
    cost = self_match_cost(rectangle, upsample=8)  # entry k: a shift of k / 8 cells
    assert cost[0] == pytest.approx(0.0, abs=1e-9) and cost[60 * 8] == pytest.approx(0.0, abs=1e-9)  # half a lap
    assert cost[20 * 8] > 1.0  # a quarter lap: a long edge onto a short one
    odd = make_ring([[0, 0], [4.05, 0], [4.05, 2], [0, 2]], 0, 1, 0.1, blur=0.25)  # 121 cells: half a lap between two
    assert odd.cells % 2 == 1 and self_match_cost(odd, upsample=8).reshape(-1)[odd.cells * 4] < 0.05
    l_shape = make_ring(load_map("paper-map-1").vertices, 0, 1, 0.1)
    shifts = np.arange(l_shape.cells * 8) * l_shape.step / 8
    away = np.minimum(shifts, l_shape.circumference - shifts) > 1.0
    assert self_match_cost(l_shape)[away].min() > 1.0


def matcher(boundary, **kw):
    nav = PlaceMatcher(boundary, PlaceMatchConfig(**kw), OFFSET)
    for ring, vertices in zip(nav.rings, [boundary.vertices, *boundary.holes], strict=True):
        RINGS[id(ring)] = vertices
    return nav


def plain_ring(boundary, step=0.1):
    ring = make_ring(boundary.vertices, 0, 1, step)
    RINGS[id(ring)] = boundary.vertices
    return ring


def test_a_long_enough_path_matches_its_place_and_a_short_one_does_not():
    nav = matcher(load_map("paper-map-1"))
    ring = nav.rings[0]
    assert nav.match(odometry_path(ring, 0.0, 3.0)).status == MatchStatus.TOO_SHORT
    vague = nav.match(odometry_path(ring, 1.0, 7.0))  # one corner: looks like any convex corner
    assert vague.status == MatchStatus.NO_MATCH
    sure = nav.match(odometry_path(ring, 10.0, 26.0, drift=0.03, scale=0.02))
    assert sure.status == MatchStatus.MATCHED
    assert sure.best.ring == 0 and sure.best.arc == pytest.approx(26.0, abs=0.15)
    assert sure.best.probability >= 0.999 and sure.best.drift == pytest.approx(0.03, abs=0.01)


def test_a_rectangle_is_ambiguous_between_its_twins():
    rectangle = polygon([[0, 0], [8, 0], [8, 4], [0, 4]])
    nav = matcher(rectangle)
    assert nav.symmetric
    match = nav.match(odometry_path(nav.rings[0], 2.0, 2.0 + 30.0))
    assert match.status == MatchStatus.AMBIGUOUS
    arcs = sorted(round(p.arc) for p in match.places[:2])
    assert arcs == [8, 20]  # 32 m and 32 - 12 m: the two opposite places
    assert match.best.probability + match.twin_probability >= 0.999


def test_a_circle_never_matches():
    nav = matcher(polygon(circle(5.0, 400)))
    assert nav.symmetric
    match = nav.match(odometry_path(nav.rings[0], 0.0, 25.0))
    assert match.status in (MatchStatus.AMBIGUOUS, MatchStatus.NO_MATCH)


def test_a_flower_bed_is_a_ring_of_its_own_travelled_clockwise():
    bed = circle(1.5, 60, centre=(8.0, 5.0))
    bed[10] = [8.0 + 2.5 * math.cos(2 * math.pi * 10 / 60), 5.0 + 2.5 * math.sin(2 * math.pi * 10 / 60)]  # a bump
    garden = polygon([[0, 0], [16, 0], [16, 10], [0, 10]], holes=[bed])
    nav = matcher(garden)
    assert [r.winding for r in nav.rings] == [1, -1]
    hole = nav.rings[1]
    match = nav.match(odometry_path(hole, 2.0, 2.0 + 1.3 * hole.circumference))
    assert match.status == MatchStatus.MATCHED and match.best.ring == 1


def test_a_dense_curved_map_matches_in_little_memory():
    """5,000 vertices: a blob whose radius varies smoothly; the matcher's memory grows with the circumference."""
    a = np.linspace(0.0, 2.0 * math.pi, 5000, endpoint=False)
    r = 12.0 + 2.0 * np.sin(3 * a) + 1.0 * np.cos(5 * a + 0.4)
    blob = polygon(np.stack([r * np.cos(a), r * np.sin(a)], axis=1).tolist())
    tracemalloc.start()
    nav = matcher(blob)
    ring = nav.rings[0]
    match = nav.match(odometry_path(ring, 20.0, 50.0, drift=-0.02))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 50e6
    assert match.status == MatchStatus.MATCHED and match.best.arc == pytest.approx(50.0, abs=0.3)


def test_undistort_inverts_the_odometry_distortion():
    ring = plain_ring(load_map("paper-map-2"), 0.05)
    truth = odometry_path(ring, 5.0, 30.0, angle=0.0, shift=(0.0, 0.0))
    bent = odometry_path(ring, 5.0, 30.0, drift=0.04, scale=-0.03, angle=0.0, shift=(0.0, 0.0))
    straight = undistort(bent, 0.04, -0.03)
    # both end at the same point with the same heading: compare them aligned at their newest point
    aligned = straight - straight[-1] + truth[-1]
    assert np.abs(aligned - truth).max() < 0.03


def test_the_pose_of_a_match_is_the_robot_pose_in_the_map():
    field = load_map("paper-map-2")
    nav = matcher(field)
    ring = nav.rings[0]
    angle, shift = -0.4, np.array([1.5, 2.5])
    path = odometry_path(ring, 8.0, 30.0, drift=0.02, scale=0.02, angle=angle, shift=shift)
    match = nav.match(path)
    assert match.status == MatchStatus.MATCHED
    # the sensor is on the ring at arc 30 heading along it; the robot 0.3 m behind
    seg = ring.point_at(30.05) - ring.point_at(29.95)
    heading = math.atan2(seg[1], seg[0])
    sensor = ring.point_at(30.0)
    true_pose = np.array([*(sensor - 0.3 * np.array([math.cos(heading), math.sin(heading)])), heading])
    end = np.diff(path[-3:], axis=0)[-1]
    odom_heading = math.atan2(end[1], end[0])
    odom_pose = np.array([*(path[-1] - 0.3 * np.array([math.cos(odom_heading), math.sin(odom_heading)])), odom_heading])
    estimate, residual = nav.estimate(path, match.best, odom_pose, path)
    assert np.hypot(*(estimate[:2] - true_pose[:2])) < 0.05
    # The heading is off by what the undistortion misses (the fitted turn scale 0.007 of the true 0.02):
    # 0.0195 rad with point-to-point steps, 0.0202 with point-to-line ones.
    assert abs(wrap_angle(estimate[2] - true_pose[2])) < 0.025
    assert residual < 0.05


def test_ratio_and_drift_convert_both_ways():
    assert ratio_to_drift(1.01, 0.235) == pytest.approx(0.0424, abs=2e-4)  # a 23.5 m curve for "straight"
    for ratio in (0.97, 1.0, 1.02):
        assert drift_to_ratio(ratio_to_drift(ratio, 0.235), 0.235) == pytest.approx(ratio, rel=1e-12)


def test_the_calibration_corrects_increments_and_learns_from_fits():
    cal = OdometryCalibration(
        OdometryConfig(wheel_base_scale=1.03, wheel_ratio=1.01, learn=True), DominantPointConfig()
    )
    dtheta = cal.correct(0.1, 0.0, 0.05)[2]
    assert dtheta == pytest.approx((0.05 - ratio_to_drift(1.01, 0.235) * 0.1) / 1.03)
    assert cal.raw_pose[2] == pytest.approx(0.05)  # the raw odometry is kept as it came
    learner = OdometryCalibration(OdometryConfig(learn=True), DominantPointConfig())
    # the raw path turned 2 % too much and gained 0.04 rad/m: taken at once, before its window is complete
    assert learner.update(0.02, -0.04, information=5.0, length=25.0) is not None
    assert learner.wheel_base_scale == pytest.approx(1.02) and learner.drift == pytest.approx(0.04)
    assert learner.update(0.2, 0.0, 5.0, 25.0) is None  # 20 %: not this robot
    assert learner.update(math.nan, 0.0, 5.0, 25.0) is None and learner.update(0.02, 0.0, 0.0, 25.0) is None
    assert learner.updates == 1 and learner.windows == 0
    for _ in range(GATED_AFTER):
        learner.next_window()
        assert learner.update(0.02, -0.04, 5.0, 25.0) is not None
    learner.next_window()
    # once a few windows agree, a fit far from them is a slip or a wrong place, not the robot
    assert learner.update(0.02 + 0.06, -0.04, 5.0, 25.0) is None
    assert learner.update(0.02, -0.04 - 0.25, 5.0, 25.0) is None
    assert learner.wheel_base_scale == pytest.approx(1.02) and learner.windows == GATED_AFTER + 1


def _windowed_estimate(scale: float, sigma: float, windows: int, fits_per_window: int, seed: int) -> tuple[float, int]:
    """The estimate after ``windows`` disjoint windows, each fitted ``fits_per_window`` times (the fits of a
    window share its path, so they share its error, plus a little of their own), and how many it took in."""
    rng = np.random.default_rng(seed)
    cal = OdometryCalibration(OdometryConfig(learn=True), DominantPointConfig())
    for _ in range(windows):
        window_error = rng.normal(0.0, sigma)
        for _ in range(fits_per_window):
            cal.update(scale - 1.0 + window_error + rng.normal(0.0, 0.1 * sigma), 0.0, 4.0, 30.0)
        cal.next_window()
    return cal.wheel_base_scale, cal.windows


def test_the_estimate_of_disjoint_windows_converges_as_one_over_the_square_root_of_their_number():
    sigma = 0.02  # one 20-40 m window of a Create 2 on a lawn knows the scale to about 2 %
    spread = {}
    for n in (1, 4, 16):
        estimates, taken = np.array([_windowed_estimate(1.03, sigma, n, 5, seed) for seed in range(300)]).T
        assert taken.sum() >= 0.97 * n * 300  # the gate turns away only the odd window 2.5 sigma off
        errors = estimates - 1.03
        assert abs(errors.mean()) < 3 * sigma / math.sqrt(n * 300)  # unbiased
        spread[n] = float(np.sqrt(np.mean(errors**2)))
        # many fits of one window are worth one window, not five
        assert spread[n] == pytest.approx(sigma / math.sqrt(n), rel=0.15)
    assert spread[16] < 0.3 * spread[1]


def test_windows_that_say_more_about_the_turn_scale_weigh_more():
    cal = OdometryCalibration(OdometryConfig(learn=True), DominantPointConfig())
    cal.update(0.04, 0.0, information=1.0, length=20.0)  # a window along straight edges: few corners
    cal.next_window()
    cal.update(0.01, 0.0, information=9.0, length=20.0)  # a window round several corners
    cal.next_window()
    assert cal.wheel_base_scale == pytest.approx(1.0 + (0.04 * 1.0 + 0.01 * 9.0) / 10.0)


def test_a_window_ends_with_its_contact_or_when_full_and_the_next_starts_at_the_newest_corner():
    def walk_an_l(cal: OdometryCalibration) -> float:
        """30 m along an L (a quarter turn halfway): the raw path's length."""
        for step in range(600):
            cal.correct(0.05, 0.0, math.pi / 2 if step == 300 else 0.0)
            cal.observe_sensor((0.0, 0.0))
        return path_length(cal.raw_points())

    cal = OdometryCalibration(OdometryConfig(learn=True, max_window=40.0), DominantPointConfig())
    assert walk_an_l(cal) == pytest.approx(30.0, abs=0.3)
    cal.update(0.01, 0.0, 4.0, 30.0)
    assert cal.windows == 0  # not full yet: later fits of the same window replace this one
    cal.update(0.02, 0.0, 4.0, 30.0)
    assert cal.windows == 0 and cal.wheel_base_scale == pytest.approx(1.02)
    cal.forget_path()  # the contact ended: the window's latest fit counts, once
    assert cal.windows == 1 and cal.wheel_base_scale == pytest.approx(1.02)
    assert path_length(cal.raw_points()) == 0.0
    assert walk_an_l(cal) == pytest.approx(30.0, abs=0.3)
    cal.update(0.0, 0.0, 4.0 * 40.0 / 30.0, 40.0)  # a full window joins at once (as much turning per metre)
    assert cal.windows == 2 and cal.wheel_base_scale == pytest.approx(1.01)
    # the next window starts at the newest corner: the L's second leg
    assert path_length(cal.raw_points()) == pytest.approx(15.0, abs=0.3)


def test_turning_content_counts_corners_not_straight_edges():
    arcs = np.arange(0.0, 20.0, 0.1) + 0.05
    straight = turning_content(np.zeros_like(arcs), arcs, 0.1)
    drifting = turning_content(0.01 * arcs + 0.3, arcs, 0.1)  # a steady turn is what the drift explains
    corner = turning_content(np.where(arcs < 10.0, 0.0, math.pi / 2), arcs, 0.1)
    corners = turning_content(np.where((arcs > 5.0) & (arcs < 15.0), math.pi / 2, 0.0), arcs, 0.1)
    assert straight == pytest.approx(0.0, abs=1e-12) and drifting == pytest.approx(0.0, abs=1e-12)
    assert corner > 0.0 and corners > corner


def test_a_path_whose_old_part_is_from_elsewhere_is_matched_on_its_newest_part():
    """Carried from one place to another while following (the odometry did not notice): the chain before
    the move fits nowhere, so the newest part decides."""
    nav = matcher(load_map("paper-map-2"))
    ring = nav.rings[0]
    before = odometry_path(ring, 2.0, 14.0, angle=0.0, shift=(0.0, 0.0))
    after = odometry_path(ring, 30.0, 50.0, angle=0.0, shift=(0.0, 0.0))
    heading_before = np.arctan2(*(before[-1] - before[-2])[::-1])
    heading_after = np.arctan2(*(after[1] - after[0])[::-1])
    # the odometry goes on from where it was, in the direction it had
    joined = (after - after[0]) @ rotation(heading_before - heading_after).T + before[-1]
    match = nav.match(np.vstack([before, joined[1:]]))
    assert match.status == MatchStatus.MATCHED and match.best.arc == pytest.approx(50.0, abs=0.3)
    assert match.path_length < 20.5


def test_newest_part_cuts_a_polyline_by_arc_length():
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0]])
    np.testing.assert_allclose(newest_part(line, 7.0), [[8.0, 0.0], [10.0, 0.0], [10.0, 5.0]])
    np.testing.assert_allclose(newest_part(line, 99.0), line)


def test_point_to_line_steps_pin_the_position_along_shallow_corners_where_point_to_point_ones_creep():
    # Three edges turning by 20 degrees twice, as a garden's: the position along them is pinned only by the
    # shallow corners. Both fits start 0.3 m back along the first edge and get eight iterations.
    turns = np.cumsum([0.0, math.radians(20), math.radians(20)])
    corners = np.concatenate([[[0.0, 0.0]], np.cumsum(4.0 * np.stack([np.cos(turns), np.sin(turns)], axis=1), axis=0)])
    line = np.vstack(
        [corners[0] - [2.0, 0.0], corners, corners[-1] + 2.0 * np.array([math.cos(turns[-1]), math.sin(turns[-1])])]
    )
    knots = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))])
    s = np.arange(1.0, knots[-1] - 1.0, 0.2)
    points = np.stack([np.interp(s, knots, line[:, 0]), np.interp(s, knots, line[:, 1])], axis=1)
    weights = np.ones(len(points))
    start = np.array([-0.3, 0.0])
    _, p2l, residual = point_to_line_fit(line, points, weights, 0.0, start, 8)
    _, p2p, _ = closest_point_fit(line, points, weights, 0.0, start, 8)
    assert np.hypot(*p2l) < 0.01 and residual < 0.005
    assert np.hypot(*p2p) > 0.05  # what left the poses on garden maps 0.12 m behind


def test_a_path_round_an_elliptic_bed_is_ambiguous_between_its_halves():
    # garden_edge-0's bed: a 4.7 m ellipse, its twin half a lap (23.5 cells) on. The posterior's hill around
    # the best place spans most of a half lap; counted within place_radius only (and half-cell shifts
    # rounded to even), the twin's mass fell short and the halves became two hypotheses, whose mixture lay
    # inside the bed.
    nav = matcher(load_map("family:garden_edge-0"))
    hole = nav.rings[1]
    assert any(t.ring == t.other == 1 for t in nav.twins)
    for laps in (1.2, 2.5):
        match = nav.match(odometry_path(hole, 1.0, 1.0 + laps * hole.circumference, drift=0.02))
        assert match.status == MatchStatus.AMBIGUOUS
        assert {p.ring for p in match.places} == {1}
        assert match.best.probability + match.twin_probability >= 0.999


def test_a_nearly_symmetric_pond_has_twins_half_a_lap_apart_and_a_round_lawn_has_none():
    # The pond's halves differ by 0.19 rad^2 m over a lap, less than the 0.35 a decision at 0.999 needs:
    # its posterior stayed at 0.8-0.98 for 1200 s. The lawn's differ by 0.65.
    pond = matcher(load_map("family:curved-0"))
    assert pond.config.twin_cost == pytest.approx(0.05 * math.log(999.0))
    shifts = [t.shift for t in pond.twins]
    assert len(shifts) == 1 and shifts[0] == pytest.approx(0.5 * pond.rings[0].circumference, abs=0.2)
    assert not matcher(load_map("family:curved-1")).symmetric
    ring = pond.rings[0]
    match = pond.match(odometry_path(ring, 3.0, 3.0 + 0.95 * ring.circumference, drift=0.01))
    assert match.status == MatchStatus.AMBIGUOUS
