"""The errors a robot owner meets when connecting a Create 2, each a one-line message with the likely fix.

All are :class:`antnav.driver.interface.RobotError` subclasses, so the CLI prints them as one line (exit 1).
"""

from __future__ import annotations

import glob

from antnav.driver.interface import RobotError, RobotTimeout, SafetyStop


class PortNotFound(RobotError):
    """The serial port does not exist."""


class PortPermissionDenied(RobotError):
    """The user may not open the serial port."""


class PortBusy(RobotError):
    """Another program holds the serial port."""


class RobotNotAnswering(RobotTimeout):
    """The port opened but nothing valid comes back: robot off, cable, or baud rate."""


class WrongBaud(RobotNotAnswering):
    """Bytes arrive, but never a valid frame: the two ends run at different rates."""


class RobotModeError(RobotError):
    """The robot will not enter (or stay in) the mode the driver needs."""


class StreamTooLarge(RobotError):
    """The requested stream does not fit in one 15 ms slot at the baud rate."""


class RobotCharging(RobotError):
    """The robot is on a powered charger (its home base or the internal charger's plug): antnav will not drive
    it off dragging the cable or tearing it off its dock."""


class ChargerConnected(SafetyStop):
    """A charger appeared while driving (the robot ran onto its dock, somebody plugged it in)."""


class LowBattery(SafetyStop):
    """The battery fell below the safety limit while driving."""


class PortClosed(RobotTimeout):
    """The connection dropped (cable pulled, mock stopped); the driver is reconnecting."""


def serial_ports() -> list[str]:
    """USB serial adapters present on this machine (the Create 2 cable is an FTDI /dev/ttyUSB*)."""
    return sorted(glob.glob("/dev/ttyUSB*") + glob.glob("/dev/ttyACM*"))


def port_not_found(port: str) -> PortNotFound:
    present = serial_ports()
    found = f"serial ports present: {', '.join(present)}" if present else "no /dev/ttyUSB* or /dev/ttyACM* present"
    return PortNotFound(f"serial port {port} does not exist ({found}); plug in the robot's cable or pass --port")
