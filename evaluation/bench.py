"""The localization and wall-follower benches: many independent simulated runs (executed by evaluation.cluster).

This is the imperative shell around the pure localizer: it owns the processes, the progress bar and the
clocks (wall-clock compute time of every localizer step). Each run gets its seeds from (bench seed, run
index) through a ``numpy.random.SeedSequence``, so a result never depends on how many processes share the
work or in which order they finish.

A run: a random start pose inside the field, a world of the chosen profile (``paper``: the paper's motion
noise and sensor noise factor; ``create2``: a real Create 2 on a real lawn, firmware_mock.profiles), and a
robot backend: ``sim``, the in-process :class:`~antnav.firmware_mock.sim_robot.SimulatedRobot` at 20 Hz,
odometry from its encoder counts (the very code the serial driver uses) and the localizer stepped once per
sample; or ``serial-like`` (:mod:`antnav.firmware_mock.serial_like`), driven by the real onboard loop
(:class:`antnav.hil.loop.Loop`) as the serial path is. The localizer only ever gets the map, the nominal
robot model and the nominal sensor offset. After the first "localized" a run can go on working
(``work``), tracking (``track``) and be kidnapped (``kidnap``, evaluation.tracking).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from antnav.driver.odometry import encoder_delta, wheel_increment
from antnav.driver.robot_model import CREATE2
from antnav.evaluation.tracking import RELOCALIZE_WINDOW, KidnapScore, TrackingScore
from antnav.firmware_mock.create2_world import marking_level
from antnav.firmware_mock.profiles import PAPER, WorldProfile
from antnav.firmware_mock.serial_like import SerialLikeRobot, backend_settings
from antnav.firmware_mock.settings import Settings
from antnav.firmware_mock.sim_robot import PAPER_SENSOR_OFFSET, SimulatedRobot
from antnav.firmware_mock.world import SimulatedWorld, World, WorldConfig, build_world, random_start_pose
from antnav.localization.boundary_map import BoundaryMap, load_map, map_from_text
from antnav.localization.config import make_config
from antnav.localization.geometry import wrap_angle
from antnav.localization.localizer import Event, Localizer
from antnav.localization.marking import REGION, BoundaryMarking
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
    world: WorldProfile = PAPER
    #: ``sim`` (SimulatedRobot, a step per 50 ms sample) or ``serial-like`` (the loop over 15 ms frames).
    backend: Settings = field(default_factory=lambda: backend_settings("sim"))
    #: Robot seconds after the first "localized" to teleport the robot to a random pose (None: never).
    kidnap: float | None = None
    #: Robot seconds to keep running and scoring after the first "localized" (None: kidnap + 600 s with a
    #: kidnap, else 0).
    track: float | None = None
    #: The map the localizer gets when it is not the field's (a recorded map placed in the world frame), as
    #: ``map_source`` is given; None: the field's map.
    localizer_map: str | None = None
    #: Start pose (x, y, theta) in the world instead of a random one; the world's draws stay the run's.
    start: tuple[float, float, float] | None = None
    #: How the field's boundary is marked (``--boundary``, localization.marking): the world renders it and
    #: the localizer is told its width, as a robot owner tells `antnav run`.
    marking: BoundaryMarking = REGION

    @property
    def track_time(self) -> float:
        if self.track is not None:
            return self.track
        return self.kidnap + RELOCALIZE_WINDOW if self.kidnap is not None else 0.0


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
    #: The estimate declared at the first "localized" and the true pose then (world frame).
    localized_pose: tuple[float, float, float] | None = None
    localized_truth: tuple[float, float, float] | None = None
    divergences: int = 0
    #: The localizer said at least once that places look the same (a symmetric map's twins) instead of
    #: choosing one.
    ambiguous: bool = False
    robot_time: float = 0.0
    wall_time: float = 0.0
    #: Microseconds (wall clock, or CPU with ``cpu_time``) of each localizer step while the filter ran.
    step_us: NDArray[np.float32] = field(default_factory=lambda: np.zeros(0, np.float32))
    #: With work: (robot time, position error, heading error, phase) every second after localization.
    work_samples: list[tuple[float, float, float, str]] = field(default_factory=list)
    #: With keep_trajectory: arrays for the example-run plot.
    trajectory: dict[str, Any] | None = None
    #: The world's values drawn for this run (create2: wheel_base_scale, wheel_ratio, ...; paper: none).
    world: dict[str, float] = field(default_factory=dict)
    #: The localizer's ``odometry_calibration`` at the end of the run, if it has one.
    odometry_calibration: dict[str, float] | None = None
    #: What the run's odometry really did against the truth (OdometryVsTruth.factors; create2 only).
    odometry_truth: dict[str, float] = field(default_factory=dict)
    tracking: TrackingScore | None = None
    kidnap: KidnapScore | None = None


def load_boundary(source: str) -> BoundaryMap:
    """A map from a shipped name, a path, or GeoJSON text (workers rebuild the map the CLI validated)."""
    return map_from_text(source) if source.lstrip().startswith("{") else load_map(source)


def run_seeds(seed: int, index: int, streams: int = 2) -> tuple[np.random.Generator, ...]:
    """(world, localizer, backend, kidnap) random streams of run ``index`` (the first ``streams`` of them): a
    pure function of the bench seed and the index; the first two are the same whatever ``streams`` is."""
    return tuple(np.random.default_rng(s) for s in np.random.SeedSequence([int(seed), int(index)]).spawn(streams))


def within_bounds(pos_err: float, heading_err: float) -> bool:
    return pos_err < SUCCESS_POSITION and heading_err < SUCCESS_HEADING


def pose_errors(estimate: NDArray[np.float64], truth: NDArray[np.float64]) -> tuple[float, float]:
    """Position error (m) and absolute heading error (rad) of an estimate."""
    return float(np.hypot(*(estimate[:2] - truth[:2]))), abs(float(wrap_angle(estimate[2] - truth[2])))


def run_overrides(run: LocalizationRun) -> list[str]:
    overrides = list(run.overrides)
    if run.particles is not None:
        overrides.append(f"particle_filter.n_particles={run.particles}")
    if run.work > 0.0:
        overrides.append("work.enabled=true")
    if run.marking.tape:
        overrides.append(f"tape_width={run.marking.width!r}")
    return overrides


def localization_run(
    run: LocalizationRun, instrument: Callable[[Localizer, World], None] | None = None
) -> LocalizationResult:
    """One simulated run from a random start pose until localized (plus work / tracking) or timeout.

    ``instrument(localizer, world)``, called once both exist, lets an evaluation look inside the run (the
    matcher calibration records every comparison with the true place); it must not change the run.
    """
    boundary = load_boundary(run.map_source)
    given = load_boundary(run.localizer_map) if run.localizer_map is not None else boundary
    config = make_config(run.method, run_overrides(run), map_name=given.name)
    world_rng, localizer_rng, backend_rng, kidnap_rng = run_seeds(run.seed, run.index, 4)
    world = build_world(run.world, boundary, world_rng, run.noise, start=run.start, marking=run.marking)
    result = LocalizationResult(run.index, run.method, world=world.drawn(run.sensor_offset))
    started = time.perf_counter()
    if run.backend.name == "sim":
        robot: SimulatedRobot | SerialLikeRobot = SimulatedRobot(world, run.sensor_offset, config.period)
    else:
        side = _field_side(run.world, run.marking)
        robot = SerialLikeRobot(world, run.sensor_offset, backend_rng, run.backend, run.noise, side)
    localizer = Localizer(given, config, localizer_rng, sensor_offset=robot.sensor_offset)
    if instrument is not None:
        instrument(localizer, world)
    monitor = RunMonitor(run, result, world, localizer, kidnap_rng)
    if isinstance(robot, SimulatedRobot):
        _step_in_process(robot, localizer, monitor, time.thread_time_ns if run.cpu_time else time.perf_counter_ns)
    else:
        _drive_loop(robot, localizer, given, monitor, time.thread_time if run.cpu_time else time.perf_counter)
    result.wall_time = time.perf_counter() - started
    result.robot_time = world.time
    result.divergences = localizer.divergences
    result.step_us = (np.asarray(monitor.step_ns, dtype=np.float64) / 1e3).astype(np.float32)
    if result.world:
        result.odometry_truth = monitor.odometry.factors()
        following = monitor.following.factors()
        result.odometry_truth.update({f"following_{k.removeprefix('effective_')}": v for k, v in following.items()})
    if localizer.config.odometry.learn:  # a calibration it only applies says nothing about its estimate
        calibration = localizer.odometry_calibration
        result.odometry_calibration = {
            k: float(calibration[k]) for k in ("wheel_base_scale", "wheel_ratio", "updates", "windows")
        }
    if run.keep_trajectory:
        result.trajectory = monitor.trajectory()
    return result


def _field_side(profile: WorldProfile, marking: BoundaryMarking) -> str:
    """Which surface is brighter, the floor or the boundary's marking (the outside, or the tape), as a robot
    owner tells the floor signal (``field=bright|dark``)."""
    if profile.name == "paper":
        return "bright"  # the mock's cliff sensors: 2600 over the field, 700 outside (or on the tape)
    return "bright" if profile.number("field_level") > marking_level(profile, marking) else "dark"


def _step_in_process(
    robot: SimulatedRobot, localizer: Localizer, monitor: RunMonitor, clock: Callable[[], int]
) -> None:
    """The paper's simulation loop: one 50 ms sample, one localizer step, one command."""
    world = robot.world
    counts = world.encoder_counts
    while world.time < monitor.end_time - 1e-9:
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
            monitor.step_ns.append(elapsed)
        robot.drive(command.v, command.omega)
        if monitor.after_step(None if estimate is None else estimate.pose):
            break


def _drive_loop(
    robot: SerialLikeRobot,
    localizer: Localizer,
    boundary: BoundaryMap,
    monitor: RunMonitor,
    clock: Callable[[], float],
) -> None:
    """The onboard loop of `antnav run` (no bus, no log) over the serial-like robot, scored tick by tick."""
    from antnav.hil.loop import Loop, LoopConfig, RemoteControl

    remote = RemoteControl()
    filter_was_active = [False]

    def on_tick(record: Any) -> None:
        if filter_was_active[0] or localizer.filter_active:
            monitor.step_ns.append(round(record.compute_time * 1e9))
        filter_was_active[0] = localizer.filter_active
        pose = None if record.pose is None else np.array(record.pose)
        if monitor.after_step(pose) or robot.world.time >= monitor.end_time - 1e-9:
            remote.stop_requested = True

    loop = Loop(robot, localizer, boundary, LoopConfig(until="forever"), remote=remote, on_tick=on_tick, clock=clock)
    loop.run()


#: OdometryVsTruth compares odometry and truth over windows this many steps long (0.5 s at 20 Hz): the
#: encoders' quantisation error does not grow with the window, the turning does.
ODOMETRY_WINDOW = 10


class OdometryVsTruth:
    """What a run's odometry really did against the truth, for comparing a calibration with (create2).

    Over windows of :data:`ODOMETRY_WINDOW` steps the true turning is fitted (least squares) as
    ``a * odometry turning + c * odometry travel``: ``1 / a`` is the *effective* wheel-base scale, the drawn
    scale plus what the mean slip adds (a wheel that slips turns the robot less than its encoder says),
    and ``c`` is the turning per metre an unequal pair of wheels adds, which the odometry cannot see
    (``effective_wheel_ratio`` from it: c = 2 (ratio - 1) / ((ratio + 1) b)). True travel over odometry
    travel is the ``effective_distance_scale``. The odometry is the regressor, so the truth's zero-mean
    noise (differential slip) does not bias the fit. The paper world's odometry is its command, with the
    noise in the truth: the bench reports these for create2 worlds only.
    """

    def __init__(self, wheel_base: float = CREATE2.wheel_base) -> None:
        self.wheel_base = wheel_base
        self._window = np.zeros(4)  # odometry turn, odometry travel, true turn, true travel
        self._steps = 0
        self._normal = np.zeros((2, 2))
        self._moment = np.zeros(2)
        self._travel = np.zeros(2)  # sum odometry travel * true travel, sum odometry travel^2

    def add(self, odometry_step: NDArray[np.float64], true_step: NDArray[np.float64]) -> None:
        self._window += (
            float(wrap_angle(odometry_step[2])),
            math.hypot(*odometry_step[:2]),
            float(wrap_angle(true_step[2])),
            math.hypot(*true_step[:2]),
        )
        self._steps += 1
        if self._steps == ODOMETRY_WINDOW:
            self.flush()

    def flush(self) -> None:
        """End the current window (also at a teleport: a window never spans one)."""
        turn, travel, true_turn, true_travel = self._window
        x = np.array([turn, travel])
        self._normal += np.outer(x, x)
        self._moment += x * true_turn
        self._travel += (travel * true_travel, travel * travel)
        self._window[:] = 0.0
        self._steps = 0

    def factors(self) -> dict[str, float]:
        if np.linalg.det(self._normal) <= 0.0 or self._travel[1] <= 0.0:
            return {}
        a, c = np.linalg.solve(self._normal, self._moment)
        half = 0.5 * c * self.wheel_base / a  # (ratio - 1) / (ratio + 1), on the true wheel base b / a
        return {
            "effective_wheel_base_scale": float(1.0 / a),
            "effective_wheel_ratio": float((1.0 + half) / (1.0 - half)),
            "effective_distance_scale": float(self._travel[0] / self._travel[1]),
        }


class RunMonitor:
    """Scores a run after every step: events, the end of the run, work samples, tracking and the kidnap."""

    def __init__(
        self,
        run: LocalizationRun,
        result: LocalizationResult,
        world: World,
        localizer: Localizer,
        kidnap_rng: np.random.Generator,
    ) -> None:
        self.run = run
        self.result = result
        self.world = world
        self.localizer = localizer
        self.kidnap_rng = kidnap_rng
        self.end_time = run.timeout
        self.step_ns: list[int] = []
        self._seen_events = 0
        self._next_work_sample = math.inf
        self._work_end = math.inf
        self._kidnap_at = math.inf
        self._last_time = 0.0
        self._track: dict[str, list[Any]] = {"truth": [], "odom": [], "estimate": []}
        self._continues = run.work > 0.0 or run.track_time > 0.0
        self.odometry = OdometryVsTruth()
        #: ... and only while the wall follower follows the boundary, the motion the calibration learns from.
        self.following = OdometryVsTruth()
        self._previous: tuple[NDArray[np.float64], NDArray[np.float64]] | None = (
            world.pose.copy(),
            localizer.raw_odometry_pose,
        )

    def after_step(self, estimate: NDArray[np.float64] | None) -> bool:
        """Account for the step just taken (world and localizer after it); True when the run is over."""
        run, result, world, localizer = self.run, self.result, self.world, self.localizer
        now = world.time
        # The odometry as it came, before the calibration: comparing the corrected odometry with the truth
        # measures only what the calibration has not corrected yet.
        odometry_pose = localizer.raw_odometry_pose
        if self._previous is not None:
            true_before, odometry_before = self._previous
            self.odometry.add(odometry_pose - odometry_before, world.pose - true_before)
            if localizer.wall_follower.mode == Mode.FOLLOW:
                self.following.add(odometry_pose - odometry_before, world.pose - true_before)
            else:
                self.following.flush()  # a window never spans a stretch off the boundary
        self._previous = (world.pose.copy(), odometry_pose)
        if run.keep_trajectory:
            self._track["truth"].append(world.pose.copy())
            self._track["odom"].append(localizer.odometry_pose)
            self._track["estimate"].append(estimate)
        events = localizer.events[self._seen_events :]
        self._seen_events = len(localizer.events)
        if events:
            was_localized = result.localized
            for event in events:
                _note_event(result, event, world.pose)
                if result.kidnap is not None and event.kind == "localized" and event.pose is not None:
                    errors = pose_errors(np.array(event.pose), world.pose)
                    result.kidnap.localized_again(now, *errors, within_bounds(*errors))
            if result.localized and not was_localized:
                if not self._continues:
                    return True
                self._start_tracking(result.localized_time)
        if result.tracking is not None:
            self._score_tracking(now, estimate, any(e.kind == "diverged" for e in events))
        if now >= self._kidnap_at - 1e-9:
            self._kidnap(now)
        if now >= self._next_work_sample - 1e-9 and now <= self._work_end + 1e-6 and estimate is not None:
            pos_err, heading_err = pose_errors(estimate, world.pose)
            result.work_samples.append((now, pos_err, heading_err, localizer.phase.value))
            self._next_work_sample += WORK_SAMPLE_PERIOD
        self._last_time = now
        return False

    def _start_tracking(self, localized_time: float) -> None:
        run = self.run
        # --work keeps its old meaning (work within the timeout); tracking may run past the timeout.
        self.end_time = max(min(run.timeout, localized_time + run.work), localized_time + run.track_time)
        if run.work > 0.0:
            self._next_work_sample = localized_time
            self._work_end = localized_time + run.work
        if run.track_time > 0.0:
            self.result.tracking = TrackingScore()
        if run.kidnap is not None:
            self._kidnap_at = localized_time + run.kidnap

    def _score_tracking(self, now: float, estimate: NDArray[np.float64] | None, diverged: bool) -> None:
        declared = self.localizer.localized
        within = estimate is not None and within_bounds(*pose_errors(estimate, self.world.pose))
        assert self.result.tracking is not None
        self.result.tracking.add(now - self._last_time, declared, within)
        if self.result.kidnap is not None:
            self.result.kidnap.observe(now, declared, diverged)

    def _kidnap(self, now: float) -> None:
        """Lift the robot and set it down at a random pose inside the (true) field; the localizer is not told."""
        self._kidnap_at = math.inf
        pose = random_start_pose(self.world.boundary, self.kidnap_rng)
        self.world.pose = pose
        self._previous = None  # the teleport is no step of the odometry
        self.odometry.flush()
        self.following.flush()
        self.result.kidnap = KidnapScore(
            now, (float(pose[0]), float(pose[1]), float(pose[2])), window=self.end_time - now
        )
        self.result.kidnap.observe(now, self.localizer.localized, False)

    def trajectory(self) -> dict[str, Any]:
        localizer = self.localizer
        return {
            "start": self.world.start_pose,
            "truth": np.array(self._track["truth"]),
            "odom": np.array(self._track["odom"]),
            "estimate": self._track["estimate"],
            "dominant_points": localizer.dominant_points.points,
            "particles": None if localizer.particles is None else localizer.particles.copy(),
            "final_estimate": None if localizer.estimate is None else localizer.estimate.pose,
            "events": [(e.time, e.kind) for e in localizer.events],
        }


def _note_event(result: LocalizationResult, event: Event, truth: NDArray[np.float64]) -> None:
    """Errors against the truth at the moment of the first estimate and of the first "localized"."""
    if event.kind == "ambiguous":
        result.ambiguous = True
    if event.pose is None:
        return
    if event.kind == "first_estimate" and math.isnan(result.first_time):
        result.first_time = event.time
        result.first_pos_err, result.first_heading_err = pose_errors(np.array(event.pose), truth)
    if event.kind == "localized" and not result.localized:
        result.localized = True
        result.localized_time = event.time
        result.localized_pose = event.pose
        result.localized_truth = (float(truth[0]), float(truth[1]), float(truth[2]))
        result.pos_err, result.heading_err = pose_errors(np.array(event.pose), truth)
        result.success = within_bounds(result.pos_err, result.heading_err)


# -- summaries ----------------------------------------------------------------------------------------------


def _mean_std(values: Iterable[float]) -> tuple[float, float]:
    v = np.array([x for x in values if not math.isnan(x)], dtype=float)
    if not len(v):
        return math.nan, math.nan
    return float(v.mean()), float(v.std())


def outcome(result: LocalizationResult) -> str:
    """``success``, ``false_confident`` (localized outside the success bounds) or ``timeout``."""
    if not result.localized:
        return "timeout"
    return "success" if result.success else "false_confident"


def summarize_localization(
    results: Sequence[LocalizationResult], *, map_name: str, method: str, noise: float, seed: int
) -> dict[str, Any]:
    """The bench's JSON object, fields exactly as issue 3 specifies.

    Errors of ``localized`` are those at the moment the localizer first declared itself localized;
    ``compute`` covers the steps while the particle filter ran; the realtime factor is robot time over
    wall time of whole runs (world, odometry and localizer), per process.
    """
    n = len(results)
    outcomes = [outcome(r) for r in results]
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
        "success_rate": outcomes.count("success") / n if n else math.nan,
        "false_confident_rate": outcomes.count("false_confident") / n if n else math.nan,
        "timeout_rate": outcomes.count("timeout") / n if n else math.nan,
        "ambiguous_rate": sum(r.ambiguous for r in results) / n if n else math.nan,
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


def per_run_rows(results: Sequence[LocalizationResult]) -> list[dict[str, Any]]:
    """One row per run, in run order (``--per-run``): the rates say how often, these say which runs to trace
    (a run is reproduced by its index and the bench's seed). Errors and times are NaN (null in the JSON) where a run
    has none."""
    return [
        {
            "index": r.index,
            "outcome": outcome(r),
            "localized_time": r.localized_time,
            "pos_err": r.pos_err,
            "heading_err": r.heading_err,
            "first_estimate_time": r.first_time,
            "first_estimate_pos_err": r.first_pos_err,
            "divergences": r.divergences,
            "ambiguous": r.ambiguous,
        }
        for r in results
    ]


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


def _spread(values: Sequence[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    return {"min": float(v.min()), "median": float(np.median(v)), "max": float(v.max())}


def summarize_world(results: Sequence[LocalizationResult], profile: WorldProfile) -> dict[str, Any]:
    """The ``world`` object: the profile and its settings, and (create2) the values drawn per run, each run
    with its outcome (to see which draws the localizer copes with)."""
    out: dict[str, Any] = {"name": profile.name, "settings": profile.as_dict}
    drawn = [r for r in results if r.world]
    if drawn:
        values = [{**r.world, **r.odometry_truth} for r in drawn]
        out["drawn"] = {key: _spread([v[key] for v in values]) for key in values[0]}
        out["per_run"] = [
            {
                "index": r.index,
                **r.world,
                **r.odometry_truth,
                "localized": r.localized,
                "success": r.success,
                "localized_time": r.localized_time,
                "pos_err": r.pos_err,
            }
            for r in drawn
        ]
    return out


#: ``odometry_calibration``: an estimate counts as good within this relative error of the truth.
CALIBRATION_TOLERANCE = 0.005


def _relative_errors(estimates: NDArray[np.float64], truths: NDArray[np.float64]) -> dict[str, float]:
    errors = estimates / truths - 1.0
    magnitude = np.abs(errors)
    return {
        "median": float(np.median(errors)),
        "abs_median": float(np.median(magnitude)),
        "abs_p90": float(np.percentile(magnitude, 90)),
        "abs_max": float(magnitude.max()),
        "within_tolerance_rate": float((magnitude <= CALIBRATION_TOLERANCE).mean()),
    }


def in_calibration_terms(key: str, world_values: NDArray[np.float64]) -> NDArray[np.float64]:
    """A world quantity as the odometry calibration states it: the world's wheel ratio is right / left,
    the calibration's left / right; the wheel-base scale means the same to both."""
    return 1.0 / world_values if key == "wheel_ratio" else world_values


def summarize_calibration(results: Sequence[LocalizationResult]) -> dict[str, Any] | None:
    """Estimate / truth - 1 of the localizer's ``odometry_calibration`` at the end of each run (None when
    the localizer has none). ``KEY_error``: against the world's drawn value (1 in the paper world: no
    error); ``KEY_error_vs_effective`` (create2): against what the run's odometry really did, slip
    included (OdometryVsTruth), the best any calibration could find; ``KEY_error_vs_following``: the same
    over the steps the wall follower followed the boundary only (the motion the calibration learns from
    and mostly corrects: turning on the spot to search slips about twice as much).

    Every truth is given in the calibration's terms: the world's ``wheel_ratio`` is the right / left radius
    (UMBmark's E_d), the calibration's the left / right one (what ``[odometry]`` files hold), so the world's
    ratios are inverted before they are compared (``wheel_ratio_true``, ``_effective``, ``_following``)."""
    calibrated = [r for r in results if r.odometry_calibration is not None]
    if not calibrated:
        return None
    # A run that never took a fit ends at the nominal robot (or the --config start): its "error" is the
    # robot's own, not the estimator's.
    learned = sum(1 for r in calibrated if r.odometry_calibration["updates"] > 0)  # type: ignore[index]
    out: dict[str, Any] = {
        "runs": len(calibrated),
        "learned_rate": learned / len(calibrated),
        "tolerance": CALIBRATION_TOLERANCE,
    }
    per_run: list[dict[str, Any]] = [
        {
            "index": r.index,
            "localized": r.localized,
            "updates": r.odometry_calibration["updates"],  # type: ignore[index]
            "windows": r.odometry_calibration["windows"],  # type: ignore[index]
        }
        for r in calibrated
    ]
    for key in ("wheel_base_scale", "wheel_ratio"):
        estimates = np.array([r.odometry_calibration[key] for r in calibrated])  # type: ignore[index]
        truths = in_calibration_terms(key, np.array([r.world.get(key, 1.0) for r in calibrated]))
        out[f"{key}_error"] = _relative_errors(estimates, truths)
        for kind in ("effective", "following"):
            actual = in_calibration_terms(
                key, np.array([r.odometry_truth.get(f"{kind}_{key}", math.nan) for r in calibrated])
            )
            known = np.isfinite(actual)
            if known.any():
                out[f"{key}_error_vs_{kind}"] = _relative_errors(estimates[known], actual[known])
            for row, value in zip(per_run, actual, strict=True):
                row[f"{key}_{kind}"] = float(value)
        for row, estimate, truth in zip(per_run, estimates, truths, strict=True):
            row.update({key: float(estimate), f"{key}_true": float(truth)})
    out["per_run"] = per_run
    return out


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
