"""`antnav run`: the onboard loop on a real Create 2 (what a robot owner runs on the laptop)."""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import click
from click.core import ParameterSource

from antnav.cli.common import (
    FLOOR_SENSOR,
    OUTPUT_FILE,
    ROBOT_PORT,
    ROBOT_TIMEOUT,
    SETTINGS_FILE,
    SETTINGS_OUTPUT,
    baud_option,
    boundary_option,
    brc_option,
    check_brc,
    foxglove_option,
    json_option,
    map_option,
    marking_overrides,
    max_speed_option,
    overrides_option,
    overwrite_option,
    refuse_existing_record,
    robot_id_option,
    seed_option,
    zenoh_config_option,
)
from antnav.driver.errors import LowBattery
from antnav.driver.floor_signal import FloorSpec, parse_floor_spec
from antnav.driver.interface import Robot
from antnav.hil.loop import Loop, LoopConfig, LoopResult, RemoteControl, Terminated, raise_on_termination
from antnav.hil.recorder import Recorder, RecorderError
from antnav.hil.runtime import (
    DEFAULT_FLOOR_SPEC,
    DEFAULT_METHOD,
    RunSettings,
    SettingsError,
    build_localizer,
    package_version,
    run_info,
    save_calibration,
)
from antnav.hil.state import TickRecord
from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.config import ConfigError, Method, make_config
from antnav.localization.marking import BoundaryMarking
from antnav.transport.foxglove_live import LiveServer, LiveServerError
from antnav.transport.zenoh_bus import Bus, BusError, RobotIdInUse, open_loop_bus, remote_control_problem

#: The live status line is redrawn at most this often (wall seconds).
STATUS_PERIOD = 0.1
#: `run --until localized` gives up after this many robot seconds unless told otherwise (half an hour:
#: localizations on the shipped maps take 200-300 s; the map family's slowest median was 932 s).
DEFAULT_TIMEOUT = 1800.0


def _localizer_status(record: TickRecord) -> str:
    from antnav.cli.view import status_text

    return status_text(record.state_message(""))


class StatusLine:
    """The live one-line status: redrawn in place on a terminal, a line per phase change otherwise.

    ``describe`` makes the line from a tick's record (default: the localizer's phase, pose and frames)."""

    def __init__(self, stream: TextIO | None = None, describe: Callable[[TickRecord], str] | None = None) -> None:
        self.stream = stream or sys.stderr  # looked up now: sys.stderr may have been replaced since import
        self.tty = self.stream.isatty()
        self.describe = describe or _localizer_status
        self._last_draw = 0.0
        self._phase = ""

    def __call__(self, record: TickRecord) -> None:
        now = time.monotonic()
        if self.tty and now - self._last_draw >= STATUS_PERIOD:
            self._last_draw = now
            self.stream.write("\r\x1b[2K" + self.describe(record))
            self.stream.flush()
        elif not self.tty and record.phase != self._phase:
            self.stream.write(self.describe(record) + "\n")
            self.stream.flush()
        self._phase = record.phase

    def close(self) -> None:
        if self.tty and self._last_draw:
            self.stream.write("\n")
            self.stream.flush()


@dataclass(frozen=True)
class RunOptions:
    """Everything `run` and `demo` share about one loop session."""

    boundary: BoundaryMap
    robot_id: str = "robot"
    method: str = DEFAULT_METHOD
    overrides: tuple[str, ...] = ()
    seed: int = 0
    record: Path | None = None
    overwrite: bool = False
    zenoh_config: Path | None = None
    until: str = "localized"
    timeout: float | None = None
    allow_remote_control: bool = False
    status: bool = True
    #: Write the learned odometry calibration there (an [odometry] section) when the run ends.
    save_calibration: Path | None = None


def check_options(options: RunOptions) -> None:
    """Check what the options mean together now, before any port is opened: an existing --record without
    --overwrite, --allow-remote-control without a config that authenticates peers, and the localizer
    configuration (a bad method, override or combination of them) are usage errors (exit 2), not failures
    after the robot was put in Full mode."""
    refuse_existing_record(options.record, options.overwrite)
    if options.allow_remote_control and (problem := remote_control_problem(options.zenoh_config)) is not None:
        raise click.BadParameter(problem, param_hint="--allow-remote-control")
    try:
        make_config(options.method, list(options.overrides), map_name=options.boundary.name)
    except ConfigError as exc:
        raise click.UsageError(str(exc)) from None


@contextlib.contextmanager
def live_server(
    address: tuple[str, int] | None, boundary: BoundaryMap, robot_id: str, **kwargs: Any
) -> Iterator[LiveServer | None]:
    """The Foxglove live server of ``--foxglove`` (None without it), started before any robot is touched.

    A taken port or a host that is not this machine's is a usage error (exit 2) naming the address.
    """
    if address is None:
        yield None
        return
    try:
        server = LiveServer(*address, boundary, robot_id=robot_id, **kwargs)
    except LiveServerError as exc:
        raise click.BadParameter(str(exc), param_hint="--foxglove") from None
    with server:
        click.echo(f"foxglove: {server.url} (Foxglove app: Open connection > Foxglove WebSocket)", err=True)
        yield server


def execute(
    robot: Robot,
    options: RunOptions,
    *,
    backend: str,
    truth: Callable[[float], tuple[float, Any]] | None = None,
    extra_info: dict[str, Any] | None = None,
    bus: Bus | None = None,
    live: LiveServer | None = None,
) -> LoopResult:
    """Build the localizer for ``robot``, open Zenoh (unless the caller opened ``bus`` with
    :func:`open_loop_bus` before the robot, as the commands do) and the log, run the loop; every exit
    stops the wheels.

    ``live`` (from :func:`live_server`) serves the run to the Foxglove app. With a log, the recorder's writer
    thread forwards what it encodes anyway (the log shares the server's time base) and the loop has nothing
    more to do; without one, the loop hands its records to the server's own thread.
    """
    localizer, params = build_localizer(
        options.boundary, options.method, options.overrides, options.seed, tuple(robot.sensor_offset)
    )
    info = run_info(
        options.boundary,
        method=options.method,
        overrides=options.overrides,
        params=params,
        seed=options.seed,
        sensor_offset=tuple(robot.sensor_offset),
        robot_id=options.robot_id,
        backend=backend,
        **(extra_info or {}),
    )
    status = StatusLine() if options.status else None
    recorder = None
    try:
        with contextlib.ExitStack() as stack:
            if bus is None:
                bus = stack.enter_context(open_loop_bus(options.robot_id, options.zenoh_config, backend))
            if options.status:
                where = ", ".join(bus.listen_endpoints) or "as configured"
                click.echo(f"zenoh: antnav/{options.robot_id}/... on {where} (`antnav view` finds it here)", err=True)
            if options.record is not None:
                recorder = Recorder(
                    options.record,
                    info,
                    options.boundary,
                    robot_id=options.robot_id,
                    overwrite=options.overwrite,
                    # A simulator waits for the disk (nothing is late there); a real robot's log may drop.
                    lossless=not getattr(robot, "real_time", True),
                    time_base_ns=live.time_base_ns if live is not None else None,
                    forward=live.send if live is not None else None,
                )
            remote = RemoteControl() if options.allow_remote_control else None
            config = LoopConfig(robot_id=options.robot_id, until=options.until, timeout=options.timeout)
            loop = Loop(
                robot,
                localizer,
                options.boundary,
                config,
                bus=bus,
                recorder=recorder,
                live=live if recorder is None else None,
                remote=remote,
                truth=truth,
                on_tick=status,
            )
            with raise_on_termination():
                return loop.run()
    finally:
        if status is not None:
            status.close()
        if recorder is not None:
            recorder.close()
        if options.save_calibration is not None:
            _save_calibration(options.save_calibration, localizer, options.boundary.name)


def _save_calibration(path: Path, localizer: Any, map_name: str) -> None:
    """Keep what the run learned about the robot's odometry for the next run (however the run ended)."""
    calibration = localizer.calibration.as_dict()
    if not calibration["updates"]:
        click.echo(
            f"antnav: {path} not written: the run learned no odometry calibration (it needs a few "
            "metres of boundary followed after it localized)",
            err=True,
        )
        return
    note = f"odometry calibration learned by antnav {package_version()} on map {map_name!r}"
    save_calibration(path, calibration, note)
    click.echo(
        f"antnav: wrote {path}: wheel_base_scale {calibration['wheel_base_scale']:.4f}, "
        f"wheel_ratio {calibration['wheel_ratio']:.4f} (use it with --config)",
        err=True,
    )


#: Said on every run on a taped field while the bench measures it as unreliable (README, "Fields marked by tape").
TAPE_WARNING = (
    "antnav: warning: localization on a field marked by tape is experimental: with 5 cm tape the bench "
    "localizes 94 runs in 100 within 20 minutes (median 4-7 minutes) and said localized at a wrong place "
    "in 1 run of 200; check the pose before trusting it"
)


def result_json(result: LoopResult) -> dict[str, Any]:
    """The fields of `run --json` (and the first fields of `demo --json`)."""
    last = result.last
    state = last.state_message("") if last is not None else {}
    summary = result.stats.summary()
    return {
        "phase": state.get("phase", "not started"),
        "localized": result.localized,
        "pose": state.get("pose"),
        "cov": state.get("cov"),
        "robot_time": last.robot_time if last is not None else 0.0,
        "run_time": round(result.run_time, 6),
        "ticks": summary["ticks"],
        "frames_good": last.frames_good if last is not None else 0,
        "frames_bad": last.frames_bad if last is not None else 0,
        "reason": result.reason,
        "odometry_calibration": state.get("odometry_calibration"),
        "loop": summary,
    }


def result_text(result: LoopResult) -> str:
    from antnav.cli.view import status_text

    if result.last is None:
        return f"ended ({result.reason}) before the first tick"
    verdict = "localized" if result.localized else f"NOT localized ({result.reason})"
    return f"{verdict}: {status_text(result.last.state_message(''))}"


def run_guarded(body: Callable[[], int]) -> int:
    """One-line errors for the failures a run can meet that are not RobotError/MapError."""
    try:
        return body()
    except RobotIdInUse as exc:
        raise click.BadParameter(str(exc), param_hint="--robot-id") from None
    except (SettingsError, BusError, RecorderError) as exc:
        raise click.ClickException(str(exc)) from None
    except Terminated as exc:
        click.echo(f"antnav: terminated ({exc.signal_name}); wheels stopped", err=True)
        return 128 + exc.signum


def sensor_option(fn: Callable[..., Any]) -> Callable[..., Any]:
    return click.option(
        "--sensor",
        type=FLOOR_SENSOR,
        default=None,
        help=f"Binary floor sensor: cliff:<left|front-left|front-right|right>[:threshold=N][:field=bright|dark] "
        f"or can:... (default: the config file's [floor] spec, else {DEFAULT_FLOOR_SPEC}).",
    )(fn)


def config_option(help: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--config FILE``: a run settings file (TOML), read and checked while click parses; the command gets
    ``settings``, a RunSettings or None."""
    return click.option("--config", "settings", type=SETTINGS_FILE, default=None, help=help)


@click.command("run")
@click.option(
    "--port",
    required=True,
    type=ROBOT_PORT,
    help="Serial port of the Create 2 (/dev/ttyUSB0, a pty path, socket://host:port).",
)
@map_option
@sensor_option
@config_option(
    "TOML settings: [floor] spec = ... (from `antnav calibrate`), [odometry] (from --save-calibration), "
    "[localizer] overrides."
)
@click.option("--record", type=OUTPUT_FILE, default=None, help="Write an MCAP log (its folder must exist).")
@overwrite_option
@click.option(
    "--save-calibration",
    type=SETTINGS_OUTPUT,
    default=None,
    help="When the run ends, write the odometry calibration it learned (wheel-base scale, wheel ratio) as the "
    "[odometry] section of this settings file (other sections kept); the next run's --config starts from it.",
)
@robot_id_option("robot")
@zenoh_config_option
@click.option("--until", type=click.Choice(["localized", "forever"]), default="localized", show_default=True)
@click.option(
    "--timeout",
    type=ROBOT_TIMEOUT,
    default=None,
    help=f"Robot seconds after which the run gives up (exit 1), or 'none' for no limit [default: "
    f"{DEFAULT_TIMEOUT:g} with --until localized, none with --until forever].",
)
@max_speed_option(
    default=None,
    what="Cap on the drive commands: the faster wheel never exceeds it, both wheels scaled together so each "
    "command's curvature is kept (the path's shape stays, it is driven slower)",
)
@click.option(
    "--dock",
    is_flag=True,
    help="End the run (localized, timeout, remote stop, low battery) with Seek Dock (143): the robot drives onto "
    "its home base by itself instead of waiting in Passive.",
)
@baud_option
@brc_option
@click.option(
    "--method",
    type=click.Choice([m.value for m in Method]),
    default=None,
    help="Localizer method (default: the config file's, else antnav).",
)
@overrides_option
@seed_option
@click.option(
    "--allow-remote-control",
    is_flag=True,
    help="Accept pause/resume/stop on antnav/<robot-id>/command (stop is always honoured then); needs a "
    "--zenoh-config that authenticates peers and denies by default (docs/remote-control.md).",
)
@boundary_option(default=None)
@foxglove_option
@json_option
def command(
    port: str,
    boundary: BoundaryMap,
    sensor: FloorSpec | None,
    settings: RunSettings | None,
    record: Path | None,
    overwrite: bool,
    save_calibration: Path | None,
    robot_id: str,
    zenoh_config: Path | None,
    until: str,
    timeout: float | None,
    max_speed: float | None,
    dock: bool,
    baud: int,
    brc: str | None,
    method: str | None,
    overrides: tuple[str, ...],
    seed: int,
    allow_remote_control: bool,
    boundary_marking: BoundaryMarking | None,
    foxglove_address: tuple[str, int] | None,
    as_json: bool,
) -> int:
    """Localize a Create 2 on MAP; exit 0 once localized (1 on --timeout with localized: false, and when the
    robot refuses: on its charger, a safety stop). A field marked by tape: --boundary line:WIDTH (or
    ``[floor] boundary = "line:0.05"`` in the --config file); the floor sensor's "field" side is the floor."""
    if timeout is None and click.get_current_context().get_parameter_source("timeout") == ParameterSource.DEFAULT:
        timeout = DEFAULT_TIMEOUT if until == "localized" else None
    check_brc(port, brc)
    settings = settings or RunSettings()
    floor = sensor or parse_floor_spec(settings.floor_spec or DEFAULT_FLOOR_SPEC)  # the file's was checked
    marking = boundary_marking or settings.marking
    if marking.tape:
        click.echo(TAPE_WARNING, err=True)
    options = RunOptions(
        boundary=boundary,
        robot_id=robot_id,
        method=method or settings.method or DEFAULT_METHOD,
        overrides=(*settings.overrides, *marking_overrides(marking), *overrides),
        seed=seed,
        record=record,
        overwrite=overwrite,
        zenoh_config=zenoh_config,
        until=until,
        timeout=timeout,
        allow_remote_control=allow_remote_control,
        save_calibration=save_calibration,
    )
    check_options(options)  # everything is checked before the port is opened

    def body() -> int:
        from antnav.driver.create2 import Create2

        with (
            open_loop_bus(robot_id, zenoh_config, "antnav run") as bus,
            live_server(foxglove_address, boundary, robot_id) as live,
            Create2(port, floor=floor, baud=baud, brc=brc, max_speed=max_speed) as robot,
        ):
            info = {
                "port": port,
                "floor": str(floor),
                "boundary_marking": str(marking),
                "baud": baud,
                "brc": brc,
                "max_speed": max_speed,
                "dock": dock,
            }
            try:
                result = execute(robot, options, backend="create2", extra_info=info, bus=bus, live=live)
            except LowBattery:
                if dock:
                    robot.seek_dock()
                    click.echo("antnav: battery low: the robot is seeking its dock", err=True)
                raise
            if dock:
                robot.seek_dock()
        click.echo(json.dumps(result_json(result)) if as_json else result_text(result))
        return 0 if result.localized else 1

    return run_guarded(body)
