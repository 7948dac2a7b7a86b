"""Tape boundaries (``--boundary line:WIDTH``): the marking, the worlds' rendering, the filter's sensor model,
the wall follower's side memory, and the bench and mock options."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from antnav.cli.main import main
from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS
from antnav.evaluation.bench import LocalizationRun, localization_run
from antnav.firmware_mock.profiles import IDEAL_CREATE2, PAPER, world_profile
from antnav.firmware_mock.sensors import CliffSensorConfig, CliffSensors
from antnav.firmware_mock.server import build_session, serve_mock
from antnav.firmware_mock.world import build_world
from antnav.localization.boundary_map import BoundaryMap, load_map
from antnav.localization.geometry import rotation, sensor_points
from antnav.localization.marking import REGION, MarkingError, parse_marking
from antnav.localization.particle_filter import ParticleFilter, ParticleFilterConfig
from antnav.localization.tape_side import CORNER_STRETCH, TapeSideConfig, TapeSides, least_turning
from antnav.localization.wall_follower import Mode

TAPE = parse_marking("line:0.05")
FRONT_RIGHT = CLIFF_SENSOR_POSITIONS["front-right"]


@pytest.fixture(scope="module")
def field():
    return load_map("paper-map-1")


@pytest.fixture(scope="module")
def holed():
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    hole = np.array([[4.0, 4.0], [4.0, 6.0], [6.0, 6.0], [6.0, 4.0]])  # clockwise, as holes are stored
    return BoundaryMap("holed", square, (hole,))


def pose_with_sensor_at(point, heading=-math.pi / 2, offset=FRONT_RIGHT):
    """The robot pose (x, y, theta) that puts the sensor at ``offset`` on ``point``."""
    xy = np.asarray(point, dtype=float) - rotation(heading) @ np.asarray(offset)
    return np.array([xy[0], xy[1], heading])


# -- the marking ------------------------------------------------------------------------------------------
def test_the_marking_parses_region_and_tape_widths():
    assert parse_marking("region") is REGION and not REGION.tape
    assert parse_marking("line:0.05").width == 0.05 and parse_marking(" LINE:0.1 ").width == 0.1
    assert TAPE.as_dict() == {"kind": "line", "width": 0.05, "spec": "line:0.05"}
    assert parse_marking(TAPE.spec) == TAPE


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("line:0", "must be positive"),
        ("line:-1", "must be positive"),
        ("line:abc", "is not a number"),
        ("line:nan", "must be positive"),
        ("line:", "has no tape width"),
        ("line:0.01", "narrower than 0.02 m"),
        ("line:0.5", "use --boundary region"),
        ("tape:0.05", "unknown boundary kind"),
        ("region:1", "unknown boundary kind"),
    ],
)
def test_bad_markings_name_the_problem_and_the_fix(text, fragment):
    with pytest.raises(MarkingError, match=fragment) as caught:
        parse_marking(text)
    assert "\n" not in str(caught.value)


# -- the world renders the tape ---------------------------------------------------------------------------
def test_the_tape_is_within_half_its_width_of_every_ring_holes_included(holed):
    points = np.random.default_rng(1).uniform(-1.0, 11.0, (20_000, 2))
    near = holed.distance_to_boundary(points) <= 0.025
    np.testing.assert_array_equal(holed.on_tape(points, 0.05), near)
    assert near.sum() > 100  # the sample does reach the tape, around the hole too
    on_hole_ring = np.array([[5.0, 4.01], [5.0, 3.99], [5.0, 4.03]])
    np.testing.assert_array_equal(holed.reads_floor(on_hole_ring, 0.05), [False, False, True])
    np.testing.assert_array_equal(holed.reads_floor(on_hole_ring), holed.contains(on_hole_ring))


@pytest.mark.parametrize(
    ("across", "floor"), [(0.0, False), (0.02, False), (-0.02, False), (0.03, True), (-0.03, True)]
)
def test_the_paper_world_reads_tape_on_the_tape_and_floor_on_both_sides(field, across, floor):
    # The edge y = 0 of paper-map-1: +across is inside the field.
    pose = pose_with_sensor_at((5.0, across))
    world = build_world(PAPER, field, np.random.default_rng(0), 0.0, start=pose, marking=TAPE)
    assert world.reads_floor(FRONT_RIGHT) is floor
    assert world.binary_reading(FRONT_RIGHT) is floor
    assert world.inside(FRONT_RIGHT) is (across > 0.0)  # the field itself is still the polygon
    sensors = CliffSensors(CliffSensorConfig(sigma=0.0, noise_factor=0.0), np.random.default_rng(0))
    reading = sensors.read(world)
    front_right = 2  # CLIFF_ORDER
    assert reading.signals[front_right] == (2600 if floor else 700)
    assert reading.inside[front_right] is floor


def test_the_create2_world_shows_the_darker_tape_level_on_the_tape_and_the_floor_beyond_it(field):
    profile = world_profile("create2", IDEAL_CREATE2)
    config = CliffSensorConfig(noise_factor=0.0)
    signals = {}
    for across in (0.1, 0.0, -0.1):
        world = build_world(
            profile, field, np.random.default_rng(0), 0.0, start=pose_with_sensor_at((5.0, across)), marking=TAPE
        )
        values, floor = world.cliff_signals(np.array([FRONT_RIGHT]), config, np.random.default_rng(0))
        signals[across] = (int(values[0]), bool(floor[0]), world.binary_reading(FRONT_RIGHT))
    assert signals == {0.1: (2600, True, True), 0.0: (300, False, False), -0.1: (2600, True, True)}


def test_the_mock_renders_the_tape_with_the_create2_tape_level_as_its_cliff_threshold(field):
    profile = world_profile("create2", IDEAL_CREATE2)
    session = build_session(field, seed=0, start=pose_with_sensor_at((5.0, 0.0)), world=profile, marking=TAPE)
    config = session.robot.cliff_sensors.config
    assert (config.field_level, config.outside_level) == (2600.0, 300.0)
    assert session.robot.world.reads_floor(FRONT_RIGHT) is False


# -- the particle filter's sensor model --------------------------------------------------------------------
def test_a_tape_reading_is_likely_only_for_particles_with_the_sensor_on_the_tape(field):
    pf = ParticleFilter(field, FRONT_RIGHT, ParticleFilterConfig(n_particles=4), np.random.default_rng(0), 0.05)
    pf.seed_gaussian((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), n=4)
    # sensor on the tape, 0.2 m inside, 0.2 m outside (past the tape), and on the tape at another edge
    pf.particles = np.array(
        [
            pose_with_sensor_at((5.0, 0.0)),
            pose_with_sensor_at((5.0, 0.2)),
            pose_with_sensor_at((5.0, -0.2)),
            pose_with_sensor_at((0.01, 5.0), heading=math.pi),
        ]
    )
    np.testing.assert_array_equal(pf.sensor_reads_floor(), [False, True, True, False])
    pf.update(False)  # "tape": likelihood w_hat = 0.8 where the sensor is on it, 0.2 elsewhere
    np.testing.assert_allclose(pf.weights, [0.4, 0.1, 0.1, 0.4])
    assert pf.predicted_floor_fraction() == pytest.approx(0.2)


def test_the_filter_asks_the_same_question_as_the_world(holed):
    rng = np.random.default_rng(3)
    pf = ParticleFilter(holed, FRONT_RIGHT, ParticleFilterConfig(n_particles=5000), rng, 0.05)
    pf.seed_uniform()
    sensors = sensor_points(pf.particles, FRONT_RIGHT)
    np.testing.assert_array_equal(pf.sensor_reads_floor(), holed.reads_floor(sensors, 0.05))


# -- the wall follower's side memory ------------------------------------------------------------------------
def feed(sides, path, floors, headings, mode):
    """Step ``sides`` along sensor points with their raw readings and robot headings (the robot's position is
    the sensor's: the side memory uses it only as the pose to home to); the last field reading."""
    out = None
    for point, floor, heading in zip(path, floors, headings, strict=True):
        out = sides.step(floor, tuple(point), (point[0], point[1], heading), mode)
    return out


def straight(start, heading, step, n):
    return np.asarray(start) + np.outer(np.arange(n) * step, [math.cos(heading), math.sin(heading)])


def test_driving_straight_through_the_tape_is_a_crossing_both_ways():
    sides = TapeSides(TapeSideConfig(0.05), 0.05)
    # the tape is y in [-0.025, 0.025]; searching downwards from y = 0.2 at 1.5 cm per reading
    path = straight((0.0, 0.2), -math.pi / 2, 0.015, 40)
    floors = np.abs(path[:, 1]) > 0.025
    assert feed(sides, path, floors, [-math.pi / 2] * 40, Mode.SEARCH) is False
    assert sides.beyond and sides.crossings == 1
    back = straight(path[-1], math.pi / 2, 0.015, 40)
    assert feed(sides, back, np.abs(back[:, 1]) > 0.025, [math.pi / 2] * 40, Mode.SEARCH) is True
    assert not sides.beyond and sides.crossings == 2


def test_two_noisy_tape_readings_are_no_crossing():
    sides = TapeSides(TapeSideConfig(0.05), 0.05)
    path = straight((0.0, 1.0), -math.pi / 2, 0.015, 10)
    floors = [True, True, False, False, True, True, True, True, True, True]
    assert feed(sides, path, floors, [-math.pi / 2] * 10, Mode.SEARCH) is True
    assert not sides.beyond and sides.crossings == 0


def test_a_crossing_with_a_flipped_reading_at_each_end_is_still_a_crossing():
    """Searching at 5 mm per reading (the tape search speed), the first tape reading comes a step late and
    the first floor reading beyond a step early: the chord is short of 90 % of the width, but the visit's
    tape readings span more than half of it."""
    sides = TapeSides(TapeSideConfig(0.05), 0.05)
    path = straight((0.0, 0.1), -math.pi / 2, 0.005, 50)
    floors = np.abs(path[:, 1]) > 0.025
    on = np.flatnonzero(~floors)
    floors[on[0]] = floors[on[-1]] = True  # the readings at both edges of the tape flipped
    chord = abs(path[on[-1], 1] - path[on[0] + 1, 1])
    assert chord < 0.9 * 0.05 - 0.0025
    assert feed(sides, path, floors, [-math.pi / 2] * 50, Mode.SEARCH) is False
    assert sides.beyond and sides.crossings == 1
    assert sides.tape_pose == pytest.approx((*path[on[0] + 1], -math.pi / 2))


def test_noisy_readings_at_the_search_speed_neither_cross_nor_mark_the_tape():
    sides = TapeSides(TapeSideConfig(0.05), 0.05)
    path = straight((0.0, 1.0), -math.pi / 2, 0.005, 12)
    floors = [True, True, False, False, True, True, False, True, False, True, True, True]
    assert feed(sides, path, floors, [-math.pi / 2] * 12, Mode.SEARCH) is True
    assert not sides.beyond and sides.crossings == 0 and sides.tape_pose is None


def test_a_visit_that_turns_back_out_of_the_tape_while_following_is_a_bounce():
    sides = TapeSides(TapeSideConfig(0.05), 0.05)
    # following along +x just inside the tape (y = 0.035) long enough for the heading average to settle
    run_in = straight((-1.2, 0.035), 0.0, 0.015, 80)
    feed(sides, run_in, [True] * 80, [0.0] * 80, Mode.FOLLOW)
    # an arc of radius 0.5 m that dips 1.5 cm into the tape and comes back out over the same edge
    angles = np.linspace(-0.35, 0.35, 40)  # the heading along the arc: it turns left
    arc = np.c_[0.5 * np.sin(angles), 0.51 - 0.5 * np.cos(angles)]  # lowest at y = 0.01, ends at y = 0.04
    floors = np.abs(arc[:, 1]) > 0.025
    assert not floors.all() and floors[0] and floors[-1]
    assert feed(sides, arc, floors, angles, Mode.FOLLOW) is True
    assert not sides.beyond and sides.crossings == 0


def test_the_least_turning_within_a_stretch_is_the_sharpest_corner_there(field):
    assert least_turning(field) == pytest.approx(-math.pi / 2)  # paper-map-1's one reflex corner
    assert least_turning(field, CORNER_STRETCH) == pytest.approx(-math.pi / 2)
    two_reflex = load_map("paper-map-2")  # reflex corners 1 m apart (at (4, 4) and (3, 4)) and 2 m apart
    assert least_turning(two_reflex) == pytest.approx(-math.pi)
    assert least_turning(two_reflex, CORNER_STRETCH) == pytest.approx(-math.pi / 2)
    assert least_turning(two_reflex, 1.0) == pytest.approx(-math.pi)
    assert least_turning(field, 0.0) == pytest.approx(-math.pi / 2)


def test_turning_right_past_any_corner_without_meeting_the_tape_means_the_last_visit_crossed(field):
    """Believed over the field the follower turns right towards the tape after a visit; it meets it again
    within the sharpest corner's turn, unless the visit went through the tape and it is turning away."""
    corner = least_turning(field, CORNER_STRETCH)
    sides = TapeSides(TapeSideConfig(0.05, corner_turning=corner), 0.05)
    # following along +x, then a visit straight through the tape (believed over the field: taken for a bounce)
    run_in = straight((-1.0, 0.06), 0.0, 0.015, 40)
    feed(sides, run_in, [True] * 40, [0.0] * 40, Mode.FOLLOW)
    visit = straight((-0.4, 0.04), -0.5, 0.015, 16)
    floors = np.abs(visit[:, 1]) > 0.025
    assert floors[-3:].all() and visit[-1, 1] < -0.025
    first = int(np.argmin(floors))
    entry_pose = (float(visit[first][0]), float(visit[first][1]), -0.5)  # the first tape reading
    assert feed(sides, visit, floors, [-0.5] * 16, Mode.FOLLOW) is True and not sides.beyond
    # then turning right on the spot on the floor: the side flips once the turn exceeds the corner's
    headings = np.linspace(-0.5, -3.0, 200)
    spot = np.repeat(visit[-1:], 200, axis=0)
    results = [sides.step(True, tuple(p), (p[0], p[1], h), Mode.FOLLOW) for p, h in zip(spot, headings, strict=True)]
    turned_at = results.index(False)
    assert headings[turned_at] - (-0.5) == pytest.approx(corner - TapeSideConfig(0.05).corner_margin, abs=0.02)
    assert sides.beyond and sides.left_field_at == pytest.approx(entry_pose)


def test_a_right_turn_as_sharp_as_a_corner_keeps_the_side():
    sides = TapeSides(TapeSideConfig(0.05, corner_turning=-math.pi / 2), 0.05)
    headings = np.linspace(0.0, -math.pi / 2 - 0.2, 100)
    assert all(sides.step(True, (0.0, 0.0), (0.0, 0.0, h), Mode.FOLLOW) for h in headings)
    assert not sides.beyond and sides.left_field_at is None


def test_believed_beyond_a_visit_as_wide_as_the_tape_brings_the_sensor_back_over_the_field():
    """Beyond the tape every reading is "outside" and the follower turns left, back over the tape: a visit
    that spans the width ends over the field, however it curved; two noisy tape readings do not."""
    sides = TapeSides(TapeSideConfig(0.05), 0.05)
    sides.set_beyond(True)
    noise = straight((0.0, -0.1), 0.0, 0.015, 6)
    assert feed(sides, noise, [True, False, False, True, True, True], [0.0] * 6, Mode.FOLLOW) is False
    assert sides.beyond
    angles = np.linspace(0.3, 2.0, 30)  # turning left on an arc from below the tape up through it
    arc = np.c_[0.3 * np.sin(angles), -0.2 + 0.3 * (1 - np.cos(angles))]
    floors = np.abs(arc[:, 1]) > 0.025
    assert arc[0, 1] < -0.025 and arc[-1, 1] > 0.025
    assert feed(sides, arc, floors, angles, Mode.FOLLOW) is True
    assert not sides.beyond


def test_a_path_with_one_right_turn_is_no_place_on_tape_but_the_whole_l_is(field):
    """Along the tape's outer edge the follower goes round the field clockwise: one of its right turns at a
    convex corner fits paper-map-1 forwards only at the reflex corner (a unique, wrong place), but read
    backwards it fits every convex corner as well, so on tape the match is not used; a path with both
    kinds of corner fits forwards only."""
    from antnav.localization.config import make_config
    from antnav.localization.localizer import Localizer
    from antnav.localization.turning import points_at_arc

    localizer = Localizer(field, make_config("antnav", ["tape_width=0.05"]), np.random.default_rng(0), FRONT_RIGHT)
    navigator = localizer.navigator
    closed = np.vstack([field.vertices, field.vertices[:1]])
    outer_cw = points_at_arc(closed, np.arange(8.0, 12.4, 0.1))[::-1]  # (10, 2) down to (10, 0), west to (8, 0)
    match = navigator.match(outer_cw)
    # the newest point, 2 m past the turn, is put 2 m past the reflex corner (arc 18 m)
    assert match.status.value == "matched" and match.places[0].arc == pytest.approx(20.0, abs=0.3)
    assert localizer._traced_backwards(navigator, outer_cw, match)
    inner_ccw = points_at_arc(closed, np.arange(12.0, 26.0, 0.1))  # over (10, 4), (6, 4) and (6, 10)
    match = navigator.match(inner_ccw)
    assert match.status.value == "matched"
    assert not localizer._traced_backwards(navigator, inner_ccw, match)
    assert not localizer.tape.beyond


def test_after_a_forced_crossing_of_the_whole_tape_the_follower_comes_back_to_the_inner_edge(field):
    """Searching straight out of the field over the tape: the follower notices it crossed, turns back over the
    tape and follows its inner edge (the sensor within a few centimetres inside the tape's inner edge)."""
    start = pose_with_sensor_at((5.0, 0.5), heading=-math.pi / 2)
    run = LocalizationRun(
        "paper-map-1", "antnav", 0.0, 0, 0, timeout=30.0, sensor_offset=FRONT_RIGHT, marking=TAPE, start=tuple(start)
    )
    seen = []

    def instrument(localizer, world):
        step = localizer.step

        def observed(delta, reading):
            out = step(delta, reading)
            p = world.sensor_position(FRONT_RIGHT)
            seen.append((world.time, float(p[1]), localizer.tape.beyond))
            return out

        localizer.step = observed

    localization_run(run, instrument)
    times, ys, beyond = (np.array(c) for c in zip(*seen, strict=True))
    crossed = np.flatnonzero(ys < -0.025)
    assert crossed.size and beyond[crossed[0] + 3]  # past the tape, it knows
    late = times > 15.0
    assert not beyond[late].any()
    assert np.all(ys[late] > -0.03) and np.median(ys[late]) == pytest.approx(0.025, abs=0.03)


def test_a_search_that_drives_farther_than_the_field_is_wide_recovers_towards_the_tape(field):
    """The sensor went through the tape unnoticed and the follower searches straight on, away from the field:
    once it has driven farther than any straight line inside the field, the localizer puts the sensor beyond
    the tape and the follower homes to where it last met the tape."""
    from antnav.localization.config import make_config
    from antnav.localization.localizer import Localizer

    localizer = Localizer(field, make_config("antnav", ["tape_width=0.05"]), np.random.default_rng(0), FRONT_RIGHT)
    met = (-0.5, 0.2, 1.0)
    localizer.tape.tape_pose = met  # the last real visit to the tape (a visit as in the test above)
    xmin, ymin, xmax, ymax = field.bounds
    widest = math.hypot(xmax - xmin, ymax - ymin)
    command = None
    for _ in range(20 * 600):
        command, _ = localizer.step((command.v * localizer.period if command else 0.0, 0.0, 0.0), True)
        if localizer.wall_follower.mode != Mode.SEARCH:
            break
    assert localizer.wall_follower.mode == Mode.RECOVER and localizer.tape.beyond
    assert [e.kind for e in localizer.events] == ["search_bounded"]
    assert widest < localizer.odometry_pose[0] < widest + 0.3
    assert localizer.wall_follower.last_inside == pytest.approx(met)
    command, _ = localizer.step((command.v * localizer.period, 0.0, 0.0), True)
    assert command.omega > 0.0  # homing: turning back towards the tape, on the left behind it


def test_on_a_region_boundary_a_long_search_goes_on(field):
    from antnav.localization.config import make_config
    from antnav.localization.localizer import Localizer

    localizer = Localizer(field, make_config("antnav"), np.random.default_rng(0), FRONT_RIGHT)
    command = None
    for _ in range(20 * 400):
        command, _ = localizer.step((command.v * localizer.period if command else 0.0, 0.0, 0.0), True)
    assert localizer.wall_follower.mode == Mode.SEARCH and math.hypot(*localizer.odometry_pose[:2]) > 30.0


def test_after_a_crossing_found_by_turning_the_path_goes_on_from_where_the_sensor_left_the_field():
    """paper-map-2, run 5 of seed 0 (the bench's defaults) with tape: the follower goes through the tape at
    80 s without noticing, turns away, finds out by turning, loses the tape beyond it and homes back. The
    new contact takes the path up where it was before that visit instead of starting it over."""
    run = LocalizationRun("paper-map-2", "antnav", 0.1, 0, 5, timeout=90.0, sensor_offset=FRONT_RIGHT, marking=TAPE)
    lengths = []

    def instrument(localizer, world):
        step = localizer.step

        def observed(delta, reading):
            out = step(delta, reading)
            trace = localizer._trace
            lengths.append((localizer.time, trace[-1][2] if trace else 0.0))
            return out

        localizer.step = observed
        seen.append(localizer)

    seen = []
    localization_run(run, instrument)
    events = seen[0].events
    contacts = [e for e in events if e.kind == "contact"]
    rejoined = [e for e in contacts if e.detail]
    assert len(rejoined) == 1 and len(contacts) >= 2
    at = rejoined[0].time
    before = [arc for t, arc in lengths if t < at]
    after = [arc for t, arc in lengths if t >= at]
    assert after[0] > 0.3  # the path before the crossing visit (forgotten, it would start at 0) ...
    assert before[-1] > after[0]  # ... without what was traced beyond the tape and on the way back
    assert after[-1] > after[0]  # and it goes on


# -- the bench and the CLI ---------------------------------------------------------------------------------
def test_the_bench_json_says_which_boundary_it_ran(capsys):
    args = ["bench", "localization", "--runs", "1", "--timeout", "30", "--processes", "1", "--json"]
    assert main([*args, "--boundary", "line:0.05"]) == 0
    assert json.loads(capsys.readouterr().out)["boundary"] == {"kind": "line", "width": 0.05, "spec": "line:0.05"}
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out)["boundary"]["kind"] == "region"


def test_a_settings_file_marks_the_field_and_run_tells_the_localizer(tmp_path):
    from antnav.cli.common import marking_overrides
    from antnav.hil.runtime import load_settings
    from antnav.localization.config import make_config

    path = tmp_path / "lab.toml"
    path.write_text('[floor]\nspec = "cliff:front-right"\nboundary = "line:0.05"\n')
    settings = load_settings(path)
    assert settings.marking == TAPE and load_settings(None).marking == REGION
    assert make_config("antnav", marking_overrides(settings.marking)).tape_width == 0.05
    assert marking_overrides(REGION) == []


@pytest.mark.slow
def test_the_bench_localizes_on_taped_paper_map_2():
    """Runs 0-4 of seed 0 (the bench's defaults), 10 % noise: some localize correctly, and none says localized
    at a wrong place (short of issue 15's target on success: see README, "Fields marked by tape")."""
    results = [
        localization_run(LocalizationRun("paper-map-2", "antnav", 0.1, 0, i, sensor_offset=FRONT_RIGHT, marking=TAPE))
        for i in range(5)
    ]
    assert any(r.success for r in results)
    assert all(r.success for r in results if r.localized)


def test_run_on_a_taped_field_says_that_its_localization_is_experimental(capsys):
    """Until the bench meets issue 15's target on tape, a robot owner hears it before trusting a pose."""
    with serve_mock(load_map("paper-map-1"), speed=20.0, seed=1, marking=TAPE) as mock:
        code = main(["run", "--port", mock.port, "--boundary", "line:0.05", "--timeout", "1", "--json"])
    captured = capsys.readouterr()
    assert code == 1 and json.loads(captured.out)["reason"] == "timeout"
    assert "localization on a field marked by tape is experimental" in captured.err
