"""`antnav drive`: drive a Create 2 from the keyboard, to see that the wheels, the cable and the robot work.

The keys and the hold-to-drive rule are hil/teleop.py's; this is the shell around them: the terminal in
cbreak mode (keys arrive one by one, unechoed; Ctrl-C still interrupts), the robot through the same
Create2 driver `antnav run` uses (its dead man, watchdogs and safety stops included), paced by the
robot's 15 ms stream.
"""

from __future__ import annotations

import contextlib
import os
import select
import sys
import termios
import time
import tty
from collections.abc import Iterator
from typing import TextIO

import click

from antnav.cli.common import ROBOT_PORT, baud_option, brc_option, check_brc, max_speed_option
from antnav.driver.interface import Robot, RobotTimeout
from antnav.hil.teleop import Key, KeyDecoder, Teleop

#: Turning in place (rad/s) before the speed cap: 1 rad/s is 0.12 m/s at each wheel.
TURN_RATE = 1.0
#: Wall seconds to wait for a sample, and without any before giving up.
SAMPLE_WAIT = 0.5
LOST_AFTER = 2.0
STATUS_PERIOD = 0.1
HELP = "arrows or WASD: drive while held | Space or any other key: stop | q: quit (the robot is left in Passive)"


@contextlib.contextmanager
def cbreak(fd: int) -> Iterator[None]:
    """The terminal at ``fd`` in cbreak mode (unbuffered, unechoed, signals on), restored on every way out."""
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def read_ready(fd: int) -> bytes:
    """What the terminal has for us now, without waiting."""
    ready, _, _ = select.select([fd], [], [], 0)
    return os.read(fd, 64) if ready else b""


def teleoperate(robot: Robot, teleop: Teleop, fd: int, out: TextIO) -> None:
    """Until q: keys from ``fd`` to drive commands, one per sample of the robot's stream."""
    decoder = KeyDecoder()
    last_sample = last_status = time.monotonic()
    try:
        while not teleop.quit:
            try:
                sample = robot.next_sample(SAMPLE_WAIT)
                last_sample = time.monotonic()
            except RobotTimeout:  # the driver has stopped the wheels; it recovers if the robot comes back
                if time.monotonic() - last_sample > LOST_AFTER:
                    raise
                sample = None
            now = time.monotonic()
            for key in decoder.feed(read_ready(fd), now):
                teleop.key(key, now)
            v, omega = teleop.command(now)
            robot.drive(v, omega)  # a safety stop (a bump, a wheel drop, a charger) raises here and ends it
            if now - last_status >= STATUS_PERIOD:
                last_status = now
                out.write("\r\x1b[2K" + _status(v, omega, teleop.motion, sample))
                out.flush()
    finally:
        out.write("\n")  # whatever ends it prints on a line of its own
        out.flush()


def _status(v: float, omega: float, motion: Key | None, sample: object) -> str:
    packets = getattr(sample, "packets", None)
    if not packets:
        return "no data from the robot: wheels stopped"
    battery = 100.0 * packets[25] / packets[26] if packets[26] else float("nan")
    doing = motion.value if motion is not None else "stopped"
    return f"{doing:8s} v {v:+.2f} m/s  omega {omega:+.2f} rad/s  battery {battery:3.0f} %"


@click.command("drive")
@click.option(
    "--port",
    required=True,
    type=ROBOT_PORT,
    help="Serial port of the Create 2 (/dev/create2, /dev/ttyUSB0, rfc2217://...).",
)
@max_speed_option(default=0.2, what="Driving speed forward and backward, and the cap on either wheel")
@baud_option
@brc_option
def command(port: str, max_speed: float, baud: int, brc: str | None) -> int:
    """Drive the robot from the keyboard: arrow keys or WASD while held (no key, no motion), Space or any other
    key stops, q quits and leaves the robot in Passive. Refuses to drive a robot on its charger."""
    stdin = sys.stdin
    if not stdin.isatty():
        raise click.UsageError("antnav drive reads the keyboard: run it in a terminal (stdin is not a terminal)")
    check_brc(port, brc)
    from antnav.driver.create2 import Create2

    teleop = Teleop(speed=max_speed, turn_rate=TURN_RATE)
    err = click.get_text_stream("stderr")
    with Create2(port, baud=baud, brc=brc, max_speed=max_speed) as robot, cbreak(stdin.fileno()):
        err.write(HELP + "\n")
        teleoperate(robot, teleop, stdin.fileno(), err)
    click.echo("stopped; the robot is in Passive", err=True)
    return 0
