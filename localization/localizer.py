"""The localizer: one object that turns odometry increments and binary readings into commands and a pose.

Phases (the ant's strategy, paper section 2):

* ``search_boundary``: drive straight until the sensor meets the boundary (wall follower mode 0);
* ``follow_match``: follow the boundary, build dominant points (DPs) from odometry, compare their shape
  with the map at each new DP (land navigation);
* ``systematic_search``: a particle filter seeded around the land-navigation estimate refines it while
  the robot keeps following the boundary;
* ``localized``: converged; the filter keeps tracking. With work enabled the robot then leaves the
  boundary (``work``) and comes back (``return_to_boundary``) when the uncertainty has grown too much;
  all three count as localized.

A filter that stops predicting the readings (``agreement``; ``evidence``, against the bare reading rate),
whose estimate leaves the field, or whose search spreads or takes too long is *diverged*: the localizer
drops it and goes back to land navigation instead of staying confidently wrong. The ``global-mcl``
baseline skips land navigation: its filter starts uniform over the whole map and runs from the first step.

A tape boundary (``config.tape_width`` > 0, localization.marking): the readings say "floor" or "tape". The
filter weighs them as they are (tape iff the sensor point is within width/2 of a ring); the wall follower
gets them through :class:`~antnav.localization.tape_side.TapeSides`, which turns floor beyond the tape into
"outside", so that it follows the tape's inner edge. That edge lies width/2 inside the map's rings: the
path land navigation matches is traced at a point width/2 to the right of the sensor (towards the ring the
robot keeps on its right), so that it lies on the rings again and the rigid fit is not biased inwards. On
tape the follower runs slower (``TAPE_SPEED``, ``TAPE_SEARCH_SPEED``), and a place match is used only if the
path does not fit the map as well read backwards (the tape's outer edge followed clockwise). A crossing the
side memory finds by turning does not start the path over when the follower homes back to where the sensor
left the field (``_snapshot``), and a search longer than the field is wide recovers beyond the tape.

Pure code: no clocks (time advances one ``config.period`` per step), randomness from the Generator given.
"""

from __future__ import annotations

import cmath
import copy
import math
from collections import deque
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.config import LocalizerConfig, Method, make_config
from antnav.localization.dominant_points import DominantPoints
from antnav.localization.geometry import body_point, compose, relative, sensor_points, wrap_angle
from antnav.localization.hypothesis_evidence import HypothesisEvidence
from antnav.localization.land_navigation import LandNavigator, Match, MatchStatus
from antnav.localization.odometry_calibration import OdometryCalibration, turning_content
from antnav.localization.particle_filter import ParticleFilter
from antnav.localization.place_matcher import Place, PlaceMatch, PlaceMatcher, newest_part, path_length
from antnav.localization.tape_side import CORNER_STRETCH, TapeSideConfig, TapeSides, least_turning
from antnav.localization.turning import Priors
from antnav.localization.wall_follower import Command, Mode, WallFollower
from antnav.localization.work import RandomWaypoints, boundary_approach

__all__ = ["LOCALIZED_PHASES", "Command", "Estimate", "Event", "Localizer", "Phase"]

#: On tape the follower runs at this fraction of its speed: the slower sensor turns back on the tape before
#: it is through more often (paper-map-1, 12 runs: 104 crossings instead of 195, 11 localized instead of 6).
TAPE_SPEED = 2.0 / 3.0
#: ... and searches at this fraction of that: through 5 cm of tape the sensor then reads it about 10 times
#: instead of 3, so a crossing is told from two flipped readings even when a reading errs.
TAPE_SEARCH_SPEED = 0.5
#: Spacing (m) of the stored odometry sensor trace used by the rigid fit.
TRACE_SPACING = 0.05
#: On tape, a path kept from before a crossing is taken up again only if the new contact lies this close
#: (m, by odometry) to where the sensor left the field: homing brings the robot back there within
#: HOME_REACHED, a recovery that ended elsewhere (the spiral) met another stretch of boundary.
REJOIN_DISTANCE = 0.5


@dataclass(frozen=True)
class _PathSnapshot:
    """The traced path as it was when the sensor went onto the tape from the field (a tape boundary)."""

    episode: int
    dominant_points: DominantPoints
    raw_path: DominantPoints
    #: The trace's newest arc (m) then, and its newest point (the sensor, odom frame).
    arc: float
    point: tuple[float, float]


def _log_evidence(navigator: PlaceMatcher, points: NDArray[np.float64]) -> float:
    """Log of the path's evidence summed over every cell of every ring (uniform prior over places)."""
    fits, _ = navigator.posterior(points)
    top = max(float(f.log_evidence.max()) for f in fits)
    return top + math.log(sum(float(np.exp(f.log_evidence - top).sum()) for f in fits))


def path_length_after(trace: NDArray[np.float64], path: NDArray[np.float64]) -> float:
    """How far the sensor has come since the path's newest point (0 when the path ends at the trace's end)."""
    return float(np.hypot(*(trace[-1] - path[-1]))) if len(trace) and len(path) else 0.0


#: Check whether the estimate left the field every this many steps (a shapely call; 0.5 s at 20 Hz).
OUTSIDE_CHECK_STEPS = 10


class Phase(StrEnum):
    SEARCH_BOUNDARY = "search_boundary"
    FOLLOW_MATCH = "follow_match"
    SYSTEMATIC_SEARCH = "systematic_search"
    LOCALIZED = "localized"
    WORK = "work"
    RETURN_TO_BOUNDARY = "return_to_boundary"


LOCALIZED_PHASES = frozenset({Phase.LOCALIZED, Phase.WORK, Phase.RETURN_TO_BOUNDARY})


@dataclass(frozen=True)
class Estimate:
    """Pose (x, y, theta) in the map frame and its 3x3 covariance (m^2, m rad, rad^2)."""

    pose: NDArray[np.float64]
    cov: NDArray[np.float64]


@dataclass(frozen=True)
class Event:
    """A milestone of the run (for benches, logs and the status line)."""

    time: float
    kind: str  # contact, first_estimate, seeded, localized, diverged, ambiguous, leave, work, return
    pose: tuple[float, float, float] | None = None
    detail: str = ""


class Localizer:
    """Call :meth:`step` once per control period with the odometry increment and the binary reading."""

    def __init__(
        self,
        boundary: BoundaryMap,
        config: LocalizerConfig | None,
        rng: np.random.Generator,
        sensor_offset: tuple[float, float] = (0.3, 0.0),
    ) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError("Localizer needs a numpy Generator (np.random.default_rng(seed)) for determinism")
        self.boundary = boundary
        self.config = config if config is not None else make_config(map_name=boundary.name)
        self.sensor_offset = (float(sensor_offset[0]), float(sensor_offset[1]))
        self._circumference = boundary.circumference
        cfg = self.config
        self.period = cfg.period
        filter_rng, work_rng = rng.spawn(2)
        follower = cfg.wall_follower
        if cfg.tape_width > 0.0:
            follower = replace(follower, v0=TAPE_SPEED * follower.v0, search_speed=TAPE_SEARCH_SPEED)
        self.wall_follower = WallFollower(follower, cfg.period)
        #: The follower's side memory on a tape boundary (None: a region boundary).
        self.tape: TapeSides | None = None
        if cfg.tape_width > 0.0:
            sides = TapeSideConfig(
                cfg.tape_width,
                corner_turning=least_turning(boundary, CORNER_STRETCH),
                least_turning=least_turning(boundary),
            )
            self.tape = TapeSides(sides, cfg.period)
        #: Where the traced boundary point sits in base_link: the sensor, or width/2 to its right on tape.
        self.trace_offset = (self.sensor_offset[0], self.sensor_offset[1] - 0.5 * cfg.tape_width)
        self.dominant_points = DominantPoints(cfg.dominant_points)
        self.global_mode = cfg.method == Method.GLOBAL_MCL
        self.navigator: LandNavigator | PlaceMatcher | None = None
        if cfg.method == Method.PAPER:
            self.navigator = LandNavigator(boundary, cfg.land_navigation, self.trace_offset)
        elif not self.global_mode:
            self.navigator = PlaceMatcher(boundary, cfg.places, self.trace_offset)
        self.filter = ParticleFilter(boundary, self.sensor_offset, cfg.particle_filter, filter_rng, cfg.tape_width)
        self.work_pattern = RandomWaypoints(boundary, cfg.work, work_rng)
        self.calibration = OdometryCalibration(cfg.odometry, cfg.dominant_points)
        self.phase = Phase.SEARCH_BOUNDARY
        self.time = 0.0
        self.steps = 0
        self._odom = [0.0, 0.0, 0.0]
        self._mean_heading: complex | None = None
        self._trace: deque[tuple[float, float, float]] = deque()  # (x, y, cumulative arc) of sensor points
        self._episode = 0
        self._contact_time = 0.0
        #: On tape: the path when the sensor last went onto the tape from the field while following, and the
        #: one to take up again at the next contact because the side memory found that visit crossed the tape.
        self._before_visit: _PathSnapshot | None = None
        self._rejoin: _PathSnapshot | None = None
        #: On tape: the robot's odometry position when the follower last started searching straight, and the
        #: farthest a search can drive inside the field (the field's widest span plus the sensor's reach).
        self._search_from: tuple[float, float] | None = None
        xmin, ymin, xmax, ymax = boundary.bounds
        self._longest_search = math.hypot(xmax - xmin, ymax - ymin) + math.hypot(*self.sensor_offset)
        #: The latest land-navigation comparison (diagnostics), None before the first.
        self.match: Match | PlaceMatch | None = None
        self._matched_at_arc = -math.inf  # trace arc of the latest place comparison
        #: True while the map's symmetry makes the answer ambiguous; ``hypotheses`` holds the candidates.
        self.ambiguous = False
        self.hypotheses: list[NDArray[np.float64]] = []
        self.events: list[Event] = []
        self.command = Command(0.0, 0.0)
        self.measurement = True
        self.filter_active = False
        self._seeded_at = 0.0
        self._seed_position_std = 0.0
        self._converged_for = 0.0
        self._last_corner = -math.inf  # time of the newest DP (the robot just passed a corner)
        self._confirmed = True  # the filter's hypothesis was confirmed by a unique land-navigation match ...
        self._confirmed_episode = 0  # ... of the path of this boundary contact (WallFollower.episode), ...
        #: ... or by the evidence the paths of several contacts gave the seed's hypotheses together.
        self._hypothesis_evidence: HypothesisEvidence | None = None
        #: The place was confirmed over several contacts' paths, which says where the robot is, not its pose.
        self._confirmed_over_contacts = False
        #: (time, land navigation's pose, odometry pose) of its last close agreement with the filter ...
        self._agreed: tuple[float, NDArray[np.float64], NDArray[np.float64]] | None = None
        self._disagreed_at = -math.inf  # ... and the last time it did not agree
        #: Trace arc (m) since which cross-checks put the robot at the filter's place but far from its pose.
        self._far_since = math.inf
        self._boundary_since = 0.0
        self.divergences = 0
        if self.global_mode:
            self.filter.seed_uniform()
            self.filter_active = True
            self._seed_position_std = self.filter.position_std

    # -- the one entry point --------------------------------------------------------------------------
    def step(self, odometry_delta: Any, binary_measurement: bool) -> tuple[Command, Estimate | None]:
        """Advance one period: odometry increment (dx, dy, dtheta) in the previous odometry frame and the
        binary reading (True: sensor over the floor, i.e. over the field for a region boundary and off the
        tape for a tape, localization.marking). Returns the velocity command and the estimate."""
        dx, dy, dtheta = self.calibration.correct(*(float(v) for v in odometry_delta))
        x, y, th = self._odom
        c, s = math.cos(th), math.sin(th)
        heading = th + dtheta
        if not -math.pi < heading <= math.pi:  # plain floats: a numpy call per step costs microseconds
            heading = float(wrap_angle(heading))
        self._odom = [x + c * dx - s * dy, y + s * dx + c * dy, heading]
        self.time += self.period
        self.steps += 1
        floor = bool(binary_measurement)
        self.measurement = floor
        if self.filter_active:
            self.filter.predict((dx, dy, dtheta))
            self.filter.update(floor)
        self.command = self._control(self._field_reading(floor))
        if self.phase not in (Phase.WORK, Phase.RETURN_TO_BOUNDARY):
            self._observe_boundary()
        if self.filter_active:
            self._supervise_filter()
        return self.command, self.estimate

    # -- public state ---------------------------------------------------------------------------------
    @property
    def localized(self) -> bool:
        return self.phase in LOCALIZED_PHASES

    @property
    def estimate(self) -> Estimate | None:
        """The filter's pose and covariance while it runs, else None."""
        if not self.filter_active:
            return None
        pose, cov = self.filter.estimate()
        return Estimate(pose, cov)

    @property
    def covariance(self) -> NDArray[np.float64] | None:
        return None if not self.filter_active else self.filter.estimate()[1]

    @property
    def particles(self) -> NDArray[np.float64] | None:
        return self.filter.particles if self.filter_active else None

    @property
    def weights(self) -> NDArray[np.float64] | None:
        return self.filter.weights if self.filter_active else None

    @property
    def odometry_calibration(self) -> dict[str, Any]:
        """The learned odometry calibration: ``wheel_base_scale``, ``wheel_ratio`` (and its update count)."""
        return self.calibration.as_dict()

    @property
    def odometry_pose(self) -> NDArray[np.float64]:
        """Pose integrated from the odometry increments (odom frame, starts at the origin)."""
        return np.array(self._odom)

    @property
    def raw_odometry_pose(self) -> NDArray[np.float64]:
        """Pose integrated from the odometry increments as they came, before the calibration corrected them
        (odom frame, heading not wrapped): what a calibration is compared with."""
        return np.array(self.calibration.raw_pose)

    @property
    def trace(self) -> NDArray[np.float64]:
        """Odometry sensor points since the current boundary contact (odom frame), oldest first, (M, 2)."""
        return np.array([(p[0], p[1]) for p in self._trace]).reshape(-1, 2)

    def first_event(self, kind: str) -> Event | None:
        return next((e for e in self.events if e.kind == kind), None)

    def state_dict(self) -> dict[str, Any]:
        """A JSON-able summary for streaming and logs (one per step is cheap enough)."""
        estimate = self.estimate
        odom = self._odom
        state: dict[str, Any] = {
            "time": self.time,
            "phase": self.phase.value,
            "localized": self.localized,
            "ambiguous": self.ambiguous,
            "method": self.config.method.value,
            "pose": None,
            "cov": None,
            "odom": {"x": odom[0], "y": odom[1], "theta": odom[2]},
            "command": {"v": self.command.v, "omega": self.command.omega},
            "measurement": self.measurement,
            "wall_follower": {"mode": self.wall_follower.mode.name.lower(), "mean": self.wall_follower.mean},
            "dominant_points": len(self.dominant_points),
            "path_length": self.dominant_points.length if len(self.dominant_points) > 1 else 0.0,
            "divergences": self.divergences,
            "odometry_calibration": self.calibration.as_dict(),
            "match": None,
            "filter": None,
        }
        if estimate is not None:
            state["pose"] = {
                "x": float(estimate.pose[0]),
                "y": float(estimate.pose[1]),
                "theta": float(estimate.pose[2]),
            }
            state["cov"] = estimate.cov.tolist()
            state["filter"] = {
                "particles": self.filter.n_particles,
                "position_std": self.filter.position_std,
                "heading_std": self.filter.heading_std,
                "agreement": self.filter.agreement,
                "evidence": self.filter.evidence,
                "ess": self.filter.ess,
            }
        match = self.match
        if isinstance(match, PlaceMatch):
            state["match"] = {
                "status": match.status.value,
                "path_length": match.path_length,
                "places": [{"ring": p.ring, "arc": p.arc, "probability": p.probability} for p in match.places],
                "twin_probability": match.twin_probability,
            }
        elif match is not None:
            state["match"] = {
                "status": match.status.value,
                "best": match.best,
                "second": match.second,
                "errors": match.errors.tolist(),
                "path_length": match.path_length,
                "candidates": list(match.candidates),
            }
        return state

    # -- control --------------------------------------------------------------------------------------
    def _field_reading(self, floor: bool) -> bool:
        """What the wall follower gets: the reading itself, or on tape the side memory's "over the field"."""
        tape = self.tape
        if tape is None:
            return floor
        x, y, th = self._odom
        was_on_tape = tape.on_tape
        reading = tape.step(floor, body_point(x, y, th, self.sensor_offset), (x, y, th), self.wall_follower.mode)
        if tape.on_tape and not was_on_tape and not tape.beyond and self.wall_follower.mode == Mode.FOLLOW:
            self._before_visit = self._snapshot()
        if tape.left_field_at is not None:
            self.wall_follower.set_last_inside(tape.left_field_at)
            tape.left_field_at = None
            self._rejoin = self._before_visit
        self._bound_search(tape)
        return reading

    def _bound_search(self, tape: TapeSides) -> None:
        """A straight search inside the field meets the tape within the field's widest span; one that drove
        farther went through the tape unnoticed (noisy readings, or the follower lost the tape beyond it
        while the side memory believed it over the field) and would drive on for ever. Then the sensor is
        beyond the tape, and the follower recovers, homing to where the sensor last met the tape."""
        wf = self.wall_follower
        if wf.mode != Mode.SEARCH or tape.beyond or tape.tape_pose is None:
            self._search_from = None
            return
        x, y, _ = self._odom
        if self._search_from is None:
            self._search_from = (x, y)
        elif math.hypot(x - self._search_from[0], y - self._search_from[1]) > self._longest_search:
            self._search_from = None
            tape.set_beyond(True)
            wf.recover(tape.tape_pose)
            self._event("search_bounded", detail="searched farther than the field is wide: beyond the tape")

    def _snapshot(self) -> _PathSnapshot | None:
        """The path so far, to take up again if the visit to the tape starting now turns out to be a crossing:
        what the follower traces beyond the tape (the outer edge the wrong way round, a turn away from it, the
        way home) is no boundary the map has, but the robot homes to where the sensor left the field, and the
        path from there on continues the one before (the same odometry frame). Without it every crossing
        started the path over (paper-map-1: a crossing every two to three minutes, a unique match wants about
        a lap)."""
        if not self._trace:
            return None
        sx, sy, arc = self._trace[-1]
        return _PathSnapshot(
            self._episode, copy.deepcopy(self.dominant_points), copy.deepcopy(self.calibration.raw_path), arc, (sx, sy)
        )

    def _control(self, inside: bool) -> Command:
        """The wall follower on the boundary, the work pattern or the way back away from it."""
        wf = self.wall_follower
        if self.phase in (Phase.WORK, Phase.RETURN_TO_BOUNDARY):
            command = wf.step(inside, self._odom)  # search mode: notices the boundary, whatever the estimate says
            if wf.mode == Mode.FOLLOW:
                self._set_phase(Phase.LOCALIZED, "boundary")
                self._boundary_since = self.time
                return command
            pose = self.filter.estimate()[0]
            if self.phase == Phase.WORK:
                return self.work_pattern.command(pose)
            return boundary_approach(self.boundary, pose, self.config.work)
        command = wf.step(inside, self._odom)
        if self.phase in (Phase.SEARCH_BOUNDARY, Phase.FOLLOW_MATCH):
            self.phase = Phase.FOLLOW_MATCH if wf.mode == Mode.FOLLOW else Phase.SEARCH_BOUNDARY
            if self.global_mode and wf.mode == Mode.FOLLOW:
                self.phase = Phase.SYSTEMATIC_SEARCH
        return command

    # -- land navigation ------------------------------------------------------------------------------
    def _observe_boundary(self) -> None:
        """While following: DPs and the sensor trace from odometry, and comparisons with the map."""
        wf = self.wall_follower
        if wf.episode != self._episode:  # a new contact: the path since a lost boundary is worthless
            rejoin, self._rejoin = self._rejoin, None
            self._contact_time = self.time
            if rejoin is not None and rejoin.episode == self._episode and self._near_trace_end(rejoin):
                self._take_up(rejoin)
                self._event("contact", detail="back where the sensor left the field: the path goes on")
            else:
                self._forget_path()
                self._event("contact")
            self._episode = wf.episode
        if wf.mode != Mode.FOLLOW or self.time - self._contact_time < self.config.dominant_points.start_delay:
            return
        sx, sy = body_point(*self._odom, self.trace_offset)
        self._record_trace(sx, sy)
        heading = complex(math.cos(self._odom[2]), math.sin(self._odom[2]))
        if self._mean_heading is None:
            self._mean_heading = heading
        else:
            keep = math.exp(-1.0 / self.config.wall_follower.K)
            self._mean_heading = keep * self._mean_heading + (1.0 - keep) * heading
        new_dp = self.dominant_points.add((sx, sy))
        if self.config.odometry.learn:
            self.calibration.observe_sensor(self.trace_offset)
        if new_dp:
            self._last_corner = self.time
            self.dominant_points.drop_oldest(self._circumference, all_excess=self.config.method != Method.PAPER)
        navigator = self.navigator
        if isinstance(navigator, LandNavigator):  # the paper: compare at each new DP
            if new_dp and self.phase == Phase.FOLLOW_MATCH:
                self._vertex_land_navigation(navigator)
            return
        if navigator is None or not self._trace:
            return
        arc = self._trace[-1][2]
        if not new_dp and arc - self._matched_at_arc < self.config.places.interval:
            return
        self._matched_at_arc = arc
        path = self.dominant_points.points
        straight = self._runs_straight(sx, sy)
        if straight:
            path = np.vstack([path, [[sx, sy]]])
        if self.phase == Phase.FOLLOW_MATCH:
            self._place_land_navigation(navigator, path)
        elif self.filter_active and self.config.search.cross_check:
            self._cross_check(navigator, path, compare_pose=straight)

    def _runs_straight(self, sx: float, sy: float) -> bool:
        """Does the robot still run straight on from the newest DP (see PlaceMatchConfig.straight_heading)?
        A chord shorter than L_min cuts nothing that matters."""
        newest = self.dominant_points.points[-1]
        chord = complex(sx - newest[0], sy - newest[1])
        if abs(chord) < self.config.dominant_points.l_min or self._mean_heading is None:
            return True
        turned = math.remainder(cmath.phase(self._mean_heading) - cmath.phase(chord), math.tau)
        return abs(turned) <= self.config.places.straight_heading

    def _forget_path(self) -> None:
        """Drop the DP chain and the trace: they no longer describe the boundary the robot is on."""
        self.dominant_points.reset()
        self._mean_heading = None
        self.calibration.forget_path()
        self._trace.clear()
        self._matched_at_arc = -math.inf
        self._far_since = math.inf
        if self._hypothesis_evidence is not None:
            self._hypothesis_evidence.new_path()

    def _near_trace_end(self, snapshot: _PathSnapshot) -> bool:
        sx, sy = body_point(*self._odom, self.trace_offset)
        return math.hypot(sx - snapshot.point[0], sy - snapshot.point[1]) <= REJOIN_DISTANCE

    def _take_up(self, snapshot: _PathSnapshot) -> None:
        """Go on with the path as it was before the visit that crossed the tape (see _snapshot)."""
        self.dominant_points = snapshot.dominant_points
        self.calibration.raw_path = snapshot.raw_path
        while self._trace and self._trace[-1][2] > snapshot.arc:
            self._trace.pop()
        self._before_visit = None  # its chain is the path now
        self._mean_heading = None  # the heading over the way beyond the tape and home says nothing of the edge
        self._matched_at_arc = -math.inf
        self._far_since = math.inf

    def _record_trace(self, sx: float, sy: float) -> None:
        if self._trace:
            px, py, arc = self._trace[-1]
            step = math.hypot(sx - px, sy - py)
            if step < TRACE_SPACING:
                return
            self._trace.append((sx, sy, arc + step))
            limit = self._circumference
            while self._trace[-1][2] - self._trace[0][2] > limit:
                self._trace.popleft()
        else:
            self._trace.append((sx, sy, 0.0))

    def _vertex_land_navigation(self, navigator: LandNavigator) -> None:
        """The paper: the newest DP on the best vertex, when the gates pass."""
        match = navigator.match(self.dominant_points.points)
        self.match = match
        if match.status not in (MatchStatus.MATCHED, MatchStatus.AMBIGUOUS):
            return
        poses = [navigator.estimate(j) for j in match.candidates]
        if match.status == MatchStatus.AMBIGUOUS:
            self._note_ambiguous(poses, f"vertices {list(match.candidates)} look the same")
            return
        self.ambiguous = False
        self.hypotheses = poses
        if self._first_estimate_pending():
            self._event("first_estimate", pose=poses[0], detail=f"vertex {match.best}")
        self._seed(poses, confirmed=True, detail=f"vertices {list(match.candidates)}")

    def _place_poses(
        self, navigator: PlaceMatcher, path: NDArray[np.float64], match: PlaceMatch
    ) -> list[NDArray[np.float64]]:
        """The robot pose at each matched place, fitted on the part of the path the match used."""
        odom = np.array(self._odom)
        used = newest_part(path, match.path_length)
        trace = newest_part(self.trace, match.path_length + path_length_after(self.trace, path))
        return [navigator.estimate(used, place, odom, trace)[0] for place in match.places]

    def _place_land_navigation(self, navigator: PlaceMatcher, path: NDArray[np.float64]) -> None:
        """antnav: seed the filter once the posterior over places is sure (or holds a few hypotheses)."""
        match = navigator.match(path)
        self.match = match
        if match.status not in (MatchStatus.MATCHED, MatchStatus.MULTIPLE, MatchStatus.AMBIGUOUS):
            return
        if self.tape is not None and self._traced_backwards(navigator, path, match):
            return
        poses = self._place_poses(navigator, path, match)
        detail = ", ".join(f"ring {p.ring} at {p.arc:.1f} m ({p.probability:.3f})" for p in match.places)
        if match.status == MatchStatus.AMBIGUOUS:
            self._note_ambiguous(poses, f"places look the same: {detail}")
            if match.places[0].ring != 0:
                # A hole that looks the same all round (an elliptic bed) never tells where the robot is, however
                # often it goes round: leave it for another boundary, which the outer one at least is.
                self.wall_follower.leave()
                self._event("leave", detail=f"ring {match.places[0].ring} looks the same all round")
            return
        self.ambiguous = False
        self.hypotheses = poses
        if self._first_estimate_pending() and match.status == MatchStatus.MATCHED:
            self._event("first_estimate", pose=poses[0], detail=detail)
        self._seed(poses, confirmed=match.status == MatchStatus.MATCHED, detail=detail, places=match.places)

    def _traced_backwards(self, navigator: PlaceMatcher, path: NDArray[np.float64], match: PlaceMatch) -> bool:
        """On tape: could the path be the rings traced backwards? A follower that misjudged a crossing follows
        the tape's outer edge the wrong way round (clockwise around the field), and such a path can fit the
        map forwards uniquely (on paper-map-1 any right turn along the outside looks like the one reflex
        corner), while read backwards it fits several places as well. Both orientations get the same prior:
        unless the forward one holds ``decide_probability`` of the evidence, the match is not used; if the
        backward one does, the sensor is beyond the tape and the side memory is told."""
        used = newest_part(path, match.path_length)
        forward = _log_evidence(navigator, used)
        backward = _log_evidence(navigator, used[::-1].copy())
        share = 1.0 / (1.0 + math.exp(min(backward - forward, 700.0)))
        decide = self.config.places.decide_probability
        if share >= decide:
            return False
        if 1.0 - share >= decide:
            assert self.tape is not None
            self.tape.set_beyond(True)
        return True

    def _note_ambiguous(self, poses: list[NDArray[np.float64]], detail: str) -> None:
        if not self.ambiguous:
            self._event("ambiguous", detail=detail)
        self.ambiguous = True
        self.hypotheses = poses

    def _seed(
        self, poses: list[NDArray[np.float64]], confirmed: bool, detail: str, places: tuple[Place, ...] = ()
    ) -> None:
        """Seed the filter around the poses. With ``places`` (one per pose), their posterior spread along the
        boundary widens the seed (a smooth curve pins the position along it down less than a corner) and
        their fitted drift, turn scale and stretch centre the particles' guesses of the remaining odometry
        error. The stretch mixes the wheels' distance error with the wall follower's corners (see
        PlaceMatcher.estimate, which therefore does not apply it), but a Create 2's slip makes its odometry
        2 % long (bench --world create2: effective distance scale 0.979), and particles seeded without it
        ran ahead along the edges (paper-map-1: 2 of 40 runs declared 0.3-0.4 m off, none with it); where
        it is the corners', resampling at the next corner takes it out."""
        base = np.asarray(self.config.search.seed_sigma, dtype=float)
        sigma = np.tile(base, (len(poses), 1))
        drift = scale = length = np.zeros(len(poses))
        if places:
            sigma[:, :2] = np.maximum(sigma[:, :2], np.array([p.spread for p in places])[:, None])
            drift = -np.array([p.drift for p in places])  # a backward-arc drift a' is a forward drift -a'
            scale = np.array([p.scale for p in places])
            length = np.array([p.stretch for p in places])
        self.filter.seed_gaussian(np.array(poses), sigma, drift=drift, scale=scale, length=length)
        self._hypothesis_evidence = HypothesisEvidence(poses, [p.probability for p in places]) if places else None
        self._confirmed = confirmed
        self._confirmed_episode = self._episode
        self._confirmed_over_contacts = False
        self._far_since = math.inf
        self.filter_active = True
        self._seeded_at = self.time
        self._seed_position_std = self.filter.position_std  # a mixture of hypotheses starts wide
        self._converged_for = 0.0
        self._set_phase(Phase.SYSTEMATIC_SEARCH, "seeded", detail=detail)

    def _cross_check(self, navigator: PlaceMatcher, path: NDArray[np.float64], compare_pose: bool) -> None:
        """Land navigation keeps watching the filter: when it is sure the robot is somewhere the filter's
        estimate is not, or its pose there is far from the filter's, the filter is wrong and is seeded
        there again; otherwise it confirms the filter. Poses are compared only with ``compare_pose``: while
        the robot turns a corner that no DP marks yet, the path ends at the previous corner and its pose
        is extrapolated by odometry through the turn, a few decimetres off along the edge."""
        match = navigator.match(path)
        self.match = match
        weighed = self._weigh_hypotheses(navigator, path, match)
        if match.status != MatchStatus.MATCHED:
            if match.status != MatchStatus.TOO_SHORT and self._episode == self._confirmed_episode:
                # The path that confirmed the filter, grown longer, no longer makes land navigation sure of the
                # place: that match was a fake boundary's shape (create2: the rim of a shadow followed 0.6 m
                # inside the field, matched with a pose 0.9 m off). A searching filter waits until land
                # navigation is sure again. A path begun at a later contact is short and unsure for a while
                # without saying anything against the filter (withdrawing then cost kidnapped runs their
                # relocalization within 600 s).
                self._confirmed = False
            # Several contacts' paths together may be sure where none alone is; never on evidence this
            # comparison did not renew, nor while land navigation disputes the filter's pose.
            undisputed = self._far_since == math.inf
            if weighed and undisputed and not self._confirmed and self._hypothesis_decided():
                self._confirmed = True
                self._confirmed_over_contacts = True
                self._confirmed_episode = self._episode
                if self._first_estimate_pending():
                    detail = "the seed's hypothesis, sure over several contacts' paths"
                    self._event("first_estimate", pose=self.filter.estimate()[0], detail=detail)
            if weighed and compare_pose and self._confirmed_over_contacts:
                self._compare_pose_at_filter_place(navigator, path, match)
            return
        best = match.places[0]
        detail = f"ring {best.ring} at {best.arc:.1f} m ({best.probability:.3f})"
        pose = self._place_poses(navigator, path, match)[0]
        if self._first_estimate_pending():
            self._event("first_estimate", pose=pose, detail=detail)
        mean = self.filter.estimate()[0]
        ring, arc = navigator.place_of(sensor_points(mean, self.trace_offset))
        support = navigator.mass_near(match, ring, arc - path_length_after(self.trace, path))
        cfg = self.config.search
        turned = compare_pose and abs(float(wrap_angle(pose[2] - mean[2]))) > cfg.cross_check_heading
        far = turned or (compare_pose and math.dist(pose[:2], mean[:2]) > cfg.cross_check_distance)
        travelled = self._trace[-1][2]
        self._far_since = min(self._far_since, travelled) if far else math.inf
        # The disagreement must persist along the boundary, past the corner being turned; once localized a
        # heading disagreement reseeds at once (a kidnapped robot's filter is seen wrong without delay).
        far_for_sure = far and travelled - self._far_since >= cfg.cross_check_persistence
        turned_for_sure = turned and self.phase in LOCALIZED_PHASES
        if support < 1.0 - self.config.places.decide_probability or far_for_sure or turned_for_sure:
            self.divergences += 1
            self._event("diverged", pose=mean, detail=f"land navigation says {detail}")
            self._seed([pose], confirmed=True, detail=f"{detail} (cross-check)", places=(best,))
            return
        if far:  # a disagreement that may yet persist confirms nothing
            self._disagreed_at = self.time
            return
        self._confirmed = True
        self._confirmed_episode = self._episode
        self._confirmed_over_contacts = False
        if compare_pose and self._close(pose, mean):
            self._agreed = (self.time, pose, np.array(self._odom))
        elif compare_pose:
            self._disagreed_at = self.time
        # Learn only where land navigation and the filter agree on the pose: a fit taken at a disputed place
        # explains the misalignment with a wrong turn scale.
        if self.phase == Phase.LOCALIZED and self.config.odometry.learn and compare_pose:
            self._learn_calibration(navigator, ring, arc)

    def _compare_pose_at_filter_place(
        self, navigator: PlaceMatcher, path: NDArray[np.float64], match: PlaceMatch
    ) -> None:
        """A place confirmed over several contacts says where along the boundary the robot is, not that the
        filter's pose is right there (loop bench, create2, seed 15: 0.25-0.4 m off, declared 0.60 m off at
        the next corner). Land navigation, not sure which of its places is the robot's, still fits a pose at
        each; the one nearest the filter's agrees with it as a unique match's would, if that place's posterior
        is narrower along the boundary than the agreement's own tolerance (confirm_distance): a fit that may
        lie anywhere within 0.4 m along the edge agreed with a filter 0.45 m off (create2 paper-map-1 run 48;
        on family corridor-0 the agreeing fits' spreads were 0.10-0.13 m)."""
        pinned = [place.spread <= self.config.search.confirm_distance for place in match.places]
        if not any(pinned):  # nothing could agree: spare the rigid fits
            return
        mean = self.filter.estimate()[0]
        poses = self._place_poses(navigator, path, match)
        nearest = int(np.argmin([math.dist(pose[:2], mean[:2]) for pose in poses]))
        if pinned[nearest] and self._close(poses[nearest], mean):
            self._agreed = (self.time, poses[nearest], np.array(self._odom))

    def _weigh_hypotheses(self, navigator: PlaceMatcher, path: NDArray[np.float64], match: PlaceMatch) -> bool:
        """The path's posterior mass at the place each of the seed's hypotheses has come to (see
        localization.hypothesis_evidence); True if the comparison said something. Only a path that looks like
        boundary does (the noise model behind the posterior holds only there); one that no longer does
        withdraws what its shorter self said (a kidnap or a slip has broken it). The filter's own hypothesis
        gets the mass within place_radius of its place, as the cross-check counts it; a rival, carried by a
        motion fitted on another place, twice that."""
        evidence = self._hypothesis_evidence
        if evidence is None:
            return False
        best = match.best
        if best is None or not match.probability or best.cost > self.config.places.max_cost_rate * match.path_length:
            evidence.withdraw_current()
            return False
        own = self._own_hypothesis(evidence)
        poses = evidence.carried(own, self.filter.estimate()[0])
        after = path_length_after(self.trace, path)
        radius = self.config.places.place_radius
        masses = []
        for index, pose in enumerate(poses):
            ring, arc = navigator.place_of(sensor_points(pose, self.trace_offset))
            masses.append(navigator.mass_near(match, ring, arc - after, radius if index == own else 2.0 * radius))
        evidence.observe(np.array(masses))
        return True

    def _own_hypothesis(self, evidence: HypothesisEvidence) -> int:
        """The seed's hypothesis most of the filter's weight descends from."""
        return int(np.argmax(self.filter.hypothesis_weights(evidence.count)))

    def _hypothesis_decided(self) -> bool:
        """Do the paths since the seeding, together, make land navigation sure of the filter's hypothesis?"""
        evidence = self._hypothesis_evidence
        if evidence is None:
            return False
        own = self._own_hypothesis(evidence)
        return bool(evidence.shares()[own] >= self.config.places.decide_probability)

    def _learn_calibration(self, navigator: PlaceMatcher, ring_index: int, arc: float) -> None:
        """The raw odometry path's drift and turn scale at a confirmed place, fitted with free distortions.

        The fit is taken at its best offset within place_radius of the place: a tenth of a metre off at a
        corner and the fit would explain the misalignment with a wrong turn scale.
        """
        ring = navigator.rings[ring_index]
        cfg = self.config.odometry
        raw = self.calibration.raw_points()
        length = path_length(raw)
        if length < min(cfg.min_path, ring.circumference):
            return
        free = Priors(drift_sigma=1.0, scale_sigma=1.0, temperature=self.config.places.temperature)
        fit = navigator.fit(raw, ring, free)
        near = ring.cells_near(arc, self.config.places.place_radius)
        best = int(near[int(np.argmin(fit.cost[near]))])
        if fit.cost[best] > cfg.max_cost_rate * length:
            if length >= cfg.max_window:  # too long to look like the boundary: start the next window
                self.calibration.next_window()
            return  # the path does not look like the boundary there: a slip, a detour, a corner cut
        cells = navigator.path_cells(raw, ring)
        # Path cell j lies in ring cell best - 1 - j (turning.fit_ring_batch).
        residual = ring.residual[(best - 1 - np.arange(len(cells.arcs))) % ring.cells]
        information = turning_content(residual, cells.arcs, ring.step)
        change = self.calibration.update(float(fit.scale[best]), float(fit.drift[best]), information, length)
        if change is not None:  # the odometry the filter gets is corrected more now: its guesses less
            self.filter.shift_odometry_error(*change)

    # -- the filter's supervision ---------------------------------------------------------------------
    def _supervise_filter(self) -> None:
        """Convergence, divergence and the work cycle, from the filter's statistics."""
        cfg = self.config.search
        pf = self.filter
        position_std, heading_std = pf.position_std, pf.heading_std
        searching = self.phase in (Phase.SEARCH_BOUNDARY, Phase.SYSTEMATIC_SEARCH)
        if self.global_mode and self._first_estimate_pending() and position_std < cfg.first_estimate_position_std:
            self._event("first_estimate", pose=pf.estimate()[0], detail="filter")
        if cfg.detect_divergence and self._diverged(searching, position_std):
            return
        converged = (
            heading_std < cfg.converge_heading_std
            and position_std < cfg.converge_position_std
            and pf.agreement >= cfg.converge_agreement
        )
        self._converged_for = self._converged_for + self.period if converged else 0.0
        settled = converged and self._converged_for >= cfg.converge_hold - 1e-9
        # Land navigation does not dispute the filter's pose just now (a disagreement that has not yet
        # persisted long enough to reseed holds back the declaration and the start of work).
        undisputed = self._far_since == math.inf
        if searching:
            confirmed = self._confirmed or not cfg.cross_check
            searched_enough = self.time - self._seeded_at >= cfg.min_search_time - 1e-9
            # Evidence that pins the position along the boundary: a corner since seeding, or land navigation
            # agreeing just now. Once land navigation has put the robot elsewhere than the filter since the
            # seeding, only its agreement settles it: a corner passed later need not have set the filter right
            # (loop bench, create2, seed 13: 0.25 m / 0.36 rad off after a corner that land navigation
            # disputed, the boundary then lost, and the new contact's first corner, on a path too short for
            # land navigation to compare, declared it 0.42 m off). The same holds for a place confirmed only over
            # several contacts, whose pose nothing has compared yet (see _compare_pose_at_filter_place).
            unsettled = self._disagreed_at > self._seeded_at or self._confirmed_over_contacts
            pinned = self._agreed_recently() or (not unsettled and self._after_corner(self._seeded_at))
            if settled and confirmed and searched_enough and pinned and undisputed:
                self._set_phase(Phase.LOCALIZED, "localized")
                self._boundary_since = self.time
            return
        work = self.config.work
        if not work.enabled:
            return
        back_long_enough = self.time - self._boundary_since >= work.min_boundary_time
        if (
            self.phase == Phase.LOCALIZED
            and settled
            and back_long_enough
            and undisputed
            and self._after_corner(self._boundary_since)
        ):
            self.wall_follower.search()
            self.work_pattern.target = None
            self._set_phase(Phase.WORK, "work")
        elif self.phase == Phase.WORK and (
            position_std > work.return_position_std or heading_std > work.return_heading_std
        ):
            self._set_phase(Phase.RETURN_TO_BOUNDARY, "return")

    def _agreed_recently(self) -> bool:
        """Did land navigation, sure of the place, put the robot where the filter has it, within
        confirm_distance and confirm_heading, in the last converge_window seconds, and is the filter still
        where that fix has gone since by odometry? Land navigation's rigid fit pins the position along the
        boundary down from the corners of the whole path, which the filter alone learns only at the next
        corner; along a straight edge the filter's cloud may drift away from it again."""
        if self._agreed is None or self.time - self._agreed[0] > self.config.search.converge_window:
            return False
        _, pose, odom = self._agreed
        carried = compose(pose, relative(odom, np.array(self._odom)))
        return self._close(carried, self.filter.estimate()[0])

    def _close(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
        cfg = self.config.search
        return math.dist(a[:2], b[:2]) <= cfg.confirm_distance and (
            abs(float(wrap_angle(a[2] - b[2]))) <= cfg.confirm_heading
        )

    def _after_corner(self, since: float) -> bool:
        """Has the robot passed a corner after ``since``, and recently enough (``converge_window``)?"""
        window = self.config.search.converge_window
        if not math.isfinite(window):
            return True
        return self._last_corner > since and self.time - self._last_corner <= window

    def _diverged(self, searching: bool, position_std: float) -> bool:
        cfg = self.config.search
        pf = self.filter
        since = self.time - self._seeded_at
        reason = ""
        if since >= cfg.divergence_grace and pf.agreement < cfg.divergence_agreement:
            reason = f"agreement {pf.agreement:.2f}"
        elif since >= cfg.divergence_grace and pf.evidence < -cfg.divergence_evidence:
            reason = f"evidence {pf.evidence:.2f}"
        elif searching and position_std > max(cfg.divergence_position_std, 1.5 * self._seed_position_std):
            reason = f"position std {position_std:.2f} m"
        elif searching and since > cfg.search_timeout:
            reason = f"no convergence in {since:.0f} s"
        elif self.steps % OUTSIDE_CHECK_STEPS == 0:
            xy = pf.estimate()[0][:2]
            if (
                not self.boundary.contains(xy)
                and float(self.boundary.distance_to_boundary(xy)) > cfg.divergence_outside + self._off_field_reach()
            ):
                reason = "estimate outside the field"
        if not reason:
            return False
        self.divergences += 1
        self._event("diverged", pose=pf.estimate()[0], detail=reason)
        self._hypothesis_evidence = None
        if self.global_mode:
            self.filter.seed_uniform()
            self._seeded_at = self.time
            self._seed_position_std = self.filter.position_std
            self.phase = Phase.SYSTEMATIC_SEARCH if self.wall_follower.mode == Mode.FOLLOW else Phase.SEARCH_BOUNDARY
        else:
            self.filter_active = False
            # The readings contradict the filter: the seed was wrong, or the robot slipped or was moved. The path
            # is kept: land navigation compares only its newest part when the whole fits nowhere.
            if self.phase in (Phase.WORK, Phase.RETURN_TO_BOUNDARY):
                self.wall_follower.search()
            self.phase = Phase.FOLLOW_MATCH if self.wall_follower.mode == Mode.FOLLOW else Phase.SEARCH_BOUNDARY
        self._converged_for = 0.0
        return True

    def _off_field_reach(self) -> float:
        """How far (m) the robot has come, by odometry, from where its sensor was last surely over the field
        (the wall follower's home): it can be that far outside the field, give or take its sensor's lever
        arm. A robot that lost the boundary outside and is homing or spiralling back is outside for real; an
        estimate outside the field there is no sign of a wrong filter, one farther out than this is."""
        home = self.wall_follower.last_inside
        if home is None:
            return 0.0
        return math.hypot(self._odom[0] - home[0], self._odom[1] - home[1])

    # -- bookkeeping ----------------------------------------------------------------------------------
    def _first_estimate_pending(self) -> bool:
        """The first estimate is the first unique land-navigation match (several hypotheses are not an
        estimate yet); for global localization, the first time the cloud has narrowed down."""
        return self.first_event("first_estimate") is None

    def _set_phase(self, phase: Phase, kind: str, detail: str = "") -> None:
        self.phase = phase
        pose = self.filter.estimate()[0] if self.filter_active else None
        self._event(kind, pose=pose, detail=detail)

    def _event(self, kind: str, pose: NDArray[np.float64] | None = None, detail: str = "") -> None:
        as_tuple = None if pose is None else (float(pose[0]), float(pose[1]), float(pose[2]))
        self.events.append(Event(self.time, kind, as_tuple, detail))
