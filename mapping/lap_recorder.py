"""Recording a map by driving: the wall follower's lap of the boundary, traced by odometry, until it closes.

A :class:`LapRecorder` is stepped like the localizer (:class:`antnav.hil.loop.Loop` drives either one): an
odometry increment and the binary reading in, a velocity command out. It never sees a map.

* The wall follower is the localizer's (:mod:`antnav.localization.wall_follower`, its configuration from
  the same ``LocalizerConfig``), given the odometry pose so that it heads back to the field when lost.
* The trace is the sensor point in the odometry frame every ``TRACE_SPACING`` metres while the follower
  follows the boundary, from ``dominant_points.start_delay`` seconds after each contact (right after a
  contact the robot is still turning onto the boundary). The follower declares the boundary lost only after
  ``lost_timeout`` seconds of evidence averaged over ``lost_window``: the trace of those seconds is dropped.
  The next contact continues the trace, and the straight line across the gap stands for the stretch of
  boundary that was not followed.
* Every ``CHECK_INTERVAL`` metres of new trace the loop-closure test (:mod:`antnav.mapping.loop_closure`)
  runs on the trace. Once the trace repeats its beginning, the recorder stops the robot, takes the drift out
  of the first lap and simplifies it to a polygon (:mod:`antnav.mapping.polygon`): the map, in the odometry
  frame the robot started in.

An odometry calibration from a settings file (``[odometry]``, written by ``antnav run --save-calibration``)
corrects every increment first, as the localizer does. The increments are kept: once the trace repeats itself,
the closure tells the robot's turn scale and drift (:mod:`antnav.mapping.lap_calibration`), and the trace is
integrated again with them before the lap is closed. A closure is taken only if that calibration is one a
Create 2 can have and the trace outside the lap lies on the lap: a lap of the wrong
length (three corners of a field of right angles, bent round by the drift) leaves the rest of the field
off it. The calibration learned is part of the result (``antnav map record`` can save it as ``[odometry]``).

Pure code: no clocks (time advances one ``config.period`` per step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from antnav.localization.boundary_map import BoundaryMap, MapError
from antnav.localization.config import LocalizerConfig
from antnav.localization.geometry import compose
from antnav.localization.odometry_calibration import OdometryCalibration, drift_to_ratio
from antnav.localization.wall_follower import STOP, Command, Mode, WallFollower
from antnav.mapping.lap_calibration import CalibrationFitConfig, LapCalibration, calibrated_lap
from antnav.mapping.loop_closure import ClosedLap, Closure, LoopClosureConfig, find_closures
from antnav.mapping.polygon import PolygonConfig, recorded_map

#: Spacing (m) of the stored sensor trace (the localizer's).
TRACE_SPACING = 0.05
#: The loop-closure test runs after every this many metres of new trace.
CHECK_INTERVAL = 0.5


class Phase(StrEnum):
    SEARCH_BOUNDARY = "search_boundary"
    FOLLOW = "follow_boundary"
    LOST = "lost_boundary"
    CLOSED = "closed"


class RecordingError(RuntimeError):
    """The lap that closed is not the field's boundary (one line naming what happened and what to do)."""


@dataclass(frozen=True)
class MapRecording:
    """What a closed lap gave: the map and the numbers behind it."""

    map: BoundaryMap
    lap: ClosedLap
    closure: Closure
    #: Robot seconds from the first step to the closure.
    time: float
    #: How often the wall follower lost the boundary on the way.
    losses: int
    #: The odometry calibration the closure implied (on top of the configured one: the robot's whole
    #: calibration), as ``[odometry]`` takes it.
    wheel_base_scale: float = 1.0
    wheel_ratio: float = 1.0

    def summary(self) -> dict[str, Any]:
        """The fields of `antnav map record --json` (SI units)."""
        return {
            "vertices": len(self.map.vertices),
            "circumference_m": self.map.circumference,
            "area_m2": self.map.area,
            "closure_error_m": self.lap.position_error,
            "closure_heading_error_rad": self.lap.heading_error,
            "lap_length_m": self.closure.lap_length,
            "traced_m": self.closure.end_arc,
            "lap_time_s": self.time,
            "boundary_losses": self.losses,
            "odometry_calibration": {"wheel_base_scale": self.wheel_base_scale, "wheel_ratio": self.wheel_ratio},
            "frame": "the robot's start odometry frame (x forward, y left of its start pose)",
        }


class LapRecorder:
    """Call :meth:`step` once per control period; ``done`` once the lap has closed (then ``result()``)."""

    #: Nothing to show the loop's particle channels (the Loop asks; the localizer has some).
    particles: NDArray[np.float64] | None = None
    weights: NDArray[np.float64] | None = None
    #: The loop reports "localized" in its records; a recording never is.
    localized = False

    def __init__(
        self,
        config: LocalizerConfig,
        sensor_offset: tuple[float, float],
        closure: LoopClosureConfig | None = None,
        polygon: PolygonConfig | None = None,
        name: str = "recorded",
        calibration_fit: CalibrationFitConfig | None = None,
    ) -> None:
        self.config = config
        self.sensor_offset = (float(sensor_offset[0]), float(sensor_offset[1]))
        self.closure_config = closure or LoopClosureConfig()
        self.polygon_config = polygon or PolygonConfig()
        self.calibration_fit = calibration_fit or CalibrationFitConfig()
        self.name = name
        self.period = config.period
        self.wall_follower = WallFollower(config.wall_follower, config.period)
        # A saved calibration corrects the increments; there is no map to learn a new one from.
        self.calibration = OdometryCalibration(replace(config.odometry, learn=False), config.dominant_points)
        self.phase = Phase.SEARCH_BOUNDARY
        self.time = 0.0
        self.steps = 0
        self.command = STOP
        self.measurement = True
        self._odom = np.zeros(3)
        #: Every (corrected) odometry increment so far, (steps, 3): the trace is integrated again from them.
        self._increments = np.zeros((1024, 3))
        self._times: list[float] = []
        #: Per trace point: how many increments had been integrated when it was taken.
        self._steps: list[int] = []
        self._points: list[tuple[float, float]] = []
        #: Per point: True when the segment that ends there crosses a gap (the boundary was lost before it).
        self._bridged: list[bool] = []
        self._gap = False
        self._arc = 0.0
        self._checked_at = 0.0
        self._episode = 0
        self._contact_time = 0.0
        self._losses = 0
        self.closure: Closure | None = None
        self._result: MapRecording | None = None
        self._error: RecordingError | None = None

    # -- the one entry point --------------------------------------------------------------------------
    def step(self, odometry_delta: Any, binary_measurement: bool) -> tuple[Command, None]:
        """Advance one period: odometry increment (dx, dy, dtheta) in the previous odometry frame and the
        binary reading (True: sensor over the field). Returns the velocity command (no pose estimate)."""
        increment = self.calibration.correct(*(float(v) for v in odometry_delta))
        self._odom = compose(self._odom, increment)
        if self.steps == len(self._increments):
            self._increments = np.concatenate([self._increments, np.zeros_like(self._increments)])
        self._increments[self.steps] = increment
        self.time += self.period
        self.steps += 1
        self.measurement = inside = bool(binary_measurement)
        if self.done:
            self.command = STOP
            return self.command, None
        wf = self.wall_follower
        self.command = wf.step(inside, self._odom)
        if wf.losses != self._losses:
            self._losses = wf.losses
            self._drop_since(self.time - wf.config.lost_timeout - wf.config.lost_window)
        if wf.episode != self._episode:
            self._episode = wf.episode
            self._contact_time = self.time
        if wf.mode == Mode.FOLLOW:
            self.phase = Phase.FOLLOW
            if self.time - self._contact_time >= self.config.dominant_points.start_delay - 1e-9:
                self._trace()
        else:
            self.phase = Phase.SEARCH_BOUNDARY if self._episode == 0 else Phase.LOST
        if self.done:
            self.command = STOP
        return self.command, None

    # -- public state ---------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        """True once the lap has closed (a map, or a lap round something that is not the field)."""
        return self.phase == Phase.CLOSED

    @property
    def odometry_pose(self) -> NDArray[np.float64]:
        return self._odom.copy()

    @property
    def trace(self) -> NDArray[np.float64]:
        """The traced sensor points so far (odometry frame), oldest first, (M, 2)."""
        return np.array(self._points, dtype=float).reshape(-1, 2)

    @property
    def losses(self) -> int:
        return self._losses

    @property
    def traced(self) -> float:
        """Metres of boundary traced so far (gaps bridged)."""
        return self._arc

    def result(self) -> MapRecording:
        """The map of the closed lap; :class:`RecordingError` when the lap was not the field's boundary, and
        RuntimeError before the lap has closed."""
        if self._error is not None:
            raise self._error
        if self._result is None:
            raise RuntimeError("the lap has not closed yet")
        return self._result

    def state_dict(self) -> dict[str, Any]:
        """A JSON-able summary for the log and the live stream."""
        closure = self.closure
        return {
            "time": self.time,
            "phase": self.phase.value,
            "odom": {"x": float(self._odom[0]), "y": float(self._odom[1]), "theta": float(self._odom[2])},
            "command": {"v": self.command.v, "omega": self.command.omega},
            "measurement": self.measurement,
            "wall_follower": {"mode": self.wall_follower.mode.name.lower(), "mean": self.wall_follower.mean},
            "traced_m": self._arc,
            "boundary_losses": self._losses,
            "closure": None
            if closure is None
            else {"lap_length": closure.lap_length, "winding": closure.winding, "cost_rate": closure.cost_rate},
        }

    # -- the trace ------------------------------------------------------------------------------------
    def _trace(self) -> None:
        x, y, th = self._odom
        ox, oy = self.sensor_offset
        c, s = math.cos(th), math.sin(th)
        point = (float(x + c * ox - s * oy), float(y + s * ox + c * oy))
        if self._points:
            step = math.dist(point, self._points[-1])
            if step < TRACE_SPACING:
                return
            self._arc += step
        self._points.append(point)
        self._times.append(self.time)
        self._steps.append(self.steps)
        self._bridged.append(self._gap and len(self._points) > 1)
        self._gap = False
        if self._arc - self._checked_at >= CHECK_INTERVAL:
            self._checked_at = self._arc
            self._check_closure()

    def _drop_since(self, time: float) -> None:
        """Forget the trace after ``time`` (the boundary was already lost then)."""
        keep = int(np.searchsorted(self._times, time, side="right"))
        del self._times[keep:], self._points[keep:], self._bridged[keep:], self._steps[keep:]
        self._gap = True
        points = self.trace
        self._arc = float(np.hypot(*np.diff(points, axis=0).T).sum()) if len(points) > 1 else 0.0
        self._checked_at = min(self._checked_at, self._arc)

    def _check_closure(self) -> None:
        points = self.trace
        for closure in find_closures(points, self.closure_config, np.array(self._bridged[1:], dtype=bool)):
            if closure.winding < 0:
                self._close(closure)
                self._error = RecordingError(
                    f"the robot went round something inside the field (clockwise, {closure.lap_length:.1f} m: a "
                    "flower bed, a tree), not round the field's edge; start it facing the outer boundary, nearer to it"
                )
                return
            increments = self._increments[: self.steps]
            steps = np.array(self._steps, dtype=np.intp)
            closed = calibrated_lap(
                points, closure, increments, steps, self.sensor_offset, self.closure_config, self.calibration_fit
            )
            if closed is None:
                continue
            lap, calibration = closed
            self._close(closure)
            try:
                boundary = recorded_map(lap.points, self.polygon_config, self.name)
            except MapError as exc:
                self._error = RecordingError(f"the closed lap is no field: {exc}")
                return
            total = LapCalibration(self.calibration.turn_scale, self.calibration.drift).then(calibration)
            self._result = MapRecording(
                boundary,
                lap,
                closure,
                self.time,
                self._losses,
                wheel_base_scale=total.turn_scale,
                wheel_ratio=drift_to_ratio(total.drift, self.config.odometry.wheel_base),
            )
            return

    def _close(self, closure: Closure) -> None:
        self.closure = closure
        self.phase = Phase.CLOSED
