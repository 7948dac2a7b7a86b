"""`antnav view`: watch a running loop (or a replay) over Zenoh: map, particles, estimate, path, truth."""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import click
import numpy as np

from antnav.cli.common import Number, ZenohEndpoint, json_option, robot_id_option, zenoh_config_option
from antnav.hil.state import particles_from_message, pose_array
from antnav.localization.boundary_map import BoundaryMap, MapError, map_from_geojson
from antnav.transport.zenoh_bus import DEFAULT_ENDPOINT, Bus, BusError, make_config

#: How many poses of the estimated and true paths the window keeps (10 minutes at 20 Hz).
PATH_LENGTH = 12_000
REFRESH_SECONDS = 0.1


class Feed:
    """The latest state, particles and truth of one robot, filled by zenoh callbacks (kept short)."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self._lock = threading.Lock()
        self.state: dict[str, Any] | None = None
        self.particles: np.ndarray | None = None
        self.estimates: deque[np.ndarray] = deque(maxlen=PATH_LENGTH)
        self.truths: deque[np.ndarray] = deque(maxlen=PATH_LENGTH)
        self.received = threading.Event()
        bus.declare_subscriber("state", self._on_state)
        bus.declare_subscriber("particles", self._on_particles)
        bus.declare_subscriber("truth", self._on_truth)

    def _on_state(self, state: Any) -> None:
        if not isinstance(state, dict):
            return
        pose = pose_array(state.get("pose"))
        with self._lock:
            if self.state is not None and state.get("tick", 0) < self.state.get("tick", 0):
                self.estimates.clear()  # a new run (or a replay restarted): start a new path
                self.truths.clear()
            self.state = state
            if pose is not None:
                self.estimates.append(pose)
        self.received.set()

    def _on_particles(self, message: Any) -> None:
        try:
            particles, _ = particles_from_message(message)
        except ValueError:
            return  # another publisher's or an older antnav's message: keep the last good set
        with self._lock:
            self.particles = particles

    def _on_truth(self, message: Any) -> None:
        pose = pose_array(message.get("pose")) if isinstance(message, dict) else None
        if pose is not None:
            with self._lock:
                self.truths.append(pose)

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {
                "state": self.state,
                "particles": self.particles,
                "estimates": list(self.estimates),
                "truths": list(self.truths),
            }

    def fetch_map(self, timeout: float = 2.0) -> BoundaryMap | None:
        """Ask the robot's ``map`` queryable; None when nobody answers (yet)."""
        for reply in self.bus.session.get(self.bus.key("map"), timeout=timeout):
            if reply.ok is not None:
                try:
                    return map_from_geojson(json.loads(reply.ok.payload.to_bytes()))
                except (ValueError, MapError):
                    return None
        return None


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
@robot_id_option("robot", help="Which robot to watch (antnav/<robot-id>/...).")
@click.option(
    "--connect",
    "endpoint",
    type=ZenohEndpoint(),
    default=DEFAULT_ENDPOINT,
    show_default=True,
    help="Zenoh endpoint of the robot's loop (what `antnav run` listens on).",
)
@zenoh_config_option
@click.option("--once", is_flag=True, help="Print the latest state and exit (no window).")
@click.option(
    "--wait", type=Number(min=0.0), default=10.0, show_default=True, help="Seconds to wait for a first state."
)
@json_option
def command(robot_id: str, endpoint: str, zenoh_config: Path | None, once: bool, wait: float, as_json: bool) -> int:
    """Live window of a running loop: map, particles, estimate, path and (from a mock) truth."""
    try:
        config = make_config(zenoh_config, connect=[endpoint] if zenoh_config is None else ())
        with Bus(robot_id, config) as bus:
            feed = Feed(bus)
            if once:
                return _print_once(feed, robot_id, endpoint, wait, as_json)
            return _window(feed, robot_id, endpoint, wait)
    except BusError as exc:
        raise click.ClickException(str(exc)) from None


def _print_once(feed: Feed, robot_id: str, endpoint: str, wait: float, as_json: bool) -> int:
    if not feed.received.wait(wait):
        raise click.ClickException(
            f"no state from robot {robot_id!r} at {endpoint} within {wait:g} s: is `antnav run` or `antnav demo` "
            "running (and is --robot-id/--connect right)?"
        )
    state = feed.snapshot()["state"]
    click.echo(json.dumps(state) if as_json else status_text(state))
    return 0


def _window(feed: Feed, robot_id: str, endpoint: str, wait: float) -> int:
    import matplotlib.pyplot as plt

    from antnav.evaluation.plotting import RunArtists

    boundary = None
    deadline = time.monotonic() + wait
    while boundary is None:
        boundary = feed.fetch_map(timeout=1.0)
        if boundary is None and time.monotonic() > deadline:
            raise click.ClickException(
                f"robot {robot_id!r} at {endpoint} does not answer the map query: is a loop running there?"
            )
    fig, ax = plt.subplots(figsize=(8, 7))
    fig.canvas.manager.set_window_title(f"antnav view: {robot_id}")
    artists = RunArtists(ax, boundary)
    while plt.fignum_exists(fig.number):
        snap = feed.snapshot()
        state = snap["state"]
        artists.update(
            estimates=snap["estimates"],
            truths=snap["truths"],
            particles=snap["particles"],
            title=status_text(state) if state else "waiting for state ...",
        )
        plt.pause(REFRESH_SECONDS)
    return 0
