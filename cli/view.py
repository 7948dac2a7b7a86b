"""`antnav view`: watch a running loop (or a replay) over Zenoh: map, particles, estimate, path, truth."""

from __future__ import annotations

import json
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click
import numpy as np

from antnav.cli.common import POSITIVE, ZenohEndpoint, json_option, robot_id_option, zenoh_config_option
from antnav.hil import foxglove
from antnav.hil.state import particles_from_message, pose_array
from antnav.localization.boundary_map import BoundaryMap, map_from_geojson
from antnav.transport.discovery import running_loops, runtime_dir
from antnav.transport.zenoh_bus import Bus, BusError, make_config

#: How many poses of the estimated and true paths the window keeps (10 minutes at 20 Hz).
PATH_LENGTH = 12_000
REFRESH_SECONDS = 0.1


#: The schema each subscribed key's messages must validate against (hil/schemas/).
SCHEMAS = {"state": "antnav.State", "particles": "antnav.Particles", "truth": "antnav.Truth"}


class Feed:
    """The latest state, particles and truth of one robot, filled by zenoh callbacks (kept short).

    Every message is checked against its schema first (and a state must name this robot): a malformed,
    forged-looking or foreign message is counted in :attr:`rejected` and ignored, never drawn or fatal.
    """

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self._lock = threading.Lock()
        self.state: dict[str, Any] | None = None
        self.particles: np.ndarray | None = None
        self.estimates: deque[np.ndarray] = deque(maxlen=PATH_LENGTH)
        self.truths: deque[np.ndarray] = deque(maxlen=PATH_LENGTH)
        self.received = threading.Event()
        #: Messages ignored, by key (state, particles, truth, map): they did not match their schema.
        self.rejected: dict[str, int] = dict.fromkeys((*SCHEMAS, "map"), 0)
        self._validators = {key: _validator(name) for key, name in SCHEMAS.items()}
        bus.declare_subscriber("state", self._checked("state", self._on_state))
        bus.declare_subscriber("particles", self._checked("particles", self._on_particles))
        bus.declare_subscriber("truth", self._checked("truth", self._on_truth))

    def _checked(self, key: str, handler: Callable[[dict[str, Any]], None]) -> Callable[[Any], None]:
        validator = self._validators[key]

        def on_message(message: Any) -> None:
            if not validator.is_valid(message) or not self._acceptable(key, message):
                self._reject(key)
                return
            try:
                handler(message)
            except (ValueError, TypeError, KeyError):  # valid by schema, wrong inside (a bad particle column)
                self._reject(key)

        return on_message

    def _acceptable(self, key: str, message: dict[str, Any]) -> bool:
        numbers = (message.get("robot_time"), *((message.get("pose") or {}).values()))
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in numbers):
            return False
        return key != "state" or message.get("robot_id") == self.bus.robot_id

    def _reject(self, key: str) -> None:
        with self._lock:
            self.rejected[key] += 1

    def _on_state(self, state: dict[str, Any]) -> None:
        pose = pose_array(state.get("pose"))
        with self._lock:
            if self.state is not None and state["tick"] < self.state["tick"]:
                self.estimates.clear()  # a new run (or a replay restarted): start a new path
                self.truths.clear()
            self.state = state
            if pose is not None:
                self.estimates.append(pose)
        self.received.set()

    def _on_particles(self, message: dict[str, Any]) -> None:
        particles, _ = particles_from_message(message)
        with self._lock:
            self.particles = particles

    def _on_truth(self, message: dict[str, Any]) -> None:
        pose = pose_array(message["pose"])
        with self._lock:
            self.truths.append(pose)

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {
                "state": self.state,
                "particles": self.particles,
                "estimates": list(self.estimates),
                "truths": list(self.truths),
                "rejected": dict(self.rejected),
            }

    def fetch_map(self, timeout: float = 2.0) -> BoundaryMap | None:
        """Ask the robot's ``map`` queryable; None when nobody answers (yet) or the answer is no map."""
        for reply in self.bus.session.get(self.bus.key("map"), timeout=timeout):
            if reply.ok is None:
                continue
            try:
                return map_from_geojson(json.loads(reply.ok.payload.to_bytes()))
            except Exception:  # a bad reply must not end the viewer, whatever the map parser raises on it
                self._reject("map")
        return None


def _validator(schema_name: str) -> Any:
    import jsonschema

    schema = json.loads(foxglove.schema_text(schema_name))
    return jsonschema.validators.validator_for(schema)(schema)


def rejected_text(rejected: dict[str, int]) -> str:
    """'' or e.g. 'ignored 3 malformed messages (state 2, map 1)'."""
    bad = {key: n for key, n in rejected.items() if n}
    if not bad:
        return ""
    detail = ", ".join(f"{key} {n}" for key, n in bad.items())
    return f"ignored {sum(bad.values())} malformed messages ({detail})"


def status_text(state: dict[str, Any]) -> str:
    """One human line for a state message (also what `run` shows live)."""
    pose = state.get("pose")
    where = "no estimate yet"
    if pose is not None:
        cov = state.get("cov") or [[0.0] * 3] * 3
        sigma_xy = float(np.sqrt(max(cov[0][0] + cov[1][1], 0.0)))
        sigma_theta = float(np.sqrt(max(cov[2][2], 0.0)))
        where = (
            f"x={pose['x']:.2f} y={pose['y']:.2f} th={pose['theta']:+.2f} (±{sigma_xy:.2f} m, ±{sigma_theta:.2f} rad)"
        )
    return (
        f"{state.get('phase', '?'):<18} t={state.get('robot_time', 0.0):8.2f} s  {where}  "
        f"frames {state.get('frames_good', 0)}/{state.get('frames_bad', 0)} good/bad"
    )


@click.command("view")
@robot_id_option(
    None, help="Which robot to watch (antnav/<robot-id>/...); default: the loop running on this laptop, if just one."
)
@click.option(
    "--connect",
    "endpoint",
    type=ZenohEndpoint(),
    default=None,
    help="Zenoh endpoint of a loop elsewhere, e.g. tcp/192.168.1.20:7447 (default: find the loops on this laptop).",
)
@zenoh_config_option
@click.option("--once", is_flag=True, help="Print the latest state and exit (no window).")
@click.option(
    "--wait", type=POSITIVE, default=10.0, show_default=True, help="Seconds to wait for a loop and its first state."
)
@json_option
def command(
    robot_id: str | None, endpoint: str | None, zenoh_config: Path | None, once: bool, wait: float, as_json: bool
) -> int:
    """Live window of a running loop: map, particles, estimate, path and (from a mock) truth.

    With no --connect and no --zenoh-config it finds the loops on this laptop (`antnav run`, `demo` and
    `replay --publish` register where they listen in $XDG_RUNTIME_DIR/antnav/).
    """
    try:
        if endpoint is None and zenoh_config is None:
            robot_id, endpoints = _find_loop(robot_id, wait)
            where = ", ".join(endpoints)
        else:
            endpoints = [endpoint] if endpoint is not None else []
            where = endpoint or f"the peers of {zenoh_config}"
            robot_id = robot_id or "robot"
        config = make_config(zenoh_config, connect=endpoints if zenoh_config is None else ())
        with Bus(robot_id, config) as bus:
            feed = Feed(bus)
            if once:
                return _print_once(feed, robot_id, where, wait, as_json)
            return _window(feed, robot_id, where, wait)
    except BusError as exc:
        raise click.ClickException(str(exc)) from None


def _find_loop(robot_id: str | None, wait: float) -> tuple[str, list[str]]:
    """The robot id and endpoints of the loop to watch, from this laptop's registry (waits up to ``wait``)."""
    deadline = time.monotonic() + wait
    while True:
        loops = [loop for loop in running_loops() if loop.endpoints and robot_id in (None, loop.robot_id)]
        if len(loops) == 1:
            return loops[0].robot_id, list(loops[0].endpoints)
        if len(loops) > 1:
            listed = ", ".join(loop.describe() for loop in loops)
            raise click.UsageError(f"several loops run on this laptop: {listed}; choose one with --robot-id")
        if time.monotonic() >= deadline:
            which = f"robot {robot_id!r}" if robot_id else "any robot"
            raise click.ClickException(
                f"no antnav loop for {which} runs on this laptop (none registered in {runtime_dir()} within "
                f"{wait:g} s): start `antnav run` or `antnav demo`, or give --connect ENDPOINT for a loop elsewhere"
            )
        time.sleep(0.1)


def _print_once(feed: Feed, robot_id: str, where: str, wait: float, as_json: bool) -> int:
    if not feed.received.wait(wait):
        raise click.ClickException(
            f"no state from robot {robot_id!r} at {where} within {wait:g} s: is `antnav run` or `antnav demo` "
            "running (and is --robot-id/--connect right)?"
        )
    snapshot = feed.snapshot()
    click.echo(json.dumps(snapshot["state"]) if as_json else status_text(snapshot["state"]))
    if note := rejected_text(snapshot["rejected"]):
        click.echo(f"warning: {note}", err=True)
    return 0


def _window(feed: Feed, robot_id: str, where: str, wait: float) -> int:
    import matplotlib.pyplot as plt

    from antnav.evaluation.plotting import RunArtists

    boundary = None
    deadline = time.monotonic() + wait
    while boundary is None:
        boundary = feed.fetch_map(timeout=1.0)
        if boundary is None and time.monotonic() > deadline:
            raise click.ClickException(
                f"robot {robot_id!r} at {where} does not answer the map query with a map: is a loop running there?"
            )
    fig, ax = plt.subplots(figsize=(8, 7))
    fig.canvas.manager.set_window_title(f"antnav view: {robot_id}")
    artists = RunArtists(ax, boundary)
    while plt.fignum_exists(fig.number):
        snap = feed.snapshot()
        state = snap["state"]
        title = status_text(state) if state else "waiting for state ..."
        if note := rejected_text(snap["rejected"]):
            title += f"\n{note}"
        artists.update(estimates=snap["estimates"], truths=snap["truths"], particles=snap["particles"], title=title)
        plt.pause(REFRESH_SECONDS)
    return 0
