"""Tables of the Create 2 Open Interface specification (Roomba 600 OI spec, 2016): opcodes and packets.

Shared by the codec (driver side) and the mock robot, so both speak from one table. Pure data.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class Opcode(IntEnum):
    RESET = 7
    START = 128
    BAUD = 129
    CONTROL = 130  # legacy alias of SAFE
    SAFE = 131
    FULL = 132
    POWER = 133
    SPOT = 134
    CLEAN = 135
    MAX = 136
    DRIVE = 137
    MOTORS = 138
    LEDS = 139
    SONG = 140
    PLAY = 141
    SENSORS = 142
    SEEK_DOCK = 143
    PWM_MOTORS = 144
    DRIVE_DIRECT = 145
    DRIVE_PWM = 146
    STREAM = 148
    QUERY_LIST = 149
    PAUSE_RESUME_STREAM = 150
    SCHEDULING_LEDS = 162
    DIGIT_LEDS_RAW = 163
    DIGIT_LEDS_ASCII = 164
    BUTTONS = 165
    SCHEDULE = 167
    SET_DAY_TIME = 168
    STOP = 173


#: Fixed number of data bytes after each opcode. Variable-length commands are absent here:
#: SONG = [140][song][N][2N bytes]; STREAM and QUERY_LIST = [op][N][N ids].
FIXED_DATA_BYTES: dict[Opcode, int] = {
    Opcode.RESET: 0,
    Opcode.START: 0,
    Opcode.BAUD: 1,
    Opcode.CONTROL: 0,
    Opcode.SAFE: 0,
    Opcode.FULL: 0,
    Opcode.POWER: 0,
    Opcode.SPOT: 0,
    Opcode.CLEAN: 0,
    Opcode.MAX: 0,
    Opcode.DRIVE: 4,
    Opcode.MOTORS: 1,
    Opcode.LEDS: 3,
    Opcode.PLAY: 1,
    Opcode.SENSORS: 1,
    Opcode.SEEK_DOCK: 0,
    Opcode.PWM_MOTORS: 3,
    Opcode.DRIVE_DIRECT: 4,
    Opcode.DRIVE_PWM: 4,
    Opcode.PAUSE_RESUME_STREAM: 1,
    Opcode.SCHEDULING_LEDS: 2,
    Opcode.DIGIT_LEDS_RAW: 4,
    Opcode.DIGIT_LEDS_ASCII: 4,
    Opcode.BUTTONS: 1,
    Opcode.SCHEDULE: 15,
    Opcode.SET_DAY_TIME: 3,
    Opcode.STOP: 0,
}

#: Baud codes of opcode 129 (spec p.9); wait 100 ms before using the new rate.
BAUD_RATES: tuple[int, ...] = (300, 600, 1200, 2400, 4800, 9600, 14400, 19200, 28800, 38400, 57600, 115200)


class OIMode(IntEnum):
    """Packet 35."""

    OFF = 0
    PASSIVE = 1
    SAFE = 2
    FULL = 3


class ChargingState(IntEnum):
    """Packet 21 (spec p.28)."""

    NOT_CHARGING = 0
    RECONDITIONING = 1
    FULL_CHARGING = 2
    TRICKLE = 3
    WAITING = 4
    FAULT = 5


#: The spec's own names of the charging states (p.28, p.37).
CHARGING_STATE_NAMES: dict[ChargingState, str] = {
    ChargingState.NOT_CHARGING: "Not charging",
    ChargingState.RECONDITIONING: "Reconditioning Charging",
    ChargingState.FULL_CHARGING: "Full Charging",
    ChargingState.TRICKLE: "Trickle Charging",
    ChargingState.WAITING: "Waiting",
    ChargingState.FAULT: "Charging Fault Condition",
}

#: Bits of packet 34, charging sources available: set = present and powered (spec p.29).
INTERNAL_CHARGER = 0x01
HOME_BASE = 0x02


@dataclass(frozen=True)
class PacketSpec:
    """One sensor packet: id, name, size in bytes, signedness, unit and valid range."""

    id: int
    name: str
    size: int
    signed: bool
    unit: str
    low: int
    high: int


def _p(pid: int, name: str, size: int, signed: bool, unit: str, low: int, high: int) -> PacketSpec:
    return PacketSpec(pid, name, size, signed, unit, low, high)


_PACKET_LIST = [
    _p(7, "bumps_wheel_drops", 1, False, "bits", 0, 15),
    _p(8, "wall", 1, False, "bool", 0, 1),
    _p(9, "cliff_left", 1, False, "bool", 0, 1),
    _p(10, "cliff_front_left", 1, False, "bool", 0, 1),
    _p(11, "cliff_front_right", 1, False, "bool", 0, 1),
    _p(12, "cliff_right", 1, False, "bool", 0, 1),
    _p(13, "virtual_wall", 1, False, "bool", 0, 1),
    _p(14, "wheel_overcurrents", 1, False, "bits", 0, 31),
    _p(15, "dirt_detect", 1, False, "count", 0, 255),
    _p(16, "unused_16", 1, False, "", 0, 255),
    _p(17, "ir_character_omni", 1, False, "code", 0, 255),
    _p(18, "buttons", 1, False, "bits", 0, 255),
    _p(19, "distance", 2, True, "mm", -32768, 32767),
    _p(20, "angle", 2, True, "deg", -32768, 32767),
    _p(21, "charging_state", 1, False, "enum", 0, 5),
    _p(22, "voltage", 2, False, "mV", 0, 65535),
    _p(23, "current", 2, True, "mA", -32768, 32767),
    _p(24, "temperature", 1, True, "degC", -128, 127),
    _p(25, "battery_charge", 2, False, "mAh", 0, 65535),
    _p(26, "battery_capacity", 2, False, "mAh", 0, 65535),
    _p(27, "wall_signal", 2, False, "", 0, 1023),
    _p(28, "cliff_left_signal", 2, False, "", 0, 4095),
    _p(29, "cliff_front_left_signal", 2, False, "", 0, 4095),
    _p(30, "cliff_front_right_signal", 2, False, "", 0, 4095),
    _p(31, "cliff_right_signal", 2, False, "", 0, 4095),
    _p(32, "unused_32", 1, False, "", 0, 255),
    _p(33, "unused_33", 2, False, "", 0, 65535),
    _p(34, "charging_sources_available", 1, False, "bits", 0, 3),
    _p(35, "oi_mode", 1, False, "enum", 0, 3),
    _p(36, "song_number", 1, False, "", 0, 15),
    _p(37, "song_playing", 1, False, "bool", 0, 1),
    _p(38, "number_of_stream_packets", 1, False, "count", 0, 108),
    _p(39, "requested_velocity", 2, True, "mm/s", -500, 500),
    _p(40, "requested_radius", 2, True, "mm", -32768, 32767),
    _p(41, "requested_right_velocity", 2, True, "mm/s", -500, 500),
    _p(42, "requested_left_velocity", 2, True, "mm/s", -500, 500),
    _p(43, "left_encoder_counts", 2, True, "counts", -32768, 32767),
    _p(44, "right_encoder_counts", 2, True, "counts", -32768, 32767),
    _p(45, "light_bumper", 1, False, "bits", 0, 127),
    _p(46, "light_bump_left_signal", 2, False, "", 0, 4095),
    _p(47, "light_bump_front_left_signal", 2, False, "", 0, 4095),
    _p(48, "light_bump_center_left_signal", 2, False, "", 0, 4095),
    _p(49, "light_bump_center_right_signal", 2, False, "", 0, 4095),
    _p(50, "light_bump_front_right_signal", 2, False, "", 0, 4095),
    _p(51, "light_bump_right_signal", 2, False, "", 0, 4095),
    _p(52, "ir_character_left", 1, False, "code", 0, 255),
    _p(53, "ir_character_right", 1, False, "code", 0, 255),
    _p(54, "left_motor_current", 2, True, "mA", -32768, 32767),
    _p(55, "right_motor_current", 2, True, "mA", -32768, 32767),
    _p(56, "main_brush_motor_current", 2, True, "mA", -32768, 32767),
    _p(57, "side_brush_motor_current", 2, True, "mA", -32768, 32767),
    _p(58, "stasis", 1, False, "enum", 0, 3),
]

#: Every single sensor packet, by id (7..58).
PACKETS: dict[int, PacketSpec] = {p.id: p for p in _PACKET_LIST}

#: Group packets: id -> member packet ids in the order the robot sends them (spec p.37).
#: The spec defines 0-6, 100, 101, 106 and 107; ids 102-105 are not defined by the Create 2 OI.
GROUPS: dict[int, tuple[int, ...]] = {
    0: tuple(range(7, 27)),
    1: tuple(range(7, 17)),
    2: tuple(range(17, 21)),
    3: tuple(range(21, 27)),
    4: tuple(range(27, 35)),
    5: tuple(range(35, 43)),
    6: tuple(range(7, 43)),
    100: tuple(range(7, 59)),
    101: tuple(range(43, 59)),
    106: tuple(range(46, 52)),
    107: tuple(range(54, 59)),
}


def packet_size(packet_id: int) -> int:
    """Size in bytes of a single or group packet; KeyError for an id the spec does not define."""
    if packet_id in PACKETS:
        return PACKETS[packet_id].size
    return sum(PACKETS[m].size for m in GROUPS[packet_id])


#: The OI's default rate (spec p.4); the other one it starts at is 19200 (Clean held 10 s, or BRC pulsed).
DEFAULT_BAUD = 115200
#: After Baud (129) wait this long before sending at the new rate (spec p.9).
BAUD_SETTLE = 0.1
#: Passive mode sleeps after this long without activity; a BRC pulse wakes the robot and restarts it (p.4, p.7).
PASSIVE_SLEEP_AFTER = 300.0

#: Stream frames every 15 ms; at 115200 baud 8N1 a slot holds 172 bytes (spec notes).
STREAM_PERIOD = 0.015
STREAM_HEADER = 19
