"""The run's Foxglove messages, built with foxglove-sdk's message types: one path for the MCAP log and the live server.

A run opens in the Foxglove app with a 3D view: the boundary as closed lines, the estimated pose as a
``map -> base_link`` transform and a pose, the particles as arrows, a mock's ground truth as a second pose.
The ``foxglove.*`` types and their schemas are foxglove-sdk's (protobuf, encoded by the SDK); antnav's own
topics are JSON with the JSON schemas shipped in ``hil/schemas/``. :func:`channel_schema` names both kinds
for the recorder's MCAP channels and the live server's channels, and :func:`encode` turns either kind of
message into the bytes both of them write.
"""

from __future__ import annotations

import json
import math
from functools import cache
from importlib import resources
from typing import Any

import numpy as np
from foxglove import Schema
from foxglove.messages import (
    Color,
    FrameTransform,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    PoseInFrame,
    PosesInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)
from numpy.typing import ArrayLike

from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.geometry import wrap_angle

MAP_FRAME = "map"
BASE_FRAME = "base_link"
#: At most this many particles are drawn as arrows (foxglove.PosesInFrame): more get slow in the app, and
#: building 500 took ~2 ms of GIL per set as JSON; 100 take 0.08 ms with the SDK's types.
MAX_PARTICLE_POSES = 100

#: The foxglove-sdk types antnav writes, by their schema name (``foxglove.PoseInFrame``, ...).
MESSAGE_TYPES: dict[str, Any] = {
    cls.get_schema().name: cls for cls in (FrameTransform, PoseInFrame, PosesInFrame, SceneUpdate, Log)
}
#: A message of a topic: a foxglove-sdk message, or the dict of an antnav JSON topic.
Message = Any


@cache
def schema_text(name: str) -> str:
    """The JSON schema of an antnav topic (``name`` such as ``antnav.State``), shipped in ``hil/schemas/``."""
    return resources.files("antnav.hil").joinpath("schemas", f"{name}.json").read_text(encoding="utf-8")


@cache
def channel_schema(name: str) -> tuple[str, Schema]:
    """(message encoding, schema) of a channel whose schema is ``name``: foxglove-sdk's own for ``foxglove.*``."""
    if name in MESSAGE_TYPES:
        return "protobuf", MESSAGE_TYPES[name].get_schema()
    return "json", Schema(name=name, encoding="jsonschema", data=schema_text(name).encode())


def encode(message: Message) -> bytes:
    """The bytes of a message as written to MCAP and sent live: protobuf for the SDK's types, compact JSON else."""
    if isinstance(message, dict):
        return json.dumps(message, separators=(",", ":")).encode()
    return message.encode()


def stamp(log_time_ns: int) -> Timestamp:
    """The message timestamp of a nanosecond log time (Foxglove wants the two equal)."""
    sec, nsec = divmod(int(log_time_ns), 1_000_000_000)
    return Timestamp(sec, nsec)


def quaternion(theta: float) -> Quaternion:
    """Rotation about +z by a planar heading."""
    half = 0.5 * float(theta)
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def _vector(x: float, y: float) -> Vector3:
    return Vector3(x=float(x), y=float(y), z=0.0)


def pose3d(pose: ArrayLike) -> Pose:
    x, y, theta = np.asarray(pose, dtype=float)
    return Pose(position=_vector(x, y), orientation=quaternion(theta))


def planar_pose(pose: Any) -> np.ndarray:
    """foxglove.Pose -> (x, y, theta), the inverse of :func:`pose3d` for rotations about +z.

    ``pose`` is a decoded protobuf message (what :func:`antnav.hil.recorder.read_run` gives), or the JSON
    dict of a log written before antnav used the SDK's types (format 2).
    """
    if isinstance(pose, dict):
        x, y, z, w = pose["position"]["x"], pose["position"]["y"], pose["orientation"]["z"], pose["orientation"]["w"]
    else:
        x, y, z, w = pose.position.x, pose.position.y, pose.orientation.z, pose.orientation.w
    return np.array([x, y, wrap_angle(2.0 * math.atan2(z, w))])


def frame_transform(log_time_ns: int, pose: ArrayLike, parent: str = MAP_FRAME, child: str = BASE_FRAME) -> Any:
    """foxglove.FrameTransform placing ``child`` at ``pose`` in ``parent``."""
    x, y, theta = np.asarray(pose, dtype=float)
    return FrameTransform(
        timestamp=stamp(log_time_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=_vector(x, y),
        rotation=quaternion(theta),
    )


def pose_in_frame(log_time_ns: int, pose: ArrayLike, frame: str = MAP_FRAME) -> Any:
    """foxglove.PoseInFrame."""
    return PoseInFrame(timestamp=stamp(log_time_ns), frame_id=frame, pose=pose3d(pose))


def particle_poses(log_time_ns: int, particles: ArrayLike, frame: str = MAP_FRAME) -> Any:
    """foxglove.PosesInFrame of an (n, 3) particle set, evenly subsampled to :data:`MAX_PARTICLE_POSES`."""
    p = np.asarray(particles, dtype=float).reshape(-1, 3)
    p = p[:: max(1, -(-len(p) // MAX_PARTICLE_POSES))]
    half = 0.5 * p[:, 2]
    columns = (p[:, 0].tolist(), p[:, 1].tolist(), np.sin(half).tolist(), np.cos(half).tolist())
    poses = [
        Pose(position=Vector3(x=x, y=y, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=s, w=c))
        for x, y, s, c in zip(*columns, strict=True)
    ]
    return PosesInFrame(timestamp=stamp(log_time_ns), frame_id=frame, poses=poses)


def _line_loop(ring: np.ndarray, color: Color, thickness: float) -> LinePrimitive:
    return LinePrimitive(
        type=LinePrimitiveLineType.LineLoop,
        pose=pose3d((0.0, 0.0, 0.0)),
        thickness=thickness,
        points=[Point3(x=x, y=y, z=0.0) for x, y in np.asarray(ring, dtype=float).tolist()],
        color=color,
    )


def boundary_scene(log_time_ns: int, boundary: BoundaryMap, entity_id: str = "boundary") -> Any:
    """foxglove.SceneUpdate with the outer ring and every hole as LINE_LOOP primitives in ``map``."""
    outer = _line_loop(boundary.vertices, Color(r=0.1, g=0.8, b=0.2, a=1.0), 0.05)
    holes = [_line_loop(h, Color(r=0.9, g=0.4, b=0.1, a=1.0), 0.04) for h in boundary.holes]
    entity = SceneEntity(
        timestamp=stamp(log_time_ns),
        frame_id=MAP_FRAME,
        id=entity_id,  # no lifetime: it stays until replaced
        metadata=[KeyValuePair(key="map", value=boundary.name)],
        lines=[outer, *holes],
    )
    return SceneUpdate(entities=[entity])


def log(log_time_ns: int, level: LogLevel, message: str, name: str = "antnav") -> Any:
    """foxglove.Log (file/line name the component, not Python source lines)."""
    return Log(timestamp=stamp(log_time_ns), level=level, message=message, name=name, file=name)
