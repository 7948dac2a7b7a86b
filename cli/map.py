"""`antnav map record`: make the map by driving one lap of the boundary with the wall follower.

The robot follows the boundary (the localizer's wall follower) until the traced shape repeats its own
beginning, closes the loop to take out the odometry's drift, simplifies the lap to a polygon and writes it as
GeoJSON that ``--map`` accepts (antnav.mapping). The map's frame is the robot's start odometry frame: x
forward and y to the left of where it stood, in metres. ``--port mock`` records a simulated Create 2 on a
pseudo-terminal (``--map`` is then the simulated field, with ``--world``), and the JSON compares the
recorded map with the true one.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any

import click
from click.core import ParameterSource

from antnav.cli.common import (
    FRACTION,
    OUTPUT_FILE,
    POSITIVE,
    ROBOT_TIMEOUT,
    SEED,
    SETTINGS_OUTPUT,
    Group,
    Number,
    baud_option,
    brc_option,
    check_brc,
    json_option,
    map_option,
    max_speed_option,
    overrides_option,
    robot_port_problem,
    world_options,
)
from antnav.cli.mock import StartPose
from antnav.cli.run import StatusLine, config_option, run_guarded, sensor_option
from antnav.driver.floor_signal import FloorSpec, parse_floor_spec
from antnav.firmware_mock.profiles import WorldProfile
from antnav.hil.loop import Loop, LoopConfig, raise_on_termination
from antnav.hil.runtime import DEFAULT_FLOOR_SPEC, RunSettings, package_version
from antnav.hil.runtime import save_calibration as save_calibration_section
from antnav.hil.state import TickRecord
from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.config import ConfigError, make_config
from antnav.mapping.lap_recorder import LapRecorder, MapRecording, RecordingError
from antnav.mapping.polygon import PolygonConfig

#: ``--port mock``: a simulated Create 2 on a pseudo-terminal, served by this process.
MOCK_PORT = "mock"
#: Options that describe the simulated robot (parameter name: option): only with --port mock.
MOCK_OPTIONS = {
    "boundary": "--map",
    "world_name": "--world",
    "world": "--world-set",
    "speed": "--speed",
    "noise": "--noise",
    "seed": "--seed",
    "start": "--start",
}
#: Robot seconds a recording may take unless told otherwise: 40 minutes, a 1.4-lap drive round a 130 m
#: boundary at the wall follower's 0.08-0.09 m/s average (a 40 m field closes in about 700-850 s).
DEFAULT_TIMEOUT = 2400.0
#: The mock's robot time runs this many times faster than real time (as `antnav demo`).
MOCK_SPEED = 10.0


@click.group("map", cls=Group, no_args_is_help=True)
def command() -> None:
    """Make maps: `antnav map record` drives one lap of the boundary and writes it as GeoJSON."""


@command.command("record")
@click.option(
    "--port",
    required=True,
    help="Serial port of the Create 2 (/dev/create2, /dev/ttyUSB0, rfc2217://...), or 'mock' for a simulated one.",
)
@click.option(
    "--output", type=OUTPUT_FILE, required=True, help="Where to write the map (GeoJSON; its folder must exist)."
)
@click.option("--overwrite", is_flag=True, help="Replace --output if it exists.")
@sensor_option
@config_option(
    "TOML settings: [floor] spec (from `antnav calibrate`), [odometry] (from `antnav run --save-calibration`: a "
    "calibrated robot drifts less, so the lap closes more surely) and [localizer] overrides."
)
@overrides_option
@click.option(
    "--timeout",
    type=ROBOT_TIMEOUT,
    default=str(DEFAULT_TIMEOUT),
    show_default=True,
    help="Robot seconds after which the recording gives up (exit 1), or 'none' for no limit.",
)
@click.option(
    "--tolerance",
    type=Number(min=0.0, min_open=True, max=2.0),
    default=PolygonConfig().tolerance,
    show_default=True,
    help="Douglas-Peucker tolerance (m): no point of the traced lap is farther than this from the polygon.",
)
@click.option("--name", default=None, help="The map's name in the GeoJSON [the --output file's stem].")
@click.option(
    "--save-calibration",
    type=SETTINGS_OUTPUT,
    default=None,
    help="Write the odometry calibration the closed lap implied (wheel-base scale, wheel ratio) as the [odometry] "
    "section of this settings file (other sections kept), for `antnav run --config` and the next recording.",
)
@max_speed_option(default=None, what="Cap on the drive commands, as for `antnav run`")
@baud_option
@brc_option
@map_option
@world_options
@click.option(
    "--speed", type=POSITIVE, default=MOCK_SPEED, show_default=True, help="With --port mock: robot time runs N x."
)
@click.option("--noise", type=FRACTION, default=0.1, show_default=True, help="With --port mock: sensor noise factor.")
@click.option("--seed", type=SEED, default=0, show_default=True, help="With --port mock: its seed (start pose, noise).")
@click.option("--start", type=StartPose(), default=None, help="With --port mock: start pose x,y,theta [from --seed].")
@json_option
def record_command(
    port: str,
    output: Path,
    overwrite: bool,
    sensor: FloorSpec | None,
    settings: RunSettings | None,
    overrides: tuple[str, ...],
    timeout: float | None,
    tolerance: float,
    name: str | None,
    save_calibration: Path | None,
    max_speed: float | None,
    baud: int,
    brc: str | None,
    boundary: BoundaryMap,
    world: WorldProfile,
    speed: float,
    noise: float,
    seed: int,
    start: tuple[float, float, float] | None,
    as_json: bool,
) -> int:
    """Follow the boundary for a lap until the traced shape repeats its beginning, close the loop and write the
    map to --output (exit 0); exit 1 when no lap closed within --timeout or the robot refused.

    With --port mock, --map is the simulated field and --world its world; the robot never sees them."""
    ctx = click.get_current_context()
    given = [flag for name, flag in MOCK_OPTIONS.items() if ctx.get_parameter_source(name) != ParameterSource.DEFAULT]
    if port != MOCK_PORT and given:
        raise click.UsageError(f"{', '.join(given)}: only for a simulated robot; use with --port mock")
    if port != MOCK_PORT and (problem := robot_port_problem(port)) is not None:
        raise click.BadParameter(problem, param_hint="--port")
    if output.exists() and not overwrite:
        raise click.BadParameter(
            f"{str(output)!r} exists: pass --overwrite to replace it, or choose another path", param_hint="--output"
        )
    check_brc(port, brc)
    settings = settings or RunSettings()
    floor = sensor or parse_floor_spec(settings.floor_spec or DEFAULT_FLOOR_SPEC)
    try:
        config = make_config(settings.method or "antnav", [*settings.overrides, *overrides])
    except ConfigError as exc:
        raise click.UsageError(str(exc)) from None
    map_name = name or output.stem

    def body() -> int:
        from antnav.driver.create2 import Create2
        from antnav.firmware_mock.server import serve_mock

        mock = None
        with contextlib.ExitStack() as stack:
            device = port
            if port == MOCK_PORT:
                mock = stack.enter_context(
                    serve_mock(boundary, transport="pty", speed=speed, noise=noise, seed=seed, start=start, world=world)
                )
                device = mock.port
                start_pose = mock.world.start_pose.copy()
            robot = stack.enter_context(Create2(device, floor=floor, baud=baud, brc=brc, max_speed=max_speed))
            recorder = LapRecorder(config, robot.sensor_offset, polygon=PolygonConfig(tolerance), name=map_name)
            status = StatusLine(describe=lambda record: _status(record, recorder))
            loop = Loop(robot, recorder, None, LoopConfig(until="done", timeout=timeout), on_tick=status)
            try:
                with raise_on_termination():
                    result = loop.run()
            finally:
                status.close()
        if result.reason != "done":
            seconds = timeout if timeout is not None else recorder.time
            raise click.ClickException(
                f"no lap closed in {seconds:g} robot seconds ({recorder.traced:.1f} m of boundary traced, "
                f"{_losses(recorder.losses)}); give the robot more time (--timeout) or look at the floor signal "
                "(antnav calibrate)"
            )
        try:
            recording = recorder.result()
        except RecordingError as exc:
            raise click.ClickException(str(exc)) from None
        _write(output, recording)
        if save_calibration is not None:
            calibration = recording.summary()["odometry_calibration"]
            note = (
                f"odometry calibration implied by the lap antnav {package_version()} map record closed ({map_name!r})"
            )
            save_calibration_section(save_calibration, calibration, note)
        report: dict[str, Any] = {"output": str(output), "name": map_name, **recording.summary()}
        if mock is not None:
            from antnav.evaluation.map_record_bench import compare_with_truth

            comparison = compare_with_truth(recording.map, start_pose, mock.world.boundary)
            report["mock"] = {"world": world.name, "seed": seed, "truth": comparison.as_dict()}
        click.echo(json.dumps(report) if as_json else _text(report))
        return 0

    return run_guarded(body)


def _losses(count: int) -> str:
    return "the boundary never lost" if count == 0 else f"the boundary lost {count} time{'s' if count > 1 else ''}"


def _status(record: TickRecord, recorder: LapRecorder) -> str:
    return (
        f"{record.phase:<16} t={record.robot_time:8.1f} s  traced {recorder.traced:6.1f} m, "
        f"{_losses(recorder.losses)}  frames {record.frames_good}/{record.frames_bad} good/bad"
    )


def _write(path: Path, recording: MapRecording) -> None:
    """The map as GeoJSON, with how it was recorded in its properties; written whole or not at all."""
    doc = recording.map.to_geojson()
    recorded = {"by": f"antnav {package_version()} map record", **recording.summary()}
    doc["features"][0]["properties"]["recorded"] = recorded
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        raise click.ClickException(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None


def _text(report: dict[str, Any]) -> str:
    odometry = report["odometry_calibration"]
    lines = [
        f"wrote {report['output']}: {report['vertices']} vertices, circumference {report['circumference_m']:.2f} m, "
        f"area {report['area_m2']:.2f} m^2",
        f"lap closed after {report['lap_time_s']:.0f} robot seconds ({report['traced_m']:.1f} m traced, "
        f"{_losses(report['boundary_losses'])}); closure error {report['closure_error_m']:.2f} m, "
        f"{report['closure_heading_error_rad']:+.3f} rad, spread along the lap",
        f"odometry calibration the lap implied: wheel_base_scale {odometry['wheel_base_scale']:.4f}, "
        f"wheel_ratio {odometry['wheel_ratio']:.4f} (--save-calibration keeps it)",
        f"frame: {report['frame']}",
    ]
    if "mock" in report:
        t = report["mock"]["truth"]
        lines.append(
            f"against the true field: Hausdorff {t['hausdorff']:.3f} m after a rigid fit "
            f"({t['hausdorff_start_pose']:.3f} m placed by the start pose), area {t['area_error']:+.1%}"
        )
    return "\n".join(lines)
