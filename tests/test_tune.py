"""`antnav tune`: a real SQLite study in a temporary folder, continued by the same command, interrupted and
killed; its TOML accepted by `bench --config` and the run settings loader; the same JSON on a cluster."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import optuna
import pytest
from distributed import LocalCluster

from antnav.cli.main import main
from antnav.evaluation import tuning
from antnav.evaluation.bench import localization_run
from antnav.hil.runtime import load_settings
from antnav.localization.config import FIELD_RULES, make_config

#: A study small enough for a test: 2 runs of at most 100 robot seconds per trial.
TINY = ["--map", "paper-map-1", "--runs", "2", "--timeout", "100", "--seed", "3", "--processes", "1"]
#: The module's study: runs long enough to localize (so its rates and medians are not all timeouts).
STUDY = [*TINY[:4], "--timeout", "300", *TINY[6:]]
BEST = {"trial", "value", "passes", "params", "success_rate", "false_confident_rate", "timeout_rate", "time_median"}
METRICS = {"success_rate", "false_confident_rate", "timeout_rate", "time_median"}


def tune(*args: str) -> dict:
    """`antnav tune ARGS --json` in this process: its JSON document."""
    assert "--output" in args and "--storage" in args  # never the defaults, files in the working directory
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["tune", *args, "--json"]) == 0
    return json.loads(out.getvalue())


def storage_of(folder: Path) -> str:
    return f"sqlite:///{folder / 'study.db'}"


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A two-trial study (the defaults and one TPE proposal) with one held-out run, and its folder."""
    folder = tmp_path_factory.mktemp("tune")
    output = folder / "best.toml"
    doc = tune(
        *STUDY,
        "--trials",
        "2",
        "--held-out",
        "1",
        "--storage",
        storage_of(folder),
        "--study",
        "s",
        "--output",
        str(output),
    )
    assert doc["output"] == str(output)
    return doc, folder, output


def test_the_summary_has_the_issue_fields(study, tmp_path):
    doc, folder, _ = study
    assert {"study", "trials", "best", "output", "held_out"} <= set(doc)
    assert set(doc["best"]) == BEST and set(doc["held_out"]["best"]) == set(doc["held_out"]["defaults"]) == METRICS
    assert (doc["study"], doc["trials"], doc["new_trials"], doc["map"]) == ("s", 2, 2, "paper-map-1")
    assert set(doc["best"]["params"]) == set(tuning.SEARCH_SPACE)
    assert doc["held_out"]["first_index"] == 2  # after the search's runs 0 and 1
    trials = optuna.load_study(study_name="s", storage=storage_of(folder)).trials
    assert trials[0].params == tuning.default_params("paper-map-1") == doc["defaults"]  # the first trial
    assert doc["best"]["value"] == min(t.value for t in trials)


def test_the_same_command_continues_the_study(study, tmp_path):
    _, folder, _ = study
    shutil.copy(folder / "study.db", tmp_path / "study.db")  # the module's study stays as it was
    args = [*STUDY, "--storage", storage_of(tmp_path), "--study", "s", "--output", str(tmp_path / "b.toml")]
    doc = tune(*args, "--trials", "1", "--held-out", "0")
    assert (doc["trials"], doc["new_trials"], doc["held_out"]) == (3, 1, None)
    numbers = [t.number for t in optuna.load_study(study_name="s", storage=storage_of(tmp_path)).trials]
    assert numbers == [0, 1, 2]


def test_the_same_seed_proposes_the_same_trials(study, tmp_path):
    """One trial in flight at a time: a study is reproducible, proposals and scores alike."""
    _, folder, _ = study
    args = ["--trials", "2", "--held-out", "0", "--storage", storage_of(tmp_path), "--study", "s"]
    tune(*STUDY, *args, "--output", str(tmp_path / "b.toml"))
    first, again = (optuna.load_study(study_name="s", storage=storage_of(f)).trials for f in (folder, tmp_path))
    assert [(t.params, t.value) for t in again] == [(t.params, t.value) for t in first]
    assert first[1].params != first[0].params  # the second trial is the sampler's, not the defaults


def test_the_toml_is_what_run_and_bench_read(study, bench_json):
    doc, _, output = study
    settings = load_settings(output)  # what `antnav run --config` reads
    assert settings.method == "antnav"
    config = make_config(settings.method, settings.overrides)
    for key, value in doc["best"]["params"].items():
        section, name = key.split(".")
        assert getattr(getattr(config, section), name) == value  # bit for bit
    bench = bench_json("--config", str(output), *STUDY)  # the best trial's runs again, from the file
    assert bench["method"] == "antnav"
    for name in ("success_rate", "false_confident_rate", "timeout_rate"):
        assert bench[name] == doc["best"][name]
    assert bench["localized"]["time_median"] == doc["best"]["time_median"]


def test_the_output_keeps_the_other_sections_of_a_settings_file(tmp_path):
    output = tmp_path / "robot.toml"
    output.write_text('[floor]\nspec = "cliff:left"\n\n[odometry]\nwheel_base_scale = 1.01\nwheel_ratio = 1.0\n')
    tune(*TINY, "--trials", "1", "--held-out", "0", "--storage", storage_of(tmp_path), "--output", str(output))
    settings = load_settings(output)
    assert settings.floor_spec == "cliff:left" and "odometry.wheel_base_scale=1.01" in settings.overrides
    assert settings.method == "antnav" and any(o.startswith("places.temperature=") for o in settings.overrides)


def test_a_study_on_a_cluster_gives_the_same_json(tmp_path):
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir(), there.mkdir()
    args = [*TINY, "--trials", "1", "--held-out", "1", "--study", "s"]
    local = tune(*args, "--storage", storage_of(here), "--output", str(here / "best.toml"))
    with LocalCluster(
        n_workers=2,
        processes=False,
        threads_per_worker=1,
        protocol="tcp",
        host="127.0.0.1",
        scheduler_port=0,
        dashboard_address=":0",
    ) as cluster:
        address = cluster.scheduler_address
        remote = tune(*args, "--storage", storage_of(there), "--output", str(there / "best.toml"), "--cluster", address)
    assert local.pop("output") != remote.pop("output")
    assert remote == local


# -- the search space and the objective ------------------------------------------------------------------


def test_the_search_space_lies_inside_the_field_rules_and_holds_the_defaults():
    defaults = tuning.default_params("paper-map-2")
    for key, bounds in tuning.SEARCH_SPACE.items():
        for value in (bounds.low, bounds.high):
            make_config(tuning.METHOD, [f"{key}={value!r}"])  # ConfigError when outside the rules
        assert bounds.low <= defaults[key] <= bounds.high, key
        assert key in FIELD_RULES or key.startswith("particle_filter.")  # that section checks itself


@pytest.mark.parametrize(
    ("success", "false_confident", "median", "expected"),
    [
        (1.0, 0.0, 180.0, 180.0),
        (0.95, 0.01, 200.0, 200.0),
        (0.9, 0.0, 150.0, 1000.0 * (2 + 0.05)),
        (1.0, 0.05, 150.0, 1000.0 * (2 + 0.04)),
        (0.0, 0.0, None, 1000.0 * (2 + 0.95)),
    ],
)
def test_a_trial_that_misses_the_bar_scores_past_the_timeout(success, false_confident, median, expected):
    scores = {"success_rate": success, "false_confident_rate": false_confident, "time_median": median}
    assert tuning.objective_value(scores, timeout=1000.0) == pytest.approx(expected)


# -- bad input ---------------------------------------------------------------------------------------------


def usage_error(capsys, args: list[str], needle: str) -> None:
    assert main(["tune", *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize(
    ("storage", "needle"),
    [
        ("nonsense", "cannot open the study storage 'nonsense'"),
        ("nonsense://x", "Can't load plugin"),
        ("sqlite:////no/such/folder/t.db", "unable to open database file"),
        ("postgresql://127.0.0.1:1/x", "with its driver installed"),
    ],
)
def test_a_bad_storage_is_a_usage_error(capsys, tmp_path, storage, needle):
    usage_error(capsys, [*TINY, "--storage", storage, "--output", str(tmp_path / "b.toml")], needle)
    assert not (tmp_path / "b.toml").exists()


def test_a_study_made_with_other_options_is_not_continued(capsys, study, tmp_path):
    _, folder, _ = study
    args = ["--storage", storage_of(folder), "--study", "s", "--output", str(tmp_path / "b.toml")]
    usage_error(capsys, [*STUDY[:2], "--runs", "3", *STUDY[4:], *args], "was made with runs 2, not 3")
    usage_error(capsys, ["--map", "paper-map-2", *STUDY[2:], *args], "was made with map")
    usage_error(capsys, [*STUDY, "--sensor", "left", *args], 'was made with sensor "front-right", not "left"')
    usage_error(capsys, [*TINY, *args], "was made with timeout 300.0, not 100.0")


def test_a_study_not_made_by_antnav_is_refused(capsys, tmp_path):
    optuna.create_study(storage=storage_of(tmp_path), study_name="theirs")
    usage_error(
        capsys, [*TINY, "--storage", storage_of(tmp_path), "--study", "theirs"], "was not made by `antnav tune`"
    )


def test_no_trials_on_a_new_study_is_a_usage_error(capsys, tmp_path):
    usage_error(capsys, [*TINY, "--trials", "0", "--storage", storage_of(tmp_path)], "has no complete trial yet")


def test_an_output_in_a_missing_folder_is_a_usage_error(capsys, tmp_path):
    usage_error(capsys, [*TINY, "--storage", storage_of(tmp_path), "--output", "/no/such/folder/b.toml"], "--output")


# -- interrupted and killed studies ------------------------------------------------------------------------


def signalling_run(signum: int, at_call: int):
    """localization_run that sends this process ``signum`` as its ``at_call``-th run starts (mid-trial)."""
    calls = []

    def run(spec):
        calls.append(spec.index)
        if len(calls) == at_call:
            os.kill(os.getpid(), signum)  # delivered to the main thread, inside the run below
        return localization_run(spec)

    return run


@pytest.mark.parametrize(("signum", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_study_loses_only_the_trial_in_flight(tmp_path, capsys, monkeypatch, request, signum, status):
    args = [*TINY, "--held-out", "0", "--storage", storage_of(tmp_path), "--study", "s"]
    args += ["--output", str(tmp_path / "b.toml")]
    monkeypatch.setattr(tuning, "localization_run", signalling_run(signum, at_call=3))  # trial 1's first run
    # Ctrl-C as from a terminal, even when this test runs in a job started in the background (SIGINT ignored)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    request.addfinalizer(lambda: signal.signal(signal.SIGINT, previous))
    assert main(["tune", *args, "--trials", "5"]) == status
    err = capsys.readouterr().err
    assert "keeps its 1 complete trials" in err and "Traceback" not in err
    assert states(tmp_path) == [optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL]
    assert not (tmp_path / "b.toml").exists()
    monkeypatch.undo()
    doc = tune(*args, "--trials", "1")
    assert (doc["trials"], doc["new_trials"], doc["failed_trials"]) == (2, 1, 1)


def trials(folder: Path, lock_timeout: float = 5.0) -> list[optuna.trial.FrozenTrial]:
    """The trials of the study that exists there, waiting at most ``lock_timeout`` s for a writer's lock on
    the database ([] when that is not enough). Opening a storage that is still being made writes to it, so
    the study must exist before another process uses the database."""
    import sqlalchemy.exc

    connect = {"connect_args": {"timeout": lock_timeout}}
    # No study / no tables yet, or a writer holds the lock (optuna wraps some lock errors in a commit's
    # StorageInternalError, e.g. when the writer was stopped between its writes).
    errors = (KeyError, sqlalchemy.exc.OperationalError, optuna.exceptions.StorageInternalError)
    with contextlib.suppress(*errors):
        storage = optuna.storages.RDBStorage(storage_of(folder), engine_kwargs=connect, skip_table_creation=True)
        return optuna.load_study(study_name="s", storage=storage).trials
    return []


def states(folder: Path) -> list[optuna.trial.TrialState]:
    return [t.state for t in trials(folder)]


def test_a_killed_study_fails_its_trial_in_flight_once_its_heartbeat_is_old(tmp_path, monkeypatch):
    args = [*TINY, "--held-out", "0", "--storage", storage_of(tmp_path), "--study", "s"]
    args += ["--output", str(tmp_path / "b.toml")]
    tune(*args, "--trials", "1")  # the study and its first complete trial, before another process opens it
    command = [sys.executable, "-m", "antnav", "tune", *args, "--trials", "500"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    running, complete = optuna.trial.TrialState.RUNNING, optuna.trial.TrialState.COMPLETE
    try:
        kill_with_a_trial_in_flight(process, tmp_path)
    finally:
        process.kill()
        process.communicate(timeout=60)
    orphan = states(tmp_path).index(running)
    kept = states(tmp_path).count(complete)
    monkeypatch.setattr(tuning, "HEARTBEAT_GRACE", 1)  # instead of 30 s: the test waits for the orphan to age
    study = optuna.load_study(study_name="s", storage=tuning.open_storage(storage_of(tmp_path)))
    deadline = time.monotonic() + 30
    while states(tmp_path)[orphan] == running and time.monotonic() < deadline:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)  # what every new trial of `antnav tune` does first
        time.sleep(0.1)
    assert states(tmp_path)[orphan] == optuna.trial.TrialState.FAIL and kept >= 1
    doc = tune(*args, "--trials", "1")
    assert (doc["trials"], doc["failed_trials"]) == (kept + 1, 1)


def kill_with_a_trial_in_flight(process: subprocess.Popen, folder: Path) -> None:
    """SIGKILL ``process`` at a moment its study has a trial running with its parameters (so it had its first
    heartbeat): stopped (SIGSTOP) while the database is read, so that the trial cannot finish in between."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and process.poll() is None:
        process.send_signal(signal.SIGSTOP)
        if any(t.state == optuna.trial.TrialState.RUNNING and t.params for t in trials(folder, lock_timeout=0.05)):
            process.send_signal(signal.SIGKILL)
            return
        process.send_signal(signal.SIGCONT)
        time.sleep(0.02)
    raise AssertionError(f"the study never had a trial in flight: {states(folder)}, exit {process.poll()}")
