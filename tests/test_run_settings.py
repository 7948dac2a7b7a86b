"""The `--config` TOML file of `antnav run`: [floor] spec and [localizer] overrides, one-line errors."""

from __future__ import annotations

import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from antnav.hil.runtime import RunSettings, SettingsError, load_settings


def test_no_file_gives_defaults():
    assert load_settings(None) == RunSettings()


def test_floor_spec_method_and_nested_overrides(tmp_path):
    path = tmp_path / "robot.toml"
    path.write_text(
        """
[floor]
spec = "cliff:right:threshold=1400:field=bright"

[localizer]
method = "paper"
period = 0.05
particle_filter.n_particles = 500
particle_filter.accumulate_weights = false
wall_follower = { v0 = 0.2 }
search = { seed_sigma = [0.1, 0.1, 0.2] }
"""
    )
    settings = load_settings(path)
    assert settings.floor_spec == "cliff:right:threshold=1400:field=bright"
    assert settings.method == "paper"
    assert settings.overrides == (
        "period=0.05",
        "particle_filter.n_particles=500",
        "particle_filter.accumulate_weights=false",
        "wall_follower.v0=0.2",
        "search.seed_sigma=0.1,0.1,0.2",
    )


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "not found"),
        ("[floor\nspec=1", "not valid TOML"),
        ("[robot]\nx = 1", "unknown section(s) ['robot']"),
        ("[floor]\nspec = 3", "must be a string"),
        ("floor = 3", "must be tables"),
        ("localizer = 3", "must be tables"),
        ('[floor]\nspec = "bogus"', "[floor] spec: unknown floor sensor kind 'bogus'"),
        ('[floor]\nspec = "can:channel=x:bit=99"', "[floor] spec: CAN bit must be 0-7"),
        ('[localizer]\nmethod = "magic"', "method 'magic' is unknown; choose one of paper, antnav"),
        ("[localizer]\nperiod = 0", "[localizer] config key 'period': 0 is out of range"),
        ("[localizer]\nseed_noise = 0.5", "[localizer] unknown config key 'seed_noise'"),
        ("[localizer]\nperiod = nan", "not nan"),
        ("x = " + "[" * 100_000, "robot.toml"),
        ("\xff", "robot.toml"),
    ],
)
def test_bad_files_are_one_line_errors(tmp_path, content, message):
    path = tmp_path / "robot.toml"
    if content is not None:
        path.write_text(content)
    with pytest.raises(SettingsError) as err:
        load_settings(path)
    assert message in str(err.value) and str(path) in str(err.value) and "\n" not in str(err.value)


def test_devices_and_pipes_are_not_read(tmp_path):
    with pytest.raises(SettingsError, match="not a regular file"):
        load_settings("/dev/zero")
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    with pytest.raises(SettingsError, match="not a regular file"):
        load_settings(fifo)


@settings(deadline=None, max_examples=200)
@given(
    st.one_of(
        st.text(max_size=80),
        st.lists(
            st.sampled_from(
                [
                    "[floor]\n",
                    "[localizer]\n",
                    'spec = "cliff:left"\n',
                    'spec = "can:"\n',
                    "period = 0\n",
                    'method = "paper"\n',
                    "search.seed_sigma = [1, 2]\n",
                    "work = { speed = -1 }\n",
                    "x = 1\n",
                    "particle_filter.n_particles = 1e3\n",
                    "[localizer.search]\n",
                    "converge_hold = inf\n",
                ]
            ),
            max_size=6,
        ).map("".join),
    )
)
def test_fuzz_settings_files_give_settings_or_a_one_line_settings_error(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("settings") / "antnav.toml"
    path.write_bytes(text.encode("utf-8", "replace"))
    try:
        result = load_settings(path)
    except SettingsError as exc:
        assert "\n" not in str(exc)
        return
    assert isinstance(result, RunSettings)
