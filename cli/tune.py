"""`antnav tune`: search the localizer's parameters for one map with optuna, the study kept in a database."""

from __future__ import annotations

import contextlib
import json
import signal
from pathlib import Path
from typing import Any

import click

from antnav.cli.common import (
    FRACTION,
    SETTINGS_OUTPUT,
    Number,
    cluster_client,
    cluster_option,
    json_option,
    json_safe,
    map_option,
    progress_bar,
    seed_option,
    sensor_offset,
    sensor_position_option,
    world_options,
)
from antnav.firmware_mock.profiles import WorldProfile
from antnav.localization.boundary_map import BoundaryMap

DEFAULT_STORAGE = "sqlite:///antnav-tune.db"


@click.command("tune")
@map_option
@world_options
@sensor_position_option("Where the simulated robot's binary sensor sits (as for `antnav bench localization`).")
@click.option(
    "--trials",
    type=click.IntRange(min=0),
    default=50,
    show_default=True,
    help="Trials to add to the study (they add up over invocations; 0: only evaluate and write its best).",
)
@click.option(
    "--runs",
    type=click.IntRange(min=1),
    default=60,
    show_default=True,
    help="Bench runs per trial: indices 0..RUNS-1 of --seed, the same for every trial. The false-confident bar "
    "sees what these runs show: with 20, settings that are wrong 3 % of the time passed (see the README).",
)
@seed_option
@click.option("--noise", type=FRACTION, default=0.1, show_default=True, help="Sensor noise factor.")
@click.option("--timeout", type=Number(min=1.0), default=1200.0, show_default=True, help="Robot seconds per run.")
@click.option(
    "--held-out",
    type=click.IntRange(min=0),
    default=100,
    show_default=True,
    help="Runs the search never used (indices RUNS..RUNS+N-1 of --seed) on which the best parameters and the "
    "defaults are compared at the end (0: none).",
)
@click.option(
    "--storage",
    default=DEFAULT_STORAGE,
    show_default=True,
    help="Where the study lives: an optuna RDB storage URL (sqlite:///FILE; postgresql://... to share it).",
)
@click.option("--study", "study_name", default=None, help="Study name [antnav-MAP]; the same name continues it.")
@click.option(
    "--output",
    type=SETTINGS_OUTPUT,
    default="best.toml",
    show_default=True,
    help="Write the best parameters there as the [localizer] section of a settings file (its other sections "
    "kept) for `antnav run --config` and `antnav bench localization --config`.",
)
@click.option("--processes", type=click.IntRange(min=1), default=None, help="Worker processes [all cores].")
@cluster_option
@json_option
def command(
    boundary: BoundaryMap,
    world: WorldProfile,
    sensor: str,
    trials: int,
    runs: int,
    seed: int,
    noise: float,
    timeout: float,
    held_out: int,
    storage: str,
    study_name: str | None,
    output: Path,
    processes: int | None,
    cluster: str | None,
    as_json: bool,
) -> None:
    """Tune the localizer's parameters on MAP: optuna trials, each a bench of --runs simulated runs.

    Objective: the median time to localized; a trial with success below 0.95 or a false-confident rate
    above 0.01 scores past the timeout (it fails). The study's first trial is the defaults. Running the
    same command again continues the study; an interrupted study loses only the trials in flight.
    """
    from antnav.evaluation import tuning
    from antnav.evaluation.cluster import runner
    from antnav.hil.loop import Terminated, raise_on_termination
    from antnav.hil.runtime import write_settings_section

    _quiet_optuna()
    name = study_name or f"antnav-{boundary.name}"
    setup = tuning.TuneSetup(
        json.dumps(boundary.to_geojson()),
        boundary.name,
        world,
        sensor,
        sensor_offset(sensor),
        noise,
        seed,
        runs,
        timeout,
    )
    with cluster_client(cluster) as client:
        try:
            study = tuning.open_study(storage, name, setup)
        except tuning.TuningError as exc:
            raise click.BadParameter(str(exc), param_hint=exc.option) from None
        before = len(tuning.complete_trials(study))
        if trials == 0 and before == 0:
            raise click.BadParameter(f"study {name!r} has no complete trial yet: give --trials 1 or more")
        total = trials * runs + 2 * held_out
        with runner(client, processes) as where, progress_bar(total, f"tune {name}") as bar:
            try:
                with raise_on_termination():
                    tuning.run_study(study, setup, trials, where, bar.update, _show_best(bar))
                    best = study.best_trial
                    held = _held_out(setup, best, held_out, where, bar.update) if held_out else None
            except (KeyboardInterrupt, Terminated) as exc:
                bar.close()
                click.echo(_interrupted(study, name, before), err=True)
                raise click.exceptions.Exit(128 + getattr(exc, "signum", signal.SIGINT)) from None
    note = (
        f"antnav tune: study {name!r} ({storage}), best of {len(tuning.complete_trials(study))} trials "
        f"(#{best.number}) on {boundary.name}, world {world.name}, sensor {sensor}, {runs} runs, seed {seed}"
    )
    write_settings_section(output, "localizer", tuning.localizer_table(dict(best.params)), note)
    report = _report(study, name, setup, before, best, held, output)
    click.echo(json.dumps(json_safe(report)) if as_json else _report_text(report))


def _held_out(setup: Any, best: Any, runs: int, where: Any, progress: Any) -> dict[str, Any]:
    """The best parameters and the defaults on ``runs`` runs the search never used."""
    from antnav.evaluation import tuning

    indices = range(setup.held_out_start, setup.held_out_start + runs)
    best_scores, default_scores = tuning.evaluate(
        setup, [dict(best.params), tuning.default_params(setup.map_name)], indices, where, progress
    )
    return {
        "runs": runs,
        "seed": setup.seed,
        "first_index": indices[0],
        "best": best_scores,
        "defaults": default_scores,
    }


def _quiet_optuna() -> None:
    """optuna logs every trial on stderr, through the progress bar, and a trial interrupted by Ctrl-C with a
    traceback: errors only (the summary says what happened; an error in a run still raises)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)


def _show_best(bar: Any) -> Any:
    def on_trial(study: Any, trial: Any) -> None:
        with contextlib.suppress(ValueError):  # no complete trial yet
            bar.set_postfix(best=f"{study.best_value:.0f} s", refresh=False)

    return on_trial


def _interrupted(study: Any, name: str, before: int) -> str:
    from antnav.evaluation import tuning

    kept = len(tuning.complete_trials(study))
    return (
        f"antnav tune: study {name!r} keeps its {kept} complete trials ({kept - before} new; the ones in flight "
        "failed): the same command continues it"
    )


def _report(
    study: Any, name: str, setup: Any, before: int, best: Any, held: dict[str, Any] | None, output: Path
) -> dict[str, Any]:
    import optuna

    from antnav.evaluation import tuning

    complete = len(tuning.complete_trials(study))
    failed = len(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.FAIL,)))
    return {
        "study": name,
        "trials": complete,
        "new_trials": complete - before,
        "failed_trials": failed,
        "map": setup.map_name,
        "world": setup.world.name,
        "sensor": setup.sensor,
        "runs": setup.runs,
        "seed": setup.seed,
        "noise": setup.noise,
        "timeout": setup.timeout,
        "objective": tuning.OBJECTIVE,
        "best": tuning.trial_summary(best),
        "defaults": tuning.default_params(setup.map_name),
        "held_out": held,
        "output": str(output),
    }


def _report_text(report: dict[str, Any]) -> str:
    best = report["best"]
    lines = [
        f"study {report['study']}: {report['trials']} trials ({report['new_trials']} new, {report['failed_trials']}"
        f" failed) on {report['map']}, {report['runs']} runs each; best #{best['trial']}: {_metrics_text(best)}"
        + ("" if best["passes"] else " (fails the bar: success >= 0.95, false-confident <= 0.01)")
    ]
    held = report["held_out"]
    if held is not None:
        lines.append(
            f"held out ({held['runs']} runs from index {held['first_index']}): best {_metrics_text(held['best'])}; "
            f"defaults {_metrics_text(held['defaults'])}"
        )
    lines.append(f"wrote {report['output']} (use it with antnav run --config / antnav bench localization --config)")
    return "\n".join(lines)


def _metrics_text(m: dict[str, Any]) -> str:
    median = "-" if m["time_median"] is None else f"{m['time_median']:.0f} s"
    return (
        f"median {median} to localized, success {m['success_rate']:.2f}, "
        f"false-confident {m['false_confident_rate']:.2f}"
    )
