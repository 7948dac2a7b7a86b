"""The localizer end to end in simulation: both paper maps, determinism, ambiguity, divergence, work."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from antnav.driver.odometry import encoder_delta, wheel_increment
from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS
from antnav.evaluation.bench import LocalizationRun, localization_run, pose_errors
from antnav.firmware_mock.sim_robot import PAPER_SENSOR_OFFSET, SimulatedRobot
from antnav.firmware_mock.world import SimulatedWorld, WorldConfig, random_start_pose
from antnav.localization.boundary_map import load_map, map_from_geojson
from antnav.localization.config import make_config
from antnav.localization.localizer import LOCALIZED_PHASES, Command, Localizer, Phase


class Simulation:
    """World, robot and localizer wired like the bench (odometry from the encoder counts)."""

    def __init__(self, boundary, method="antnav", seed=0, overrides=(), noise=0.1):
        rng = np.random.default_rng(seed)
        world_rng, localizer_rng = rng.spawn(2)
        start = random_start_pose(boundary, world_rng)
        self.world = SimulatedWorld(boundary, start, world_rng, WorldConfig(noise_factor=noise))
        self.robot = SimulatedRobot(self.world)
        config = make_config(method, list(overrides), map_name=boundary.name)
        self.localizer = Localizer(boundary, config, localizer_rng, sensor_offset=self.robot.sensor_offset)
        self._counts = self.world.encoder_counts

    def step(self):
        sample = self.robot.next_sample()
        delta = wheel_increment(
            encoder_delta(self._counts[0], sample.left_counts), encoder_delta(self._counts[1], sample.right_counts)
        )
        self._counts = (sample.left_counts, sample.right_counts)
        command, estimate = self.localizer.step(delta, sample.floor)
        self.robot.drive(command.v, command.omega)
        return command, estimate

    def run_until(self, condition, seconds):
        while self.world.time < seconds:
            self.step()
            if condition(self.localizer):
                return True
        return False


@pytest.mark.parametrize(("map_name", "index"), [(m, i) for m in ("paper-map-1", "paper-map-2") for i in range(3)])
def test_localizes_on_both_paper_maps(map_name, index):
    result = localization_run(LocalizationRun(map_name, "antnav", 0.1, seed=7, index=index))
    assert result.localized and result.localized_time < 1200.0
    assert result.pos_err < 0.3 and result.heading_err < 0.3
    assert result.first_pos_err < 0.3 and result.first_heading_err < 0.3


GARDEN = {
    "type": "Polygon",
    "coordinates": [[[0, 0], [9, 0], [11, 4], [8, 9], [5, 7], [1, 9], [-1, 4], [0, 0]]],
}


@pytest.mark.parametrize("seed", [0, 1])
def test_localizes_on_a_map_nobody_tuned(seed):
    """A user's own garden: no per-map parameters exist; antnav derives its gates from the map."""
    garden = map_from_geojson(GARDEN, name="my-garden")
    sim = Simulation(garden, seed=seed)
    assert sim.run_until(lambda loc: loc.localized, 1200.0)
    pos_err, heading_err = pose_errors(sim.localizer.estimate.pose, sim.world.pose)
    assert pos_err < 0.3 and heading_err < 0.3


def test_same_seed_same_result_bit_for_bit():
    runs = [localization_run(LocalizationRun("paper-map-2", "antnav", 0.1, seed=3, index=1)) for _ in range(2)]
    a, b = runs
    assert (a.localized_time, a.pos_err, a.heading_err, a.first_time) == (
        b.localized_time,
        b.pos_err,
        b.heading_err,
        b.first_time,
    )
    other = localization_run(LocalizationRun("paper-map-2", "antnav", 0.1, seed=3, index=2))
    assert other.localized_time != a.localized_time


def test_same_inputs_same_state():
    boundary = load_map("paper-map-1")
    sims = [Simulation(boundary, seed=11) for _ in range(2)]
    for sim in sims:
        sim.run_until(lambda loc: loc.phase == Phase.SYSTEMATIC_SEARCH, 400.0)
        for _ in range(100):
            sim.step()
    first, second = (sim.localizer for sim in sims)
    assert json.dumps(first.state_dict()) == json.dumps(second.state_dict())
    np.testing.assert_array_equal(first.particles, second.particles)


def test_phases_and_state_for_streaming():
    boundary = load_map("paper-map-1")
    sim = Simulation(boundary, seed=5)
    loc = sim.localizer
    assert loc.phase == Phase.SEARCH_BOUNDARY and loc.estimate is None and loc.particles is None
    seen = set()
    while not loc.localized and sim.world.time < 1200:
        command, estimate = sim.step()
        assert isinstance(command, Command)
        seen.add(loc.phase)
        assert (estimate is None) == (loc.phase in (Phase.SEARCH_BOUNDARY, Phase.FOLLOW_MATCH))
    assert {Phase.SEARCH_BOUNDARY, Phase.FOLLOW_MATCH, Phase.SYSTEMATIC_SEARCH} <= seen
    state = json.loads(json.dumps(loc.state_dict()))
    assert state["phase"] == "localized" and state["localized"] is True and state["ambiguous"] is False
    assert set(state["pose"]) == {"x", "y", "theta"} and np.array(state["cov"]).shape == (3, 3)
    assert state["match"]["status"] == "matched" and state["match"]["places"][0]["probability"] >= 0.999
    assert set(state["odometry_calibration"]) == {"wheel_base_scale", "wheel_ratio", "updates", "windows"}
    assert loc.particles.shape == (1000, 3) and loc.weights.sum() == pytest.approx(1.0)
    kinds = [e.kind for e in loc.events]
    assert kinds.index("contact") < kinds.index("first_estimate") < kinds.index("localized")


def test_a_rectangle_is_reported_ambiguous_and_never_localized():
    ring = [[0, 0], [8, 0], [8, 4], [0, 4], [0, 0]]
    rectangle = map_from_geojson({"type": "Polygon", "coordinates": [ring]}, name="rectangle")
    sim = Simulation(rectangle, seed=2)
    assert sim.run_until(lambda loc: loc.ambiguous, 600.0)
    loc = sim.localizer
    assert len(loc.hypotheses) == 2 and not loc.localized and loc.estimate is None
    truth = sim.world.pose
    errors = sorted(pose_errors(h, truth)[0] for h in loc.hypotheses)
    assert errors[0] < 0.5  # one of the two symmetric answers is the truth
    assert not sim.run_until(lambda loc: loc.localized, sim.world.time + 120.0)


def test_a_kidnapped_robot_is_noticed_instead_of_staying_confidently_wrong():
    """Noticed, and localized again at the right place (within a place's radius; the other arm of the L
    is metres away). How often the new pose is also within the 0.3 m success bounds is a rate (along a
    straight edge a relocalization can land a few decimetres off, a few percent of the time, before this
    change as after it): tests/test_bench_targets.py measures it over a battery of kidnaps."""
    boundary = load_map("paper-map-1")
    sim = Simulation(boundary, seed=4)
    assert sim.run_until(lambda loc: loc.localized, 1200.0)
    kidnapped_at, before = sim.world.time, sim.localizer.divergences
    sim.world.pose = np.array([3.0, 7.0, 0.0])  # carried into the other arm of the L
    assert sim.run_until(lambda loc: loc.divergences > before, kidnapped_at + 300.0)
    assert not sim.localizer.localized
    assert sim.run_until(lambda loc: loc.localized, kidnapped_at + 1200.0)
    pos_err, heading_err = pose_errors(sim.localizer.estimate.pose, sim.world.pose)
    assert pos_err < sim.localizer.config.places.place_radius and heading_err < 0.3


def _outside_check(home_distance: float) -> list[str]:
    """A localizer whose sensor read the field at the odometry origin and then drove ``home_distance`` m
    straight out, with a (tight, seeded by hand) estimate 1.2 m outside the square field: its divergences."""
    side = 6.0
    ring = [[0, 0], [side, 0], [side, side], [0, side], [0, 0]]
    boundary = map_from_geojson({"type": "Polygon", "coordinates": [ring]}, name="square")
    loc = Localizer(boundary, make_config("antnav"), np.random.default_rng(0), sensor_offset=(0.15, 0.0))
    loc.step((0.0, 0.0, 0.0), True)  # the sensor over the field here: the wall follower's home
    steps = round(home_distance / 0.05)
    for _ in range(steps):  # straight out, the sensor reading outside
        loc.step((0.05, 0.0, 0.0), False)
    loc.filter.seed_gaussian(np.array([side + 1.2, 3.0, 0.0]), np.array([0.02, 0.02, 0.01]))
    loc.filter_active = True
    for _ in range(20):  # standing still: two outside checks
        loc.step((0.0, 0.0, 0.0), False)
    return [e.detail for e in loc.events if e.kind == "diverged"]


def test_an_estimate_outside_the_field_is_wrong_only_if_the_robot_cannot_be_there():
    """The robot can be as far outside the field as it has come since its sensor was last over it (homing
    or spiralling back after losing the boundary outside): a correct estimate there is kept. Right after
    reading the field, an estimate 1.2 m out is wrong (a kidnap is often noticed this way)."""
    assert "estimate outside the field" not in _outside_check(1.5)
    assert "estimate outside the field" in _outside_check(0.0)


def test_global_mcl_starts_with_particles_all_over_the_map():
    boundary = load_map("paper-map-2")
    sim = Simulation(boundary, method="global-mcl", seed=1)
    loc = sim.localizer
    particles = loc.particles
    assert particles.shape == (2000, 3) and loc.estimate is not None
    assert boundary.contains(particles[:, :2]).all()
    assert np.ptp(particles[:, 0]) > 10.0 and np.ptp(particles[:, 1]) > 8.0
    sim.step()
    assert loc.phase == Phase.SEARCH_BOUNDARY and loc.navigator is None


def test_work_away_from_the_boundary_and_come_back():
    boundary = load_map("paper-map-1")
    sim = Simulation(boundary, seed=6, overrides=["work.enabled=true", "work.return_position_std=0.3"])
    assert sim.run_until(lambda loc: loc.localized, 1200.0)
    phases, outside = [], []

    def watch(loc):
        phases.append(loc.phase)
        if loc.phase == Phase.WORK and not boundary.contains(sim.world.pose[:2]):
            outside.append(float(boundary.distance_to_boundary(sim.world.pose[:2])))
        return False

    sim.run_until(watch, sim.world.time + 900.0)
    assert all(p in LOCALIZED_PHASES for p in phases)  # never lost on the way
    changes = [p for k, p in enumerate(phases) if k == 0 or phases[k - 1] != p]
    assert changes.count(Phase.WORK) >= 2  # worked, came back to the boundary, worked again
    assert Phase.RETURN_TO_BOUNDARY in changes
    assert phases.count(Phase.WORK) > 0.1 * len(phases)
    assert max(outside, default=0.0) < 0.3  # a boundary contact while working ends the excursion
    pos_err, _ = pose_errors(sim.localizer.estimate.pose, sim.world.pose)
    assert pos_err < 0.5 and math.isfinite(pos_err)


@pytest.mark.parametrize("sensor", ["front-right", "paper"])
def test_along_a_straight_edge_the_compared_path_ends_at_the_sensor(sensor):
    """Land navigation compares the path up to the current sensor point while the robot runs straight on from
    the newest corner: only then can it see an edge go on past where a look-alike place turns. The wall
    follower's wiggle must not read as a corner being turned (judged by the DP fit error, the path of the
    front-right cliff sensor ended at the newest corner half the time along an edge, and a run waited 73 s
    on a 10 m edge)."""
    offset = PAPER_SENSOR_OFFSET if sensor == "paper" else CLIFF_SENSOR_POSITIONS[sensor]
    boundary = load_map("paper-map-1")
    on_edge: list[bool] = []

    def instrument(localizer, world):
        matcher = localizer.navigator
        compare = matcher.match
        corner = {"newest": None, "at": None}

        def match(points):
            dps = localizer.dominant_points.points
            here = world.sensor_position(offset)
            if corner["newest"] is None or not np.array_equal(dps[-1], corner["newest"]):
                corner.update(newest=dps[-1].copy(), at=here)
            far_from_vertices = np.hypot(*(boundary.vertices - here).T).min() > 1.5
            if far_from_vertices and math.dist(corner["at"], here) > 2.0:
                on_edge.append(not np.allclose(points[-1], dps[-1]))
            return compare(points)

        matcher.match = match

    # On through the cross-checks after localized: more than a lap of boundary.
    localization_run(LocalizationRun("paper-map-1", "antnav", 0.1, 0, 0, sensor_offset=offset, track=400.0), instrument)
    assert len(on_edge) > 20, len(on_edge)
    assert np.mean(on_edge) > 0.9, (np.mean(on_edge), len(on_edge))
