"""The Create 2's BRC pin on a control line of the serial cable: wake a sleeping robot, keep it awake.

BRC ("baud rate change", Mini-DIN pin 5, spec p.3) is the robot's one input besides the serial data. A
falling edge wakes a sleeping robot, and in Passive mode, where the robot sleeps after 5 minutes without
activity, a low pulse restarts that timer; the spec suggests pulsing it low for 1 s once a minute, a
pulse too long to count as one of the three 50-500 ms pulses that switch the robot to 19200 baud
(p.4, p.7). Safe and Full never sleep.

Which control line drives BRC depends on the cable. Homemade FTDI cables wire the FTDI's RTS# output to
BRC; iRobot's own USB cable reportedly does not connect BRC to anything on at least some batches
(pycreate2 issue 4, libcreate issue 18: the driver cannot wake those robots, a person presses Clean). So
``--brc`` is an option: ``rts`` (the usual wiring), ``dtr``, or ``none`` (the default: leave the lines as
pyserial opens them). FTDI outputs are active low: asserting the line (``port.rts = True``) pulls BRC low.
With a BRC line the driver holds it deasserted (BRC high) from the moment it opens the port, so opening
is not a pulse; Linux itself may still glitch RTS/DTR on open, a few milliseconds at most.

A pseudo-terminal has no modem lines and ``socket://`` carries none; ``rfc2217://`` (ser2net, pyserial's
RFC 2217 server, the mock) does. :func:`brc_problem` says so before any port is opened.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

BRC_LINES = ("rts", "dtr")
#: Wall seconds of the wake pulse at connect, and of the wait for the robot to come up after it.
WAKE_PULSE = 1.0
WAKE_BOOT = 1.0
#: Robot seconds between keep-awake pulses in Passive, and their length (the spec's example).
KEEP_AWAKE_PERIOD = 60.0
KEEP_AWAKE_PULSE = 1.0
#: URL schemes pyserial opens without modem control lines (their rts/dtr settings are silently ignored).
_NO_LINES = ("socket", "loop", "spy", "hwgrep", "alt", "cp2110")


def brc_problem(port: str, line: str | None) -> str | None:
    """Why ``line`` cannot drive BRC on ``port`` (None: it can, as far as the name tells)."""
    if line is None:
        return None
    scheme, sep, _ = port.partition("://")
    if sep and scheme in _NO_LINES:
        return (
            f"--brc {line}: {scheme}:// carries no control lines; use the serial device, an rfc2217:// port, "
            "or --brc none"
        )
    if not sep and os.path.realpath(port).startswith("/dev/pts/"):
        return f"--brc {line}: {port} is a pseudo-terminal, which has no {line.upper()} line; pass --brc none"
    return None


@dataclass
class KeepAwake:
    """When to pulse BRC so that a robot antnav holds in Passive never reaches its 5-minute sleep.

    Sans-I/O, on robot time (the stream's clock, so a mock N times faster gets its pulses N times faster):
    feed it every frame's time and mode; it answers the level BRC must go to now (True: low), or None.
    The period starts at the first frame in Passive (entering Passive restarts the robot's timer too).
    """

    period: float = KEEP_AWAKE_PERIOD
    pulse: float = KEEP_AWAKE_PULSE
    _next: float | None = None
    _low_until: float | None = field(default=None, repr=False)

    def update(self, robot_time: float, passive: bool) -> bool | None:
        if self._low_until is not None:
            if robot_time < self._low_until:
                return None
            self._low_until = None
            return False
        if not passive:
            self._next = None
            return None
        if self._next is None:  # the first frame in Passive: the robot's own timer starts about now
            self._next = robot_time + self.period
            return None
        if robot_time < self._next:
            return None
        self._low_until = robot_time + self.pulse
        self._next = robot_time + self.period
        return True
