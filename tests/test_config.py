"""The localizer configuration: method presets, the paper's per-map table, dotted overrides, errors."""

from __future__ import annotations

import json
import math

import pytest

from antnav.localization.config import (
    ConfigError,
    LocalizerConfig,
    Method,
    apply_overrides,
    config_from_dict,
    config_to_dict,
    make_config,
)
from antnav.localization.land_navigation import Estimator, Metric


def test_defaults_are_the_papers_values():
    cfg = LocalizerConfig()
    wf = cfg.wall_follower
    assert (wf.a_mu, wf.a_v, wf.K, wf.v0, wf.omega0) == (0.7, 0.7, 100, 0.3, 0.6)
    assert (cfg.dominant_points.l_min, cfg.dominant_points.e_max) == (0.5, 0.01)
    assert cfg.particle_filter.odometry_alphas == (0.0849, 0.0412, 0.0316, 0.0173)
    assert cfg.particle_filter.w_hat == 0.8 and cfg.search.converge_heading_std == 0.2
    assert cfg.period == 0.05


def test_paper_method_uses_the_papers_table_per_map():
    one = make_config("paper", map_name="paper-map-1")
    two = make_config("paper", map_name="paper-map-2")
    assert (one.land_navigation.c_min, one.land_navigation.u_min) == (0.2, 0.5)
    assert (two.land_navigation.c_min, two.land_navigation.u_min) == (0.3, 0.4)
    assert one.search.seed_sigma == pytest.approx((0.31, 0.31, 0.82))
    assert two.search.seed_sigma == pytest.approx((0.83, 0.83, 0.70))
    assert one.land_navigation.metric == Metric.SQUARED and one.land_navigation.estimator == Estimator.VERTEX
    assert not one.particle_filter.accumulate_weights and one.particle_filter.n_particles == 500
    assert one.wall_follower.lost_timeout == math.inf


def test_antnav_is_the_default_and_derives_gates_from_the_map():
    cfg = make_config()
    assert cfg.method == Method.ANTNAV
    assert cfg.land_navigation.auto and cfg.land_navigation.estimator == Estimator.RIGID
    assert make_config(map_name="paper-map-1") == cfg  # no per-map tuning for antnav
    assert make_config("global-mcl").method == Method.GLOBAL_MCL


def test_string_overrides_are_parsed_by_type():
    cfg = make_config(
        "antnav",
        [
            "land_navigation.c_min=0.25",
            "search.seed_sigma=0.1,0.2,0.05",
            "land_navigation.metric=squared",
            "wall_follower.lost_timeout=inf",
            "particle_filter.accumulate_weights=false",
            "particle_filter.n_particles=750",
            "particle_filter.odometry_alphas=[0.1, 0.2, 0.3, 0.4]",
        ],
    )
    assert cfg.land_navigation.c_min == 0.25
    assert cfg.search.seed_sigma == (0.1, 0.2, 0.05)
    assert cfg.land_navigation.metric == Metric.SQUARED
    assert cfg.wall_follower.lost_timeout == math.inf
    assert cfg.particle_filter.accumulate_weights is False and cfg.particle_filter.n_particles == 750
    assert cfg.particle_filter.odometry_alphas == (0.1, 0.2, 0.3, 0.4)


def test_nested_mapping_overrides_like_a_config_file():
    cfg = apply_overrides(make_config(), {"search": {"converge_hold": 2}, "wall_follower.a_mu": 0.5})
    assert cfg.search.converge_hold == 2.0 and cfg.wall_follower.a_mu == 0.5


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("land_navigation.c_mni=0.2", "unknown config key 'land_navigation.c_mni'; valid keys under 'land_navigation'"),
        ("bogus=1", "valid keys at the top level"),
        ("search.seed_sigma=0.1,0.2", "expected 3 comma-separated values"),
        ("particle_filter.n_particles=2.5", "not valid"),
        ("wall_follower.a_mu=fast", "not valid"),
        ("land_navigation.metric=cubic", "expected one of absolute, squared"),
        ("search=1", "is a section"),
        ("search.seed_sigma.x=1", "is a value, not a section"),
        ("particle_filter.w_hat=0.3", "w_hat must lie strictly between 0.5 and 1"),
        ("no-equals-sign", "is not key=value"),
    ],
)
def test_bad_overrides_give_one_clear_line(override, message):
    with pytest.raises(ConfigError) as err:
        make_config("antnav", [override])
    assert message in str(err.value) and "\n" not in str(err.value)


def test_unknown_method():
    with pytest.raises(ConfigError, match="unknown method 'magic'; choose one of paper, antnav, global-mcl"):
        make_config("magic")


def test_round_trip_through_json():
    cfg = make_config("paper", ["search.converge_hold=3"], map_name="paper-map-2")
    text = json.dumps(config_to_dict(cfg))
    assert config_from_dict(json.loads(text)) == cfg
