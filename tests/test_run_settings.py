"""The `--config` TOML file of `antnav run`: [floor] spec and [localizer] overrides, one-line errors."""

from __future__ import annotations

import os
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from antnav.cli.run import RunOptions, execute, result_json
from antnav.firmware_mock.sim_robot import SimulatedRobot
from antnav.firmware_mock.world import SimulatedWorld, random_start_pose
from antnav.hil.runtime import RunSettings, SettingsError, build_localizer, load_settings, save_calibration
from antnav.localization.boundary_map import load_map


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


def test_a_saved_calibration_is_where_the_next_run_starts(tmp_path):
    """`run --save-calibration` adds [odometry] to the settings file `antnav calibrate` wrote."""
    path = tmp_path / "antnav.toml"
    path.write_text('[floor]\nspec = "cliff:front-right:threshold=1500"\n', encoding="utf-8")
    save_calibration(path, {"wheel_base_scale": 1.0231, "wheel_ratio": 0.99412, "updates": 7}, "learned on a test")
    settings = load_settings(path)
    assert settings.floor_spec == "cliff:front-right:threshold=1500"
    assert "odometry.wheel_base_scale=1.0231" in settings.overrides
    localizer, _ = build_localizer(load_map("paper-map-1"), "antnav", settings.overrides, 0, (0.15, -0.04))
    assert localizer.calibration.wheel_base_scale == pytest.approx(1.0231)
    assert localizer.calibration.wheel_ratio == pytest.approx(0.99412)
    assert path.read_text(encoding="utf-8").startswith("# learned on a test")


def test_a_run_saves_what_it_learned(tmp_path):
    """An in-process run that follows the boundary after localizing learns a calibration and saves it."""
    boundary = load_map("paper-map-1")
    rng = np.random.default_rng(5)
    world = SimulatedWorld(boundary, random_start_pose(boundary, rng), rng)
    robot = SimulatedRobot(world, sensor_offset=(0.15, -0.04))
    path = tmp_path / "learned.toml"
    options = RunOptions(boundary=boundary, seed=5, until="forever", timeout=700.0, status=False, save_calibration=path)
    result = execute(robot, options, backend="simulated")
    assert result.reason == "timeout" and result.localized
    saved = tomllib.loads(path.read_text(encoding="utf-8"))["odometry"]
    # the paper's world has no systematic odometry error: what was learned is close to none
    assert saved["wheel_base_scale"] == pytest.approx(1.0, abs=0.03)
    assert saved["wheel_ratio"] == pytest.approx(1.0, abs=0.003)
    learned = result_json(result)["odometry_calibration"]
    assert learned["wheel_base_scale"] != 1.0  # it did learn from the boundary, not merely keep the nominal
    assert learned["wheel_ratio"] == pytest.approx(saved["wheel_ratio"], abs=1e-5)
