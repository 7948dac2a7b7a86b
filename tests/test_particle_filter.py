"""Particle filter: resampling, circular statistics, odometry motion model, binary likelihood, tracking."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LinearRing, Point

from antnav.driver.odometry import encoder_delta, wheel_increment
from antnav.firmware_mock.world import SimulatedWorld, WorldConfig
from antnav.localization.boundary_map import load_map, map_from_geojson
from antnav.localization.geometry import compose, sensor_points, wrap_angle
from antnav.localization.particle_filter import (
    ParticleFilter,
    ParticleFilterConfig,
    circular_mean,
    circular_std,
    low_variance_resample,
    odometry_decomposition,
    sample_odometry_motion,
)

OFFSET = (0.3, 0.0)  # the paper's sensor position in base_link


@pytest.fixture(scope="module")
def map1():
    return load_map("paper-map-1")


@pytest.fixture(scope="module")
def holed_map():
    outer = [[0, 0], [10, 0], [10, 8], [0, 8]]
    holes = [[[2, 2], [4, 2], [4, 4], [2, 4]], [[6, 3], [8, 3], [7, 6]]]
    return map_from_geojson({"type": "Polygon", "coordinates": [outer, *holes]}, name="holed")


def make_filter(boundary, seed=0, **config):
    return ParticleFilter(boundary, OFFSET, ParticleFilterConfig(**config), np.random.default_rng(seed))


# -- low-variance resampling -----------------------------------------------------------------------------


def test_uniform_weights_keep_every_particle_exactly_once():
    idx = low_variance_resample(np.full(7, 1 / 7), np.random.default_rng(3))
    assert idx.tolist() == list(range(7))


def test_resample_hand_computed_counts_and_zero_weight_never_drawn():
    w = np.array([0.5, 0.25, 0.0, 0.25])
    for seed in range(20):
        counts = np.bincount(low_variance_resample(w, np.random.default_rng(seed), n=8), minlength=4)
        assert counts.tolist() == [4, 2, 0, 2]  # n*w is an integer: systematic resampling hits it exactly


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0.0, 1.0), min_size=1, max_size=40).filter(lambda w: sum(w) > 1e-3),
    st.integers(1, 500),
    st.integers(0, 2**32 - 1),
)
def test_resample_counts_within_one_of_n_times_weight(weights, n, seed):
    w = np.asarray(weights) / np.sum(weights)
    counts = np.bincount(low_variance_resample(w, np.random.default_rng(seed), n=n), minlength=len(w))
    assert counts.sum() == n
    assert np.all(np.abs(counts - n * w) < 1.0 + 1e-9)


def test_resample_is_unbiased_over_seeds():
    w = np.array([0.07, 0.33, 0.1, 0.5])
    mean_counts = np.mean(
        [np.bincount(low_variance_resample(w, np.random.default_rng(s), n=10), minlength=4) for s in range(4000)],
        axis=0,
    )
    np.testing.assert_allclose(mean_counts, 10 * w, atol=0.03)


@pytest.mark.parametrize("bad", [[], [0.0, 0.0], [0.5, -0.1], [np.nan, 1.0], [[0.5, 0.5]]])
def test_resample_rejects_bad_weights(bad):
    with pytest.raises(ValueError, match="weights"):
        low_variance_resample(np.asarray(bad, dtype=float), np.random.default_rng(0))


# -- circular statistics ---------------------------------------------------------------------------------


def test_circular_mean_across_pi_is_pi_not_zero():
    assert abs(wrap_angle(circular_mean([3.1, -3.1]) - math.pi)) < 1e-12
    assert circular_mean([3.1, -3.1]) > 0  # wrapped to (-pi, pi]: +pi, never -pi


def test_circular_mean_weighted_hand_computed():
    assert circular_mean([0.0, math.pi / 2]) == pytest.approx(math.pi / 4)
    assert circular_mean([0.0, math.pi / 2], [3.0, 1.0]) == pytest.approx(math.atan2(1.0, 3.0))
    assert circular_mean([-0.2, 0.4], [2.0, 1.0]) == pytest.approx(
        math.atan2(2 * math.sin(-0.2) + math.sin(0.4), 2 * math.cos(-0.2) + math.cos(0.4))
    )


def test_circular_std_hand_computed():
    d = 0.1
    assert circular_std([math.pi - d, -math.pi + d]) == pytest.approx(math.sqrt(-2 * math.log(math.cos(d))))
    assert circular_std([1.0, 1.0, 1.0]) == pytest.approx(0.0, abs=1e-7)
    assert circular_std([0.0, math.pi / 2, math.pi, -math.pi / 2]) > 5.0  # uniform: no direction at all
    samples = np.random.default_rng(1).normal(math.pi, 0.3, 100_000)
    assert circular_std(wrap_angle(samples)) == pytest.approx(0.3, rel=0.02)
    # weights: only the first two angles count
    assert circular_std([0.1, -0.1, 2.0], [1.0, 1.0, 0.0]) == pytest.approx(math.sqrt(-2 * math.log(math.cos(0.1))))


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(-0.5, 0.5), min_size=1, max_size=20),
    st.floats(-math.pi, math.pi),
    st.floats(-10.0, 10.0),
)
def test_circular_mean_rotates_with_the_angles(deviations, centre, shift):
    angles = np.asarray(deviations) + centre
    expected = wrap_angle(circular_mean(angles) + shift)
    assert abs(wrap_angle(circular_mean(wrap_angle(angles + shift)) - expected)) < 1e-9


# -- odometry motion model -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("delta", "expected"),
    [
        ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
        ((1.0, 1.0, math.pi / 2), (math.pi / 4, math.sqrt(2), math.pi / 4)),
        ((-1.0, 0.0, 0.0), (0.0, -1.0, 0.0)),  # reversing is not a half turn
        ((-1.0, -1.0, 0.0), (math.pi / 4, -math.sqrt(2), -math.pi / 4)),
        ((1e-4, 1e-4, 0.5), (0.0, math.sqrt(2) * 1e-4, 0.5)),  # turn on the spot: rot1 undefined -> 0
        ((-5e-4, 0.0, -0.2), (0.0, -5e-4, -0.2)),  # ... and a tiny backward creep stays backward
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ],
)
def test_odometry_decomposition(delta, expected):
    np.testing.assert_allclose(odometry_decomposition(delta), expected, atol=1e-12)


@pytest.mark.parametrize("delta", [(0.3, 0.1, 0.2), (-0.2, 0.05, -0.3), (0.015, 0.0004, 0.03), (0.0, 0.0, 1.0)])
def test_zero_noise_reproduces_the_odometry_increment_exactly(delta):
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(-5, 5, (50, 2)), rng.uniform(-math.pi, math.pi, 50)])
    moved = sample_odometry_motion(poses, delta, (0.0, 0.0, 0.0, 0.0), rng)
    expected = np.array([compose(p, delta) for p in poses])
    np.testing.assert_allclose(moved[:, :2], expected[:, :2], atol=1e-12)
    np.testing.assert_allclose(wrap_angle(moved[:, 2] - expected[:, 2]), 0.0, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-3.0, 3.0), st.floats(-math.pi, math.pi))
def test_zero_noise_motion_is_compose_for_any_increment(dx, dy, dtheta, heading):
    pose = np.array([[1.0, -2.0, heading]])
    moved = sample_odometry_motion(pose, (dx, dy, dtheta), (0.0, 0.0, 0.0, 0.0), np.random.default_rng(0))[0]
    expected = compose(pose[0], (dx, dy, dtheta))
    if math.hypot(dx, dy) >= 1e-3:  # below that the direction of a creep is deliberately ignored
        np.testing.assert_allclose(moved[:2], expected[:2], atol=1e-12)
    else:
        assert np.hypot(*(moved[:2] - expected[:2])) <= 2e-3
    assert abs(wrap_angle(moved[2] - expected[2])) < 1e-12
    assert -math.pi < moved[2] <= math.pi


def test_motion_noise_statistics_match_the_model_for_a_straight_move():
    a1, a2, a3, a4 = 0.05, 0.02, 0.04, 0.03
    n = 200_000
    out = sample_odometry_motion(np.zeros((n, 3)), (1.0, 0.0, 0.0), (a1, a2, a3, a4), np.random.default_rng(7))
    # rot1 = rot2 = 0, trans = 1: sigma_rot1 = sigma_rot2 = a2, sigma_trans = a3.
    assert out[:, 0].mean() == pytest.approx(1.0 - a2**2 / 2, abs=5e-4)  # E[cos(rot1)] = exp(-a2^2/2)
    assert out[:, 0].std() == pytest.approx(a3, rel=0.02)
    assert out[:, 1].mean() == pytest.approx(0.0, abs=5e-4)
    assert out[:, 1].std() == pytest.approx(a2, rel=0.02)
    assert out[:, 2].mean() == pytest.approx(0.0, abs=5e-4)
    assert out[:, 2].std() == pytest.approx(math.sqrt(2) * a2, rel=0.02)


def test_motion_noise_statistics_match_the_model_for_a_turn_on_the_spot():
    a1, a2, a3, a4 = 0.05, 0.02, 0.04, 0.03
    out = sample_odometry_motion(np.zeros((200_000, 3)), (0.0, 0.0, 1.0), (a1, a2, a3, a4), np.random.default_rng(8))
    # rot1 = 0, trans = 0, rot2 = 1: sigma_rot2 = a1, sigma_trans = a4 * 1 (in direction rot1_hat = 0).
    assert out[:, 2].mean() == pytest.approx(1.0, abs=5e-4)
    assert out[:, 2].std() == pytest.approx(a1, rel=0.02)
    assert out[:, 0].mean() == pytest.approx(0.0, abs=5e-4)
    assert out[:, 0].std() == pytest.approx(a4, rel=0.02)
    np.testing.assert_array_equal(out[:, 1], 0.0)


def test_filter_predict_uses_scaled_alphas(map1):
    pf = make_filter(map1, seed=2, odometry_alphas=(0.0, 0.05, 0.0, 0.0), alpha_scale=2.0)
    pf.seed_gaussian((5.0, 2.0, 0.0), (0.0, 0.0, 0.0), n=100_000)
    pf.predict((0.5, 0.0, 0.0))
    sigma_rot = 2.0 * 0.05 * 0.5  # alpha_scale * a2 * trans, for rot1 and rot2 alike
    assert pf.particles[:, 2].std() == pytest.approx(math.sqrt(2) * sigma_rot, rel=0.02)
    assert pf.particles[:, 1].std() == pytest.approx(0.5 * sigma_rot, rel=0.02)


def test_zero_increment_moves_nothing_and_draws_nothing(map1):
    pf = make_filter(map1, seed=4)
    pf.seed_gaussian((5.0, 2.0, 0.3), (0.1, 0.1, 0.1))
    before = pf.particles.copy()
    state = pf.rng.bit_generator.state
    pf.predict((0.0, 0.0, 0.0))
    np.testing.assert_array_equal(pf.particles, before)
    assert pf.rng.bit_generator.state == state
    moved = sample_odometry_motion(before, (0.0, 0.0, 0.0), (0.1, 0.1, 0.1, 0.1), pf.rng)
    np.testing.assert_array_equal(moved, before)
    assert pf.rng.bit_generator.state == state


# -- measurement update ----------------------------------------------------------------------------------


def split_filter(map1, **config):
    """Four particles on the bottom edge of map 1: sensors of the first two inside, of the last two outside."""
    pf = make_filter(map1, resample_ess_fraction=0.0, **config)
    pf.seed_gaussian((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), n=4)
    pf.particles = np.array([[2.0, 0.5, 0.0], [3.0, 0.5, 0.0], [2.0, -0.5, 0.0], [3.0, 0.2, -math.pi / 2]])
    return pf


def test_update_agreeing_particles_gain_weight(map1):
    pf = split_filter(map1)
    np.testing.assert_array_equal(pf.sensor_reads_floor(), [True, True, False, False])
    assert pf.predicted_floor_fraction() == pytest.approx(0.5)
    pf.update(True)
    # likelihoods 0.8, 0.8, 0.2, 0.2 with uniform prior -> 0.4, 0.4, 0.1, 0.1
    np.testing.assert_allclose(pf.weights, [0.4, 0.4, 0.1, 0.1])
    assert pf.agreement == pytest.approx(0.98 * 0.8 + 0.02 * 0.5)
    assert pf.predicted_floor_fraction() == pytest.approx(0.8)
    pf.update(True)  # accumulates: 0.4*0.8, 0.4*0.8, 0.1*0.2, 0.1*0.2 normalised
    np.testing.assert_allclose(pf.weights, np.array([0.32, 0.32, 0.02, 0.02]) / 0.68)
    assert pf.ess == pytest.approx(1 / np.sum((np.array([0.32, 0.32, 0.02, 0.02]) / 0.68) ** 2))


def test_particles_remember_the_hypothesis_they_were_seeded_from_through_resampling(map1):
    """Seeded from two hypotheses, one with its sensor over the field and one off it, readings of "field"
    leave the particles descending from the first; the labels go with the particles when resampled."""
    pf = make_filter(map1, n_particles=400, resample_ess_fraction=0.5)
    pf.seed_gaussian([[2.0, 0.5, 0.0], [2.0, -0.5, 0.0]], (0.02, 0.02, 0.0), mixture_weights=[1.0, 3.0])
    np.testing.assert_allclose(pf.hypothesis_weights(2), [0.25, 0.75])
    for _ in range(20):
        pf.update(True)
    assert pf.resample_count > 0
    share = pf.hypothesis_weights(2)
    assert share[0] > 0.99
    # the two clouds stay 1 m apart: the weight of each cloud is the weight of its label
    from_first = pf.particles[:, 1] > 0.0
    assert share[0] == pytest.approx(pf.weights[from_first].sum())
    assert share[1] == pytest.approx(pf.weights[~from_first].sum())


def test_evidence_weighs_the_filter_against_the_bare_reading_rate_hand_computed(map1):
    pf = split_filter(map1, agreement_smoothing=0.9)
    assert pf.evidence == 0.0
    pf.update(True)  # predictive 0.5; the rate 0.5 predicts it as well: no evidence either way
    assert pf.evidence == pytest.approx(0.0)
    pf.update(True)  # predictive 0.68 (weights 0.4, 0.4, 0.1, 0.1); the rate is 0.55 now
    assert pf.evidence == pytest.approx(0.1 * math.log(0.68 / 0.55))
    before = pf.evidence
    pf.update(False)  # the filter expected "inside" more than the rate (0.595) did
    predictive = float(np.dot(np.array([0.32, 0.32, 0.02, 0.02]) / 0.68, [0.2, 0.2, 0.8, 0.8]))
    assert pf.evidence == pytest.approx(0.9 * before + 0.1 * math.log(predictive / (1.0 - 0.595)))
    for _ in range(200):  # the rate is held within [1 - w_hat, w_hat], like any prediction of the filter:
        pf.update(False)  # a filter sure of "outside" (0.8) and the rate (0.8 at most) tie
    assert pf.evidence == pytest.approx(0.0, abs=1e-3)


def test_paper_era_update_overwrites_the_weights(map1):
    pf = split_filter(map1, accumulate_weights=False)
    pf.update(True)
    pf.update(False)
    np.testing.assert_allclose(pf.weights, [0.1, 0.1, 0.4, 0.4])


def test_long_disagreement_underflows_gracefully(map1):
    pf = split_filter(map1)
    for _ in range(3000):  # 4**3000 is far beyond the float range
        pf.update(False)
    assert np.isfinite(pf.weights).all()
    assert pf.weights.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(pf.weights, [0.0, 0.0, 0.5, 0.5])
    assert pf.agreement == pytest.approx(0.8, abs=1e-6)  # the surviving particles agree with every reading


def test_low_ess_triggers_resampling_to_the_agreeing_particles(map1):
    pf = make_filter(map1, seed=5, min_position_sigma=0.0, min_heading_sigma=0.0)
    # 250 particles whose sensor is inside, 750 whose sensor is outside
    pf.seed_gaussian([(2.0, 0.5, 0.0), (2.0, -0.5, 0.0)], (0.01, 0.01, 0.01), mixture_weights=(1, 3), n=1000)
    pf.update(True)  # weights 0.8 : 0.2 -> ESS = 350^2 / (250 * 0.64 + 750 * 0.04) = 644.7 > 500
    assert pf.resample_count == 0
    assert pf.ess == pytest.approx(350.0**2 / 190.0)
    pf.update(True)  # 0.64 : 0.04 -> ESS = 190^2 / (250 * 0.4096 + 750 * 0.0016) = 348.5 < 500: resample
    assert pf.resample_count == 1
    np.testing.assert_array_equal(pf.weights, np.full(1000, 1e-3))
    # the inside cluster held 160/190 of the weight; systematic resampling copies it within one particle
    assert pf.sensor_reads_floor().mean() == pytest.approx(160.0 / 190.0, abs=1.5e-3)


def test_roughening_separates_resampled_copies(map1):
    pf = make_filter(map1, seed=6, min_position_sigma=0.01, min_heading_sigma=0.005)
    pf.seed_gaussian((2.0, 0.5, 0.0), (0.0, 0.0, 0.0), n=2000)
    pf.resample()
    assert np.unique(pf.particles[:, 0]).size == 2000
    assert pf.particles[:, 0].std() == pytest.approx(0.01, rel=0.1)
    assert pf.heading_std == pytest.approx(0.005, rel=0.1)


@pytest.mark.parametrize(("sigma", "alive"), [(0.0, False), (0.003, True)])
def test_roughening_keeps_a_standing_robots_cloud_from_collapsing(map1, sigma, alive):
    pf = make_filter(map1, seed=7, min_position_sigma=sigma, min_heading_sigma=sigma)
    pf.seed_gaussian((5.0, -0.3, math.pi / 2), (0.05, 0.05, 0.02), n=1000)  # sensors straddle the bottom edge
    readings = np.random.default_rng(8).random(300) < 0.95  # standing with the sensor just inside, noise 0.1
    for reading in readings:
        pf.predict((0.0, 0.0, 0.0))  # standing still: no odometry noise to separate copies
        pf.update(bool(reading))
    assert pf.resample_count >= 1
    distinct = np.unique(pf.particles, axis=0).shape[0]
    assert (distinct == 1000) if alive else (distinct < 700)


def test_sensor_inside_agrees_with_boundary_map_including_holes(holed_map):
    pf = make_filter(holed_map, seed=9)
    pf.seed_uniform(n=5000)
    moved = pf.particles.copy()
    moved[:, :2] += np.random.default_rng(1).normal(0.0, 1.0, (5000, 2))  # some sensors end up outside
    pf.particles = moved
    expected = holed_map.contains(sensor_points(pf.particles, OFFSET))
    np.testing.assert_array_equal(pf.sensor_reads_floor(), expected)
    assert 0.05 < expected.mean() < 0.95


# -- seeding and statistics ------------------------------------------------------------------------------


def test_seed_uniform_inside_the_field_and_never_in_a_hole(holed_map):
    pf = make_filter(holed_map, seed=11)
    pf.seed_uniform(n=20_000)
    xy = pf.particles[:, :2]
    assert holed_map.contains(xy).all()
    in_square_hole = (xy[:, 0] > 2) & (xy[:, 0] < 4) & (xy[:, 1] > 2) & (xy[:, 1] < 4)
    assert not in_square_hole.any()
    # uniform over the area: the unit square [8, 9] x [0, 1] holds area-share of the particles
    share = np.mean((xy[:, 0] > 8) & (xy[:, 0] < 9) & (xy[:, 1] < 1))
    assert share == pytest.approx(1.0 / holed_map.area, rel=0.15)
    assert pf.particles[:, 2].min() > -math.pi and pf.particles[:, 2].max() <= math.pi
    assert circular_std(pf.particles[:, 2]) > 2.0
    np.testing.assert_array_equal(pf.weights, np.full(20_000, 1 / 20_000))


def test_seed_gaussian_mixture_shares_particles_by_weight(map1):
    pf = make_filter(map1, seed=12)
    means = [(2.0, 1.0, math.pi - 0.05), (8.0, 2.0, 0.0)]
    pf.seed_gaussian(means, (0.1, 0.2, 0.1), mixture_weights=(3.0, 1.0), n=1000)
    first = pf.particles[:, 0] < 5
    assert first.sum() == 750
    np.testing.assert_allclose(pf.particles[first, :2].std(axis=0), [0.1, 0.2], rtol=0.15)
    assert abs(wrap_angle(circular_mean(pf.particles[first, 2]) - means[0][2])) < 0.02
    assert pf.particles[:, 2].max() <= math.pi and pf.particles[:, 2].min() > -math.pi  # wrapped across pi
    assert pf.particles[first, 2].min() < 0  # some headings crossed +pi and were wrapped


def test_estimate_uses_circular_heading_and_wrapped_covariance(map1):
    pf = make_filter(map1)
    pf.seed_gaussian((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), n=4)
    pf.particles = np.array([[1.0, 0.0, 3.1], [3.0, 0.0, -3.1], [1.0, 2.0, 3.1], [3.0, 2.0, -3.1]])
    pf.weights = np.array([0.25, 0.25, 0.25, 0.25])
    mean, cov = pf.estimate()
    np.testing.assert_allclose(mean[:2], [2.0, 1.0])
    assert abs(wrap_angle(mean[2] - math.pi)) < 1e-12
    d = math.pi - 3.1
    # x and heading deviations are (-1, -d), (1, d), (-1, -d), (1, d): correlated; y is not
    np.testing.assert_allclose(cov, [[1.0, 0.0, d], [0.0, 1.0, 0.0], [d, 0.0, d * d]], atol=1e-12)
    assert pf.position_std == pytest.approx(math.sqrt(2.0))
    assert pf.heading_std == pytest.approx(math.sqrt(-2 * math.log(math.cos(d))))


def test_state_is_read_only_and_assignment_refreshes_the_statistics(map1):
    pf = make_filter(map1)
    pf.seed_gaussian((2.0, 1.0, 0.0), (0.1, 0.1, 0.1), n=100)
    with pytest.raises(ValueError, match="read-only"):
        pf.particles[0, 0] = 5.0
    assert pf.position_std > 0.05
    pf.particles = np.tile([3.0, 2.0, 4.0], (100, 1))  # heading wrapped on assignment
    assert pf.position_std == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(pf.estimate()[0], [3.0, 2.0, 4.0 - 2 * math.pi])
    pf.weights = np.arange(100.0)  # normalised on assignment
    assert pf.weights.sum() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="particles"):
        pf.particles = np.zeros((99, 3))
    with pytest.raises(ValueError, match="weights"):
        pf.weights = np.zeros(100)


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="w_hat"):
        ParticleFilterConfig(w_hat=0.5)
    with pytest.raises(ValueError, match="w_hat"):
        ParticleFilterConfig(w_hat=1.0)
    with pytest.raises(ValueError, match="n_particles"):
        ParticleFilterConfig(n_particles=0)
    with pytest.raises(ValueError, match="alphas"):
        ParticleFilterConfig(odometry_alphas=(0.1, -0.1, 0.0, 0.0))
    with pytest.raises(ValueError, match="resample_ess_fraction"):
        ParticleFilterConfig(resample_ess_fraction=1.5)


def test_unseeded_filter_says_so(map1):
    pf = make_filter(map1)
    with pytest.raises(RuntimeError, match="seed"):
        pf.update(True)
    with pytest.raises(RuntimeError, match="seed"):
        pf.estimate()


def test_seed_rejects_bad_shapes(map1):
    pf = make_filter(map1)
    with pytest.raises(ValueError, match="means"):
        pf.seed_gaussian((1.0, 2.0), (0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="sigma"):
        pf.seed_gaussian((1.0, 2.0, 0.0), (0.1, -0.1, 0.1))
    with pytest.raises(ValueError, match="mixture_weights"):
        pf.seed_gaussian([(1.0, 2.0, 0.0), (3.0, 2.0, 0.0)], (0.1, 0.1, 0.1), mixture_weights=(1.0,))


# -- the filter in the simulated world -------------------------------------------------------------------


class BoundaryDrive:
    """Scripted drive counter-clockwise along a map's boundary (steered on the *true* pose, so that the
    test does not depend on the wall follower), the sensor weaving +-0.15 m across the boundary line."""

    def __init__(self, boundary, start_pose, seed, noise_factor=0.1):
        config = WorldConfig(noise_factor=noise_factor)
        self.world = SimulatedWorld(boundary, start_pose, np.random.default_rng(seed), config)
        self.ring = LinearRing(boundary.vertices)
        self.counts = self.world.encoder_counts

    def step(self, dt=0.05):
        """Advance one period; return (odometry increment from the encoders, noisy binary reading)."""
        w = self.world
        sensor = w.sensor_position(OFFSET)
        s = self.ring.project(Point(sensor)) + 0.6
        ahead, further = (
            self.ring.interpolate(s % self.ring.length),
            self.ring.interpolate((s + 0.01) % self.ring.length),
        )
        tangent = np.array([further.x - ahead.x, further.y - ahead.y])
        inward = np.array([-tangent[1], tangent[0]]) / (np.hypot(*tangent) + 1e-12)
        target = np.array([ahead.x, ahead.y]) + inward * 0.15 * math.sin(2 * math.pi * w.time / 5.0)
        error = wrap_angle(math.atan2(target[1] - w.pose[1], target[0] - w.pose[0]) - w.pose[2])
        w.set_command(0.3 * max(0.2, math.cos(error)), float(np.clip(3.0 * error, -1.5, 1.5)))
        w.advance(dt)
        counts = w.encoder_counts
        delta = wheel_increment(encoder_delta(self.counts[0], counts[0]), encoder_delta(self.counts[1], counts[1]))
        self.counts = counts
        return delta, w.binary_reading(OFFSET)


def test_filter_seeded_at_the_truth_tracks_a_boundary_drive_within_03_m(map1):
    drive = BoundaryDrive(map1, (1.0, 0.1, 0.0), seed=21)
    pf = make_filter(map1, seed=22)
    pf.seed_gaussian(drive.world.pose, (0.1, 0.1, 0.05))
    errors, heading_errors = [], []
    for _ in range(int(90 / 0.05)):  # 90 s: 26 m of boundary, round the three corners of the L
        delta, reading = drive.step()
        pf.predict(delta)
        pf.update(reading)
        mean, _ = pf.estimate()
        errors.append(np.hypot(*(mean[:2] - drive.world.pose[:2])))
        heading_errors.append(abs(wrap_angle(mean[2] - drive.world.pose[2])))
    assert drive.world.pose[0] < 7.0 and drive.world.pose[1] > 4.5  # really went round to the inner edge
    assert max(errors) < 0.3
    assert np.mean(errors) < 0.15
    assert max(heading_errors[400:]) < 0.2
    assert pf.agreement > 0.7


def test_filter_seeded_15_m_off_has_clearly_lower_agreement(map1):
    drive = BoundaryDrive(map1, (1.0, 0.1, 0.0), seed=31)
    right, wrong = make_filter(map1, seed=32), make_filter(map1, seed=33)
    right.seed_gaussian(drive.world.pose, (0.1, 0.1, 0.05))
    wrong.seed_gaussian(np.add(drive.world.pose, (0.0, 1.5, 0.0)), (0.1, 0.1, 0.05))  # 1.5 m into the field
    for _ in range(int(15 / 0.05)):  # later the wrong cloud diffuses onto the true boundary and recovers
        delta, reading = drive.step()
        for pf in (right, wrong):
            pf.predict(delta)
            pf.update(reading)
    assert np.hypot(*(wrong.estimate()[0][:2] - drive.world.pose[:2])) > 1.0  # still wrong: the premise
    assert np.hypot(*(right.estimate()[0][:2] - drive.world.pose[:2])) < 0.2
    assert right.agreement > 0.7
    assert wrong.agreement < 0.6
    assert right.agreement - wrong.agreement > 0.15
    # The readings are better explained by the bare reading rate than by the wrong cloud, not by the right one.
    assert wrong.evidence < -0.2 < 0.0 < right.evidence


def test_same_seed_gives_identical_particles_bit_for_bit(map1):
    def run(seed):
        drive = BoundaryDrive(map1, (1.0, 0.1, 0.0), seed=41)
        pf = make_filter(map1, seed=seed, n_particles=300)
        pf.seed_gaussian(drive.world.pose, (0.3, 0.3, 0.2))
        for _ in range(300):
            delta, reading = drive.step()
            pf.predict(delta)
            pf.update(reading)
        return pf

    a, b, c = run(5), run(5), run(6)
    assert a.resample_count > 0
    np.testing.assert_array_equal(a.particles, b.particles)
    np.testing.assert_array_equal(a.weights, b.weights)
    assert a.agreement == b.agreement
    assert not np.array_equal(a.particles, c.particles)
