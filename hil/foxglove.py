"""Builders of Foxglove messages (plain dicts that validate against the official JSON schemas).

A recorded run opens in the Foxglove app with a 3D view: the boundary as a closed line, the estimated
pose as a ``map -> base_link`` transform and a pose, the particles as arrows. Only the official schemas
shipped in ``hil/schemas/`` are used, registered under their exact names (``foxglove.<Type>``).
"""

from __future__ import annotations

import json
import math
from functools import cache
from importlib import resources
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.geometry import wrap_angle

MAP_FRAME = "map"
BASE_FRAME = "base_link"

#: foxglove.Log levels.
LOG_DEBUG, LOG_INFO, LOG_WARNING, LOG_ERROR, LOG_FATAL = 1, 2, 3, 4, 5
#: foxglove.LineType LINE_LOOP: a closed polygon.
LINE_LOOP = 1


@cache
def schema_text(name: str) -> str:
    """The JSON schema shipped in ``hil/schemas/<name>.json`` (``name`` such as ``foxglove.Log``)."""
    file_name = name.removeprefix("foxglove.") + ".json"
    return resources.files("antnav.hil").joinpath("schemas", file_name).read_text(encoding="utf-8")


@cache
def schema(name: str) -> dict[str, Any]:
    return json.loads(schema_text(name))


def stamp(log_time_ns: int) -> dict[str, int]:
    """``{sec, nsec}`` of a nanosecond log time (Foxglove wants the message timestamp = its log time)."""
    sec, nsec = divmod(int(log_time_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def quaternion(theta: float) -> dict[str, float]:
    """Rotation about +z by a planar heading."""
    half = 0.5 * float(theta)
    return {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)}


def pose3d(pose: ArrayLike) -> dict[str, Any]:
    x, y, theta = (float(v) for v in np.asarray(pose, dtype=float))
    return {"position": {"x": x, "y": y, "z": 0.0}, "orientation": quaternion(theta)}


def planar_pose(pose: dict[str, Any]) -> np.ndarray:
    """foxglove.Pose -> (x, y, theta), the inverse of :func:`pose3d` for rotations about +z."""
    q = pose["orientation"]
    return np.array([pose["position"]["x"], pose["position"]["y"], wrap_angle(2.0 * math.atan2(q["z"], q["w"]))])


def frame_transform(log_time_ns: int, pose: ArrayLike, parent: str = MAP_FRAME, child: str = BASE_FRAME) -> dict:
    """foxglove.FrameTransform placing ``child`` at ``pose`` in ``parent``."""
    p = pose3d(pose)
    return {
        "timestamp": stamp(log_time_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": p["position"],
        "rotation": p["orientation"],
    }


def pose_in_frame(log_time_ns: int, pose: ArrayLike, frame: str = MAP_FRAME) -> dict:
    """foxglove.PoseInFrame."""
    return {"timestamp": stamp(log_time_ns), "frame_id": frame, "pose": pose3d(pose)}


def poses_in_frame(log_time_ns: int, poses: ArrayLike, frame: str = MAP_FRAME) -> dict:
    """foxglove.PosesInFrame for an (n, 3) array of planar poses (vectorised quaternions)."""
    p = np.asarray(poses, dtype=float).reshape(-1, 3)
    half = 0.5 * p[:, 2]
    sz, cz = np.sin(half).tolist(), np.cos(half).tolist()
    xs, ys = p[:, 0].tolist(), p[:, 1].tolist()
    items = [
        {"position": {"x": x, "y": y, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": s, "w": c}}
        for x, y, s, c in zip(xs, ys, sz, cz, strict=True)
    ]
    return {"timestamp": stamp(log_time_ns), "frame_id": frame, "poses": items}


def _line_loop(ring: np.ndarray, color: dict[str, float], thickness: float) -> dict:
    return {
        "type": LINE_LOOP,
        "pose": pose3d((0.0, 0.0, 0.0)),
        "thickness": thickness,
        "scale_invariant": False,
        "points": [{"x": float(x), "y": float(y), "z": 0.0} for x, y in ring],
        "color": color,
        "colors": [],
        "indices": [],
    }


def boundary_scene(log_time_ns: int, boundary: BoundaryMap, entity_id: str = "boundary") -> dict:
    """foxglove.SceneUpdate with the outer ring and every hole as LINE_LOOP primitives in ``map``."""
    outer = _line_loop(boundary.vertices, {"r": 0.1, "g": 0.8, "b": 0.2, "a": 1.0}, 0.05)
    holes = [_line_loop(h, {"r": 0.9, "g": 0.4, "b": 0.1, "a": 1.0}, 0.04) for h in boundary.holes]
    entity = {
        "timestamp": stamp(log_time_ns),
        "frame_id": MAP_FRAME,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},  # stays until replaced
        "frame_locked": False,
        "metadata": [{"key": "map", "value": boundary.name}],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": [outer, *holes],
        "triangles": [],
        "texts": [],
        "models": [],
    }
    return {"deletions": [], "entities": [entity]}


def log(log_time_ns: int, level: int, message: str, name: str = "antnav") -> dict:
    """foxglove.Log (file/line name the component, not Python source lines)."""
    return {
        "timestamp": stamp(log_time_ns),
        "level": int(level),
        "message": message,
        "name": name,
        "file": name,
        "line": 0,
    }
