"""The map-recording bench: record a simulated field by driving, compare the map with the truth, localize on it.

A run: a world of the chosen profile behind the true field (``paper``: the map itself; ``create2``: the
ground the map was surveyed from, wheels with systematic errors, a floor that reads wrong in places), a
random start pose, the in-process robot, and the onboard loop (:class:`antnav.hil.loop.Loop`) stepping a
:class:`~antnav.mapping.lap_recorder.LapRecorder` exactly as `antnav map record` does. The recorder never
sees the true boundary: only odometry and the binary reading.

The recorded map lives in the robot's start odometry frame. It is compared with the true boundary in two
alignments: placed by the start pose the simulator knows (what the map frame means: any odometry error on
the way to the boundary shows as a frame error), and after a rigid fit onto the truth (closest-point
iterations from that placement: the map's shape alone). ``hausdorff`` is the shape's, ``hausdorff_start_pose``
the placed map's, ``frame_error`` the rigid motion between the two. The area error needs no alignment.

Then the same robot on the same ground is carried to a new random pose and localizes on the recorded map
with the localization bench's run (:func:`antnav.evaluation.bench.localization_run`, the recorded map placed
by the start pose): its estimate is scored against the truth in the recorded map's frame (through the start
pose), and in the fitted frame.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray

from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS
from antnav.evaluation.bench import (
    LocalizationRun,
    load_boundary,
    localization_run,
    pose_errors,
    run_seeds,
    within_bounds,
)
from antnav.firmware_mock.profiles import PAPER, WorldProfile
from antnav.firmware_mock.sim_robot import SimulatedRobot
from antnav.firmware_mock.world import build_world, random_start_pose
from antnav.hil.loop import Loop, LoopConfig
from antnav.localization.boundary_map import BoundaryMap, map_from_geojson
from antnav.localization.config import make_config
from antnav.localization.geometry import compose, relative, rotation
from antnav.localization.place_matcher import closest_point_fit
from antnav.mapping.lap_recorder import LapRecorder, MapRecording, RecordingError
from antnav.mapping.polygon import PolygonConfig

#: The issue's targets for a recorded map.
TARGET_HAUSDORFF = 0.25
TARGET_AREA_ERROR = 0.03
#: Boundaries are compared at points this far apart (m): the Hausdorff distance is exact to half of it.
COMPARE_SPACING = 0.02
#: Closest-point iterations of the rigid fit onto the truth.
FIT_ITERATIONS = 100
#: The relocation pose is drawn from this stream of the run's seeds (0-3 are the localization run's).
RELOCATION_STREAM = 4


# -- comparing a recorded map with the truth -------------------------------------------------------------------
def ring_line(vertices: NDArray[np.float64]) -> shapely.LinearRing:
    return shapely.LinearRing(vertices)


def boundary_hausdorff(a: NDArray[np.float64], b: NDArray[np.float64], spacing: float = COMPARE_SPACING) -> float:
    """Hausdorff distance (m) between two closed rings (vertex arrays): both sampled every ``spacing`` metres,
    each sample's distance to the other ring (vectorised in shapely), the largest either way."""
    line_a, line_b = ring_line(a), ring_line(b)
    points_a = shapely.points(shapely.get_coordinates(shapely.segmentize(line_a, spacing)))
    points_b = shapely.points(shapely.get_coordinates(shapely.segmentize(line_b, spacing)))
    return float(max(shapely.distance(line_b, points_a).max(), shapely.distance(line_a, points_b).max()))


def transform_points(points: NDArray[np.float64], pose: NDArray[np.float64]) -> NDArray[np.float64]:
    """Points given in the frame of ``pose`` (x, y, theta), expressed in the frame ``pose`` is given in."""
    return np.asarray(points, dtype=float) @ rotation(float(pose[2])).T + np.asarray(pose[:2], dtype=float)


@dataclass(frozen=True)
class MapComparison:
    """A recorded map against the true boundary (see the module docstring)."""

    hausdorff: float
    hausdorff_start_pose: float
    area_error: float
    #: The recorded map's frame in the world: through the start pose, and after the rigid fit.
    start_pose: tuple[float, float, float]
    fitted_pose: tuple[float, float, float]
    frame_error_m: float
    frame_error_rad: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def compare_with_truth(recorded: BoundaryMap, start_pose: NDArray[np.float64], truth: BoundaryMap) -> MapComparison:
    """The recorded map (start odometry frame) against ``truth`` (world frame); ``start_pose`` in the world."""
    start = np.asarray(start_pose, dtype=float)
    placed = transform_points(recorded.vertices, start)
    ring = np.vstack([truth.vertices, truth.vertices[:1]])
    dense = shapely.get_coordinates(shapely.segmentize(ring_line(placed), 0.1))
    angle, translation, _ = closest_point_fit(ring, dense, np.ones(len(dense)), 0.0, np.zeros(2), FIT_ITERATIONS)
    correction = np.array([translation[0], translation[1], angle])  # applied after the start placement
    fitted = compose(correction, start)
    return MapComparison(
        hausdorff=boundary_hausdorff(transform_points(recorded.vertices, fitted), truth.vertices),
        hausdorff_start_pose=boundary_hausdorff(placed, truth.vertices),
        area_error=recorded.area / truth.area - 1.0,
        start_pose=(float(start[0]), float(start[1]), float(start[2])),
        fitted_pose=(float(fitted[0]), float(fitted[1]), float(fitted[2])),
        frame_error_m=float(math.hypot(fitted[0] - start[0], fitted[1] - start[1])),
        frame_error_rad=abs(float(relative(start, fitted)[2])),
    )


def placed_map(recorded: BoundaryMap, pose: NDArray[np.float64]) -> BoundaryMap:
    """The recorded map moved into the world frame by ``pose`` (how a simulator hands it to a localizer)."""
    vertices = transform_points(recorded.vertices, pose)
    ring = [[float(x), float(y)] for x, y in np.vstack([vertices, vertices[:1]])]
    doc = {"type": "Polygon", "coordinates": [ring]}
    return map_from_geojson(doc, name=recorded.name, crs="metres")


# -- one run ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MapRecordRun:
    """Everything one simulated recording (and the localization after it) needs (picklable)."""

    #: The true field: a shipped map name, a GeoJSON path, or GeoJSON text.
    map_source: str
    seed: int
    index: int
    world: WorldProfile = PAPER
    noise: float = 0.1
    sensor_offset: tuple[float, float] = CLIFF_SENSOR_POSITIONS["front-right"]
    #: Robot seconds the recording may take, and the localization after it.
    timeout: float = 2400.0
    localize_timeout: float = 1200.0
    localize: bool = True
    tolerance: float = PolygonConfig().tolerance
    overrides: tuple[str, ...] = ()


@dataclass
class MapRecordResult:
    index: int
    closed: bool = False
    #: Why the recording ended: done, timeout, or the RecordingError's message.
    reason: str = ""
    recording: dict[str, Any] = field(default_factory=dict)
    comparison: dict[str, Any] = field(default_factory=dict)
    #: The localization on the recorded map (localized, success, errors in both frames, time).
    localization: dict[str, Any] = field(default_factory=dict)
    world: dict[str, Any] = field(default_factory=dict)
    wall_time: float = 0.0
    map_geojson: dict[str, Any] | None = None

    @property
    def within_targets(self) -> bool:
        c = self.comparison
        return bool(c) and c["hausdorff"] <= TARGET_HAUSDORFF and abs(c["area_error"]) <= TARGET_AREA_ERROR


def record_in_world(
    world: Any, sensor_offset: tuple[float, float], config: Any, timeout: float, tolerance: float
) -> tuple[LapRecorder, str]:
    """Record a map with the in-process robot in ``world`` through the onboard loop; (recorder, loop reason)."""
    robot = SimulatedRobot(world, sensor_offset, config.period)
    recorder = LapRecorder(config, robot.sensor_offset, polygon=PolygonConfig(tolerance))
    result = Loop(robot, recorder, None, LoopConfig(until="done", timeout=timeout), clock=time.perf_counter).run()
    return recorder, result.reason


def map_record_run(run: MapRecordRun) -> MapRecordResult:
    """One recording from a random start pose, its comparison with the truth, and a localization on it."""
    started = time.perf_counter()
    truth_map = load_boundary(run.map_source)
    config = make_config("antnav", list(run.overrides))
    streams = run_seeds(run.seed, run.index, RELOCATION_STREAM + 1)
    world = build_world(run.world, truth_map, streams[0], run.noise)
    result = MapRecordResult(run.index, world=world.drawn(run.sensor_offset))
    start = world.start_pose.copy()
    recorder, reason = record_in_world(world, run.sensor_offset, config, run.timeout, run.tolerance)
    result.reason = reason
    try:
        recording: MapRecording = recorder.result()
    except RecordingError as exc:
        result.reason = str(exc)
    except RuntimeError:
        pass  # no lap closed before the timeout
    else:
        result.closed = True
        result.recording = recording.summary()
        result.map_geojson = recording.map.to_geojson()
        comparison = compare_with_truth(recording.map, start, world.boundary)
        result.comparison = comparison.as_dict()
        if run.localize:
            relocated = random_start_pose(world.boundary, streams[RELOCATION_STREAM])
            result.localization = _localize(run, recording.map, comparison, relocated)
    result.wall_time = time.perf_counter() - started
    return result


def _localize(
    run: MapRecordRun, recorded: BoundaryMap, comparison: MapComparison, relocated: NDArray[np.float64]
) -> dict[str, Any]:
    """The localization bench's run on the same robot and ground from ``relocated``, its localizer given the
    recorded map placed by the start pose; errors in that frame and in the fitted one."""
    start = np.array(comparison.start_pose)
    given = placed_map(recorded, start)
    localized = localization_run(
        LocalizationRun(
            run.map_source,
            "antnav",
            run.noise,
            run.seed,
            run.index,
            run.localize_timeout,
            sensor_offset=run.sensor_offset,
            world=run.world,
            localizer_map=json.dumps(given.to_geojson()),
            start=(float(relocated[0]), float(relocated[1]), float(relocated[2])),
        )
    )
    out: dict[str, Any] = {
        "localized": localized.localized,
        "success": localized.success,
        "time": localized.localized_time,
        "pos_err": localized.pos_err,
        "heading_err": localized.heading_err,
        "success_fitted": False,
        "pos_err_fitted": math.nan,
        "heading_err_fitted": math.nan,
    }
    if localized.localized_pose is not None and localized.localized_truth is not None:
        # The estimate in the recorded map's own frame, then placed by the fitted frame instead.
        in_map = relative(start, np.array(localized.localized_pose))
        fitted = compose(np.array(comparison.fitted_pose), in_map)
        pos_err, heading_err = pose_errors(fitted, np.array(localized.localized_truth))
        out.update(success_fitted=within_bounds(pos_err, heading_err), pos_err_fitted=pos_err)
        out["heading_err_fitted"] = heading_err
    return out


# -- many runs -------------------------------------------------------------------------------------------------
def _spread(values: Sequence[float]) -> dict[str, float | None]:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not len(v):
        return {"median": None, "p90": None, "max": None}
    return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "max": float(v.max())}


def summarize_map_record(results: Sequence[MapRecordResult], *, map_name: str, world: WorldProfile, seed: int) -> dict:
    """The bench's JSON: rates over all runs, spreads over the closed ones, and every run."""
    n = len(results)
    closed = [r for r in results if r.closed]
    localized = [r for r in closed if r.localization]

    def rate(predicate: Any, among: Sequence[MapRecordResult]) -> float | None:
        return sum(bool(predicate(r)) for r in among) / len(among) if among else None

    return {
        "map": map_name,
        "world": {"name": world.name, "settings": world.as_dict},
        "runs": n,
        "seed": seed,
        "targets": {"hausdorff_m": TARGET_HAUSDORFF, "area_error": TARGET_AREA_ERROR},
        "closed_rate": len(closed) / n if n else None,
        "within_targets_rate": rate(lambda r: r.within_targets, results),
        "hausdorff_m": _spread([r.comparison["hausdorff"] for r in closed]),
        "hausdorff_start_pose_m": _spread([r.comparison["hausdorff_start_pose"] for r in closed]),
        "area_error_abs": _spread([abs(r.comparison["area_error"]) for r in closed]),
        "frame_error_m": _spread([r.comparison["frame_error_m"] for r in closed]),
        "closure_error_m": _spread([r.recording["closure_error_m"] for r in closed]),
        "lap_time_s": _spread([r.recording["lap_time_s"] for r in closed]),
        "localization": {
            "runs": len(localized),
            "success_rate": rate(lambda r: r.localization["success"], localized),
            "success_rate_fitted": rate(lambda r: r.localization["success_fitted"], localized),
            "pos_err_m": _spread([r.localization["pos_err"] for r in localized]),
            "pos_err_fitted_m": _spread([r.localization["pos_err_fitted"] for r in localized]),
            "time_s": _spread([r.localization["time"] for r in localized]),
        },
        "per_run": [
            {
                "index": r.index,
                "closed": r.closed,
                "reason": r.reason,
                "within_targets": r.within_targets,
                **r.recording,
                **r.comparison,
                "localization": r.localization,
                "world": r.world,
                "wall_time_s": r.wall_time,
            }
            for r in results
        ],
    }
