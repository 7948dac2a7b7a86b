"""The localization and wall-follower benches: many independent simulated runs on all cores.

This is the imperative shell around the pure localizer: it owns the processes, the progress bar and the
clocks (wall-clock compute time of every localizer step). Each run gets its seeds from (bench seed, run
index) through a ``numpy.random.SeedSequence``, so a result never depends on how many processes share the
work or in which order they finish.

A run: a random start pose inside the map, a :class:`~antnav.firmware_mock.world.SimulatedWorld` with the
paper's motion noise and sensor noise factor, the in-process :class:`~antnav.firmware_mock.sim_robot.SimulatedRobot`
at 20 Hz with the sensor 0.3 m ahead, odometry from its encoder counts (the very code the serial driver
uses), and the localizer stepped once per sample.
"""

from __future__ import annotations

import itertools
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from antnav.driver.odometry import encoder_delta, wheel_increment
from antnav.firmware_mock.sim_robot import PAPER_SENSOR_OFFSET, SimulatedRobot
from antnav.firmware_mock.world import SimulatedWorld, WorldConfig, random_start_pose
from antnav.localization.boundary_map import BoundaryMap, load_map, map_from_text
from antnav.localization.config import make_config
from antnav.localization.geometry import wrap_angle
from antnav.localization.localizer import Event, Localizer
from antnav.localization.wall_follower import Mode, WallFollower

#: Success bounds of the issue: declared localized with errors below these (m, rad).
SUCCESS_POSITION = 0.3
SUCCESS_HEADING = 0.3
#: Wall-follower bench: the lap starts when the following sensor is this close to the boundary (m).
CONTACT_DISTANCE = 0.1
#: With ``work``: error samples are taken this often (robot seconds).
WORK_SAMPLE_PERIOD = 1.0


# -- one localization run ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class LocalizationRun:
    """Everything one simulated localization run needs (picklable, for the worker processes)."""

    #: A shipped map name, a GeoJSON path, or the GeoJSON text itself (what the CLI passes).
    map_source: str
    method: str
    noise: float
    seed: int
    index: int
    timeout: float = 1200.0
    particles: int | None = None
    work: float = 0.0
    overrides: tuple[str, ...] = ()
    keep_trajectory: bool = False
    #: Time localizer steps with the thread's CPU clock instead of the wall clock: on a shared machine
    #: the wall clock also counts the time the scheduler gave to other processes.
    cpu_time: bool = False
    #: Where the binary sensor sits in base_link (m): the paper's (0.3, 0) or a Create 2 cliff sensor.
    sensor_offset: tuple[float, float] = PAPER_SENSOR_OFFSET


@dataclass
class LocalizationResult:
    index: int
    method: str
    localized: bool = False
    success: bool = False
    localized_time: float = math.nan
    pos_err: float = math.nan
    heading_err: float = math.nan
    first_time: float = math.nan
    first_pos_err: float = math.nan
    first_heading_err: float = math.nan
    divergences: int = 0
    robot_time: float = 0.0
    wall_time: float = 0.0
    #: Microseconds (wall clock, or CPU with ``cpu_time``) of each localizer step while the filter ran.
    step_us: NDArray[np.float32] = field(default_factory=lambda: np.zeros(0, np.float32))
    #: With work: (robot time, position error, heading error, phase) every second after localization.
    work_samples: list[tuple[float, float, float, str]] = field(default_factory=list)
    #: With keep_trajectory: arrays for the example-run plot.
    trajectory: dict[str, Any] | None = None


def load_boundary(source: str) -> BoundaryMap:
    """A map from a shipped name, a path, or GeoJSON text (workers rebuild the map the CLI validated)."""
    return map_from_text(source) if source.lstrip().startswith("{") else load_map(source)


def run_seeds(seed: int, index: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(world rng, localizer rng) of run ``index``: a pure function of the bench seed and the index."""
    world_seq, localizer_seq = np.random.SeedSequence([int(seed), int(index)]).spawn(2)
    return np.random.default_rng(world_seq), np.random.default_rng(localizer_seq)


def pose_errors(estimate: NDArray[np.float64], truth: NDArray[np.float64]) -> tuple[float, float]:
    """Position error (m) and absolute heading error (rad) of an estimate."""
    return float(np.hypot(*(estimate[:2] - truth[:2]))), abs(float(wrap_angle(estimate[2] - truth[2])))


def run_overrides(run: LocalizationRun) -> list[str]:
    overrides = list(run.overrides)
    if run.particles is not None:
        overrides.append(f"particle_filter.n_particles={run.particles}")
    if run.work > 0.0:
        overrides.append("work.enabled=true")
    return overrides


def localization_run(run: LocalizationRun) -> LocalizationResult:
    """One simulated run from a random start pose until localized (plus ``work`` seconds) or timeout."""
    boundary = load_boundary(run.map_source)
    config = make_config(run.method, run_overrides(run), map_name=boundary.name)
    world_rng, localizer_rng = run_seeds(run.seed, run.index)
    start = random_start_pose(boundary, world_rng)
    world = SimulatedWorld(boundary, start, world_rng, WorldConfig(noise_factor=run.noise))
    robot = SimulatedRobot(world, sensor_offset=run.sensor_offset, period=config.period)
    localizer = Localizer(boundary, config, localizer_rng, sensor_offset=robot.sensor_offset)
    result = LocalizationResult(run.index, run.method)
    track: dict[str, list[Any]] = {"truth": [], "odom": [], "estimate": []}
    step_ns: list[int] = []
    clock = time.thread_time_ns if run.cpu_time else time.perf_counter_ns
    counts = world.encoder_counts
    seen_events = 0
    end_time = run.timeout
    next_work_sample = math.inf
    started = time.perf_counter()
    while world.time < end_time - 1e-9:
        sample = robot.next_sample()
        delta = wheel_increment(
            encoder_delta(counts[0], sample.left_counts), encoder_delta(counts[1], sample.right_counts)
        )
        counts = (sample.left_counts, sample.right_counts)
        filter_was_active = localizer.filter_active
        t0 = clock()
        command, estimate = localizer.step(delta, sample.floor)
        elapsed = clock() - t0
        if filter_was_active or localizer.filter_active:
            step_ns.append(elapsed)
        robot.drive(command.v, command.omega)
        if run.keep_trajectory:
            track["truth"].append(world.pose.copy())
            track["odom"].append(localizer.odometry_pose)
            track["estimate"].append(None if estimate is None else estimate.pose)
        if len(localizer.events) != seen_events:
            was_localized = result.localized
            for event in localizer.events[seen_events:]:
                _note_event(result, event, world.pose)
            seen_events = len(localizer.events)
            if result.localized and not was_localized:
                if run.work <= 0.0:
                    break
                end_time = min(run.timeout, result.localized_time + run.work)
                next_work_sample = result.localized_time
        if world.time >= next_work_sample - 1e-9 and estimate is not None:
            pos_err, heading_err = pose_errors(estimate.pose, world.pose)
            result.work_samples.append((world.time, pos_err, heading_err, localizer.phase.value))
            next_work_sample += WORK_SAMPLE_PERIOD
    result.wall_time = time.perf_counter() - started
    result.robot_time = world.time
    result.divergences = localizer.divergences
    result.step_us = (np.asarray(step_ns, dtype=np.float64) / 1e3).astype(np.float32)
    if run.keep_trajectory:
        result.trajectory = {
            "start": start,
            "truth": np.array(track["truth"]),
            "odom": np.array(track["odom"]),
            "estimate": track["estimate"],
            "dominant_points": localizer.dominant_points.points,
            "particles": None if localizer.particles is None else localizer.particles.copy(),
            "final_estimate": None if localizer.estimate is None else localizer.estimate.pose,
            "events": [(e.time, e.kind) for e in localizer.events],
        }
    return result


def _note_event(result: LocalizationResult, event: Event, truth: NDArray[np.float64]) -> None:
    """Errors against the truth at the moment of the first estimate and of the first "localized"."""
    if event.pose is None:
        return
    if event.kind == "first_estimate" and math.isnan(result.first_time):
        result.first_time = event.time
        result.first_pos_err, result.first_heading_err = pose_errors(np.array(event.pose), truth)
    if event.kind == "localized" and not result.localized:
        result.localized = True
        result.localized_time = event.time
        result.pos_err, result.heading_err = pose_errors(np.array(event.pose), truth)
        result.success = result.pos_err < SUCCESS_POSITION and result.heading_err < SUCCESS_HEADING


# -- running many --------------------------------------------------------------------------------------------


def parallel_map(
    function: Callable[[Any], Any],
    items: Sequence[Any],
    processes: int | None = None,
    progress: Callable[[], None] | None = None,
) -> list[Any]:
    """``function`` over ``items`` on ``processes`` worker processes (default: all cores), results in order."""
    workers = max(1, min(processes or os.cpu_count() or 1, len(items)))
    out: list[Any] = []
    if workers == 1:
        for item in items:
            out.append(function(item))
            if progress:
                progress()
        return out
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        for value in pool.imap(function, items, chunksize=1):
            out.append(value)
            if progress:
                progress()
    return out


def _mean_std(values: Iterable[float]) -> tuple[float, float]:
    v = np.array([x for x in values if not math.isnan(x)], dtype=float)
    if not len(v):
        return math.nan, math.nan
    return float(v.mean()), float(v.std())


def summarize_localization(
    results: Sequence[LocalizationResult], *, map_name: str, method: str, noise: float, seed: int
) -> dict[str, Any]:
    """The bench's JSON object, fields exactly as issue 3 specifies.

    Errors of ``localized`` are those at the moment the localizer first declared itself localized;
    ``compute`` covers the steps while the particle filter ran; the realtime factor is robot time over
    wall time of whole runs (world, odometry and localizer), per process.
    """
    n = len(results)
    localized = [r for r in results if r.localized]
    first = [r for r in results if not math.isnan(r.first_time)]
    steps = np.concatenate([r.step_us for r in results]) if results else np.zeros(0)
    wall = sum(r.wall_time for r in results)
    first_pos, first_pos_std = _mean_std(r.first_pos_err for r in first)
    first_head, first_head_std = _mean_std(r.first_heading_err for r in first)
    pos, pos_std = _mean_std(r.pos_err for r in localized)
    head, head_std = _mean_std(r.heading_err for r in localized)
    times = [r.localized_time for r in localized]
    return {
        "map": map_name,
        "method": method,
        "runs": n,
        "noise": noise,
        "seed": seed,
        "success_rate": sum(r.success for r in results) / n if n else math.nan,
        "false_confident_rate": sum(r.localized and not r.success for r in results) / n if n else math.nan,
        "timeout_rate": sum(not r.localized for r in results) / n if n else math.nan,
        "first_estimate": {
            "pos_err_mean": first_pos,
            "pos_err_std": first_pos_std,
            "heading_err_mean": first_head,
            "heading_err_std": first_head_std,
            "time_mean": _mean_std(r.first_time for r in first)[0],
        },
        "localized": {
            "pos_err_mean": pos,
            "pos_err_std": pos_std,
            "heading_err_mean": head,
            "heading_err_std": head_std,
            "time_mean": _mean_std(times)[0],
            "time_median": float(np.median(times)) if times else math.nan,
        },
        "compute": {
            "step_us_median": float(np.median(steps)) if len(steps) else math.nan,
            "step_us_p99": float(np.percentile(steps, 99)) if len(steps) else math.nan,
            "realtime_factor": sum(r.robot_time for r in results) / wall if wall > 0 else math.nan,
        },
    }


def summarize_work(results: Sequence[LocalizationResult]) -> dict[str, Any]:
    """How the error grows away from the boundary and recovers on it (bench ``--work``).

    Error samples are taken every second of robot time after the first "localized"; ``returns_per_run``
    counts the trips back to the boundary, ``lost_rate`` the runs whose localizer had given up being
    localized (divergence) when the work period ended.
    """
    worked = [r for r in results if r.work_samples]
    if not worked:
        return {"runs": 0}
    samples = [s for r in worked for s in r.work_samples]
    pos = np.array([s[1] for s in samples])
    heading = np.array([s[2] for s in samples])
    phases = np.array([s[3] for s in samples])

    def mean_where(mask: NDArray[np.bool_]) -> float:
        return float(pos[mask].mean()) if mask.any() else math.nan

    returns = [sum(a[3] == "work" and b[3] != "work" for a, b in itertools.pairwise(r.work_samples)) for r in worked]
    lost = [r for r in worked if r.work_samples[-1][3] not in ("work", "localized", "return_to_boundary")]
    return {
        "runs": len(worked),
        "pos_err_mean": float(pos.mean()),
        "pos_err_p95": float(np.percentile(pos, 95)),
        "pos_err_max": float(pos.max()),
        "heading_err_mean": float(heading.mean()),
        "pos_err_mean_working": mean_where(phases == "work"),
        "pos_err_mean_returning": mean_where(phases == "return_to_boundary"),
        "pos_err_mean_on_boundary": mean_where(phases == "localized"),
        "time_fraction_working": float((phases == "work").mean()),
        "returns_per_run": float(np.mean(returns)),
        "lost_rate": len(lost) / len(worked),
    }


# -- the wall-follower bench -------------------------------------------------------------------------------


@dataclass(frozen=True)
class WallFollowerRun:
    map_source: str
    a_mu: float
    a_v: float
    noise: float
    seed: int
    index: int
    method: str = "paper"
    timeout: float = 2400.0


def wall_follower_run(run: WallFollowerRun) -> dict[str, Any]:
    """One lap after the first contact: MSE of the sensor's distance to the boundary and mean speed U / T.

    The lap starts at the first *true* contact (following, with the sensor within CONTACT_DISTANCE of the
    boundary: a contact faked by sensor noise deep inside the field is not the boundary) and is measured
    on the true sensor position projected onto the boundary ring: complete when the projection has
    advanced one circumference (counter-clockwise).
    """
    boundary = load_boundary(run.map_source)
    base = make_config(run.method, map_name=boundary.name).wall_follower
    world_rng, _ = run_seeds(run.seed, run.index)
    start = random_start_pose(boundary, world_rng)
    world = SimulatedWorld(boundary, start, world_rng, WorldConfig(noise_factor=run.noise))
    robot = SimulatedRobot(world, sensor_offset=PAPER_SENSOR_OFFSET)
    follower = WallFollower(replace(base, a_mu=run.a_mu, a_v=run.a_v), robot.period)
    ring = boundary.polygon.exterior
    circumference = boundary.circumference
    progress, last, squared, started = 0.0, None, [], math.nan
    while world.time < run.timeout:
        command = follower.step(robot.next_sample().floor)
        robot.drive(command.v, command.omega)
        sensor = world.sensor_position(robot.sensor_offset)
        if last is None and (
            follower.mode != Mode.FOLLOW or float(boundary.distance_to_boundary(sensor)) > CONTACT_DISTANCE
        ):
            continue
        position = ring.project(shapely.Point(sensor))
        if last is None:
            started = world.time
        else:
            progress += (position - last + 0.5 * circumference) % circumference - 0.5 * circumference
        last = position
        squared.append(float(boundary.distance_to_boundary(sensor)) ** 2)
        if progress >= circumference:
            lap = world.time - started
            return {"mse": float(np.mean(squared)), "v_mean": circumference / lap, "lap_time": lap, "done": True}
    mse = float(np.mean(squared)) if squared else math.nan
    return {"mse": mse, "v_mean": math.nan, "lap_time": math.nan, "done": False}


def summarize_wall_follower(runs: Sequence[WallFollowerRun], laps: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (noise, a_mu, a_v): mean MSE and mean velocity over the completed laps."""
    cells: dict[tuple[float, float, float], list[dict[str, Any]]] = {}
    for run, lap in zip(runs, laps, strict=True):
        cells.setdefault((run.noise, run.a_mu, run.a_v), []).append(lap)
    rows = []
    for (noise, a_mu, a_v), group in sorted(cells.items()):
        done = [g for g in group if g["done"]]
        rows.append(
            {
                "noise": noise,
                "a_mu": a_mu,
                "a_v": a_v,
                "runs": len(group),
                "laps_completed": len(done),
                "mse": float(np.mean([g["mse"] for g in done])) if done else math.nan,
                "v_mean": float(np.mean([g["v_mean"] for g in done])) if done else math.nan,
                "lap_time": float(np.mean([g["lap_time"] for g in done])) if done else math.nan,
            }
        )
    return rows
