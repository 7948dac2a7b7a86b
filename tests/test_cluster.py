"""Benches on a Dask cluster: a real scheduler and workers on loopback, the same JSON as on local processes,
a worker killed mid-run costs no result, and an unusable --cluster is a usage error before any run."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import threading
import time

import pytest
from distributed import Client, LocalCluster

from antnav.cli.main import main
from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS
from antnav.evaluation import cluster as cluster_module
from antnav.evaluation.bench import LocalizationRun, localization_run
from antnav.evaluation.cluster import ClusterError, check_address, parallel_map, version_mismatch
from antnav.localization.boundary_map import load_map

#: A tiny bench: 2 runs that end at the timeout or before (a few seconds of CPU in all).
TINY = ["--map", "paper-map-1", "--runs", "2", "--seed", "5", "--timeout", "150"]


def loopback_cluster(workers: int, processes: bool) -> LocalCluster:
    """A scheduler on a free loopback TCP port (what `--cluster` connects to) with one-thread workers."""
    return LocalCluster(
        n_workers=workers,
        processes=processes,
        threads_per_worker=1,
        protocol="tcp",
        host="127.0.0.1",
        scheduler_port=0,
        dashboard_address=":0",  # any free port (None still takes 8787)
    )


@pytest.fixture(scope="module")
def threads_cluster():
    with loopback_cluster(2, processes=False) as cluster:
        yield cluster


@pytest.fixture
def unanswered_address(monkeypatch):
    """A loopback port that refuses connections (bound, not listening) for the test's duration."""
    monkeypatch.setattr(cluster_module, "CONNECT_TIMEOUT", 0.5)
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        yield f"tcp://127.0.0.1:{sock.getsockname()[1]}"


def without_compute(doc: dict) -> dict:
    doc.pop("compute")  # wall-clock timings: the only field that may differ between two machines
    return doc


def test_the_same_seed_gives_the_same_json_locally_and_on_the_cluster(bench_json, threads_cluster):
    local = without_compute(bench_json(*TINY, "--processes", "2"))
    remote = without_compute(bench_json(*TINY, "--cluster", threads_cluster.scheduler_address))
    assert remote == local and local["runs"] == 2


def test_bench_config_on_the_cluster_is_the_config_locally(bench_json, threads_cluster, tmp_path):
    settings = tmp_path / "settings.toml"
    settings.write_text('[localizer]\nmethod = "paper"\n[localizer.wall_follower]\nv0 = 0.25\n')
    local = without_compute(bench_json(*TINY, "--config", str(settings), "--processes", "1"))
    address = threads_cluster.scheduler_address
    remote = without_compute(bench_json(*TINY, "--config", str(settings), "--cluster", address))
    assert remote == local and local["method"] == "paper"  # the file's method, as `antnav run` reads it
    assert bench_json(*TINY, "--config", str(settings), "--method", "antnav")["method"] == "antnav"  # option wins


def test_bench_config_names_the_sensor_of_its_floor_spec(bench_json, tmp_path):
    settings = tmp_path / "settings.toml"
    settings.write_text('[floor]\nspec = "cliff:left"\n')
    doc = bench_json(*TINY, "--config", str(settings), "--processes", "1")
    assert doc["sensor"] == {"name": "cliff:left", "position": list(CLIFF_SENSOR_POSITIONS["left"])}
    assert bench_json(*TINY, "--config", str(settings), "--sensor", "right")["sensor"]["name"] == "right"


def test_a_worker_killed_mid_run_costs_no_result():
    """SIGKILL the process of a worker while it runs a bench run: the scheduler runs it again elsewhere."""
    geojson = json.dumps(load_map("paper-map-1").to_geojson())
    specs = [LocalizationRun(geojson, "antnav", 0.1, 5, i, 150.0) for i in range(4)]
    killed: dict = {}
    with loopback_cluster(2, processes=True) as cluster, Client(cluster) as client:
        pids = client.run(os.getpid)

        def kill_a_busy_worker() -> None:
            with Client(cluster.scheduler_address) as watcher:
                deadline = time.monotonic() + 60
                while not killed and time.monotonic() < deadline:
                    for worker, keys in watcher.processing().items():
                        if keys:
                            os.kill(pids[worker], signal.SIGKILL)
                            killed.update(worker=worker, keys=list(keys))
                            break
                    time.sleep(0.002)  # a poll of the scheduler, not a wait for the runs

        watcher = threading.Thread(target=kill_a_busy_worker)
        watcher.start()
        results = parallel_map(localization_run, specs, client=client)
        watcher.join()
        stories = [client.story(key) for key in killed["keys"]]
        assert killed["worker"] not in client.scheduler_info()["workers"]
    # the run it held went from processing back to released when the worker died, and was run again
    assert any(any(row[0] == "scheduler" and row[2:4] == ("processing", "released") for row in s) for s in stories)
    expected = parallel_map(localization_run, specs, processes=1)
    assert [comparable(r) for r in results] == [comparable(r) for r in expected]


def comparable(result) -> tuple:
    """A run's outcome without its wall-clock fields, NaN made comparable."""
    fields = (result.localized, result.success, result.localized_time, result.pos_err, result.heading_err)
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in (*fields, result.robot_time))


@pytest.mark.parametrize("address", ["127.0.0.1:8786", "http://127.0.0.1:8786", "tcp://host", "tcp://h:99999", ""])
def test_a_malformed_address_is_refused(address):
    with pytest.raises(ClusterError, match="not a Dask scheduler address"):
        check_address(address)


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:8786", "tls://sched.lan:8786", "tcp://[::1]:8786"])
def test_a_scheduler_address_passes(address):
    assert check_address(address) == address


def one_line_usage_error(capsys, args: list[str], needle: str) -> None:
    assert main(args) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


def test_an_unreachable_cluster_is_a_usage_error_before_any_run(capsys, unanswered_address):
    one_line_usage_error(
        capsys, ["bench", "localization", *TINY, "--cluster", unanswered_address], "no Dask scheduler answers"
    )
    one_line_usage_error(capsys, ["tune", "--cluster", unanswered_address], "no Dask scheduler answers")


def test_a_malformed_cluster_option_is_a_usage_error(capsys):
    one_line_usage_error(capsys, ["bench", "localization", "--cluster", "localhost:8786"], "give tcp://HOST:PORT")


def test_a_scheduler_without_workers_is_a_usage_error(capsys, monkeypatch):
    monkeypatch.setattr(cluster_module, "CONNECT_TIMEOUT", 0.5)
    with loopback_cluster(0, processes=False) as empty:
        one_line_usage_error(
            capsys, ["bench", "localization", *TINY, "--cluster", empty.scheduler_address], "has no workers"
        )


def test_workers_on_other_versions_are_named():
    mine = {"antnav": "0.2.0", "numpy": "2.0.0", "shapely": "2.0.0"}
    same = {"client": {"packages": mine}, "workers": {"tcp://a:1": {"packages": dict(mine)}}}
    assert version_mismatch(same) is None
    other = {"client": {"packages": mine}, "workers": {"tcp://b:2": {"packages": {**mine, "antnav": None}}}}
    assert version_mismatch(other) == "worker tcp://b:2 has antnav missing, this machine 0.2.0"


def test_an_error_in_a_run_ends_the_bench_with_it():
    with pytest.raises(ValueError, match="math domain error"):
        parallel_map(math.log, [1.0, 0.0, 2.0], processes=2)
