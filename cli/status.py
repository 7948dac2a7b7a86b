"""`antnav status`: look at the robot before trusting it: mode, battery, charger, cliff signals, bumpers.

A read-only session (the Create2 driver with ``drive=False``): Start puts the robot in Passive (where it
keeps charging), nothing moves, and the robot is left in Passive. ``--reset`` also reboots it (Reset, 7)
to read the firmware version from its banner: a few seconds on a real robot.
"""

from __future__ import annotations

import json

import click

from antnav.cli.common import ROBOT_PORT, baud_option, brc_option, check_brc, json_option
from antnav.driver.interface import RobotTimeout
from antnav.driver.status import STATUS_PACKETS, status_report, status_text

#: Wall seconds to wait for each sample.
SAMPLE_WAIT = 1.0


@click.command("status")
@click.option(
    "--port",
    required=True,
    type=ROBOT_PORT,
    help="Serial port of the Create 2 (/dev/create2, /dev/ttyUSB0, rfc2217://...).",
)
@json_option
@click.option(
    "--reset",
    is_flag=True,
    help="Also reboot the robot (Reset, 7) and report the firmware version from its banner (takes seconds).",
)
@click.option(
    "--samples",
    type=click.IntRange(1, 1000),
    default=10,
    show_default=True,
    help="Stream frames to read (15 ms apart): the cliff signals are reported from each.",
)
@baud_option
@brc_option
def command(port: str, as_json: bool, reset: bool, samples: int, baud: int, brc: str | None) -> int:
    """Report the robot's OI mode, battery, charging state and chargers, cliff signals, encoders, bumpers and
    wheel drops, and the baud rate it talks at, without moving it (it stays in Passive)."""
    check_brc(port, brc)
    from antnav.driver.create2 import Create2

    with Create2(port, baud=baud, brc=brc, drive=False, extra_packets=STATUS_PACKETS) as robot:
        if reset:
            click.echo("resetting the robot to read its banner (a few seconds)...", err=True)
        banner = robot.reset() if reset else None
        packets = [_next(robot).packets for _ in range(samples)]
        report = status_report(
            packets,
            port=port,
            baud=robot.session.baud,
            connected_at=baud,
            mode_before=robot.mode_before,
            banner=banner,
        )
    click.echo(json.dumps(report) if as_json else status_text(report))
    return 0


def _next(robot):  # type: ignore[no-untyped-def]
    """The next sample, over one scheduling hiccup of this laptop (two in a row are a lost stream)."""
    try:
        return robot.next_sample(SAMPLE_WAIT)
    except RobotTimeout:
        return robot.next_sample(SAMPLE_WAIT)
