"""The localizer configuration: method presets, the paper's per-map table, dotted overrides, errors."""

from __future__ import annotations

import dataclasses
import json
import math
import typing

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from antnav.localization.config import (
    FIELD_RULES,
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
        ("period=0", "config key 'period': 0 is out of range (it must be a finite number > 0)"),
        ("period=-1", "config key 'period': -1 is out of range"),
        ("period=inf", "inf is out of range (it must be a finite number > 0)"),
        ("period=nan", "not nan"),
        ("wall_follower.K=0", "it must be an integer >= 1"),
        ("wall_follower.a_mu=1", "it must be a finite number >= 0 and < 1"),
        ("search.seed_sigma=0.1,-0.1,0.1", "each value must be a finite number >= 0"),
        ("search.converge_agreement=1.5", ">= 0 and <= 1"),
        ("search.search_timeout=-inf", "a number > 0 (or inf)"),
        ("land_navigation.n_samples=1" + "0" * 400, "a 401-digit integer is out of range"),
        ("particle_filter.n_particles=0", "n_particles must be within 1-10000000"),
        ("search.seed_sigma=" + "[" * 5000, "is not valid"),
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


def _numeric_keys(node, prefix=""):
    hints = typing.get_type_hints(type(node))
    for f in dataclasses.fields(node):
        value = getattr(node, f.name)
        if dataclasses.is_dataclass(value):
            yield from _numeric_keys(value, f"{prefix}{f.name}.")
        elif hints[f.name] in (int, float) or typing.get_origin(hints[f.name]) is tuple:
            yield f"{prefix}{f.name}", type(node)


def test_every_numeric_parameter_has_a_range():
    """A new (or renamed) parameter must say which values make sense, unless its section checks itself."""
    keys = dict(_numeric_keys(LocalizerConfig()))
    self_checking = {key for key, section in keys.items() if "__post_init__" in vars(section)}
    assert self_checking == {k for k in keys if k.startswith("particle_filter.")}
    assert set(FIELD_RULES) == set(keys) - self_checking
    for method in Method:  # every preset (and the paper's map table) lies within the ranges
        for map_name in (None, "paper-map-1", "paper-map-2"):
            make_config(method, map_name=map_name)


@pytest.mark.parametrize(("key", "section"), list(_numeric_keys(LocalizerConfig())))
def test_nan_is_refused_for_every_numeric_parameter(key, section):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        make_config("antnav", [f"{key}=nan"])


_KEYS = [key for key, _ in _numeric_keys(LocalizerConfig())] + ["method", "search.cross_check", "bogus", "search"]
_values = st.one_of(
    st.sampled_from(["0", "-1", "1", "0.5", "inf", "-inf", "nan", "1e400", "true", "", "[1,2]", "1,2,3", "squared"]),
    st.text(max_size=12),
    st.integers(),
    st.floats(),
    st.booleans(),
    st.lists(st.floats(), max_size=4),
)


@settings(deadline=None, max_examples=300)
@given(
    st.lists(st.tuples(st.sampled_from(_KEYS), _values), max_size=4),
    st.sampled_from([*Method, "magic"]),
    st.booleans(),
)
def test_fuzz_overrides_give_a_config_in_range_or_a_one_line_config_error(pairs, method, as_strings):
    overrides = [f"{k}={v}" for k, v in pairs] if as_strings else dict(pairs)
    try:
        config = make_config(method, overrides)
    except ConfigError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    flat = config_to_dict(config)
    for key, bound in FIELD_RULES.items():
        value = flat
        for part in key.split("."):
            value = value[part]
        assert all(bound.allows(v) for v in (value if isinstance(value, list) else [value])), key


@settings(deadline=None, max_examples=200)
@given(st.text(max_size=60))
def test_fuzz_override_strings_never_raise_anything_else(text):
    try:
        make_config("antnav", [text])
    except ConfigError as exc:
        assert "\n" not in str(exc)
