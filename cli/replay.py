"""`antnav replay FILE.mcap`: re-run the localizer on a recorded run; exact reproduction, what-ifs, plots."""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import Any

import click

from antnav.cli.common import (
    OUTPUT_FILE,
    Number,
    foxglove_option,
    json_option,
    overrides_option,
    robot_id_option,
    zenoh_config_option,
)
from antnav.cli.run import live_server
from antnav.hil import foxglove
from antnav.hil.loop import PARTICLE_PERIOD
from antnav.hil.recorder import LogFormatError, RunLog, read_run
from antnav.hil.replay import ReplayedTick, ReplayResult, replay
from antnav.hil.runtime import SettingsError, recipe_from_run_info
from antnav.hil.state import particles_message, pose_array, pose_dict
from antnav.transport.foxglove_live import LiveServer
from antnav.transport.zenoh_bus import Bus, BusError, open_bus, validate_robot_id


class Publisher:
    """Streams a replay to Zenoh (and Foxglove live) at ``rate`` times robot time (0: as fast as possible), like
    a live loop: the replayed states and particles, the recorded truth, the phase changes."""

    def __init__(self, bus: Bus, log: RunLog, rate: float, live: LiveServer | None = None) -> None:
        self.bus = bus
        self.live = live
        self.rate = rate
        self.truths = log.truths()
        self._truth_index = 0
        self._started: float | None = None
        self._t0 = 0.0
        self._last_particles = -1e9
        self._phase = ""
        bus.declare_queryable("map", lambda: log.metadata["map_geojson"])
        bus.liveliness_token()

    def __call__(self, tick: ReplayedTick, localizer: Any) -> None:
        now = time.monotonic()
        if self._started is None:
            self._started, self._t0 = now, tick.robot_time
        if self.rate > 0:
            delay = self._started + (tick.robot_time - self._t0) / self.rate - now
            if delay > 0:
                time.sleep(delay)
        self.bus.publish("state", tick.state)
        if self.live is not None:
            self.live.tick(tick.robot_time, pose_array(tick.state["pose"]), lambda: tick.state)
            if tick.state["phase"] != self._phase:
                self._phase = tick.state["phase"]
                self.live.log(tick.robot_time, foxglove.LogLevel.Info, f"phase {self._phase} (replay)")
        if tick.robot_time - self._last_particles >= PARTICLE_PERIOD:
            self._last_particles = tick.robot_time
            particles = getattr(localizer, "particles", None)
            if particles is not None:
                weights = getattr(localizer, "weights", None)
                self.bus.publish("particles", particles_message(tick.robot_time, particles, weights))
                if self.live is not None:
                    self.live.particles(tick.robot_time, particles)
            truth = self._truth_at(tick.robot_time)
            if truth is not None:
                self.bus.publish("truth", {"robot_time": tick.robot_time, "pose": pose_dict(truth)})
                if self.live is not None:
                    self.live.truth(tick.robot_time, truth)

    def _truth_at(self, robot_time: float) -> Any:
        """The last recorded truth at or before ``robot_time`` (truth is recorded at 5 Hz)."""
        while self._truth_index + 1 < len(self.truths) and self.truths[self._truth_index + 1][0] <= robot_time:
            self._truth_index += 1
        return self.truths[self._truth_index][1] if self.truths else None


def plot_run(path: Path, result: ReplayResult, log: RunLog, particles: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from antnav.evaluation.plotting import RunArtists

    fig, ax = plt.subplots(figsize=(8, 7))
    artists = RunArtists(ax, result.boundary)
    estimates = [pose_array(s["pose"]) for s in result.states if s.get("pose") is not None]
    truths = [pose for _, pose in log.truths()]
    final = result.final or {}
    title = f"{log.path.name}: {final.get('phase', '?')} after {final.get('robot_time', 0.0):.1f} s"
    artists.update(estimates=estimates, truths=truths, particles=particles, title=title)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


@click.command("replay")
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--rate",
    type=Number(min=0),
    default=1.0,
    show_default=True,
    help="With --publish: playback speed in multiples of robot time (0 = as fast as possible).",
)
@click.option(
    "--publish", is_flag=True, help="Stream the replay to Zenoh so `antnav view` shows it (and with --foxglove live)."
)
@overrides_option
@click.option("--plot", type=OUTPUT_FILE, default=None, help="Draw the run to a PNG (its folder must exist).")
@robot_id_option(None, help="Publish under antnav/<robot-id>/ (default: the recorded robot id).")
@zenoh_config_option
@foxglove_option
@json_option
def command(
    file: Path,
    rate: float,
    publish: bool,
    overrides: tuple[str, ...],
    plot: Path | None,
    robot_id: str | None,
    zenoh_config: Path | None,
    foxglove_address: tuple[str, int] | None,
    as_json: bool,
) -> int:
    """Re-run the localizer on FILE's recorded inputs; exit 1 if the recorded estimates are not reproduced."""
    if foxglove_address is not None and not publish:
        raise click.UsageError("--foxglove streams the replay live: add --publish (and --rate for its speed)")
    try:
        log = read_run(file)
    except LogFormatError as exc:
        raise click.BadParameter(str(exc), param_hint="FILE") from None
    try:
        recipe = recipe_from_run_info(log.metadata, overrides)  # a damaged log is refused before anything starts
        publish_id = validate_robot_id(robot_id or str(log.metadata.get("robot_id", "robot")))
    except (SettingsError, BusError) as exc:
        raise click.BadParameter(f"{str(file)!r}: {exc}", param_hint="FILE") from None
    if log.truncated:
        click.echo(f"warning: {file} is truncated ({log.truncation_reason}); replaying up to the cut", err=True)
    last_particles: dict[str, Any] = {}

    def keep_particles(tick: ReplayedTick, localizer: Any) -> None:
        last_particles["p"] = getattr(localizer, "particles", None)

    try:
        if publish:
            with contextlib.ExitStack() as stack:
                time_base = int(log.metadata.get("time_base_ns", 0))
                live = stack.enter_context(
                    live_server(foxglove_address, recipe.boundary, publish_id, time_base_ns=time_base)
                )
                bus = stack.enter_context(open_bus(publish_id, zenoh_config))
                publisher = Publisher(bus, log, rate, live)

                def both(tick: ReplayedTick, localizer: Any) -> None:
                    publisher(tick, localizer)
                    keep_particles(tick, localizer)

                result = replay(log, overrides, on_tick=both)
        else:
            result = replay(log, overrides, on_tick=keep_particles if plot else None)
    except (SettingsError, BusError) as exc:
        raise click.ClickException(str(exc)) from None
    if plot is not None:
        plot_run(plot, result, log, last_particles.get("p"))
    summary = {
        "identical": result.identical,
        "mismatches": result.mismatches,
        "first_mismatch": result.first_mismatch,
        "ticks": result.ticks,
        "compared": result.compared,
        "localized": result.localized,
        "truncated": result.truncated,
        "overrides": list(overrides),
        "final": result.final,
        "plot": str(plot) if plot else None,
    }
    if as_json:
        click.echo(json.dumps(summary))
    else:
        click.echo(_text(result, overrides))
    return 0 if result.identical or overrides else 1


def _text(result: ReplayResult, overrides: tuple[str, ...]) -> str:
    verdict = "localized" if result.localized else "not localized"
    if result.identical:
        head = f"replayed {result.ticks} ticks: identical to the recorded estimates (bit for bit)"
    elif overrides:
        head = (
            f"replayed {result.ticks} ticks with {', '.join(overrides)}: {result.mismatches} ticks differ from the log"
        )
    else:
        head = (
            f"replayed {result.ticks} ticks: {result.mismatches} of {result.compared} differ from the recorded "
            f"estimates (first at tick {result.first_mismatch}) - the run is NOT reproduced"
        )
    return f"{head}; {verdict} at the end"
