"""One mock robot session without I/O: the OI state machine, its world and the fault injector, slot by slot.

The server moves bytes between this and a pty or socket; tests call it directly with robot time, so the
whole robot (commands, world trajectory, stream, faults) is checked deterministically without a clock.

A stream frame longer than the serial line carries in one 15 ms slot at the robot's current rate
(172 bytes at 115200 baud, 28 at 19200; spec p.22) loses its tail: the spec only promises that such a
stream "will eventually become corrupted", and cutting every over-long frame makes the mistake visible
at once instead of after a while.
"""

from __future__ import annotations

from dataclasses import dataclass

from antnav.driver.oi.spec import STREAM_PERIOD
from antnav.firmware_mock.faults import FaultInjector
from antnav.firmware_mock.oi_robot import OIRobot


def slot_capacity(baud: int) -> int:
    """Bytes one 15 ms slot carries at ``baud`` with 8N1 framing (10 bits a byte)."""
    return int(baud * STREAM_PERIOD / 10)


@dataclass(frozen=True)
class SlotOutput:
    data: bytes
    #: A disconnect fault fired in this slot: the transport must cut the connection.
    disconnect: bool = False


class MockSession:
    """Steps an :class:`OIRobot` in 15 ms slots and passes everything it sends through the faults."""

    def __init__(self, robot: OIRobot, faults: FaultInjector | None = None) -> None:
        self.robot = robot
        self.faults = faults
        self.slots = 0
        #: Stream frames that did not fit their slot and were cut.
        self.overruns = 0
        #: Stream frames that went out (a stall keeps them in): the serial driver's clock counts these.
        self.frames_sent = 0

    @property
    def robot_time(self) -> float:
        return self.slots * STREAM_PERIOD

    def receive(self, data: bytes) -> bytes:
        """Bytes from the client, at the current robot time; returns what the robot answers."""
        return self._send(self.robot.feed(data, self.robot_time))

    def slot(self) -> SlotOutput:
        """Run the next 15 ms slot of robot time."""
        self.slots += 1
        t = self.robot_time
        disconnect = self.faults.apply_events(self.robot, t) if self.faults else False
        frame = self.robot.tick(t)
        capacity = slot_capacity(self.robot.baud)
        if len(frame) > capacity:
            self.overruns += 1
            frame = frame[:capacity]
        if frame and not (self.faults and self.faults.stalled(t)):
            self.frames_sent += 1
        if frame and self.faults:
            frame = self.faults.garbage() + frame
        return SlotOutput(self._send(frame), disconnect)

    def stream_time(self, at: float) -> float | None:
        """The serial driver's robot time of the moment ``at`` (robot time within the current slot): frames
        received x 15 ms, the driver's clock (driver.create2). None while the robot does not stream and
        during a stall (no frame carries those moments; the driver's clock stands still through them).

        The next frame out carries the world at the end of this slot, and the driver stamps it with the
        frames before it x 15 ms; a sample paired with the truth of the same stream time is paired exactly,
        however late the laptop read it (pairing by wall time is off by the robot's motion in that delay).
        """
        if not self.robot.streaming or (self.faults is not None and self.faults.stalled(self.robot_time)):
            return None
        return self.frames_sent * STREAM_PERIOD - (self.robot_time - at)

    def _send(self, data: bytes) -> bytes:
        if not data or self.faults is None:
            return data
        if self.faults.stalled(self.robot_time):
            self.faults.counts["stall"] += 1
            return b""
        return self.faults.corrupt(data)
