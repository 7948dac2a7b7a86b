"""`antnav demo`: the mock Create 2 on a pseudo-terminal, driven through the real serial path until localized."""

from __future__ import annotations

import bisect
import contextlib
import json
import math
import threading
import time
from collections import deque
from datetime import datetime
from pathlib import Path
from typing import Any

import click
import numpy as np

from antnav.cli.common import (
    FAULTS,
    OUTPUT_FILE,
    POSITIVE,
    SEED,
    boundary_option,
    check_world_marking,
    drawn_text,
    foxglove_option,
    json_option,
    map_option,
    marking_overrides,
    output_file_problem,
    overwrite_option,
    robot_id_option,
    world_options,
    zenoh_config_option,
)
from antnav.cli.run import RunOptions, check_options, execute, live_server, result_json, result_text, run_guarded
from antnav.firmware_mock.profiles import WorldProfile
from antnav.hil.loop import LoopResult
from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.geometry import wrap_angle
from antnav.localization.marking import BoundaryMarking
from antnav.transport.zenoh_bus import open_loop_bus

#: Fast enough that a localization (a few hundred robot seconds) takes well under a minute of wall time
#: (10x: 27-29 s here), slow enough that the loop keeps up on a 2-core laptop with the mock in the same
#: process. At 20x the mock's thread and the loop outran the GIL on a 2-core VM: the driver's sample queue
#: overflowed, ticks spanned up to 0.4 s of robot time, and 2 of 3 runs timed out (`antnav bench
#: loop`, with the mock in its own process, does localize at 20x).
DEFAULT_SPEED = 10.0
#: The default seed of the mock (start pose, noise) and the localizer; nothing is picked per seed.
DEFAULT_SEED = 0
#: Robot seconds after which the demo gives up (the localization bench's success limit).
DEFAULT_TIMEOUT = 1200.0
#: The demo follows the boundary with the front-right cliff sensor, (0.15, -0.04) m in base_link. Its
#: lever arm points forward, as the paper's sensor does, so every wiggle of the wall follower sweeps it
#: across the boundary: measured on paper-map-1 (in-process, noise 0.1, 8 start poses) it localized all
#: 8 in 215-286 robot seconds, against 448-882 s with the side-mounted `cliff:right` (run's default).
DEMO_FLOOR_SPEC = "cliff:front-right"
RUNS_DIR = Path("antnav-runs")


def default_record_path(map_name: str, now: datetime | None = None) -> Path:
    """The default log path, its folder created, checked writable like an explicit --record."""
    stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    path = RUNS_DIR / f"demo-{map_name}-{stamp}.mcap"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise click.UsageError(
            f"cannot create {str(path.parent)!r} for the log ({exc.strerror}); pass --record"
        ) from None
    problem = output_file_problem(path)
    if problem is not None:
        raise click.UsageError(f"{problem} (or pass --record)")
    return path


class TruthTrack:
    """The mock's true poses, to pair an estimate with the truth of its own moment.

    Exactly, by :meth:`at_stream_time`: the mock stamps every truth with the serial driver's robot time of
    that moment (frames sent x 15 ms), so the sample a tick closed on, however late the laptop read it, meets
    the truth of the moment the robot sent it. Approximately, by :meth:`at` (wall time): the mock's
    simulation thread sends a frame and reports the truth of the same robot time together, so the truth
    nearest in wall time to a sample's *reception* is that sample's truth only while the laptop reads at
    once. A reader descheduled for 50 ms at speed 20 reads a robot second late: the robot's motion in that
    second is then added to the "error".
    """

    def __init__(self, history: int = 8192) -> None:
        self._walls: deque[float] = deque(maxlen=history)
        self._truths: deque[tuple[float, np.ndarray]] = deque(maxlen=history)
        self._streamed: deque[tuple[float, float, np.ndarray]] = deque(maxlen=history)  # (stream time, t, pose)
        self._lock = threading.Lock()

    def __call__(self, robot_time: float, pose: np.ndarray, stream_time: float | None = None) -> None:
        """A :data:`antnav.firmware_mock.server.TruthListener` (the mock's sim thread: be quick)."""
        self.add(robot_time, pose, time.monotonic(), stream_time)

    def add(self, robot_time: float, pose: np.ndarray, wall_time: float, stream_time: float | None = None) -> None:
        """A truth produced at ``wall_time`` (time.monotonic(), from any process on this machine)."""
        with self._lock:
            self._walls.append(wall_time)
            self._truths.append((robot_time, pose))
            if stream_time is not None and (not self._streamed or stream_time > self._streamed[-1][0]):
                self._streamed.append((stream_time, robot_time, pose))

    def at(self, wall_time: float) -> tuple[float, np.ndarray]:
        with self._lock:
            if not self._walls:
                raise LookupError("the mock has not reported its pose yet")
            i = min(bisect.bisect_left(self._walls, wall_time), len(self._walls) - 1)
            if i > 0 and wall_time - self._walls[i - 1] < self._walls[i] - wall_time:
                i -= 1
            return self._truths[i]

    def at_stream_time(self, robot_time: float) -> tuple[float, np.ndarray]:
        """The truth of the moment a sample stamped ``robot_time`` by the serial driver was sent: the mock's
        (robot time, pose) interpolated between the two truths around it (50 ms apart). LookupError when
        that moment is not (or no longer) in the track."""
        with self._lock:
            times = [s for s, _, _ in self._streamed]
            i = bisect.bisect_left(times, robot_time)
            if not times or i == len(times) or (i == 0 and times[0] > robot_time):
                raise LookupError(f"no truth streamed around robot time {robot_time:.3f} s")
            (s1, t1, p1) = self._streamed[i]
            if s1 == robot_time:
                return t1, p1
            (s0, t0, p0) = self._streamed[i - 1]
        f = (robot_time - s0) / (s1 - s0)
        heading = p0[2] + f * float(wrap_angle(p1[2] - p0[2]))
        pose = np.array([p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1]), float(wrap_angle(heading))])
        return t0 + f * (t1 - t0), pose

    def of(self, sample_robot_time: float, sample_wall_time: float) -> tuple[float, np.ndarray]:
        """The truth of a sample: by stream time when the mock stamped one, else by wall time."""
        try:
            return self.at_stream_time(sample_robot_time)
        except LookupError:
            return self.at(sample_wall_time)

    def window(self, start: float, end: float) -> list[tuple[float, np.ndarray]]:
        """The (robot time, pose) pairs with ``start <= robot time <= end`` (the mock's robot time)."""
        with self._lock:
            return [(t, pose) for t, pose in self._truths if start <= t <= end]


def errors(result: LoopResult, truth_pose: Any) -> dict[str, Any]:
    """Ground truth (base_link) next to the estimate, and the position and heading errors."""
    x, y, theta = (float(v) for v in truth_pose)
    out: dict[str, Any] = {"truth": {"x": x, "y": y, "theta": theta}, "pos_err": None, "heading_err": None}
    if result.last is not None and result.last.pose is not None:
        ex, ey, etheta = result.last.pose
        out["pos_err"] = math.hypot(ex - x, ey - y)
        out["heading_err"] = abs(float(wrap_angle(etheta - theta)))
    return out


@click.command("demo")
@map_option
@click.option(
    "--speed",
    type=POSITIVE,
    default=DEFAULT_SPEED,
    show_default=True,
    help="Robot time runs N times faster than real time.",
)
@click.option(
    "--seed",
    type=SEED,
    default=DEFAULT_SEED,
    show_default=True,
    help="Seed of the mock (start pose, noise) and of the localizer.",
)
@click.option("--faults", type=FAULTS, default=None, help="Mock faults, e.g. drop=0.001,flip=0.001,stall=1s@60s.")
@click.option(
    "--record",
    type=OUTPUT_FILE,
    default=None,
    help="MCAP log path (default: antnav-runs/demo-<map>-<time>.mcap).",
)
@overwrite_option
@zenoh_config_option
@robot_id_option("demo")
@click.option(
    "--timeout",
    type=POSITIVE,
    default=DEFAULT_TIMEOUT,
    show_default=True,
    help="Robot seconds before giving up.",
)
@foxglove_option
@world_options
@boundary_option()
@json_option
def command(
    boundary: BoundaryMap,
    speed: float,
    seed: int,
    faults: str | None,
    record: Path | None,
    overwrite: bool,
    zenoh_config: Path | None,
    robot_id: str,
    timeout: float,
    foxglove_address: tuple[str, int] | None,
    world: WorldProfile,
    boundary_marking: BoundaryMarking,
    as_json: bool,
) -> int:
    """Run the mock robot on a pseudo-terminal and localize it through the serial driver (on a field marked
    by tape with --boundary line:WIDTH: the mock renders it, the localizer is told)."""
    check_world_marking(world, boundary_marking)
    record_path = record or default_record_path(boundary.name)
    options = RunOptions(
        boundary=boundary,
        robot_id=robot_id,
        overrides=tuple(marking_overrides(boundary_marking)),
        seed=seed,
        record=record_path,
        overwrite=overwrite,
        zenoh_config=zenoh_config,
        until="localized",
        timeout=timeout,
    )
    check_options(options)  # everything is checked before the mock robot starts

    def body() -> int:
        from antnav.driver.create2 import Create2
        from antnav.firmware_mock.server import serve_mock

        with contextlib.ExitStack() as stack:
            bus = stack.enter_context(open_loop_bus(robot_id, zenoh_config, "antnav demo"))  # before the robot
            live = stack.enter_context(live_server(foxglove_address, boundary, robot_id))
            handle = stack.enter_context(
                serve_mock(
                    boundary,
                    transport="pty",
                    speed=speed,
                    noise=0.1,
                    seed=seed,
                    faults=faults,
                    world=world,
                    marking=boundary_marking,
                )
            )
            track = TruthTrack()
            handle.add_truth_listener(track)
            robot = stack.enter_context(Create2(handle.port, floor=DEMO_FLOOR_SPEC))
            drawn = handle.world.drawn(robot.sensor_offset)
            world_info = {"name": world.name, "settings": world.as_dict, "drawn": drawn}
            mock_info = {"speed": speed, "faults": faults, "seed": seed, "world": world_info}
            info = {"mock": mock_info, "floor": DEMO_FLOOR_SPEC, "boundary_marking": str(boundary_marking)}
            result = execute(robot, options, backend="mock-pty", truth=track.at, extra_info=info, bus=bus, live=live)
        # The truth when the sample of the final estimate was sent, not when it was read or the loop stopped.
        last = result.last
        _, truth_pose = track.of(last.robot_time, last.wall_time) if last is not None else handle.truth()
        report = {**result_json(result), **errors(result, np.asarray(truth_pose)), "record": str(record_path)}
        report["world"] = world_info
        if as_json:
            click.echo(json.dumps(report))
        else:
            click.echo(result_text(result))
            t = report["truth"]
            click.echo(f"truth:     x={t['x']:.2f} y={t['y']:.2f} th={t['theta']:+.2f}")
            if report["pos_err"] is not None:
                click.echo(f"error:     {report['pos_err']:.3f} m, {report['heading_err']:.3f} rad")
            if drawn:
                click.echo(f"world:     {world.name}{drawn_text(drawn)}")
            click.echo(f"log:       {record_path}  (antnav replay {record_path})")
        return 0 if result.localized else 1

    return run_guarded(body)
