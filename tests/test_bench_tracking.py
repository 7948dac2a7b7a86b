"""The bench after the first "localized": --track, --kidnap, the world's draws and odometry_calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS
from antnav.evaluation.bench import LocalizationRun, localization_run, summarize_calibration
from antnav.firmware_mock.profiles import world_profile
from antnav.localization.boundary_map import load_map
from antnav.localization.localizer import Localizer

FRONT_RIGHT = CLIFF_SENSOR_POSITIONS["front-right"]


@pytest.fixture
def bench(bench_json):
    return lambda *args: bench_json("--map", "paper-map-1", "--seed", "5", "--processes", "1", *args)


def test_kidnap_and_track_objects_are_present_and_sane(bench):
    doc = bench("--runs", "2", "--kidnap", "20", "--track", "120")
    assert doc["success_rate"] == 1.0
    kidnap, tracking = doc["kidnap"], doc["tracking"]
    assert {"detected_rate", "detect_time_median", "relocalized_rate", "relocalize_time_median"} <= set(kidnap)
    assert {"time_fraction_correct", "time_fraction_false_confident"} <= set(tracking)
    assert kidnap["kidnapped"] == 2 and kidnap["runs"] == 2
    assert kidnap["window"] == pytest.approx(100.0, abs=0.06)  # --track counts from "localized", not the kidnap
    for rate in ("detected_rate", "relocalized_rate", "false_relocalized_rate"):
        assert 0.0 <= kidnap[rate] <= 1.0
    if kidnap["detect_time_median"] is not None:
        assert 0.0 <= kidnap["detect_time_median"] <= 100.0
    assert tracking["runs"] == 2 and tracking["tracked_time"] == pytest.approx(240.0, abs=0.2)
    correct, wrong = tracking["time_fraction_correct"], tracking["time_fraction_false_confident"]
    # Right until the kidnap 20 s in (the paper world at seed 5 localizes well), at most wrong afterwards.
    assert correct >= 20.0 / 120.0 - 0.01 and correct + wrong <= 1.0 + 1e-9


def test_track_alone_scores_the_time_after_localized_and_keeps_the_old_fields(bench):
    plain = bench("--runs", "1")
    tracked = bench("--runs", "1", "--track", "60")
    assert "kidnap" not in tracked and tracked["tracking"]["tracked_time"] == pytest.approx(60.0, abs=0.1)
    for doc in (plain, tracked):
        doc.pop("compute")
        doc.pop("tracking", None)
        doc.pop("odometry_calibration")  # the calibration at the end of the run: it learns on while tracking
    assert plain == tracked  # tracking never changes what the first localization scored


def test_a_kidnap_teleports_the_truth_into_the_field_without_telling_the_localizer():
    # A kidnap tracks long enough to relocalize unless --track says otherwise.
    assert LocalizationRun("paper-map-1", "antnav", 0.1, 2, 0, kidnap=10.0).track_time == 610.0
    result = localization_run(
        LocalizationRun("paper-map-1", "antnav", 0.1, 2, 0, kidnap=10.0, track=60.0, keep_trajectory=True)
    )
    kidnap = result.kidnap
    assert kidnap is not None and kidnap.time == pytest.approx(result.localized_time + 10.0, abs=0.051)
    boundary = load_map("paper-map-1")
    assert boundary.contains(kidnap.pose[:2]) and boundary.distance_to_boundary(kidnap.pose[:2]) >= 0.5
    truth = result.trajectory["truth"]
    jumps = np.hypot(*np.diff(truth[:, :2], axis=0).T)
    assert np.count_nonzero(jumps > 0.1) == 1  # the robot never moves 0.1 m in a step by itself
    # recorded before the step moved the robot: one step later it is a step's travel from where it was put
    assert truth[np.argmax(jumps) + 1][:2] == pytest.approx(kidnap.pose[:2], abs=0.03)
    assert result.robot_time == pytest.approx(result.localized_time + 60.0, abs=0.1)


def test_track_and_work_compose():
    result = localization_run(LocalizationRun("paper-map-1", "antnav", 0.1, 5, 0, work=60.0, track=100.0))
    assert result.tracking.tracked == pytest.approx(100.0, abs=0.1)
    # work samples stay within the work period: one a second from "localized" for 60 s
    times = [s[0] for s in result.work_samples]
    assert times[-1] - times[0] == pytest.approx(60.0, abs=0.06) and len(times) == 61


def test_the_create2_world_reports_its_draws_per_run(bench):
    doc = bench("--runs", "2", "--world", "create2", "--sensor", "front-right", "--timeout", "60")
    world = doc["world"]
    assert world["name"] == "create2" and world["settings"]["wheel_base_error"] == 0.03
    assert [r["index"] for r in world["per_run"]] == [0, 1]
    scales = [r["wheel_base_scale"] for r in world["per_run"]]
    assert all(abs(s - 1.0) <= 0.03 for s in scales) and scales[0] != scales[1]
    assert world["drawn"]["wheel_base_scale"]["min"] == min(scales)
    assert all(r["sensor_mount_error"] <= 0.01 for r in world["per_run"])
    calibration = doc["odometry_calibration"]  # what antnav learned, against each run's drawn truth
    assert calibration["runs"] == 2 and [r["wheel_base_scale_true"] for r in calibration["per_run"]] == scales
    # 60 s is too short to localize, let alone to fit a calibration: both runs end at the nominal robot
    assert calibration["learned_rate"] == 0.0 and [r["updates"] for r in calibration["per_run"]] == [0, 0]
    assert doc["sensor"] == {"name": "front-right", "position": list(CLIFF_SENSOR_POSITIONS["front-right"])}


def test_odometry_calibration_is_compared_with_the_drawn_truth(monkeypatch):
    # The world's wheel ratio is right / left, the calibration's left / right: a robot drawn with 1.004 is
    # calibrated right at 1 / 1.004.
    estimate = {"wheel_base_scale": 1.01, "wheel_ratio": 1.0 / 1.004, "updates": 7.0, "windows": 3.0}
    monkeypatch.setattr(Localizer, "odometry_calibration", estimate, raising=False)
    profile = world_profile("create2", ["wheel_base_scale=1.02", "wheel_ratio=1.004"])
    results = [
        localization_run(
            LocalizationRun("paper-map-1", "antnav", 0.1, 0, i, timeout=30.0, sensor_offset=FRONT_RIGHT, world=profile)
        )
        for i in range(2)
    ]
    assert results[0].odometry_calibration == estimate
    summary = summarize_calibration(results)
    assert summary["runs"] == 2 and summary["learned_rate"] == 1.0  # every run took a fit
    assert summary["wheel_base_scale_error"]["median"] == pytest.approx(1.01 / 1.02 - 1.0)
    assert summary["wheel_ratio_error"]["abs_max"] == pytest.approx(0.0, abs=1e-12)
    assert summary["per_run"][0]["wheel_ratio_true"] == pytest.approx(1.0 / 1.004)
    assert summary["wheel_base_scale_error"]["within_tolerance_rate"] == 0.0
    assert summary["per_run"][1]["wheel_base_scale_true"] == 1.02
    assert summary["per_run"][1]["windows"] == 3  # how many windows of path the estimate holds


def test_a_localizer_that_does_not_learn_its_odometry_gives_no_calibration_report():
    result = localization_run(LocalizationRun("paper-map-1", "paper", 0.1, 0, 0, timeout=10.0))
    assert result.odometry_calibration is None and summarize_calibration([result]) is None
    assert math.isnan(result.localized_time)


def test_the_effective_odometry_errors_of_a_run_recover_the_drawn_ones_without_slip_and_add_the_slip():
    def run(*settings):
        profile = world_profile("create2", ["wheel_base_scale=1.03", "wheel_ratio=1.008", *settings])
        spec = LocalizationRun(
            "paper-map-1", "antnav", 0.1, 0, 1, timeout=150.0, sensor_offset=FRONT_RIGHT, world=profile
        )
        return localization_run(spec).odometry_truth

    exact = run("slip=0")
    assert exact["effective_wheel_base_scale"] == pytest.approx(1.03, abs=0.002)
    assert exact["effective_wheel_ratio"] == pytest.approx(1.008, abs=0.0005)
    assert exact["effective_distance_scale"] == pytest.approx(1.0, abs=0.001)
    slipping = run("slip=0.04", "turn_slip=0")
    assert slipping["effective_distance_scale"] == pytest.approx(0.96, abs=0.005)
    assert slipping["effective_wheel_base_scale"] > 1.03 * 1.02  # a slipping wheel turns the robot less


def test_the_effective_odometry_errors_are_those_of_the_raw_odometry_whatever_calibration_corrects_it():
    """The truth a calibration is compared with is what the encoders' odometry did: measured on the corrected
    odometry it would say only what the calibration has not corrected yet (1.03 / 1.1 here)."""
    profile = world_profile("create2", ["wheel_base_scale=1.03", "wheel_ratio=1.008", "slip=0"])
    spec = LocalizationRun(
        "paper-map-1",
        "antnav",
        0.1,
        0,
        1,
        timeout=150.0,
        sensor_offset=FRONT_RIGHT,
        world=profile,
        overrides=("odometry.learn=false", "odometry.wheel_base_scale=1.1"),
    )
    truth = localization_run(spec).odometry_truth
    assert truth["effective_wheel_base_scale"] == pytest.approx(1.03, abs=0.002)
    assert truth["effective_wheel_ratio"] == pytest.approx(1.008, abs=0.0005)


def test_the_odometry_is_also_compared_with_the_truth_while_following_only():
    """The effective wheel-base scale over the steps the follower follows the boundary, next to the whole
    run's (which also holds the search's turns on the spot, where the tyres slip about twice as much)."""
    run = LocalizationRun(
        "paper-map-2", "antnav", 0.1, 0, 0, sensor_offset=FRONT_RIGHT, world=world_profile("create2"), track=60.0
    )
    result = localization_run(run)
    truth = result.odometry_truth
    drawn = result.world["wheel_base_scale"]
    for kind in ("effective", "following"):
        # slip makes every turn read more than the geometric wheel base alone would, by percents
        assert 1.0 < truth[f"{kind}_wheel_base_scale"] / drawn < 1.08
    assert truth["following_wheel_base_scale"] != truth["effective_wheel_base_scale"]
    summary = summarize_calibration([result])
    assert summary["per_run"][0]["wheel_base_scale_following"] == truth["following_wheel_base_scale"]
    error = result.odometry_calibration["wheel_base_scale"] / truth["following_wheel_base_scale"] - 1.0
    assert summary["wheel_base_scale_error_vs_following"]["median"] == pytest.approx(error)
