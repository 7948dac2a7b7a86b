"""The mock's home base and its Seek Dock behaviour (opcode 143).

A real Create 2 finds its dock by the dock's infrared beams and drives onto its charging contacts; the
spec only says Seek Dock "directs Roomba to drive onto the dock the next time it encounters the docking
beams" and leaves the OI in Passive. The mock has no beams: it knows where its home base is (the pose the
robot stands in when docked, facing the dock) and drives there on its own, on the truth, turning towards
it and driving straight, then turning to face the dock. The contacts touch, and the home base counts as
a powered charging source (packet 34 bit 1), whenever the robot stands within :data:`CONTACT_RADIUS` of
that pose facing the dock within :data:`CONTACT_HEADING`, however it got there: placed there at the start,
docked by itself, or driven onto it.

Pure functions of the true pose: the OI state machine (firmware_mock.oi_robot) applies the commands.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from antnav.localization.geometry import wrap_angle

CONTACT_RADIUS = 0.05
CONTACT_HEADING = 0.3
#: The docking behaviour's speeds: slower than a cleaning robot's approach, well inside the wheel limit.
APPROACH_SPEED = 0.15
TURN_RATE = 1.0
#: Beyond this bearing error the robot turns in place before driving on.
TURN_FIRST = 0.3


def in_contact(pose: Sequence[float], home_base: Sequence[float]) -> bool:
    """True when the robot at ``pose`` (x, y, theta) sits on the home base's contacts."""
    distance = math.hypot(home_base[0] - pose[0], home_base[1] - pose[1])
    return distance <= CONTACT_RADIUS and abs(float(wrap_angle(home_base[2] - pose[2]))) <= CONTACT_HEADING


def seek_command(pose: Sequence[float], home_base: Sequence[float]) -> tuple[float, float] | None:
    """(v, omega) that brings the robot at ``pose`` onto the home base; None once it is there."""
    if in_contact(pose, home_base):
        return None
    dx, dy = home_base[0] - pose[0], home_base[1] - pose[1]
    if math.hypot(dx, dy) > CONTACT_RADIUS:
        bearing = float(wrap_angle(math.atan2(dy, dx) - pose[2]))
        if abs(bearing) > TURN_FIRST:
            return 0.0, math.copysign(TURN_RATE, bearing)
        return APPROACH_SPEED, 2.0 * bearing
    heading = float(wrap_angle(home_base[2] - pose[2]))
    return 0.0, math.copysign(TURN_RATE, heading)
