"""`antnav calibrate`: measure a cliff sensor over field and outside, propose a threshold, save it.

The robot starts over the field; during the recording the user pushes it across the boundary and back
(or ``--creep`` drives it slowly straight ahead, towards the boundary). The two clusters of signal
strength give the threshold between them and its margin; with one cluster only it refuses. The result
goes into the ``[floor]`` table of a TOML file that ``antnav run --config FILE`` reads (other tables
of an existing file are kept).
"""

from __future__ import annotations

import tomllib
from datetime import datetime
from pathlib import Path
from typing import Any

import click
import tomli_w

from antnav.cli.common import OUTPUT_FILE, ROBOT_PORT, Checked, Number, baud_option, brc_option, check_brc
from antnav.driver.create2 import Create2
from antnav.driver.floor_signal import (
    DEFAULT_CLIFF_SENSOR,
    WEAK_MARGIN_SIGMAS,
    Calibration,
    CliffFloorSpec,
    calibrate_threshold,
    parse_floor_spec,
)
from antnav.driver.interface import RobotTimeout

#: --creep: slow enough to read many frames on each side of the boundary line (0.75 mm per frame).
CREEP_SPEED = 0.05
#: Wall seconds without a sample after which the recording gives up.
SAMPLE_WAIT = 1.0


def _cliff_sensor(text: str) -> CliffFloorSpec:
    """A cliff floor sensor spec (a CAN sensor sends its bit: nothing to calibrate)."""
    spec = parse_floor_spec(text)
    if not isinstance(spec, CliffFloorSpec):
        raise ValueError(f"{text!r}: only cliff sensors are calibrated (a CAN sensor sends its bit)")
    return spec


def _record(robot: Create2, packet_id: int, seconds: float, creep: bool) -> list[int]:
    """The sensor's signal over ``seconds`` of robot time, with a progress line on stderr every second."""
    values: list[int] = []
    start: float | None = None
    next_report = 1.0
    retried = False
    while True:
        try:
            sample = robot.next_sample(SAMPLE_WAIT)
        except RobotTimeout:
            if retried:
                raise
            retried = True  # one hiccup of the stream is survivable; two in a row are not
            continue
        retried = False
        if creep:
            robot.drive(CREEP_SPEED, 0.0)  # every frame: the driver's command watchdog wants fresh commands
        start = sample.robot_time if start is None else start
        elapsed = sample.robot_time - start
        if elapsed >= seconds:
            robot.stop()
            return values
        values.append(sample.packets[packet_id])
        if elapsed >= next_report:
            click.echo(f"recording {elapsed:4.0f}/{seconds:.0f} s   signal {values[-1]:4d}", err=True)
            next_report += 1.0


def _write_config(path: Path, calibration: Calibration, seconds: float) -> None:
    doc: dict[str, Any] = {}
    if path.exists():
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise click.ClickException(f"cannot update {path}: {exc}; choose another --output") from None
    doc["floor"] = {
        "spec": calibration.spec,
        "field_level": round(calibration.field_level, 1),
        "field_sigma": round(calibration.field_sigma, 1),
        "outside_level": round(calibration.outside_level, 1),
        "outside_sigma": round(calibration.outside_sigma, 1),
        "margin": round(calibration.margin, 1),
        "margin_sigmas": round(calibration.margin_sigmas, 1),
        "frames": calibration.frames,
    }
    header = (
        f"# [floor] written by `antnav calibrate` on {datetime.now().isoformat(timespec='seconds')}: "
        f"{calibration.frames} frames over {seconds:g} s.\n# Use it with: antnav run --config {path}\n"
    )
    try:
        path.write_text(header + tomli_w.dumps(doc), encoding="utf-8")
    except OSError as exc:
        raise click.ClickException(f"cannot write {path}: {exc.strerror}") from None


@click.command("calibrate")
@click.option(
    "--port", required=True, type=ROBOT_PORT, help="Serial port of the robot (/dev/ttyUSB0, a pty, socket://host:port)."
)
@click.option(
    "--sensor",
    type=Checked("SPEC", _cliff_sensor),
    default=f"cliff:{DEFAULT_CLIFF_SENSOR}",
    show_default=True,
    help="Cliff sensor to calibrate: cliff:<left|front-left|front-right|right>[:field=bright|dark].",
)
@click.option("--seconds", type=Number(min=1.0), default=20.0, show_default=True, help="Recording time (robot s).")
@click.option(
    "--output",
    type=OUTPUT_FILE,
    default=Path("antnav.toml"),
    show_default=True,
    help="TOML file to write the [floor] spec to (other tables of an existing file are kept).",
)
@click.option("--creep", is_flag=True, help=f"Drive straight ahead at {CREEP_SPEED} m/s instead of being pushed.")
@baud_option
@brc_option
def command(
    port: str, sensor: CliffFloorSpec, seconds: float, output: Path, creep: bool, baud: int, brc: str | None
) -> None:
    """Propose a cliff-sensor threshold from a recording over field and outside, and save it.

    Start with the robot over the field. During the recording push it across the boundary and back a
    few times (do not lift it), or pass --creep with the robot facing the boundary.
    """
    check_brc(port, brc)
    packet_id = sensor.packet_ids[0]
    how = f"creeping ahead at {CREEP_SPEED} m/s" if creep else "push the robot across the boundary and back"
    click.echo(f"recording cliff {sensor.sensor} for {seconds:g} s: {how}", err=True)
    with Create2(port, floor=sensor, baud=baud, brc=brc) as robot:
        values = _record(robot, packet_id, seconds, creep)
    try:
        calibration = calibrate_threshold(values, sensor.sensor, sensor.field)
    except ValueError as exc:
        raise click.ClickException(str(exc)) from None
    _write_config(output, calibration, seconds)
    click.echo(
        f"threshold {calibration.threshold}: field ({calibration.field}) {calibration.field_level:.0f} +- "
        f"{calibration.field_sigma:.0f}, outside {calibration.outside_level:.0f} +- {calibration.outside_sigma:.0f}, "
        f"margin {calibration.margin:.0f} counts ({calibration.margin_sigmas:.1f} sigma)"
    )
    if calibration.margin_sigmas < WEAK_MARGIN_SIGMAS:
        click.echo("warning: the two levels are close; expect a noisy floor signal", err=True)
    click.echo(f"wrote [floor] spec = {calibration.spec!r} to {output}; run: antnav run --config {output}")
