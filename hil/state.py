"""What one loop tick produced, and the JSON messages built from it (Zenoh ``state``, MCAP topics).

One definition serves the live stream, the log and the replay, so the viewer, the recorder and
``antnav replay`` cannot disagree about field names. Floats are written with Python's shortest
round-trip repr, so a pose read back from the JSON log is bit-for-bit the pose the localizer returned.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Particle values are rounded to this many decimals in the compact ``particles`` message (0.1 mm/mrad).
PARTICLE_DECIMALS = 4


def pose_dict(pose: ArrayLike | None) -> dict[str, float] | None:
    if pose is None:
        return None
    x, y, theta = (float(v) for v in np.asarray(pose, dtype=float))
    return {"x": x, "y": y, "theta": theta}


def pose_array(pose: dict[str, float] | None) -> NDArray[np.float64] | None:
    if pose is None:
        return None
    return np.array([pose["x"], pose["y"], pose["theta"]], dtype=float)


@dataclass(frozen=True)
class TickRecord:
    """The inputs and outputs of one localizer step, with the loop's timing and frame counters."""

    tick: int
    robot_time: float  # s, robot clock at the sample that closed this tick
    wall_time: float  # s, time.monotonic() when that sample arrived
    odometry_delta: tuple[float, float, float]  # (dx, dy, dtheta) in the previous odometry frame
    floor: bool  # the binary measurement given to the localizer
    odom_pose: tuple[float, float, float]  # integrated odometry in the odom frame
    command: tuple[float, float]  # (v, omega) sent to the robot
    phase: str
    localized: bool
    pose: tuple[float, float, float] | None  # estimate in the map frame, None before the first one
    cov: tuple[tuple[float, ...], ...] | None  # 3x3 covariance of the estimate
    frames_good: int
    frames_bad: int
    compute_time: float  # s of wall time from the closing sample to the command sent
    overruns: int  # ticks so far whose work took longer than a tick period

    def input_message(self) -> dict[str, Any]:
        """The per-tick localizer input: everything replay needs to re-run the step."""
        return {
            "tick": self.tick,
            "robot_time": self.robot_time,
            "odometry_delta": list(self.odometry_delta),
            "floor": self.floor,
        }

    def state_message(self, robot_id: str) -> dict[str, Any]:
        """The ``state`` message (Zenoh ``antnav/<robot-id>/state`` and MCAP ``/antnav/state``)."""
        return {
            "robot_id": robot_id,
            "tick": self.tick,
            "robot_time": self.robot_time,
            "phase": self.phase,
            "localized": self.localized,
            "pose": pose_dict(self.pose),
            "cov": [list(row) for row in self.cov] if self.cov is not None else None,
            "odom_pose": pose_dict(self.odom_pose),
            "floor": self.floor,
            "command": {"v": self.command[0], "omega": self.command[1]},
            "frames_good": self.frames_good,
            "frames_bad": self.frames_bad,
            "compute_ms": round(self.compute_time * 1e3, 3),
            "overruns": self.overruns,
        }


def particles_message(robot_time: float, particles: ArrayLike, weights: ArrayLike | None) -> dict[str, Any]:
    """The compact ``particles`` message: columns rounded to 0.1 mm / 0.1 mrad, weights normalised."""
    p = np.round(np.asarray(particles, dtype=float).reshape(-1, 3), PARTICLE_DECIMALS)
    message: dict[str, Any] = {
        "robot_time": robot_time,
        "count": int(p.shape[0]),
        "x": p[:, 0].tolist(),
        "y": p[:, 1].tolist(),
        "theta": p[:, 2].tolist(),
    }
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        total = float(w.sum())
        message["weight"] = np.round(w / total if total > 0 else w, 8).tolist()
    return message
