"""Sans-I/O codec of the Create 2 Open Interface: bytes in, values out; commands in, bytes out.

Nothing here touches a port: the serial session (driver side) and the mock robot both wrap it.
"""

from __future__ import annotations

import operator
from collections.abc import Iterable, Mapping, Sequence
from typing import NamedTuple

from antnav.driver.oi.spec import BAUD_RATES, GROUPS, PACKETS, STREAM_HEADER, STREAM_PERIOD, Opcode, packet_size


class CodecError(ValueError):
    """Bytes or values that do not fit the specification."""


def expand_packet_ids(packet_ids: Iterable[int]) -> list[int]:
    """Member single packets, in wire order, of a list of single and group packet ids."""
    out: list[int] = []
    for pid in packet_ids:
        if pid in PACKETS:
            out.append(pid)
        elif pid in GROUPS:
            out.extend(GROUPS[pid])
        else:
            raise CodecError(
                f"packet id {pid} is not defined by the Create 2 OI (valid: 7-58, groups 0-6, 100, 101, 106, 107)"
            )
    return out


def encode_value(packet_id: int, value: int) -> bytes:
    """Bytes of one single packet's value, high byte first, two's complement where signed.

    Values outside the packet's width are wrapped like the robot's counters (encoders roll over).
    """
    spec = PACKETS[packet_id]
    bits = 8 * spec.size
    raw = int(value) & ((1 << bits) - 1)
    return raw.to_bytes(spec.size, "big")


def decode_value(packet_id: int, data: bytes) -> int:
    """Value of one single packet from exactly its bytes."""
    spec = PACKETS[packet_id]
    if len(data) != spec.size:
        raise CodecError(f"packet {packet_id} takes {spec.size} bytes, got {len(data)}")
    return int.from_bytes(data, "big", signed=spec.signed)


def encode_packets(packet_id: int, values: Mapping[int, int]) -> bytes:
    """The raw response to ``[142][packet_id]``: the member values, no header and no checksum."""
    return b"".join(encode_value(pid, values[pid]) for pid in expand_packet_ids([packet_id]))


def decode_packets(packet_id: int, data: bytes) -> dict[int, int]:
    """Decode the raw response to ``[142][packet_id]`` (single or group) into values by packet id."""
    if len(data) != packet_size(packet_id):
        raise CodecError(f"packet {packet_id} takes {packet_size(packet_id)} bytes, got {len(data)}")
    out: dict[int, int] = {}
    pos = 0
    for pid in expand_packet_ids([packet_id]):
        size = PACKETS[pid].size
        out[pid] = decode_value(pid, data[pos : pos + size])
        pos += size
    return out


def checksum(body: bytes) -> int:
    """The byte that makes the sum of all frame bytes, checksum included, 0 modulo 256."""
    return (-sum(body)) & 0xFF


def encode_stream_frame(packet_ids: Iterable[int], values: Mapping[int, int]) -> bytes:
    """One stream frame ``[19][n][id][data]...[checksum]`` for the requested (single or group) ids.

    Each requested id is followed by its data (a group id by all its members' data), as the robot sends it.
    """
    body = bytearray()
    for pid in packet_ids:
        body.append(pid)
        body += encode_packets(pid, values)
    frame = bytes([STREAM_HEADER, len(body)]) + bytes(body)
    return frame + bytes([checksum(frame)])


# -- commands -----------------------------------------------------------------------------------------
# Every encoder returns the complete command (opcode and all data bytes) as one ``bytes`` object, so the
# session can write it atomically: a command cut short makes the OI swallow whatever follows (spec p.8).

#: Drive (137) radius special values (spec p.13).
DRIVE_STRAIGHT = 0x7FFF
DRIVE_STRAIGHT_ALT = 0x8000
TURN_IN_PLACE_CLOCKWISE = -1
TURN_IN_PLACE_COUNTER_CLOCKWISE = 1

MAX_WHEEL_SPEED_MM_S = 500
MAX_RADIUS_MM = 2000
MAX_DRIVE_PWM = 255
MAX_SONG_NUMBER = 4
MAX_SONG_NOTES = 16


def _integer(name: str, value: object, low: int, high: int) -> int:
    """``value`` as an int in ``low..high``; floats are refused rather than truncated silently."""
    try:
        number = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise CodecError(f"{name} must be an integer in {low}..{high}, got {value!r}") from None
    if not low <= number <= high:
        raise CodecError(f"{name} must be in {low}..{high}, got {number}")
    return number


def _s16(value: int) -> bytes:
    return (value & 0xFFFF).to_bytes(2, "big")


def _command(opcode: Opcode, *data: int) -> bytes:
    return bytes([opcode, *data])


def start() -> bytes:
    """[128]: starts the OI in Passive; the only command Off mode listens to."""
    return _command(Opcode.START)


def reset() -> bytes:
    """[7]: like re-inserting the battery; the robot prints its boot banner and ends in Off."""
    return _command(Opcode.RESET)


def stop_oi() -> bytes:
    """[173]: ends the OI and its streams; the robot ignores everything until Start."""
    return _command(Opcode.STOP)


def baud(rate: int) -> bytes:
    """[129][code] for a baud rate in bits/s (one of :data:`BAUD_RATES`); wait 100 ms before using it."""
    if rate not in BAUD_RATES:
        raise CodecError(f"baud rate {rate!r} is not one the OI supports ({', '.join(map(str, BAUD_RATES))})")
    return _command(Opcode.BAUD, BAUD_RATES.index(rate))


def control() -> bytes:
    """[130]: the legacy alias of Safe."""
    return _command(Opcode.CONTROL)


def safe() -> bytes:
    """[131]: Safe mode (the robot stops and drops to Passive on a cliff, a wheel drop or a charger)."""
    return _command(Opcode.SAFE)


def full() -> bytes:
    """[132]: Full mode, no built-in safety (the cliff sensor is our boundary sensor)."""
    return _command(Opcode.FULL)


def power() -> bytes:
    """[133]: powers the robot down."""
    return _command(Opcode.POWER)


def spot() -> bytes:
    return _command(Opcode.SPOT)


def clean() -> bytes:
    return _command(Opcode.CLEAN)


def max_clean() -> bytes:
    return _command(Opcode.MAX)


def seek_dock() -> bytes:
    return _command(Opcode.SEEK_DOCK)


def drive(velocity: int, radius: int) -> bytes:
    """[137]: mean velocity in mm/s (-500..500) on a turning radius in mm.

    The radius is -2000..2000, or one of the special values: :data:`DRIVE_STRAIGHT` (0x7FFF) or
    :data:`DRIVE_STRAIGHT_ALT` (0x8000, also accepted as -32768) to drive straight, and -1 / +1 to turn
    in place clockwise / counter-clockwise. Positive velocity and radius drive forward turning left.
    """
    velocity = _integer("drive velocity (mm/s)", velocity, -MAX_WHEEL_SPEED_MM_S, MAX_WHEEL_SPEED_MM_S)
    try:
        radius = operator.index(radius)
    except TypeError:
        raise CodecError(f"drive radius must be an integer (mm), got {radius!r}") from None
    if radius not in (DRIVE_STRAIGHT, DRIVE_STRAIGHT_ALT, -DRIVE_STRAIGHT_ALT) and not (
        -MAX_RADIUS_MM <= radius <= MAX_RADIUS_MM
    ):
        raise CodecError(f"drive radius must be in -2000..2000 mm or 32767/32768 (straight), got {radius}")
    return _command(Opcode.DRIVE) + _s16(velocity) + _s16(radius)


def drive_direct(*, left: int, right: int) -> bytes:
    """[145]: wheel velocities in mm/s (-500..500 each). On the wire the RIGHT wheel comes first."""
    right = _integer("right wheel velocity (mm/s)", right, -MAX_WHEEL_SPEED_MM_S, MAX_WHEEL_SPEED_MM_S)
    left = _integer("left wheel velocity (mm/s)", left, -MAX_WHEEL_SPEED_MM_S, MAX_WHEEL_SPEED_MM_S)
    return _command(Opcode.DRIVE_DIRECT) + _s16(right) + _s16(left)


def drive_pwm(*, left: int, right: int) -> bytes:
    """[146]: raw wheel PWM (-255..255 each), RIGHT wheel first on the wire."""
    right = _integer("right wheel PWM", right, -MAX_DRIVE_PWM, MAX_DRIVE_PWM)
    left = _integer("left wheel PWM", left, -MAX_DRIVE_PWM, MAX_DRIVE_PWM)
    return _command(Opcode.DRIVE_PWM) + _s16(right) + _s16(left)


def motors(bits: int) -> bytes:
    """[138]: bit 0 side brush, 1 vacuum, 2 main brush on; bit 3 side brush clockwise, 4 main brush outward."""
    return _command(Opcode.MOTORS, _integer("motor bits", bits, 0, 31))


def pwm_motors(main_brush: int, side_brush: int, vacuum: int) -> bytes:
    """[144]: duty cycles of the main brush and side brush (-127..127) and the vacuum (0..127)."""
    main_brush = _integer("main brush PWM", main_brush, -127, 127)
    side_brush = _integer("side brush PWM", side_brush, -127, 127)
    vacuum = _integer("vacuum PWM", vacuum, 0, 127)
    return _command(Opcode.PWM_MOTORS, main_brush & 0xFF, side_brush & 0xFF, vacuum)


def leds(bits: int, power_color: int, power_intensity: int) -> bytes:
    """[139]: LED bits (0 debris, 1 spot, 2 dock, 3 check robot), power LED colour and intensity (0..255)."""
    return _command(
        Opcode.LEDS,
        _integer("LED bits", bits, 0, 255),
        _integer("power LED colour", power_color, 0, 255),
        _integer("power LED intensity", power_intensity, 0, 255),
    )


def scheduling_leds(weekday_bits: int, scheduling_bits: int) -> bytes:
    """[162]: weekday LEDs (bit 0 Sunday .. bit 6 Saturday) and scheduling LEDs (colon, PM, AM, clock, schedule)."""
    return _command(
        Opcode.SCHEDULING_LEDS,
        _integer("weekday LED bits", weekday_bits, 0, 255),
        _integer("scheduling LED bits", scheduling_bits, 0, 255),
    )


def digit_leds_raw(digits: Sequence[int]) -> bytes:
    """[163]: segment bits of the four digits, left to right (digit 3 first). Broken in current firmware."""
    if len(digits) != 4:
        raise CodecError(f"digit LEDs take 4 digits (3, 2, 1, 0), got {len(digits)}")
    return _command(Opcode.DIGIT_LEDS_RAW, *(_integer(f"digit {3 - i} bits", d, 0, 255) for i, d in enumerate(digits)))


def digit_leds_ascii(text: str) -> bytes:
    """[164]: up to four printable ASCII characters (32..126), left-aligned and padded with spaces."""
    if len(text) > 4:
        raise CodecError(f"the digit display shows 4 characters, got {len(text)}: {text!r}")
    codes = [ord(c) for c in text.ljust(4)]
    for c, code in zip(text, codes, strict=False):
        if not 32 <= code <= 126:
            raise CodecError(f"digit LED character {c!r} is not printable ASCII (32..126)")
    return _command(Opcode.DIGIT_LEDS_ASCII, *codes)


def buttons(bits: int) -> bytes:
    """[165]: push buttons (bit 0 clean, 1 spot, 2 dock, 3 minute, 4 hour, 5 day, 6 schedule, 7 clock)."""
    return _command(Opcode.BUTTONS, _integer("button bits", bits, 0, 255))


def song(number: int, notes: Sequence[tuple[int, int]]) -> bytes:
    """[140]: store song 0..4 of 1..16 (MIDI note, duration in 1/64 s) pairs; notes outside 31..127 are rests."""
    number = _integer("song number", number, 0, MAX_SONG_NUMBER)
    if not 1 <= len(notes) <= MAX_SONG_NOTES:
        raise CodecError(f"a song has 1..{MAX_SONG_NOTES} notes, got {len(notes)}")
    data = [number, len(notes)]
    for i, (note, duration) in enumerate(notes):
        data += [_integer(f"note {i + 1} number", note, 0, 255), _integer(f"note {i + 1} duration", duration, 0, 255)]
    return _command(Opcode.SONG, *data)


def play(number: int) -> bytes:
    """[141]: play a stored song (0..4)."""
    return _command(Opcode.PLAY, _integer("song number", number, 0, MAX_SONG_NUMBER))


def _packet_id(packet_id: object) -> int:
    pid = _integer("packet id", packet_id, 0, 255)
    expand_packet_ids([pid])  # raises CodecError naming the valid ids
    return pid


def sensors(packet_id: int) -> bytes:
    """[142][id]: ask once for one single or group packet (raw data back, no header or checksum)."""
    return _command(Opcode.SENSORS, _packet_id(packet_id))


def _packet_list(opcode: Opcode, packet_ids: Sequence[int]) -> bytes:
    if not 1 <= len(packet_ids) <= 255:
        raise CodecError(f"a packet list holds 1..255 ids, got {len(packet_ids)}")
    return _command(opcode, len(packet_ids), *(_packet_id(p) for p in packet_ids))


def query_list(packet_ids: Sequence[int]) -> bytes:
    """[149][N][ids]: ask once for a list of packets, returned raw in this order."""
    return _packet_list(Opcode.QUERY_LIST, packet_ids)


def stream(packet_ids: Sequence[int]) -> bytes:
    """[148][N][ids]: stream these packets every 15 ms as ``[19][n][id][data]...[checksum]`` frames."""
    return _packet_list(Opcode.STREAM, packet_ids)


def pause_resume_stream(resume: bool) -> bytes:
    """[150][0|1]: pause or resume the stream, keeping its packet list."""
    return _command(Opcode.PAUSE_RESUME_STREAM, 1 if resume else 0)


DAY_NAMES = ("Sunday", "Monday", "Tuesday", "Wednesday", "Thursday", "Friday", "Saturday")


def schedule(days: int, times: Sequence[tuple[int, int]]) -> bytes:
    """[167]: day bits (bit 0 Sunday .. bit 6 Saturday) and seven (hour, minute) pairs, Sunday first.

    All zeros disables scheduled cleaning.
    """
    days = _integer("schedule day bits", days, 0, 127)
    if len(times) != 7:
        raise CodecError(f"a schedule has 7 (hour, minute) pairs, Sunday to Saturday, got {len(times)}")
    data = [days]
    for day, (hour, minute) in zip(DAY_NAMES, times, strict=True):
        data += [_integer(f"{day} hour", hour, 0, 23), _integer(f"{day} minute", minute, 0, 59)]
    return _command(Opcode.SCHEDULE, *data)


def set_day_time(day: int, hour: int, minute: int) -> bytes:
    """[168]: set the clock; day 0 Sunday .. 6 Saturday, 24-hour time."""
    return _command(
        Opcode.SET_DAY_TIME,
        _integer("day (0 Sunday .. 6 Saturday)", day, 0, 6),
        _integer("hour", hour, 0, 23),
        _integer("minute", minute, 0, 59),
    )


# -- stream sizing ------------------------------------------------------------------------------------


def stream_frame_length(packet_ids: Iterable[int]) -> int:
    """Bytes of one stream frame for this request: header, n, each id with its data, checksum."""
    ids = list(packet_ids)
    expand_packet_ids(ids)
    return 3 + sum(1 + packet_size(pid) for pid in ids)


def slot_capacity(baud_rate: int) -> int:
    """Bytes that fit in one 15 ms stream slot at 8N1 (10 bits a byte): 172 at 115200 baud."""
    return int(STREAM_PERIOD * baud_rate / 10)


# -- fields of the bit packets ------------------------------------------------------------------------


class BumpsWheelDrops(NamedTuple):
    """Packet 7."""

    bump_right: bool
    bump_left: bool
    wheel_drop_right: bool
    wheel_drop_left: bool


class Overcurrents(NamedTuple):
    """Packet 14 (masks 0x01, 0x04, 0x08, 0x10; bit 1 is unused on the Roomba 600)."""

    side_brush: bool
    main_brush: bool
    right_wheel: bool
    left_wheel: bool


class Buttons(NamedTuple):
    """Packet 18 (and the bits of the Buttons command 165)."""

    clean: bool
    spot: bool
    dock: bool
    minute: bool
    hour: bool
    day: bool
    schedule: bool
    clock: bool


class ChargingSources(NamedTuple):
    """Packet 34."""

    internal_charger: bool
    home_base: bool


class LightBumper(NamedTuple):
    """Packet 45."""

    left: bool
    front_left: bool
    center_left: bool
    center_right: bool
    front_right: bool
    right: bool


#: Bit masks of each bit packet's fields, in the order of its named result.
_BIT_FIELDS: dict[int, tuple[type[NamedTuple], tuple[int, ...]]] = {
    7: (BumpsWheelDrops, (0x01, 0x02, 0x04, 0x08)),
    14: (Overcurrents, (0x01, 0x04, 0x08, 0x10)),
    18: (Buttons, (0x01, 0x02, 0x04, 0x08, 0x10, 0x20, 0x40, 0x80)),
    34: (ChargingSources, (0x01, 0x02)),
    45: (LightBumper, (0x01, 0x02, 0x04, 0x08, 0x10, 0x20)),
}


def decode_bits(packet_id: int, value: int) -> NamedTuple:
    """The named fields of a bit packet (7, 14, 18, 34 or 45) from its decoded value."""
    if packet_id not in _BIT_FIELDS:
        raise CodecError(f"packet {packet_id} is not a bit packet (bit packets: {sorted(_BIT_FIELDS)})")
    result_type, masks = _BIT_FIELDS[packet_id]
    return result_type(*(bool(value & mask) for mask in masks))
