"""`antnav bench`: simulated benchmarks of the localizer and of the wall follower (all cores)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import click
from click.core import ParameterSource

from antnav.cli.common import (
    FRACTION,
    OUTPUT_FOLDER,
    POSITIVE,
    SETTINGS_FILE,
    Group,
    Number,
    boundary_option,
    check_world_marking,
    cluster_client,
    cluster_option,
    family_kinds_option,
    json_option,
    json_safe,
    map_option,
    overrides_option,
    progress_bar,
    seed_option,
    sensor_offset,
    sensor_position_option,
    settings_options,
    world_options,
)
from antnav.firmware_mock.profiles import WorldProfile
from antnav.firmware_mock.serial_like import BACKENDS, SERIAL_LIKE_SETTINGS, backend_settings
from antnav.firmware_mock.settings import Settings
from antnav.hil.runtime import RunSettings
from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.config import ConfigError, Method, make_config
from antnav.localization.marking import REGION, BoundaryMarking
from antnav.localization.particle_filter import MAX_PARTICLES


class FloatList(click.ParamType):
    """A comma-separated list of numbers within [low, high]."""

    name = "LIST"

    def __init__(self, low: float, high: float) -> None:
        self.low, self.high = low, high

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> tuple[float, ...]:
        if isinstance(value, tuple):
            return value
        try:
            numbers = tuple(float(v) for v in str(value).split(",") if v.strip())
        except ValueError:
            self.fail(f"{value!r} is not a comma-separated list of numbers (e.g. 0.1,0.5,0.9)", param, ctx)
        if not numbers or not all(self.low <= v <= self.high for v in numbers):
            self.fail(f"{value!r}: give numbers between {self.low:g} and {self.high:g}, comma-separated", param, ctx)
        return numbers


def _methods(value: str) -> list[str]:
    names = [m.strip() for m in value.split(",") if m.strip()]
    valid = [m.value for m in Method]
    bad = [m for m in names if m not in valid]
    if not names or bad:
        raise click.BadParameter(
            f"{','.join(bad) or value!r}: choose from {', '.join(valid)} (comma list allowed)", param_hint="--method"
        )
    return names


def _check_overrides(method: str, overrides: tuple[str, ...], map_name: str) -> None:
    """--set values the localizer would refuse, as a usage error before any run starts."""
    try:
        make_config(method, list(overrides), map_name=map_name)
    except ConfigError as exc:
        raise click.BadParameter(str(exc), param_hint="--set") from None


processes_option = click.option(
    "--processes", type=click.IntRange(min=1), default=None, help="Worker processes [all cores]."
)
noise_option = click.option("--noise", type=FRACTION, default=0.1, show_default=True, help="Sensor noise factor.")


@click.group("bench", cls=Group)
def command() -> None:
    """Simulated benchmarks: localization success, accuracy, time and compute; the wall follower."""


backend_options = settings_options(
    "backend",
    BACKENDS,
    "sim",
    backend_settings,
    name_help="sim: a localizer step per 50 ms sample, commands act at once (the paper's simulation); serial-like: "
    "the onboard loop over 15 ms frames with the serial path's ingredients (--backend-set).",
    set_help="A setting of the serial-like backend (repeatable): "
    + "; ".join(setting.describe() for setting in SERIAL_LIKE_SETTINGS),
)


@command.command("localization")
@map_option
@click.option("--runs", type=click.IntRange(min=1), default=100, show_default=True, help="Independent runs.")
@noise_option
@seed_option
@click.option(
    "--method",
    "method_list",
    default="antnav",
    show_default=True,
    help="paper, antnav or global-mcl; a comma list runs them side by side (with --json: a JSON list "
    "holding one object per method, in the order given; a single method prints one object).",
)
@click.option(
    "--particles", type=click.IntRange(1, MAX_PARTICLES), default=None, help="Particle count (e.g. for global-mcl)."
)
@click.option(
    "--work",
    type=Number(min=0.0),
    default=0.0,
    show_default=True,
    help="After localization, work away from the boundary for this many robot seconds and report how the "
    'error grows and recovers (a "work" object in the JSON).',
)
@click.option("--timeout", type=Number(min=1.0), default=1200.0, show_default=True, help="Robot seconds per run.")
@click.option(
    "--plot",
    "plot_dir",
    type=OUTPUT_FOLDER,
    default=None,
    help="Write PNGs there: error histograms and an example run per method (and the work errors).",
)
@overrides_option
@processes_option
@click.option(
    "--cpu-time",
    is_flag=True,
    help="Time localizer steps with the thread CPU clock (wall clock by default; on a shared machine the wall "
    "clock also counts time given to other processes).",
)
@click.option(
    "--config",
    "settings",
    type=SETTINGS_FILE,
    default=None,
    help="The TOML settings of `antnav run --config` (e.g. the [localizer] `antnav tune` wrote): its method and "
    "overrides apply unless --method / --set say otherwise, its [floor] spec gives the sensor position.",
)
@cluster_option
@sensor_position_option(
    "Where the binary sensor sits: one of the Create 2's cliff sensors (the default is `antnav run`'s), or the "
    "paper's, (0.3 m, 0) ahead (default with --config: its [floor] spec's sensor)."
)
@world_options
@boundary_option(default=None)
@backend_options
@click.option(
    "--kidnap",
    type=Number(min=0.0),
    default=None,
    help="T robot seconds after a run first localized, teleport the robot to a random pose inside the field "
    "(the localizer is not told); implies --track T+600 (600 s to relocalize) unless --track is given. Adds a "
    "kidnap object (its window: the seconds after the kidnap, --track minus T).",
)
@click.option(
    "--track",
    type=Number(min=0.0),
    default=None,
    help="Keep running and scoring for this many robot seconds after the first localized (also past "
    "--timeout); adds a tracking object: time fractions declared localized and right / wrong.",
)
@click.option(
    "--per-run",
    is_flag=True,
    help="Add a per_run list to the JSON: each run's index, outcome (success, false_confident, timeout), "
    "time and errors at the first localized, first estimate and divergences, to pick runs to trace.",
)
@json_option
def localization_command(
    boundary: BoundaryMap,
    runs: int,
    noise: float,
    seed: int,
    method_list: str,
    particles: int | None,
    work: float,
    timeout: float,
    plot_dir: Path | None,
    overrides: tuple[str, ...],
    processes: int | None,
    cpu_time: bool,
    settings: RunSettings | None,
    cluster: str | None,
    sensor: str,
    world: WorldProfile,
    boundary_marking: BoundaryMarking | None,
    backend: Settings,
    kidnap: float | None,
    track: float | None,
    per_run: bool,
    as_json: bool,
) -> None:
    """Independent simulated localizations from random start poses.

    Success: localized within --timeout with position error < 0.3 m and heading error < 0.3 rad;
    false-confident: localized outside those bounds. Run i's seeds derive from (--seed, i) alone.
    The localizer gets the map, the nominal robot model and the nominal sensor offset, never the world's
    values; the JSON's world object says which world ran and what it drew per run, its boundary object
    how the field was marked (--boundary).
    """
    from antnav.evaluation.bench import (
        LocalizationRun,
        localization_run,
        per_run_rows,
        summarize_calibration,
        summarize_localization,
        summarize_work,
        summarize_world,
    )
    from antnav.evaluation.cluster import parallel_map
    from antnav.evaluation.tracking import summarize_kidnap, summarize_tracking

    method_list, overrides, sensor_name, offset = _with_settings(settings, method_list, overrides, sensor)
    marking = boundary_marking or (settings.marking if settings is not None else REGION)
    check_world_marking(world, marking)
    methods = _methods(method_list)
    for method in methods:
        _check_overrides(method, overrides, boundary.name)
    if kidnap is not None and track is not None and track <= kidnap:
        raise click.BadParameter(f"--track {track:g} must be longer than --kidnap {kidnap:g}", param_hint="--track")
    geojson = json.dumps(boundary.to_geojson())
    specs = [
        LocalizationRun(
            geojson,
            method,
            noise,
            seed,
            i,
            timeout,
            particles,
            work,
            tuple(overrides),
            cpu_time=cpu_time,
            sensor_offset=offset,
            world=world,
            backend=backend,
            kidnap=kidnap,
            track=track,
            marking=marking,
        )
        for method in methods
        for i in range(runs)
    ]
    with cluster_client(cluster) as client, progress_bar(len(specs), f"bench {boundary.name}") as bar:
        results = parallel_map(localization_run, specs, processes, bar.update, client)
    summaries = []
    for k, method in enumerate(methods):
        mine = results[k * runs : (k + 1) * runs]
        summary = summarize_localization(mine, map_name=boundary.name, method=method, noise=noise, seed=seed)
        if work > 0.0:
            summary["work"] = summarize_work(mine)
        summary["world"] = summarize_world(mine, world)
        summary["boundary"] = marking.as_dict()
        summary["backend"] = {"name": backend.name, "settings": backend.as_dict}
        summary["sensor"] = {"name": sensor_name, "position": list(offset)}  # base_link metres
        if specs[0].track_time > 0.0:
            summary["tracking"] = summarize_tracking([r.tracking for r in mine])
        if kidnap is not None:
            summary["kidnap"] = summarize_kidnap([r.kidnap for r in mine], len(mine))
        calibration = summarize_calibration(mine)
        if calibration is not None:
            summary["odometry_calibration"] = calibration
        if per_run:
            summary["per_run"] = per_run_rows(mine)
        summaries.append(summary)
        if plot_dir is not None:
            _plot_localization(boundary, specs[k * runs], mine, plot_dir, work > 0.0)
    if as_json:
        out = summaries[0] if len(summaries) == 1 else summaries
        click.echo(json.dumps(json_safe(out)))
    else:
        click.echo(_localization_table(summaries))


def _with_settings(
    settings: RunSettings | None, method_list: str, overrides: tuple[str, ...], sensor: str
) -> tuple[str, tuple[str, ...], str, tuple[float, float]]:
    """The methods, overrides, sensor name and sensor offset of a bench with ``--config``: the file's, as
    `antnav run` reads them, under what the command line gave (--method, --set, --sensor win)."""
    from antnav.driver.floor_signal import parse_floor_spec

    settings = settings or RunSettings()
    context = click.get_current_context()
    if settings.method is not None and context.get_parameter_source("method_list") == ParameterSource.DEFAULT:
        method_list = settings.method
    name, offset = sensor, sensor_offset(sensor)
    if settings.floor_spec is not None and context.get_parameter_source("sensor") == ParameterSource.DEFAULT:
        name, offset = settings.floor_spec, parse_floor_spec(settings.floor_spec).offset  # checked on reading
    return method_list, (*settings.overrides, *overrides), name, offset


def _plot_localization(boundary: BoundaryMap, first_spec: Any, results: list[Any], directory: Path, work: bool) -> None:
    from dataclasses import replace

    from antnav.evaluation import bench_plots
    from antnav.evaluation.bench import localization_run

    stem = f"{boundary.name}-{first_spec.method}"
    label = f"{boundary.name}, {first_spec.method}, {len(results)} runs, noise {first_spec.noise:g}"
    written = [bench_plots.error_histograms(results, label, directory / f"{stem}-errors.png")]
    example = localization_run(replace(first_spec, keep_trajectory=True))  # run 0 again: same seeds, same run
    title = f"{stem} run 0: " + (
        f"localized at {example.localized_time:.0f} s, error {example.pos_err:.2f} m / {example.heading_err:.3f} rad"
        if example.localized
        else "not localized"
    )
    written.append(bench_plots.example_run(boundary, example, title, directory / f"{stem}-example.png"))
    if work:
        written.append(
            bench_plots.work_errors(results, f"{label}: working away from the boundary", directory / f"{stem}-work.png")
        )
    for path in written:
        click.echo(f"wrote {path}", err=True)


def _localization_table(summaries: list[dict[str, Any]]) -> str:
    header = (
        f"{'method':<11} {'success':>7} {'false':>6} {'timeout':>7} | {'first pos':>9} {'head':>6} {'t':>5} |"
        f" {'loc pos':>7} {'head':>6} {'t med':>6} | {'step med':>8} {'p99':>7} {'x real':>7}"
    )
    first = summaries[0]
    lines = [
        f"world {first['world']['name']}, boundary {first['boundary']['spec']}, backend {first['backend']['name']}",
        header,
        "-" * len(header),
    ]
    for s in summaries:
        f, loc, c = s["first_estimate"], s["localized"], s["compute"]
        lines.append(
            f"{s['method']:<11} {s['success_rate']:>7.2f} {s['false_confident_rate']:>6.2f} {s['timeout_rate']:>7.2f} |"
            f" {f['pos_err_mean']:>8.3f}m {f['heading_err_mean']:>6.3f} {f['time_mean']:>5.0f} |"
            f" {loc['pos_err_mean']:>6.3f}m {loc['heading_err_mean']:>6.3f} {loc['time_median']:>5.0f}s |"
            f" {c['step_us_median']:>6.0f}us {c['step_us_p99']:>5.0f}us {c['realtime_factor']:>6.0f}x"
        )
        if "work" in s and s["work"].get("runs"):
            w = s["work"]
            lines.append(
                f"{'':<11} work: error mean {w['pos_err_mean']:.3f} m (working {w['pos_err_mean_working']:.3f},"
                f" on boundary {w['pos_err_mean_on_boundary']:.3f}), p95 {w['pos_err_p95']:.3f}, max"
                f" {w['pos_err_max']:.3f}; {w['returns_per_run']:.1f} returns/run; lost {w['lost_rate']:.2f}"
            )
        if "tracking" in s:
            t = s["tracking"]
            lines.append(
                f"{'':<11} tracking: {t['tracked_time']:.0f} s in {t['runs']} runs, localized and right"
                f" {_fraction(t['time_fraction_correct'])}, localized and wrong"
                f" {_fraction(t['time_fraction_false_confident'])}"
            )
        if "kidnap" in s:
            k = s["kidnap"]
            lines.append(
                f"{'':<11} kidnap: {k['kidnapped']} kidnapped, detected {_fraction(k['detected_rate'])} (median"
                f" {_seconds(k['detect_time_median'])}), relocalized within {_seconds(k['window'])}"
                f" {_fraction(k['relocalized_rate'])} (median"
                f" {_seconds(k['relocalize_time_median'])}), falsely {_fraction(k['false_relocalized_rate'])}"
            )
        if "odometry_calibration" in s:
            c = s["odometry_calibration"]
            lines.append(
                f"{'':<11} odometry calibration: wheel base |error| median"
                f" {c['wheel_base_scale_error']['abs_median']:.4f}, ratio {c['wheel_ratio_error']['abs_median']:.4f}"
            )
    return "\n".join(lines)


def _fraction(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.2f}"


def _seconds(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.0f} s"


@command.command("matcher")
@map_option
@click.option("--runs", type=click.IntRange(min=1), default=40, show_default=True, help="Independent runs.")
@noise_option
@seed_option
@sensor_position_option("Where the binary sensor sits (as for bench localization).")
@world_options
@click.option(
    "--temperatures",
    type=FloatList(1e-4, 10.0),
    default="0.01,0.02,0.05,0.1,0.2",
    show_default=True,
    help="Noise-model temperatures (rad^2 m) to score on the recorded comparisons.",
)
@click.option(
    "--track",
    type=Number(min=0.0),
    default=300.0,
    show_default=True,
    help="Robot seconds each run goes on after it localized (more comparisons, while localized).",
)
@overrides_option
@processes_option
@json_option
def matcher_command(
    boundary: BoundaryMap,
    runs: int,
    noise: float,
    seed: int,
    sensor: str,
    world: WorldProfile,
    temperatures: tuple[float, ...],
    track: float,
    overrides: tuple[str, ...],
    processes: int | None,
    as_json: bool,
) -> None:
    """Calibrate land navigation's noise model: record every comparison of simulated runs with the true place,
    then score each temperature on them (wrong declarations, boundary needed for the first one)."""
    from antnav.evaluation.bench import LocalizationRun
    from antnav.evaluation.cluster import parallel_map
    from antnav.evaluation.matcher_calibration import calibrate, record_comparisons

    _check_overrides("antnav", overrides, boundary.name)
    geojson = json.dumps(boundary.to_geojson())
    offset = sensor_offset(sensor)
    specs = [
        LocalizationRun(
            geojson,
            "antnav",
            noise,
            seed,
            i,
            overrides=tuple(overrides),
            sensor_offset=offset,
            world=world,
            track=track,
        )
        for i in range(runs)
    ]
    with progress_bar(len(specs), f"matcher {boundary.name}") as bar:
        recorded = parallel_map(record_comparisons, specs, processes, bar.update)
    comparisons = [c for run in recorded for c in run]
    rows = calibrate(comparisons, geojson, list(temperatures), runs)
    report = {"map": boundary.name, "world": world.name, "runs": runs, "seed": seed, "temperatures": rows}
    if as_json:
        click.echo(json.dumps(json_safe(report)))
        return
    click.echo(f"{boundary.name}, world {world.name}, {runs} runs, {len(comparisons)} comparisons")
    for row in rows:
        click.echo(
            f"temperature {row['temperature']:g}: {row['decisions']} declared, {row['wrong_decisions']} wrong "
            f"({row['wrong_rate']:.4f}), runs with a wrong one {row['runs_with_a_wrong_decision']:.3f}, "
            f"runs decided {row['runs_decided']:.2f}, first declaration after {row['first_decision_path_median']:.1f} m"
        )


@command.command("wall-follower")
@map_option
@click.option("--a-mu", "a_mu", type=FloatList(0.0, 0.99), default="0.1,0.3,0.5,0.7,0.9", show_default=True)
@click.option("--a-v", "a_v", type=FloatList(0.0, 0.99), default="0.1,0.3,0.5,0.7,0.9", show_default=True)
@click.option("--noise", type=FloatList(0.0, 1.0), default="0,0.2,0.4", show_default=True)
@click.option("--runs", type=click.IntRange(min=1), default=10, show_default=True, help="Laps per cell (paper: 10).")
@seed_option
@click.option(
    "--method",
    type=click.Choice([m.value for m in Method]),
    default="paper",
    show_default=True,
    help="Which wall follower: the paper's, or with antnav's fixes (global-mcl uses antnav's).",
)
@click.option("--timeout", type=Number(min=1.0), default=2400.0, show_default=True, help="Robot seconds per lap.")
@click.option("--plot", "plot_dir", type=OUTPUT_FOLDER, default=None, help="Write the figures' PNGs there.")
@processes_option
@json_option
def wall_follower_command(
    boundary: BoundaryMap,
    a_mu: tuple[float, ...],
    a_v: tuple[float, ...],
    noise: tuple[float, ...],
    runs: int,
    seed: int,
    method: str,
    timeout: float,
    plot_dir: Path | None,
    processes: int | None,
    as_json: bool,
) -> None:
    """MSE of the sensor's distance to the boundary and mean velocity U/T over one lap (paper, Fig. 5-7)."""
    from antnav.evaluation.bench import WallFollowerRun, summarize_wall_follower, wall_follower_run
    from antnav.evaluation.cluster import parallel_map

    geojson = json.dumps(boundary.to_geojson())
    specs = [
        WallFollowerRun(geojson, m, v, n, seed, i, method, timeout)
        for n in noise
        for m in a_mu
        for v in a_v
        for i in range(runs)
    ]
    with progress_bar(len(specs), f"wall follower {boundary.name}") as bar:
        laps = parallel_map(wall_follower_run, specs, processes, bar.update)
    rows = summarize_wall_follower(specs, laps)
    if plot_dir is not None:
        from antnav.evaluation import bench_plots

        for path in bench_plots.wall_follower_figures(rows, f"{boundary.name}, {method} wall follower", plot_dir):
            click.echo(f"wrote {path}", err=True)
    if as_json:
        doc = {"map": boundary.name, "method": method, "runs": runs, "seed": seed, "rows": rows}
        click.echo(json.dumps(json_safe(doc)))
        return
    click.echo(f"map {boundary.name}, {method} wall follower, {runs} laps per cell, seed {seed}")
    click.echo(f"{'noise':>5} {'a_mu':>5} {'a_v':>5} {'laps':>5} {'MSE m^2':>9} {'v m/s':>7} {'lap s':>7}")
    for r in rows:
        click.echo(
            f"{r['noise']:>5.2f} {r['a_mu']:>5.2f} {r['a_v']:>5.2f} {r['laps_completed']:>2}/{r['runs']:<2}"
            f" {r['mse']:>9.4f} {r['v_mean']:>7.3f} {r['lap_time']:>7.0f}"
        )


@command.command("family")
@family_kinds_option
@click.option(
    "--per-kind", type=click.IntRange(min=1), default=2, show_default=True, help="Members (seeds 0..N-1) per kind."
)
@click.option("--runs", type=click.IntRange(min=1), default=10, show_default=True, help="Runs per map.")
@click.option("--noise", type=click.FloatRange(0.0, 1.0), default=0.1, show_default=True, help="Sensor noise factor.")
@seed_option
@click.option("--method", type=click.Choice([m.value for m in Method]), default="antnav", show_default=True)
@sensor_position_option("Where the binary sensor sits (as for bench localization).")
@click.option(
    "--timeout", type=click.FloatRange(min=1.0), default=1200.0, show_default=True, help="Robot seconds per run."
)
@click.option(
    "--max-vertices",
    type=click.IntRange(min=3),
    default=None,
    help="Skip members whose outer ring has more vertices (reported as skipped) [run all].",
)
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Localizer parameter override.")
@world_options
@processes_option
@click.option(
    "--per-run",
    is_flag=True,
    help="Add a per_run list to each map's row, as bench localization's --per-run gives it (which runs to trace).",
)
@json_option
def family_command(
    kinds: list[str],
    per_kind: int,
    runs: int,
    noise: float,
    seed: int,
    method: str,
    sensor: str,
    timeout: float,
    max_vertices: int | None,
    overrides: tuple[str, ...],
    world: WorldProfile,
    processes: int | None,
    per_run: bool,
    as_json: bool,
) -> None:
    """The localization bench on every member of the map family (see `antnav maps --family`), one row per map.

    Run i on every map uses the seeds of (--seed, i), as in `antnav bench localization`, in the world
    --world names (its draws per run are the same on every map). A map the localizer cannot start on (out of
    memory, refused) is reported with status "error" and the reason.
    """
    from antnav.evaluation.family_bench import family_table, family_totals, run_family, runnable
    from antnav.localization.maps.family import family

    members = family(kinds, per_kind)
    _check_overrides(method, overrides, members[0].name)
    with progress_bar(runs * len(runnable(members, max_vertices)), "bench family") as bar:
        rows = run_family(
            members,
            runs,
            method=method,
            noise=noise,
            seed=seed,
            max_vertices=max_vertices,
            processes=processes,
            progress=bar.update,
            per_run=per_run,
            timeout=timeout,
            overrides=overrides,
            sensor_offset=sensor_offset(sensor),
            world=world,
        )
    totals = family_totals(rows)
    if as_json:
        doc = {"method": method, "runs": runs, "noise": noise, "seed": seed, "timeout": timeout, "sensor": sensor}
        doc["world"] = {"name": world.name, "settings": world.as_dict}
        click.echo(json.dumps(json_safe({**doc, "maps": rows, "totals": totals})))
    else:
        click.echo(f"world {world.name}")
        click.echo(family_table(rows, totals, runs))


@command.command("map-record")
@map_option
@click.option("--runs", type=click.IntRange(min=1), default=10, show_default=True, help="Independent recordings.")
@noise_option
@seed_option
@sensor_position_option("Where the binary sensor sits (as for bench localization).")
@world_options
@click.option("--timeout", type=Number(min=1.0), default=2400.0, show_default=True, help="Robot seconds per recording.")
@click.option(
    "--localize-timeout",
    type=Number(min=1.0),
    default=1200.0,
    show_default=True,
    help="Robot seconds for the localization on the recorded map.",
)
@click.option("--no-localize", is_flag=True, help="Only record and compare; do not localize on the recorded map.")
@click.option(
    "--tolerance",
    type=Number(min=0.0, min_open=True, max=2.0),
    default=None,
    help="Douglas-Peucker tolerance of the polygon (m) [antnav map record's].",
)
@overrides_option
@processes_option
@json_option
def map_record_command(
    boundary: BoundaryMap,
    runs: int,
    noise: float,
    seed: int,
    sensor: str,
    world: WorldProfile,
    timeout: float,
    localize_timeout: float,
    no_localize: bool,
    tolerance: float | None,
    overrides: tuple[str, ...],
    processes: int | None,
    as_json: bool,
) -> None:
    """Record the simulated field by driving (as `antnav map record` does), compare each map with the true
    boundary (Hausdorff distance after a rigid fit and as placed by the start pose, area error), then carry the
    robot to a random pose and localize it on the recorded map. Run i's seeds derive from (--seed, i) alone."""
    from antnav.evaluation.cluster import parallel_map
    from antnav.evaluation.map_record_bench import MapRecordRun, map_record_run, summarize_map_record
    from antnav.mapping.polygon import PolygonConfig

    _check_overrides("antnav", overrides, boundary.name)
    geojson = json.dumps(boundary.to_geojson())
    offset = sensor_offset(sensor)
    specs = [
        MapRecordRun(
            geojson,
            seed,
            i,
            world=world,
            noise=noise,
            sensor_offset=offset,
            timeout=timeout,
            localize_timeout=localize_timeout,
            localize=not no_localize,
            tolerance=tolerance if tolerance is not None else PolygonConfig().tolerance,
            overrides=tuple(overrides),
        )
        for i in range(runs)
    ]
    with progress_bar(len(specs), f"map-record {boundary.name}") as bar:
        results = parallel_map(map_record_run, specs, processes, bar.update)
    summary = summarize_map_record(results, map_name=boundary.name, world=world, seed=seed)
    if as_json:
        click.echo(json.dumps(json_safe(summary)))
        return
    click.echo(_map_record_table(summary))


def _map_record_table(s: dict[str, Any]) -> str:
    def spread(d: dict[str, Any], unit: str = "", scale: float = 1.0) -> str:
        if d["median"] is None:
            return "-"
        return f"{d['median'] * scale:.3g}{unit} (p90 {d['p90'] * scale:.3g}, max {d['max'] * scale:.3g})"

    loc = s["localization"]
    lines = [
        f"map {s['map']}, world {s['world']['name']}, {s['runs']} runs, seed {s['seed']}",
        f"closed {_fraction(s['closed_rate'])}, within targets (Hausdorff <= {s['targets']['hausdorff_m']} m, "
        f"area <= {s['targets']['area_error']:.0%}) {_fraction(s['within_targets_rate'])}",
        f"Hausdorff (rigid fit)   {spread(s['hausdorff_m'], ' m')}",
        f"Hausdorff (start pose)  {spread(s['hausdorff_start_pose_m'], ' m')}",
        f"area error              {spread(s['area_error_abs'], ' %', 100.0)}",
        f"frame error             {spread(s['frame_error_m'], ' m')}",
        f"closure error           {spread(s['closure_error_m'], ' m')}",
        f"lap time                {spread(s['lap_time_s'], ' s')}",
        f"localization on the map: {loc['runs']} runs, success {_fraction(loc['success_rate'])} (start-pose frame), "
        f"{_fraction(loc['success_rate_fitted'])} (fitted frame); error {spread(loc['pos_err_m'], ' m')}",
    ]
    return "\n".join(lines)


def _loaded_map_name(ctx: click.Context, param: click.Parameter, value: str) -> str:
    """The map's name, once it loads (the mock process loads it again by that name)."""
    from antnav.localization.boundary_map import MapError, load_map

    try:
        load_map(value)
    except MapError as exc:
        raise click.BadParameter(str(exc), ctx, param) from None
    return value


def _foxglove_modes(ctx: click.Context, param: click.Parameter, value: str) -> list[str]:
    from antnav.evaluation.loop_bench import FOXGLOVE_MODES

    modes = [m.strip() for m in value.split(",") if m.strip()]
    unknown = sorted(set(modes) - set(FOXGLOVE_MODES))
    if not modes or unknown:
        raise click.BadParameter(f"{value!r}: use a comma-separated list of {', '.join(FOXGLOVE_MODES)}", ctx, param)
    return modes


def _progress_line(line: dict[str, Any]) -> None:
    click.echo(json.dumps(line), err=True)


@command.command("loop")
@click.option(
    "--map",
    "map_name",
    default="paper-map-1",
    show_default=True,
    callback=_loaded_map_name,
    help="Shipped map name, family:KIND-SEED or GeoJSON path.",
)
@click.option("--speed", type=POSITIVE, default=20.0, show_default=True, help="Robot time / wall time of the mock.")
@click.option("--seeds", type=click.IntRange(min=1), default=3, show_default=True, help="Runs with seeds 0..N-1.")
@click.option("--timeout", type=POSITIVE, default=1200.0, show_default=True, help="Robot seconds per run.")
@click.option(
    "--until",
    type=click.Choice(["localized", "forever"]),
    default="localized",
    show_default=True,
    help="forever: run --timeout robot seconds.",
)
@click.option("--no-record", is_flag=True, help="Without the MCAP recorder.")
@click.option(
    "--mock",
    type=click.Choice(["process", "in-process"]),
    default="process",
    show_default=True,
    help="The mock in its own process (as a real robot is another machine) or in this one (as `antnav demo`).",
)
@click.option(
    "--foxglove",
    default="off",
    show_default=True,
    metavar="MODES",
    callback=_foxglove_modes,
    help="Comma-separated off, idle (live server, nobody connected), client (a subscribed WebSocket client); "
    "every seed runs once per mode.",
)
@world_options
@click.option(
    "--keep-failed",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Keep the MCAP log and the mock's truth of every run that does not end localized within the success "
    "bounds in this folder (MAP-seedN-MODE.mcap, .truth.jsonl), for `antnav replay` [logs are deleted].",
)
def loop_command(
    map_name: str,
    speed: float,
    seeds: int,
    timeout: float,
    until: str,
    no_record: bool,
    mock: str,
    foxglove: list[str],
    world: WorldProfile,
    keep_failed: Path | None,
) -> None:
    """The onboard loop through the real serial path (the mock on a pseudo-terminal, the serial driver, the
    localizer, Zenoh and MCAP as `antnav run` has them): overruns, tick jitter, compute per tick, wall time
    to localized, estimate error. One JSON line per run on stderr, the summary as JSON on stdout."""
    from antnav.evaluation.loop_bench import loop_bench

    summary = loop_bench(
        map_name,
        speed,
        seeds,
        timeout,
        until,
        not no_record,
        mock,
        foxglove,
        world,
        progress=_progress_line,
        keep_failed=keep_failed,
    )
    click.echo(json.dumps(summary))


def _signal_names(ctx: click.Context, param: click.Parameter, value: str) -> list[str]:
    import signal

    names = [n.strip().upper().removeprefix("SIG") for n in value.split(",") if n.strip()]
    unknown = [n for n in names if not hasattr(signal, f"SIG{n}")]
    if not names or unknown:
        raise click.BadParameter(f"{value!r}: give signal names such as KILL,HUP,TERM,QUIT", ctx, param)
    return names


@command.command("dead-man")
@click.option("--kills", type=click.IntRange(min=1), default=10, show_default=True, help="Kills per signal.")
@click.option("--speed", type=POSITIVE, default=10.0, show_default=True, help="Robot time / wall time of the mock.")
@click.option("--signals", default="KILL,HUP,TERM,QUIT", show_default=True, callback=_signal_names)
def dead_man_command(kills: int, speed: float, signals: list[str]) -> None:
    """How fast the wheels stop when `antnav run` is killed: runs `antnav run --until forever` on `antnav mock
    --pty` again and again, kills it once the wheels turn and reads the mock's truth for when they stood
    still. Latency per signal and whether every run left the robot in Passive, as JSON on stdout."""
    from antnav.evaluation.dead_man_bench import dead_man_bench

    click.echo(json.dumps(dead_man_bench(kills, speed, signals, progress=_progress_line)))
