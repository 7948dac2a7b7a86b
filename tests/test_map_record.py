"""`antnav map record` against the mock through the serial path, the recorder in-process, and the bench.

The CLI tests record a small field (a 13.6 m pentagon: a lap closes in about 250 robot seconds, 13 s of wall
time at speed 20) served by a mock in this process, so they can read the mock's own state: its true field,
its start pose (the recorded map's frame) and the wheel speeds it was last told.
"""

from __future__ import annotations

import json
import math
import signal
import tomllib

import numpy as np
import pytest

from antnav.cli.main import main
from antnav.driver.oi.spec import OIMode
from antnav.evaluation.map_record_bench import (
    TARGET_AREA_ERROR,
    TARGET_HAUSDORFF,
    MapRecordRun,
    compare_with_truth,
    map_record_run,
)
from antnav.firmware_mock.server import serve_mock
from antnav.hil.loop import Terminated
from antnav.localization.boundary_map import load_map, map_from_geojson
from antnav.mapping.lap_recorder import LapRecorder

PENTAGON = [[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [2.0, 3.5], [0.0, 3.0], [0.0, 0.0]]
SPEED = 20.0


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    path = tmp_path_factory.mktemp("field") / "pentagon.geojson"
    doc = {
        "type": "Feature",
        "properties": {"name": "pentagon"},
        "geometry": {"type": "Polygon", "coordinates": [PENTAGON]},
    }
    path.write_text(json.dumps(doc))
    return path


def _wheels_stopped(mock) -> bool:
    with mock.lock:
        return (mock.oi.requested_left, mock.oi.requested_right) == (0, 0) and mock.oi.mode == OIMode.PASSIVE


def test_map_record_writes_a_map_that_loads_and_matches_the_mocks_field(field, tmp_path, capsys):
    boundary = load_map(field)
    output = tmp_path / "garden.geojson"
    with serve_mock(boundary, speed=SPEED, seed=0) as mock:
        start = mock.world.start_pose.copy()
        settings = tmp_path / "robot.toml"
        args = ["--output", str(output), "--save-calibration", str(settings), "--json"]
        code = main(["map", "record", "--port", mock.port, *args])
        captured = capsys.readouterr()
        assert code == 0, captured.err
        assert _wheels_stopped(mock)
    report = json.loads(captured.out)
    recorded = load_map(output)  # what --map accepts
    assert recorded.name == "garden" and report["output"] == str(output)
    assert report["vertices"] == len(recorded.vertices) == 5
    assert report["area_m2"] == pytest.approx(recorded.area)
    assert {"closure_error_m", "closure_heading_error_rad", "lap_time_s", "circumference_m", "frame"} <= set(report)
    assert 0.0 < report["closure_error_m"] < 2.0 and report["lap_time_s"] < 600.0
    # In the start odometry frame: placed by the mock's start pose, the map lies on the true field.
    comparison = compare_with_truth(recorded, start, boundary)
    assert comparison.hausdorff <= TARGET_HAUSDORFF and comparison.hausdorff_start_pose <= 0.5
    assert abs(comparison.area_error) <= 0.1  # a small field: the follower's rounded corners weigh more
    properties = json.loads(output.read_text())["features"][0]["properties"]
    assert properties["frame"] == "map" and properties["recorded"]["vertices"] == 5
    # The calibration the lap implied, as `run --config` reads it (the paper world's robot is unbiased).
    odometry = tomllib.loads(settings.read_text())["odometry"]
    assert odometry == pytest.approx(report["odometry_calibration"], abs=1e-5)
    assert odometry["wheel_ratio"] == pytest.approx(1.0, abs=0.003)
    assert odometry["wheel_base_scale"] == pytest.approx(1.0, abs=0.05)


def test_map_record_gives_up_at_the_timeout_with_the_wheels_stopped_and_no_file(field, tmp_path, capsys):
    output = tmp_path / "never.geojson"
    with serve_mock(load_map(field), speed=SPEED, seed=0) as mock:
        code = main(["map", "record", "--port", mock.port, "--output", str(output), "--timeout", "20"])
        err = capsys.readouterr().err
        assert _wheels_stopped(mock)
    assert code == 1 and not output.exists()
    last = err.strip().splitlines()[-1]
    assert last.startswith("antnav: error: no lap closed in 20 robot seconds") and "--timeout" in last


@pytest.mark.parametrize("failure", ["terminated", "crash"])
def test_the_wheels_stop_when_the_recording_dies(field, tmp_path, capsys, monkeypatch, failure):
    original = LapRecorder.step
    moving: list[tuple[float, float]] = []

    def dying(self, odometry_delta, binary_measurement):
        if self.time > 10.0:  # driving along by now
            moving.append(mock.oi.wheel_speeds)
            if failure == "terminated":
                raise Terminated(signal.SIGTERM)
            raise RuntimeError("a bug in the recorder")
        return original(self, odometry_delta, binary_measurement)

    monkeypatch.setattr(LapRecorder, "step", dying)
    output = tmp_path / "never.geojson"
    with serve_mock(load_map(field), speed=SPEED, seed=0) as mock:
        argv = ["map", "record", "--port", mock.port, "--output", str(output)]
        if failure == "terminated":
            assert main(argv) == 128 + signal.SIGTERM
            assert "terminated (SIGTERM); wheels stopped" in capsys.readouterr().err
        else:
            with pytest.raises(RuntimeError, match="a bug in the recorder"):
                main(argv)
        assert moving[0] != (0.0, 0.0)  # the wheels turned when the recording died ...
        assert _wheels_stopped(mock)  # ... and were stopped on the way out
    assert not output.exists()


def test_port_mock_records_a_simulated_robot_and_refuses_an_existing_output(field, tmp_path, capsys):
    output = tmp_path / "mock.geojson"
    argv = ["map", "record", "--port", "mock", "--map", str(field), "--speed", str(SPEED), "--output", str(output)]
    assert main([*argv, "--timeout", "15"]) == 1  # the simulated robot drove, and gave up when told
    assert "no lap closed in 15 robot seconds" in capsys.readouterr().err
    output.write_text("{}")
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exists: pass --overwrite" in err[0]
    assert output.read_text() == "{}"


# -- the recorder in-process (the bench's run) ----------------------------------------------------------------------
def test_a_recorded_paper_map_1_is_within_the_targets_and_run_localizes_on_it():
    """Seed 0, run 0 of `antnav bench map-record --map paper-map-1` (the paper world)."""
    result = map_record_run(MapRecordRun("paper-map-1", seed=0, index=0))
    assert result.closed and result.reason == "done"
    comparison = result.comparison
    assert comparison["hausdorff"] <= TARGET_HAUSDORFF and abs(comparison["area_error"]) <= TARGET_AREA_ERROR
    assert comparison["frame_error_m"] < 0.3 and comparison["frame_error_rad"] < 0.1
    assert result.recording["lap_length_m"] == pytest.approx(40.0, rel=0.05)
    recorded = map_from_geojson(result.map_geojson)
    assert len(recorded.vertices) >= 6
    # Carried to another pose, the same robot localizes on the recorded map: within the bounds of the truth
    # where the map lies on the true field (the map's own frame, placed by the start pose, is off by the frame
    # error: the bench reports both).
    localization = result.localization
    assert localization["localized"] and localization["success_fitted"], localization
    assert localization["pos_err_fitted"] < 0.3 and localization["heading_err_fitted"] < 0.3


def test_a_create2_whose_heading_drifts_records_paper_map_1_within_the_targets_and_learns_its_wheel_ratio():
    """A Create 2 whose right wheel is 0.8 % larger (its odometry drifts 0.034 rad/m: 1.5 rad over a lap), slip
    and floor disturbances off so that the drift is the one error: the closure tells the drift, the trace is
    integrated again with it, and the map is within the targets (spreading the closure error linearly along
    the lap took a wrong lap length here, 53 m, and a map 4 m off). The calibration written for `run --config`
    is the inverse ratio (left / right)."""
    from antnav.firmware_mock.profiles import world_profile

    world = world_profile(
        "create2",
        ["wheel_base_scale=1.0", "wheel_ratio=1.008", "slip=0", "patches=0", "shadows=0", "wet_stripes=0"],
    )
    result = map_record_run(MapRecordRun("paper-map-1", seed=0, index=0, world=world, localize=False))
    assert result.closed and result.reason == "done"
    comparison = result.comparison
    assert comparison["hausdorff"] <= TARGET_HAUSDORFF and abs(comparison["area_error"]) <= TARGET_AREA_ERROR
    assert result.recording["lap_length_m"] == pytest.approx(42.0, abs=1.0)  # the 40 m field, wiggled
    calibration = result.recording["odometry_calibration"]
    assert calibration["wheel_ratio"] == pytest.approx(1.0 / 1.008, abs=0.001)
    assert calibration["wheel_base_scale"] == pytest.approx(1.0, abs=0.02)


def test_bench_map_record_json(field, capsys):
    code = main(["bench", "map-record", "--map", str(field), "--runs", "1", "--no-localize", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code in (0, None)
    assert out["runs"] == 1 and out["closed_rate"] == 1.0 and out["world"]["name"] == "paper"
    run = out["per_run"][0]
    for key in ("hausdorff", "hausdorff_start_pose", "area_error", "frame_error_m", "closure_error_m", "vertices"):
        assert isinstance(run[key], (int, float)) and math.isfinite(run[key]), key
    assert out["hausdorff_m"]["median"] == pytest.approx(run["hausdorff"])
    assert out["localization"]["runs"] == 0 and run["localization"] == {}


def test_the_trace_of_a_lost_boundary_is_dropped():
    """While the follower is lost the trace stops, and the seconds before the loss (already off the boundary)
    are forgotten: the boundary resumes at the next contact, across a bridged gap."""
    from antnav.localization.config import make_config

    recorder = LapRecorder(make_config("antnav"), (0.15, -0.04))
    # Outside for a while: contact, then follow with the sensor over the field half the time.
    readings = [True] * 10 + [False] * 8 + [bool(i % 2) for i in range(400)]
    for inside in readings:
        recorder.step((0.01, 0.0, 0.0), inside)
    traced = recorder.traced
    assert traced > 1.0 and recorder.phase.value == "follow_boundary"
    for _ in range(400):  # the readings say "deep outside" until the follower gives up on the boundary
        recorder.step((0.0, 0.0, 0.01), False)
    assert recorder.losses == 1 and recorder.traced < traced
    assert np.all(np.isfinite(recorder.trace))


@pytest.mark.parametrize("turn", [1.0, -1.0], ids=["counter-clockwise", "clockwise"])
def test_a_lap_round_the_field_is_a_map_and_a_lap_round_a_bed_is_refused(turn):
    """The recorder stepped by hand: readings that keep the follower on the boundary, and an odometry going
    round a circle of 2 m (the boundary on the robot's right: the field; on its left: a bed inside it)."""
    from antnav.localization.config import make_config
    from antnav.mapping.lap_recorder import RecordingError

    recorder = LapRecorder(make_config("antnav"), (0.15, -0.04))
    step = 0.01
    for i in range(5000):
        recorder.step((step, 0.0, turn * step / 2.0), i < 10 or (i > 18 and i % 2 == 0))
        if recorder.done:
            break
    assert recorder.done and recorder.losses == 0
    if turn > 0:
        recording = recorder.result()
        radius = math.hypot(2.0 + 0.04, 0.15)  # of the sensor's circle (the sensor sits outward, on the right)
        assert recording.closure.lap_length == pytest.approx(2 * math.pi * radius, rel=0.01)
        lap = recording.lap.points
        assert np.hypot(*(lap - lap.mean(axis=0)).T) == pytest.approx(radius, rel=0.01)
        # Douglas-Peucker at 0.25 m makes an octagon of it: a circle wants a smaller --tolerance.
        assert len(recording.map.vertices) == 8 and recording.map.area == pytest.approx(math.pi * radius**2, rel=0.06)
    else:
        with pytest.raises(RecordingError, match="went round something inside the field"):
            recorder.result()
