"""Working away from the boundary: random waypoints inside the field, driven on the pose estimate.

While the robot works (mows, cleans) the binary sensor says "inside" all the time, so the particle filter
tracks on odometry alone and its uncertainty grows; the localizer then sends the robot back to the
boundary, where the readings shrink it again. The pattern is deliberately simple: straight lines to random
waypoints that keep a margin from the boundary (a job planner would replace it).
"""

from __future__ import annotations

import math

import numpy as np
import shapely
import shapely.ops
from numpy.typing import NDArray

from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.config import WorkConfig
from antnav.localization.geometry import wrap_angle
from antnav.localization.wall_follower import Command

#: Gain of the heading controller (rad/s per rad of heading error).
HEADING_GAIN = 2.0


def steer_towards(pose: NDArray[np.float64], target: NDArray[np.float64], speed: float, max_turn: float) -> Command:
    """Turn towards ``target`` and drive there; slow down while the heading is far off (no wide arcs)."""
    error = float(wrap_angle(math.atan2(target[1] - pose[1], target[0] - pose[0]) - pose[2]))
    omega = max(-max_turn, min(max_turn, HEADING_GAIN * error))
    return Command(speed * max(0.0, math.cos(error)) ** 2, omega)


class RandomWaypoints:
    """Random waypoints whose straight connections stay ``margin`` inside the field."""

    def __init__(self, boundary: BoundaryMap, config: WorkConfig, rng: np.random.Generator) -> None:
        self.boundary = boundary
        self.config = config
        self.rng = rng
        self._inner = boundary.polygon.buffer(-config.margin)
        self._corridor = boundary.polygon.buffer(-0.5 * config.margin)
        shapely.prepare(self._inner)
        shapely.prepare(self._corridor)
        self.target: NDArray[np.float64] | None = None

    def command(self, pose: NDArray[np.float64]) -> Command:
        """Velocity command towards the current waypoint; picks the next one when it is reached."""
        cfg = self.config
        if self.target is None or math.dist(pose[:2], self.target) < cfg.waypoint_tolerance:
            self.target = self._next_target(pose[:2])
        return steer_towards(pose, self.target, cfg.speed, cfg.max_turn_rate)

    def _next_target(self, here: NDArray[np.float64]) -> NDArray[np.float64]:
        xmin, ymin, xmax, ymax = self._inner.bounds if not self._inner.is_empty else self.boundary.bounds
        start_ok = self._corridor.contains(shapely.Point(here))
        for _ in range(200):
            candidate = self.rng.uniform((xmin, ymin), (xmax, ymax))
            if not self._inner.contains(shapely.Point(candidate)):
                continue
            if start_ok and not self._corridor.contains(shapely.LineString([here, candidate])):
                continue
            return candidate
        point = (self._inner if not self._inner.is_empty else self.boundary.polygon).representative_point()
        return np.array([point.x, point.y])


#: The return target lies this far beyond the nearest boundary point (m), so the robot keeps driving
#: outwards until its sensor meets the boundary even when the estimate has drifted.
APPROACH_OVERSHOOT = 3.0


def boundary_approach(boundary: BoundaryMap, pose: NDArray[np.float64], config: WorkConfig) -> Command:
    """Drive out through the boundary point nearest to the estimated robot position: the outer boundary or
    a flower bed's, whichever is nearer (land navigation knows the beds' shapes as well as the outline)."""
    here = shapely.Point(pose[0], pose[1])
    point = shapely.ops.nearest_points(boundary.polygon.boundary, here)[0]
    nearest = np.array([point.x, point.y])
    outward = nearest - pose[:2]
    norm = float(np.hypot(*outward))
    if norm < 1e-6:  # on the boundary already: straight on
        outward, norm = np.array([math.cos(pose[2]), math.sin(pose[2])]), 1.0
    target = nearest + APPROACH_OVERSHOOT * outward / norm
    return steer_towards(pose, target, config.speed, config.max_turn_rate)
