"""`antnav replay FILE.mcap`: re-run the localizer on a recorded run; exact reproduction, what-ifs, plots."""

from __future__ import annotations

import contextlib
import json
import math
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
from antnav.hil.log_reader import LogFormatError, LogReader, open_log
from antnav.hil.loop import PARTICLE_PERIOD
from antnav.hil.replay import ReplayedTick, ReplayResult, replay
from antnav.hil.runtime import SettingsError, recipe_from_run_info
from antnav.hil.state import particles_message, pose_array, pose_dict
from antnav.transport.foxglove_live import LiveServer
from antnav.transport.zenoh_bus import Bus, BusError, RobotIdInUse, open_loop_bus, validate_robot_id

#: Exit status of a log with ticks missing inside it (damaged chunks, recorder drops) whose remaining
#: estimates reproduce (0: reproduced, 1: NOT reproduced, 2: not an antnav log or bad options).
EXIT_DAMAGED = 3
#: Points kept per path for --plot: a whole run at any length, thinned evenly (every 2nd, 4th, ... point).
PLOT_POINTS = 20_000


class Publisher:
    """Streams a replay to Zenoh (and Foxglove live) at ``rate`` times robot time (0: as fast as possible), like
    a live loop: the replayed states and particles, the recorded truth, the phase changes."""

    def __init__(self, bus: Bus, log: LogReader, rate: float, live: LiveServer | None = None) -> None:
        self.bus = bus
        self.live = live
        self.rate = rate
        self._started: float | None = None
        self._t0 = 0.0
        self._last_particles = -1e9
        self._phase = ""
        geojson = log.metadata["map_geojson"]
        bus.declare_queryable("map", lambda: geojson)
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
            if tick.truth is not None:
                self.bus.publish("truth", {"robot_time": tick.robot_time, "pose": pose_dict(tick.truth)})
                if self.live is not None:
                    self.live.truth(tick.robot_time, tick.truth)


class ThinnedPath:
    """At most ``limit`` points of a path of any length, evenly spaced: when full, every other point goes
    and only every 2nd (4th, ...) new one is kept (bounded memory for a plot of a whole day of log)."""

    def __init__(self, limit: int = PLOT_POINTS) -> None:
        self.limit = limit
        self.points: list[Any] = []
        self._stride = 1
        self._seen = 0

    def add(self, point: Any) -> None:
        if self._seen % self._stride == 0:
            self.points.append(point)
            if len(self.points) > self.limit:
                self.points = self.points[::2]
                self._stride *= 2
        self._seen += 1


class PlotData:
    """What --plot draws, gathered tick by tick: thinned paths and the last particle set."""

    def __init__(self) -> None:
        self.estimates = ThinnedPath()
        self.truths = ThinnedPath()
        self.particles: Any = None
        self._last_truth: Any = None

    def __call__(self, tick: ReplayedTick, localizer: Any) -> None:
        self.particles = getattr(localizer, "particles", None)
        pose = tick.state.get("pose")
        if pose is not None:
            self.estimates.add(pose_array(pose))
        if tick.truth is not None and tick.truth is not self._last_truth:
            self._last_truth = tick.truth
            self.truths.add(tick.truth)


def plot_run(path: Path, result: ReplayResult, log: LogReader, data: PlotData) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from antnav.evaluation.plotting import RunArtists

    fig, ax = plt.subplots(figsize=(8, 7))
    artists = RunArtists(ax, result.boundary)
    final = result.final or {}
    title = f"{log.path.name}: {final.get('phase', '?')} after {final.get('robot_time', 0.0):.1f} s"
    artists.update(estimates=data.estimates.points, truths=data.truths.points, particles=data.particles, title=title)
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
    """Re-run the localizer on FILE's recorded inputs; exit 1 if the recorded estimates are not reproduced,
    3 if the log is damaged (ticks lost inside it) but what remains reproduces. Reproduced means bit for bit
    on the machine that recorded it; elsewhere within floating-point rounding (`max_difference`)."""
    if foxglove_address is not None and not publish:
        raise click.UsageError("--foxglove streams the replay live: add --publish (and --rate for its speed)")
    try:
        log = open_log(file)
    except LogFormatError as exc:
        raise click.BadParameter(str(exc), param_hint="FILE") from None
    with log:
        try:
            recipe = recipe_from_run_info(log.metadata, overrides)  # a damaged log is refused before anything starts
            publish_id = validate_robot_id(robot_id or str(log.metadata.get("robot_id", "robot")))
        except (SettingsError, BusError) as exc:
            raise click.BadParameter(f"{str(file)!r}: {exc}", param_hint="FILE") from None
        plot_data = PlotData() if plot is not None else None
        try:
            if publish:
                with contextlib.ExitStack() as stack:
                    bus = stack.enter_context(open_loop_bus(publish_id, zenoh_config, "antnav replay --publish"))
                    time_base = int(log.metadata.get("time_base_ns", 0))
                    live = stack.enter_context(
                        live_server(foxglove_address, recipe.boundary, publish_id, time_base_ns=time_base)
                    )
                    publisher = Publisher(bus, log, rate, live)

                    def both(tick: ReplayedTick, localizer: Any) -> None:
                        publisher(tick, localizer)
                        if plot_data is not None:
                            plot_data(tick, localizer)

                    result = replay(log, overrides, on_tick=both)
            else:
                result = replay(log, overrides, on_tick=plot_data)
        except RobotIdInUse as exc:
            raise click.BadParameter(str(exc), param_hint="--robot-id") from None
        except (SettingsError, BusError) as exc:
            raise click.ClickException(str(exc)) from None
        if log.truncated:
            click.echo(f"warning: {file} is truncated ({log.truncation_reason}); replayed up to the cut", err=True)
        if result.damaged:
            click.echo(f"warning: {file} is damaged: {_damage_text(result)}", err=True)
        if plot is not None and plot_data is not None:
            plot_run(plot, result, log, plot_data)
    summary = {
        "identical": result.identical,
        "reproduced": result.reproduced,
        "max_difference": result.max_difference if math.isfinite(result.max_difference) else None,
        "mismatches": result.mismatches,
        "first_mismatch": result.first_mismatch,
        "ticks": result.ticks,
        "compared": result.compared,
        "localized": result.localized,
        "truncated": result.truncated,
        "damaged": result.damaged,
        "ticks_lost": result.ticks_lost,
        "damaged_chunks": result.damaged_chunks,
        "bytes_skipped": result.bytes_skipped,
        "uncompared": result.uncompared,
        "overrides": list(overrides),
        "final": result.final,
        "plot": str(plot) if plot else None,
    }
    if as_json:
        click.echo(json.dumps(summary))
    else:
        click.echo(_text(result, overrides))
    if not (result.reproduced or overrides):
        return 1
    return EXIT_DAMAGED if result.damaged else 0


def _damage_text(result: ReplayResult) -> str:
    return (
        f"{result.ticks_lost} ticks lost ({result.damaged_chunks} damaged regions, {result.bytes_skipped} bytes "
        f"skipped); the {result.uncompared} ticks after the first loss were re-run without the lost inputs and "
        "not compared"
    )


def _text(result: ReplayResult, overrides: tuple[str, ...]) -> str:
    verdict = "localized" if result.localized else "not localized"
    if result.identical:
        upto = " up to the first lost tick" if result.damaged else ""
        head = f"replayed {result.ticks} ticks: identical to the recorded estimates{upto} (bit for bit)"
    elif result.reproduced and not overrides:
        head = (
            f"replayed {result.ticks} ticks: the recorded estimates reproduced within floating-point rounding "
            f"(largest difference {result.max_difference:.1e}; {result.mismatches} ticks not bit for bit, as on "
            "another machine or numpy build)"
        )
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
