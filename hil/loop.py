"""The onboard loop: every 50 ms of robot time, samples -> odometry -> localizer -> drive -> publish, record.

The clock is the robot's (``RobotSample.robot_time``), not the laptop's: ticks fall on a 50 ms grid of
robot time even though a Create 2 streams every 15 ms, so a mock running N times faster clocks the loop
N times faster and a slow laptop never changes the maths. The loop talks to :class:`antnav.driver.interface.Robot`
only and never knows whether a serial Create 2 or the in-process simulator is behind it.

Safety: every exit of :meth:`Loop.run` (localized, timeout, remote stop, an exception, Ctrl-C, SIGTERM,
SIGHUP or SIGQUIT via :func:`raise_on_termination`) stops the wheels in ``finally``; deaths that no
handler sees are the serial driver's dead man's business (:mod:`antnav.driver.dead_man`). A stream that
goes quiet for ``stall_after`` robot seconds (converted to wall time at the pace the robot has been
streaming, so a mock at speed 20 is caught as early in robot time as a real robot) stops the wheels at
once (a Create 2 keeps its last velocity otherwise), and after ``lost_timeout`` wall seconds the run ends
with :class:`RobotTimeout`. The checks run on every tick, overrun or not; an overrun only defers the
optional extras (particles).

The hot path is lean: one small JSON state message per tick on the bus, only when somebody listens;
records are handed to the recorder's own thread (which also forwards them to a Foxglove live server) or,
without a log, to the live server's own thread while a client watches; particles go out at most every
``particle_period`` of robot time.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from enum import Enum
from typing import Any, Protocol

import numpy as np
from ddsketch import LogCollapsingLowestDenseDDSketch
from numpy.typing import NDArray

from antnav.driver.interface import Robot, RobotSample, RobotTimeout
from antnav.driver.odometry import encoder_delta, wheel_increment
from antnav.hil import foxglove
from antnav.hil.recorder import Recorder
from antnav.hil.state import TickRecord, odometry_calibration_of, particles_message, pose_dict
from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.geometry import compose
from antnav.transport.foxglove_live import LiveServer
from antnav.transport.zenoh_bus import Bus

#: The paper's (and the localizer's) step: 20 Hz of robot time.
TICK_PERIOD = 0.05
#: Particles are published and recorded at most this often (robot seconds): 5 Hz.
PARTICLE_PERIOD = 0.2
#: Tolerance on the tick grid (simulators accumulate 0.05 in floating point).
GRID_EPSILON = 1e-6
#: Ticks over which the robot's streaming pace is measured (2 robot seconds).
PACE_WINDOW = 40
#: Loop statistics: quantiles within 1 % in at most this many bins (a few tens of KB per distribution).
SKETCH_ACCURACY = 0.01
SKETCH_BINS = 2048
#: The stall watchdog never waits less than this (wall seconds): a loaded laptop deschedules a process
#: for 10-20 ms now and then, which must not count as a stalled robot.
MIN_STALL_WALL = 0.02


#: Handled like SIGTERM: a closed terminal or dropped SSH link (SIGHUP) and Ctrl-\ (SIGQUIT) end the run too.
TERMINATION_SIGNALS = (signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)


class Terminated(Exception):
    """SIGTERM, SIGHUP or SIGQUIT arrived; raised inside the loop so ``finally`` stops the wheels."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        self.signal_name = signal.Signals(signum).name
        super().__init__(f"terminated by {self.signal_name}")


@contextlib.contextmanager
def raise_on_termination() -> Iterator[None]:
    """Turn the :data:`TERMINATION_SIGNALS` into :class:`Terminated` in the main thread for the duration."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise Terminated(signum)

    previous = {signum: signal.signal(signum, handler) for signum in TERMINATION_SIGNALS}
    try:
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


class Command(Protocol):
    v: float
    omega: float


class Estimate(Protocol):
    pose: NDArray[np.float64]
    cov: NDArray[np.float64]


class Localizer(Protocol):
    """What the loop needs from :class:`antnav.localization.localizer.Localizer`."""

    phase: Any  # a str Enum
    localized: bool
    particles: NDArray[np.float64] | None
    weights: NDArray[np.float64] | None

    def step(self, odometry_delta: tuple[float, float, float], binary_measurement: bool) -> tuple[Any, Any]: ...

    def state_dict(self) -> dict[str, Any]: ...


def phase_name(phase: Any) -> str:
    return str(phase.value) if isinstance(phase, Enum) else str(phase)


class RemoteControl:
    """pause / resume / stop from ``antnav/<robot-id>/command`` (only with ``--allow-remote-control``).

    The zenoh callback only sets flags; the loop reads them at its next tick. ``stop`` wins over
    everything and cannot be undone by a later ``resume``.
    """

    COMMANDS = ("pause", "resume", "stop")

    def __init__(self) -> None:
        self.paused = False
        self.stop_requested = False
        self.rejected = 0

    def handle(self, message: Any) -> None:
        name = message.get("command") if isinstance(message, dict) else message
        if name == "stop":
            self.stop_requested = True
        elif name == "pause":
            self.paused = True
        elif name == "resume":
            self.paused = False
        else:
            self.rejected += 1


class Distribution:
    """Quantiles of a stream of non-negative numbers in bounded memory: a DDSketch (values within 1 %,
    at most :data:`SKETCH_BINS` bins whatever the run's length) and the exact maximum."""

    def __init__(self) -> None:
        self._sketch = LogCollapsingLowestDenseDDSketch(relative_accuracy=SKETCH_ACCURACY, bin_limit=SKETCH_BINS)
        self.count = 0
        self.max = -math.inf

    def add(self, value: float) -> None:
        self._sketch.add(max(value, 0.0))
        self.count += 1
        self.max = max(self.max, value)

    def quantile(self, q: float) -> float | None:
        """The ``q`` quantile (0..1; 1 is the exact maximum); None when empty."""
        if not self.count:
            return None
        return self.max if q >= 1.0 else min(float(self._sketch.get_quantile_value(q)), self.max)


class LoopStats:
    """Timing of the loop on its wall clock, streamed: counters, first and last tick, and distributions.

    Memory stays the same for a run of any length (``--until forever``): nothing is kept per tick.
    Jitter is the lateness of a tick: |wall interval since the previous tick - robot interval scaled to
    wall|, where the scale is the robot's streaming pace over the previous :data:`PACE_WINDOW` ticks (the
    mock's speed-up, 1 for a real robot; ticks before the window is full are not counted). Scaling removes
    both the mock's speed-up and the 15 ms frame grid of the Create 2 (ticks close on frames 45 or 60 ms
    apart). What remains comes from the loop itself (``latency``) and from the stream (``stream_jitter``,
    the same measure on the arrival times of the samples that closed the ticks: the robot's side, serial
    link and a mock competing for the CPU, which the loop cannot make better).
    """

    def __init__(self) -> None:
        self.ticks = 0
        self.overruns = 0  # ticks whose work took longer than a tick period of the stream
        self.missed_ticks = 0  # grid points skipped because no sample fell into them (stream gaps)
        self.stalls = 0  # times the stream went quiet and the wheels were stopped
        self.compute = Distribution()  # closing sample -> command sent
        self.busy = Distribution()  # the whole tick, publishing and recording included
        self.latency = Distribution()  # closing sample received -> tick started (lag)
        self.jitter = Distribution()
        self.stream_jitter = Distribution()
        self._first: tuple[float, float] | None = None  # (robot, wall) of the first tick
        self._last: tuple[float, float, float] | None = None  # (robot, wall, sample wall) of the last tick

    def add_tick(
        self,
        robot_time: float,
        started: float,
        sample_wall: float,
        compute: float,
        busy: float,
        wall_per_robot: float | None,
    ) -> None:
        """One tick's numbers; ``wall_per_robot`` is the streaming pace (None while it is not known yet)."""
        self.ticks += 1
        self.compute.add(compute)
        self.busy.add(busy)
        self.latency.add(started - sample_wall)
        if self._first is None:
            self._first = (robot_time, started)
        elif wall_per_robot is not None and self._last is not None:
            last_robot, last_wall, last_sample_wall = self._last
            expected = wall_per_robot * (robot_time - last_robot)
            self.jitter.add(abs(started - last_wall - expected))
            self.stream_jitter.add(abs(sample_wall - last_sample_wall - expected))
        self._last = (robot_time, started, sample_wall)

    def summary(self) -> dict[str, Any]:
        """Numbers for reports: milliseconds, percentiles over the run."""

        def ms(distribution: Distribution, q: float) -> float | None:
            value = distribution.quantile(q)
            return round(value * 1e3, 3) if value is not None else None

        realtime_factor = None
        if self._first is not None and self._last is not None and self._last[1] > self._first[1]:
            realtime_factor = round((self._last[0] - self._first[0]) / (self._last[1] - self._first[1]), 3)
        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "missed_ticks": self.missed_ticks,
            "stalls": self.stalls,
            "jitter_ms_p50": ms(self.jitter, 0.5),
            "jitter_ms_p99": ms(self.jitter, 0.99),
            "jitter_ms_max": ms(self.jitter, 1.0),
            "stream_jitter_ms_p99": ms(self.stream_jitter, 0.99),
            "compute_ms_p50": ms(self.compute, 0.5),
            "compute_ms_p99": ms(self.compute, 0.99),
            "busy_ms_p50": ms(self.busy, 0.5),
            "busy_ms_p99": ms(self.busy, 0.99),
            "busy_ms_max": ms(self.busy, 1.0),
            "latency_ms_p50": ms(self.latency, 0.5),
            "latency_ms_p99": ms(self.latency, 0.99),
            "realtime_factor": realtime_factor,
        }


@dataclass(frozen=True)
class LoopResult:
    """How a run ended: ``reason`` is ``localized``, ``timeout`` or ``stopped`` (remote stop)."""

    reason: str
    last: TickRecord | None
    stats: LoopStats
    #: Robot time (s) of the run's first sample: the stream may have run for a while before the loop began.
    started: float | None = None

    @property
    def run_time(self) -> float:
        """Robot seconds from the first sample to the last tick (what --timeout limits)."""
        return self.last.robot_time - self.started if self.last is not None and self.started is not None else 0.0

    @property
    def localized(self) -> bool:
        return self.last is not None and self.last.localized


@dataclass
class LoopConfig:
    robot_id: str = "robot"
    #: ``localized``: end once the localizer says so; ``forever``: run until timeout, stop or Ctrl-C; ``done``:
    #: end once the session says it is done (``done``: a map recording whose lap has closed).
    until: str = "localized"
    #: Robot seconds after the first sample at which the run ends (None: no limit).
    timeout: float | None = None
    #: Robot seconds without a sample after which the wheels are stopped while waiting (4 ticks).
    stall_after: float = 0.2
    #: Wall seconds without a sample after which the stream counts as lost (RobotTimeout).
    lost_timeout: float = 2.0
    particle_period: float = PARTICLE_PERIOD


class Loop:
    """Runs one localization session on a robot; see the module docstring for the guarantees."""

    def __init__(
        self,
        robot: Robot,
        localizer: Localizer,
        boundary: BoundaryMap | None,
        config: LoopConfig | None = None,
        *,
        bus: Bus | None = None,
        recorder: Recorder | None = None,
        live: LiveServer | None = None,
        remote: RemoteControl | None = None,
        truth: Callable[[float], tuple[float, Any]] | None = None,
        on_tick: Callable[[TickRecord], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """``truth(wall_time)``, from a mock only: its (robot time, true pose) when the tick's sample, received
        at ``wall_time``, was sent (LookupError while it has none yet); published and recorded at 5 Hz next
        to the estimate of that sample."""
        self.robot = robot
        self.localizer = localizer
        self.boundary = boundary
        self.config = config or LoopConfig()
        self.bus = bus
        self.recorder = recorder
        self.live = live
        self.remote = remote
        self.truth = truth
        self.on_tick = on_tick
        self.clock = clock
        self.stats = LoopStats()
        self._odom_pose = np.zeros(3)
        self._counts: tuple[int, int] | None = None
        self._first: RobotSample | None = None
        #: (robot time, wall time) of recent tick samples: the pace the robot streams at right now.
        self._pace: deque[tuple[float, float]] = deque(maxlen=PACE_WINDOW)
        self._next_index = 0
        self._last_extras = -math.inf
        self._phase = ""
        self._command = (0.0, 0.0)
        self._last: TickRecord | None = None
        self._tick = 0
        self._presence: list[Any] = []  # map queryable, liveliness token, command subscriber
        self._pending: list[RobotSample] = []  # samples since the last tick, recorded with it

    # -- the run ----------------------------------------------------------------------------------
    def run(self) -> LoopResult:
        """Drive until the end condition; the wheels are stopped on every way out."""
        reason = "error"
        try:
            self._announce()
            while True:
                sample = self._next_tick_sample()
                reason = self._check_end(sample)
                if reason:
                    break
                record = self._tick_once(sample)
                if self.config.until == "localized" and record.localized:
                    reason = "localized"
                    break
                if self.config.until == "done" and getattr(self.localizer, "done", False):
                    reason = "done"
                    break
            started = self._first.robot_time if self._first is not None else None
            return LoopResult(reason, self._last, self.stats, started)
        except BaseException as exc:
            reason = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            try:
                self.robot.stop()
            finally:
                self._finish(reason)

    def _announce(self) -> None:
        if self.bus is not None:
            if self.boundary is not None:
                geojson = self.boundary.to_geojson()
                self._presence.append(self.bus.declare_queryable("map", lambda: geojson))
            self._presence.append(self.bus.liveliness_token())
            if self.remote is not None:
                self._presence.append(self.bus.declare_subscriber("command", self.remote.handle))
        where = f" on map {self.boundary.name!r}" if self.boundary is not None else " (no map: recording one)"
        self._log(foxglove.LogLevel.Info, f"loop started{where}", 0.0)

    def _finish(self, reason: str) -> None:
        for entity in self._presence:  # the liveliness token means "a loop runs": withdraw it now
            with contextlib.suppress(Exception):
                entity.undeclare()
        self._presence.clear()
        robot_time = self._last.robot_time if self._last is not None else 0.0
        normal = reason in ("localized", "done", "timeout", "stopped")
        level = foxglove.LogLevel.Info if normal else foxglove.LogLevel.Error
        with contextlib.suppress(Exception):  # the wheels are already stopped; the log is best effort now
            if self.recorder is not None:
                self.recorder.samples(self._pending)
                self.recorder.localizer_state(robot_time, phase_name(self.localizer.phase), self.localizer.state_dict())
            self._log(level, f"loop ended: {reason}; wheels stopped", robot_time)

    def _check_end(self, sample: RobotSample) -> str:
        """End conditions checked on every tick, overrun or not, before any new command goes out."""
        if self.remote is not None and self.remote.stop_requested:
            return "stopped"
        timeout = self.config.timeout
        if timeout is not None and self._first is not None and sample.robot_time - self._first.robot_time >= timeout:
            return "timeout"
        return ""

    # -- samples and the tick grid ----------------------------------------------------------------------
    def _wait_sample(self) -> RobotSample:
        """The next sample; a quiet stream stops the wheels at once and ends the run when lost."""
        stall_wall = max(MIN_STALL_WALL, self.config.stall_after * self._wall_per_robot_second())
        started = self.clock()
        try:
            return self.robot.next_sample(stall_wall)
        except RobotTimeout:
            pass
        self.robot.stop()
        self.stats.stalls += 1
        self._command = (0.0, 0.0)
        self._log(foxglove.LogLevel.Warning, f"no sensor data for {stall_wall * 1e3:.0f} ms: wheels stopped")
        deadline = started + self.config.lost_timeout
        while True:  # the driver may report the same silence too: it is lost only when the deadline passes
            try:
                sample = self.robot.next_sample(max(deadline - self.clock(), 0.0))
                break
            except RobotTimeout:
                if self.clock() >= deadline:
                    raise
                time.sleep(MIN_STALL_WALL)  # a backend that reports at once must not make this a busy loop
        self._log(foxglove.LogLevel.Info, "sensor stream back")
        return sample

    def _next_tick_sample(self) -> RobotSample:
        """Consume samples until one reaches the next 50 ms grid point of robot time."""
        while True:
            sample = self._wait_sample()
            self._pending.append(sample)
            if self._first is None:  # the first sample sets the encoder reference and the grid origin
                self._first = sample
                self._counts = (sample.left_counts, sample.right_counts)
                self._next_index = math.floor(sample.robot_time / TICK_PERIOD + GRID_EPSILON) + 1
                continue
            if sample.robot_time >= self._next_index * TICK_PERIOD - GRID_EPSILON:
                reached = math.floor(sample.robot_time / TICK_PERIOD + GRID_EPSILON)
                self.stats.missed_ticks += max(0, reached - self._next_index)
                self._next_index = reached + 1
                return sample

    def _wall_per_robot_second(self) -> float:
        """Wall seconds per robot second over the last ticks (1/speed of a mock); 1.0 until known."""
        if len(self._pace) < 2 or self._pace[-1][0] - self._pace[0][0] < TICK_PERIOD:
            return 1.0
        (r0, w0), (r1, w1) = self._pace[0], self._pace[-1]
        return (w1 - w0) / (r1 - r0)

    # -- one tick -------------------------------------------------------------------------------------
    def _tick_once(self, sample: RobotSample) -> TickRecord:
        started = self.clock()
        if self.remote is not None and self.remote.paused:
            # No step and no odometry update: the encoder counts since the pause go into the next step.
            self.robot.stop()
            self._command = (0.0, 0.0)
            delta, estimate = (0.0, 0.0, 0.0), None
            phase = "paused"
        else:
            delta = self._odometry_increment(sample)
            command, estimate = self.localizer.step(delta, bool(sample.floor))
            self._command = (float(command.v), float(command.omega))
            self.robot.drive(*self._command)
            phase = phase_name(self.localizer.phase)
        compute = self.clock() - started
        record = self._record(sample, delta, phase, estimate, compute)
        self._pace.append((sample.robot_time, sample.wall_time))
        period = TICK_PERIOD * self._wall_per_robot_second()
        self._publish(record, extras_allowed=self.clock() - started < 0.5 * period)
        busy = self.clock() - started
        pace = self._wall_per_robot_second() if len(self._pace) == PACE_WINDOW else None
        self.stats.add_tick(sample.robot_time, started, sample.wall_time, compute, busy, pace)
        self.stats.overruns += busy > period
        return record

    def _odometry_increment(self, sample: RobotSample) -> tuple[float, float, float]:
        """(dx, dy, dtheta) since the previous step, in the odometry frame of the previous step."""
        assert self._counts is not None
        d_left = encoder_delta(self._counts[0], sample.left_counts)
        d_right = encoder_delta(self._counts[1], sample.right_counts)
        self._counts = (sample.left_counts, sample.right_counts)
        delta = wheel_increment(d_left, d_right)
        self._odom_pose = compose(self._odom_pose, delta)
        return delta

    def _record(
        self, sample: RobotSample, delta: tuple[float, float, float], phase: str, estimate: Any, compute: float
    ) -> TickRecord:
        paused = phase == "paused"
        if estimate is not None:
            pose = (float(estimate.pose[0]), float(estimate.pose[1]), float(estimate.pose[2]))
            cov = tuple(tuple(float(v) for v in row) for row in np.asarray(estimate.cov))
        elif paused and self._last is not None:
            pose, cov = self._last.pose, self._last.cov
        else:
            pose = cov = None
        record = TickRecord(
            tick=self._tick,
            robot_time=sample.robot_time,
            wall_time=sample.wall_time,
            odometry_delta=delta,
            floor=bool(sample.floor),
            odom_pose=(float(self._odom_pose[0]), float(self._odom_pose[1]), float(self._odom_pose[2])),
            command=self._command,
            phase=phase,
            localized=bool(self.localizer.localized),
            pose=pose,
            cov=cov,
            frames_good=sample.frames_good,
            frames_bad=sample.frames_bad,
            compute_time=compute,
            overruns=self.stats.overruns,
            recorder_dropped=self.recorder.dropped if self.recorder is not None else 0,
            odometry_calibration=odometry_calibration_of(self.localizer),
        )
        if not paused:  # tick numbers count localizer steps: the index replay uses
            self._tick += 1
        self._last = record
        return record

    # -- the outside world ------------------------------------------------------------------------------
    def _publish(self, record: TickRecord, extras_allowed: bool) -> None:
        paused = record.phase == "paused"
        if self.recorder is not None:
            self.recorder.samples(self._pending)
            if not paused:
                self.recorder.tick(record)
        self._pending = []
        if self.bus is not None:
            self.bus.publish("state", record.state_message(self.config.robot_id))
        if self.live is not None:
            self.live.tick(record.robot_time, record.pose, lambda: record.state_message(self.config.robot_id))
        if record.phase != self._phase:
            self._phase = record.phase
            self._log(foxglove.LogLevel.Info, f"phase {record.phase}", record.robot_time)
            if self.recorder is not None and not paused:
                self.recorder.localizer_state(record.robot_time, record.phase, self.localizer.state_dict())
        due = record.robot_time - self._last_extras >= self.config.particle_period - GRID_EPSILON
        if due and extras_allowed:  # deferred to a later tick when this one is already late
            self._last_extras = record.robot_time
            self._publish_extras(record)
        if self.on_tick is not None:
            self.on_tick(record)

    def _publish_extras(self, record: TickRecord) -> None:
        """The 5 Hz extras: particles and, from a mock, the ground truth."""
        particles = getattr(self.localizer, "particles", None)
        if particles is not None:
            weights = getattr(self.localizer, "weights", None)
            if self.recorder is not None:
                self.recorder.particles(record.robot_time, particles, weights)
            if self.bus is not None and self.bus.has_subscribers("particles"):
                self.bus.publish("particles", particles_message(record.robot_time, particles, weights))
            if self.live is not None:
                self.live.particles(record.robot_time, particles)
        if self.truth is not None:
            try:
                truth_time, truth_pose = self.truth(record.wall_time)
            except LookupError:  # the mock has not reported a pose yet
                return
            if self.recorder is not None:
                self.recorder.truth(record.robot_time, truth_pose)
            if self.live is not None:
                self.live.truth(record.robot_time, truth_pose)
            if self.bus is not None:
                self.bus.publish("truth", {"robot_time": truth_time, "pose": pose_dict(truth_pose)})

    def _log(self, level: foxglove.LogLevel, message: str, robot_time: float | None = None) -> None:
        t = robot_time if robot_time is not None else (self._last.robot_time if self._last else 0.0)
        if self.recorder is not None:
            self.recorder.log(t, level, message)
        if self.live is not None:
            self.live.log(t, level, message)
