"""What one loop tick produced, and the JSON messages built from it (Zenoh ``state``, MCAP topics).

One definition serves the live stream, the log and the replay, so the viewer, the recorder and
``antnav replay`` cannot disagree about field names. Floats are written with Python's shortest
round-trip repr, so a pose read back from the JSON log is bit-for-bit the pose the localizer returned.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: How the columns of the compact ``particles`` message are encoded: little-endian float32, base64. A
#: thousand particles encode in tens of microseconds (JSON number lists took ~1 ms and held the GIL: at
#: speed 20 that alone made the loop overrun), and float32 keeps 1 um on a 10 m map.
PARTICLE_ENCODING = "float32-le-base64"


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
    recorder_dropped: int = 0  # records the log lost so far because the disk could not keep up
    #: The localizer's learned odometry calibration (wheel-base scale, left/right wheel ratio), if it has one.
    odometry_calibration: tuple[float, float] | None = None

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
            "recorder_dropped": self.recorder_dropped,
            "odometry_calibration": calibration_message(self.odometry_calibration),
        }


def odometry_calibration_of(localizer: Any) -> tuple[float, float] | None:
    """(wheel-base scale, wheel ratio) of a localizer's learned odometry calibration, None if it has none."""
    calibration = getattr(localizer, "calibration", None)
    if calibration is None:
        return None
    return (float(calibration.wheel_base_scale), float(calibration.wheel_ratio))


def calibration_message(calibration: tuple[float, float] | None) -> dict[str, float] | None:
    """The ``odometry_calibration`` field of the state message."""
    if calibration is None:
        return None
    return {"wheel_base_scale": calibration[0], "wheel_ratio": calibration[1]}


def particles_message(robot_time: float, particles: ArrayLike, weights: ArrayLike | None) -> dict[str, Any]:
    """The compact ``particles`` message: x, y, theta (and normalised weights) as base64 float32 columns."""
    p = np.asarray(particles, dtype=float).reshape(-1, 3)
    message: dict[str, Any] = {
        "robot_time": robot_time,
        "count": int(p.shape[0]),
        "encoding": PARTICLE_ENCODING,
        "x": _encode_column(p[:, 0]),
        "y": _encode_column(p[:, 1]),
        "theta": _encode_column(p[:, 2]),
    }
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        total = float(w.sum())
        message["weight"] = _encode_column(w / total if total > 0 else w)
    return message


def particles_from_message(message: Any) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """The (n, 3) particles and the weights (or None) of a ``particles`` message; ValueError when malformed."""
    if not isinstance(message, dict) or message.get("encoding") != PARTICLE_ENCODING:
        found = message.get("encoding") if isinstance(message, dict) else type(message).__name__
        raise ValueError(f"not an antnav particles message (encoding {found!r}, expected {PARTICLE_ENCODING!r})")
    count = message.get("count")
    columns = [_decode_column(message, key, count) for key in ("x", "y", "theta")]
    weights = _decode_column(message, "weight", count) if "weight" in message else None
    return np.column_stack(columns), weights


def _encode_column(values: NDArray[np.float64]) -> str:
    return base64.b64encode(np.ascontiguousarray(values, dtype="<f4").tobytes()).decode("ascii")


def _decode_column(message: dict[str, Any], key: str, count: Any) -> NDArray[np.float64]:
    try:
        column = np.frombuffer(base64.b64decode(message[key], validate=True), dtype="<f4").astype(float)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"particles message: column {key!r} is missing or not base64 float32 ({exc})") from None
    if column.size != count:
        raise ValueError(f"particles message: column {key!r} has {column.size} values, count says {count}")
    return column
