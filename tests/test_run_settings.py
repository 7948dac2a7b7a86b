"""The `--config` TOML file of `antnav run`: [floor] spec and [localizer] overrides, one-line errors."""

from __future__ import annotations

import pytest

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
seed_noise = 0.5
particle_filter.n_particles = 500
particle_filter.accumulate_weights = false
wall_follower = { v0 = 0.2, gains = [1, 2] }
"""
    )
    settings = load_settings(path)
    assert settings.floor_spec == "cliff:right:threshold=1400:field=bright"
    assert settings.method == "paper"
    assert settings.overrides == (
        "seed_noise=0.5",
        "particle_filter.n_particles=500",
        "particle_filter.accumulate_weights=false",
        "wall_follower.v0=0.2",
        "wall_follower.gains=1,2",
    )


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "not found"),
        ("[floor\nspec=1", "not valid TOML"),
        ("[robot]\nx = 1", "unknown section(s) ['robot']"),
        ("[floor]\nspec = 3", "must be a string"),
        ("floor = 3", "must be tables"),
    ],
)
def test_bad_files_are_one_line_errors(tmp_path, content, message):
    path = tmp_path / "robot.toml"
    if content is not None:
        path.write_text(content)
    with pytest.raises(SettingsError) as err:
        load_settings(path)
    assert message in str(err.value) and str(path) in str(err.value) and "\n" not in str(err.value)
