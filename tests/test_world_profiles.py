"""World profiles: the paper world is the pre-profile model bit for bit; settings; one-line errors."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from antnav.cli.main import main
from antnav.driver.oi import codec
from antnav.evaluation.bench import run_seeds
from antnav.firmware_mock.profiles import CREATE2_SETTINGS, assignments_of, world_profile
from antnav.firmware_mock.server import build_session
from antnav.firmware_mock.settings import SettingError
from antnav.firmware_mock.sim_robot import SimulatedRobot
from antnav.firmware_mock.world import build_world
from antnav.localization.boundary_map import load_map


def scripted_drive_digest(world, sensor_offset) -> str:
    """Samples and the final pose of ``world`` driven open-loop (forward arcs, turns on the spot): the world
    alone, whatever the localizer would have commanded."""
    robot = SimulatedRobot(world, sensor_offset=sensor_offset, period=0.05)
    h = hashlib.sha256()
    for i in range(4000):
        if i % 40 == 0:
            k = i // 40
            robot.drive(0.2 * (k % 3 != 2), (-1.0) ** k * 0.3 * (1 + k % 4))
        s = robot.next_sample()
        h.update(np.array([s.robot_time, s.left_counts, s.right_counts, s.floor], dtype=np.float64).tobytes())
    h.update(np.asarray(world.pose, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


def test_the_paper_world_gives_the_samples_it_gave_before_profiles_bit_for_bit():
    # Recorded on main (5b75a23), before world profiles existed: the bench's world of run 0, seed 0, on
    # paper-map-1 at noise 0.1 (SimulatedWorld with WorldConfig(noise_factor=0.1)), under the same drive.
    world = build_world(world_profile("paper"), load_map("paper-map-1"), run_seeds(0, 0)[0], 0.1)
    assert scripted_drive_digest(world, (0.3, 0.0)) == "23989b76efc8675f"
    assert world.drawn((0.3, 0.0)) == {}


def test_the_paper_world_behind_the_serial_mock_is_unchanged():
    session = build_session(load_map("paper-map-1"), seed=3, noise=0.1)
    session.receive(codec.start() + codec.full() + codec.stream((7, 28, 29, 30, 31, 43, 44, 9, 10, 11, 12)))
    frames = hashlib.sha256()
    for i in range(2000):
        if i % 200 == 0:
            session.receive(codec.drive_direct(left=200 if i % 400 else -100, right=150))
        frames.update(session.slot().data)
    assert frames.hexdigest()[:16] == "14a3837d2c0a4647"  # recorded on main before profiles
    # Commands now act within a noise period too (they did from the next one): here they come on its grid
    # points, up to the last bits of the world's float clock, so the pose differs in its last bits only.
    assert session.robot.world.pose == pytest.approx([0.7884894637146485, 2.4054570473723573, 2.147025671384554])


def test_settings_resolve_with_defaults_bounds_and_fixed_twins():
    profile = world_profile("create2", ["wheel_base_error=0.02", "wheel_ratio=1.005", "patches=2"])
    assert profile["wheel_base_error"] == 0.02 and profile["wheel_ratio"] == 1.005 and profile.count("patches") == 2
    assert profile["slip"] == 0.02 and profile["wheel_base_scale"] is None
    assert world_profile("create2", assignments_of(profile)) == profile
    assert {s.name for s in CREATE2_SETTINGS} == set(profile.as_dict)


@pytest.mark.parametrize(
    ("name", "assignments", "needle"),
    [
        ("create2", ["nope=1"], "has no such setting"),
        ("create2", ["slip"], "is not KEY=VALUE"),
        ("create2", ["slip=lots"], "not a number"),
        ("create2", ["slip=0.9"], "must be within 0..0.3"),
        ("create2", ["patches=2.5"], "whole number"),
        ("create2", ["slip=0.01", "slip=0.02"], "given twice"),
        ("create2", ["sensor_dx=0.01"], "give both"),
        ("create2", ["field_level=700"], "must differ"),
        ("paper", ["slip=0.01"], "has no settings"),
        ("mars", [], "unknown world"),
    ],
)
def test_bad_settings_name_the_problem(name, assignments, needle):
    with pytest.raises(SettingError, match=needle):
        world_profile(name, assignments)


@pytest.mark.parametrize(
    "args",
    [
        ["bench", "localization", "--world", "create2", "--world-set", "wheel_base_error=1"],
        ["bench", "localization", "--world", "create2", "--world-set", "magic=1"],
        ["bench", "localization", "--world", "paper", "--world-set", "slip=0.01"],
        ["bench", "localization", "--world", "moon"],
        ["bench", "localization", "--backend", "serial-like", "--backend-set", "latency=-1"],
        ["bench", "localization", "--backend-set", "latency=2"],
        ["mock", "--world", "create2", "--world-set", "slip=x"],
        ["demo", "--world", "create2", "--world-set", "survey_error=5"],
    ],
)
def test_bad_world_and_backend_options_are_one_line_and_exit_2(capsys, args):
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0]


@pytest.mark.parametrize(
    "args, named",
    [
        (["bench", "loop", "--world", "create2", "--world-set", "slip=7"], "slip=7"),
        (["bench", "loop", "--map", "no-such-map"], "no-such-map"),
        (["bench", "loop", "--foxglove", "off,loud"], "loud"),
        (["bench", "dead-man", "--signals", "KILL,NOPE"], "NOPE"),
    ],
)
def test_serial_path_benches_reject_bad_options_in_one_line_before_starting(capsys, args, named):
    from antnav.cli.main import main

    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and named in err[0]


def test_help_documents_every_world_setting(capsys):
    assert main(["bench", "localization", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for setting in CREATE2_SETTINGS:
        assert setting.name in text
