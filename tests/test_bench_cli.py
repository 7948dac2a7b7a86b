"""`antnav bench`: the JSON contract, side-by-side methods, seeds independent of processes, errors, plots."""

from __future__ import annotations

import json

import pytest

from antnav.cli.main import main

FIELDS = {
    "map",
    "method",
    "runs",
    "noise",
    "seed",
    "success_rate",
    "false_confident_rate",
    "timeout_rate",
    "ambiguous_rate",  # issue 11: a symmetric map's places are to be reported ambiguous
    "first_estimate",
    "localized",
    "compute",
}
FIRST = {"pos_err_mean", "pos_err_std", "heading_err_mean", "heading_err_std", "time_mean"}
LOCALIZED = FIRST | {"time_median"}
COMPUTE = {"step_us_median", "step_us_p99", "realtime_factor"}


@pytest.fixture
def bench(bench_json):
    return lambda *args: bench_json("--map", "paper-map-1", "--runs", "2", "--seed", "5", *args)


def test_json_object_has_exactly_the_issue_fields(bench):
    doc = bench("--method", "antnav", "--processes", "1")
    assert set(doc) == FIELDS | {
        "world",
        "boundary",
        "sensor",
        "backend",
        "odometry_calibration",
    }  # antnav learns odometry
    assert set(doc["first_estimate"]) == FIRST and set(doc["localized"]) == LOCALIZED
    assert set(doc["compute"]) == COMPUTE
    assert (doc["map"], doc["method"], doc["runs"], doc["noise"], doc["seed"]) == ("paper-map-1", "antnav", 2, 0.1, 5)
    assert doc["success_rate"] + doc["false_confident_rate"] + doc["timeout_rate"] == pytest.approx(1.0)
    assert doc["success_rate"] == 1.0 and doc["localized"]["pos_err_mean"] < 0.3
    assert doc["compute"]["step_us_median"] > 0 and doc["compute"]["realtime_factor"] > 1


def test_per_run_rows_name_each_run_and_agree_with_the_rates(bench):
    """--per-run lists the runs in order with their outcome; the rates are those outcomes counted, and the
    rows come from the same runs as the summary (the mean error is the rows' mean). A run that timed out
    has no time or error (null). Without the flag there is no list (the exact field set above)."""
    for timeout in ("1200", "150"):  # seed 5's two runs localize in 1200 s, in 150 s neither does
        doc = bench("--processes", "1", "--per-run", "--timeout", timeout)
        rows = doc["per_run"]
        assert [row["index"] for row in rows] == [0, 1]
        outcomes = [row["outcome"] for row in rows]
        assert set(outcomes) <= {"success", "false_confident", "timeout"}
        counted = {name: outcomes.count(name) / 2 for name in ("success", "false_confident", "timeout")}
        assert (doc["success_rate"], doc["false_confident_rate"], doc["timeout_rate"]) == tuple(counted.values())
        for row in rows:
            assert (row["localized_time"] is None) == (row["pos_err"] is None) == (row["outcome"] == "timeout")
        localized = [row["pos_err"] for row in rows if row["outcome"] != "timeout"]
        if localized:
            assert doc["localized"]["pos_err_mean"] == pytest.approx(sum(localized) / len(localized))
        assert outcomes == (["success", "success"] if timeout == "1200" else ["timeout", "timeout"])


def test_results_do_not_depend_on_the_number_of_processes(bench):
    one = bench("--processes", "1")
    two = bench("--processes", "2")
    for doc in (one, two):
        doc.pop("compute")
    assert one == two


def test_the_sensor_position_changes_the_runs(bench):
    paper = bench("--processes", "1", "--timeout", "300", "--sensor", "paper")
    cliff = bench("--processes", "1", "--timeout", "300")  # the default: run's sensor, cliff:front-right
    assert cliff == bench("--processes", "1", "--timeout", "300", "--sensor", "front-right") | {
        "compute": cliff["compute"]
    }
    for doc in (paper, cliff):
        doc.pop("compute")
    assert (
        set(cliff) == FIELDS - {"compute"} | {"world", "boundary", "sensor", "backend", "odometry_calibration"}
        and cliff != paper
    )


def test_a_comma_list_gives_one_object_per_method_in_order(bench):
    docs = bench("--method", "antnav,paper", "--timeout", "400")
    assert [d["method"] for d in docs] == ["antnav", "paper"]
    antnav, paper = docs  # antnav learns its odometry's calibration, the paper's method does not
    assert set(antnav) == FIELDS | {"world", "boundary", "sensor", "backend", "odometry_calibration"}
    assert set(paper) == FIELDS | {"world", "boundary", "sensor", "backend"}


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--method", "magic"], "choose from paper, antnav, global-mcl"),
        (["--set", "search.nope=1"], "unknown config key 'search.nope'"),
        (["--runs", "0"], "--runs"),
        (["--map", "no-such-map"], "no map named 'no-such-map'"),
        (["--sensor", "top"], "'top' is not one of 'paper', 'left'"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys, args, needle):
    assert main(["bench", "localization", *args, "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_plots_are_written(capsys, tmp_path):
    code = main(["bench", "localization", "--runs", "1", "--plot", str(tmp_path), "--work", "60", "--processes", "1"])
    assert code == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["paper-map-1-antnav-errors.png", "paper-map-1-antnav-example.png", "paper-map-1-antnav-work.png"]
    assert all(p.stat().st_size > 10_000 for p in tmp_path.iterdir())
    table = capsys.readouterr().out
    assert "antnav" in table and "work: error mean" in table


def test_wall_follower_bench_one_cell(capsys):
    code = main(["bench", "wall-follower", "--a-mu", "0.7", "--a-v", "0.7", "--noise", "0", "--runs", "1", "--json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    (row,) = doc["rows"]
    assert row["laps_completed"] == 1 and 0 < row["mse"] < 0.01 and 0.05 < row["v_mean"] < 0.3


def test_wall_follower_bench_rejects_a_bad_list(capsys):
    assert main(["bench", "wall-follower", "--a-mu", "0.5,fast"]) == 2
    assert "comma-separated list of numbers" in capsys.readouterr().err
