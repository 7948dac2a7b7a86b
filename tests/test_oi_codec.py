"""Command encoders and the value layer of the OI codec against the specification's own byte vectors."""

from __future__ import annotations

import pytest

from antnav.driver.oi import codec
from antnav.driver.oi.codec import CodecError
from antnav.driver.oi.spec import FIXED_DATA_BYTES, GROUPS, PACKETS, Opcode, packet_size

# -- golden vectors from the spec text --------------------------------------------------------------


def test_drive_example_from_the_spec():
    # p.13: "drive in reverse at a velocity of -200 mm/s while turning at a radius of 500mm"
    assert codec.drive(-200, 500) == bytes([137, 255, 56, 1, 244])


@pytest.mark.parametrize(
    ("radius", "radius_bytes"),
    [
        (codec.DRIVE_STRAIGHT, [0x7F, 0xFF]),
        (codec.DRIVE_STRAIGHT_ALT, [0x80, 0x00]),
        (-32768, [0x80, 0x00]),  # 0x8000 written as a signed number
        (codec.TURN_IN_PLACE_CLOCKWISE, [0xFF, 0xFF]),
        (codec.TURN_IN_PLACE_COUNTER_CLOCKWISE, [0x00, 0x01]),
        (-2000, [0xF8, 0x30]),
        (2000, [0x07, 0xD0]),
    ],
)
def test_drive_radius_special_values(radius, radius_bytes):
    assert codec.drive(100, radius) == bytes([137, 0, 100, *radius_bytes])


@pytest.mark.parametrize(("velocity", "radius"), [(501, 0), (-501, 0), (0, 2001), (0, -2001), (0, 32766), (1.5, 0)])
def test_drive_out_of_range_is_a_codec_error(velocity, radius):
    with pytest.raises(CodecError):
        codec.drive(velocity, radius)


def test_drive_direct_sends_the_right_wheel_first():
    # right -50 = 0xFFCE, left 100 = 0x0064
    assert codec.drive_direct(left=100, right=-50) == bytes([145, 0xFF, 0xCE, 0x00, 0x64])
    assert codec.drive_direct(left=-500, right=500) == bytes([145, 0x01, 0xF4, 0xFE, 0x0C])


def test_drive_pwm_sends_the_right_wheel_first():
    assert codec.drive_pwm(left=-255, right=255) == bytes([146, 0x00, 0xFF, 0xFF, 0x01])


@pytest.mark.parametrize(
    "call",
    [
        lambda: codec.drive_direct(left=501, right=0),
        lambda: codec.drive_direct(left=0, right=-501),
        lambda: codec.drive_direct(left=0.5, right=0),  # floats are refused (pycreate2 broke on them)
        lambda: codec.drive_pwm(left=256, right=0),
        lambda: codec.motors(32),
        lambda: codec.pwm_motors(128, 0, 0),
        lambda: codec.pwm_motors(0, 0, -1),
        lambda: codec.leds(256, 0, 0),
        lambda: codec.scheduling_leds(0, 256),
        lambda: codec.digit_leds_raw([0, 0, 0]),
        lambda: codec.digit_leds_raw([0, 0, 0, 256]),
        lambda: codec.digit_leds_ascii("ABCDE"),
        lambda: codec.digit_leds_ascii("\x7f"),
        lambda: codec.buttons(-1),
        lambda: codec.song(5, [(60, 32)]),
        lambda: codec.song(0, []),
        lambda: codec.song(0, [(60, 32)] * 17),
        lambda: codec.song(0, [(60, 256)]),
        lambda: codec.play(5),
        lambda: codec.sensors(102),  # groups 102-105 do not exist on the Create 2
        lambda: codec.sensors(59),
        lambda: codec.query_list([]),
        lambda: codec.stream([7, 200]),
        lambda: codec.baud(9601),
        lambda: codec.schedule(128, [(0, 0)] * 7),
        lambda: codec.schedule(0, [(0, 0)] * 6),
        lambda: codec.schedule(0, [(24, 0)] + [(0, 0)] * 6),
        lambda: codec.set_day_time(7, 0, 0),
        lambda: codec.set_day_time(0, 0, 60),
    ],
)
def test_out_of_range_arguments_are_codec_errors(call):
    with pytest.raises(CodecError):
        call()


def test_codec_error_names_the_argument_and_its_range():
    with pytest.raises(CodecError, match=r"left wheel velocity \(mm/s\) must be in -500\.\.500, got 501"):
        codec.drive_direct(left=501, right=0)


@pytest.mark.parametrize(
    ("encoder", "opcode"),
    [
        (codec.start, 128),
        (codec.reset, 7),
        (codec.stop_oi, 173),
        (codec.control, 130),
        (codec.safe, 131),
        (codec.full, 132),
        (codec.power, 133),
        (codec.spot, 134),
        (codec.clean, 135),
        (codec.max_clean, 136),
        (codec.seek_dock, 143),
    ],
)
def test_commands_without_data(encoder, opcode):
    assert encoder() == bytes([opcode])


def test_examples_of_the_spec():
    assert codec.leds(4, 0, 128) == bytes([139, 4, 0, 128])  # p.16: Home LED, power green half intensity
    assert codec.motors(13) == bytes([138, 13])  # p.15: main brush inward, side brush clockwise
    assert codec.query_list([7, 13]) == bytes([149, 2, 7, 13])  # p.21
    assert codec.stream([29, 13]) == bytes([148, 2, 29, 13])  # p.22
    assert codec.digit_leds_ascii("ABCD") == bytes([164, 65, 66, 67, 68])  # p.18
    # p.12: 3:00 PM on Wednesdays and 10:36 AM on Fridays; and all zeros to disable the schedule
    times = [(0, 0), (0, 0), (0, 0), (15, 0), (0, 0), (10, 36), (0, 0)]
    assert codec.schedule(40, times) == bytes([167, 40, 0, 0, 0, 0, 0, 0, 15, 0, 0, 0, 10, 36, 0, 0])
    assert codec.schedule(0, [(0, 0)] * 7) == bytes([167] + [0] * 15)


def test_other_commands():
    assert codec.baud(115200) == bytes([129, 11])
    assert codec.baud(19200) == bytes([129, 7])
    assert codec.baud(300) == bytes([129, 0])
    assert codec.song(3, [(60, 32), (30, 16)]) == bytes([140, 3, 2, 60, 32, 30, 16])
    assert codec.play(4) == bytes([141, 4])
    assert codec.sensors(100) == bytes([142, 100])
    assert codec.sensors(6) == bytes([142, 6])
    assert codec.pause_resume_stream(False) == bytes([150, 0])
    assert codec.pause_resume_stream(True) == bytes([150, 1])
    assert codec.pwm_motors(-1, 127, 64) == bytes([144, 255, 127, 64])
    assert codec.scheduling_leds(0x7F, 0x1F) == bytes([162, 0x7F, 0x1F])
    assert codec.digit_leds_raw([1, 2, 3, 4]) == bytes([163, 1, 2, 3, 4])
    assert codec.digit_leds_ascii("OK") == bytes([164, 79, 75, 32, 32])
    assert codec.buttons(0x04) == bytes([165, 4])
    assert codec.set_day_time(3, 15, 0) == bytes([168, 3, 15, 0])


def test_fixed_length_commands_have_the_data_bytes_the_spec_table_gives():
    samples = {
        Opcode.BAUD: codec.baud(57600),
        Opcode.DRIVE: codec.drive(0, 0),
        Opcode.MOTORS: codec.motors(0),
        Opcode.LEDS: codec.leds(0, 0, 0),
        Opcode.PLAY: codec.play(0),
        Opcode.SENSORS: codec.sensors(7),
        Opcode.PWM_MOTORS: codec.pwm_motors(0, 0, 0),
        Opcode.DRIVE_DIRECT: codec.drive_direct(left=0, right=0),
        Opcode.DRIVE_PWM: codec.drive_pwm(left=0, right=0),
        Opcode.PAUSE_RESUME_STREAM: codec.pause_resume_stream(True),
        Opcode.SCHEDULING_LEDS: codec.scheduling_leds(0, 0),
        Opcode.DIGIT_LEDS_RAW: codec.digit_leds_raw([0, 0, 0, 0]),
        Opcode.DIGIT_LEDS_ASCII: codec.digit_leds_ascii("    "),
        Opcode.BUTTONS: codec.buttons(0),
        Opcode.SCHEDULE: codec.schedule(0, [(0, 0)] * 7),
        Opcode.SET_DAY_TIME: codec.set_day_time(0, 0, 0),
    }
    for opcode, command in samples.items():
        assert command[0] == opcode
        assert len(command) == 1 + FIXED_DATA_BYTES[opcode], opcode.name


# -- sensor values -------------------------------------------------------------------------------------


def test_stream_example_of_the_spec():
    # p.22: "19 5 29 2 25 13 0 163". The prose says packet 29 "was 549 (0x0225)", but its bytes 2, 25
    # are 2*256 + 25 = 537 (0x0219), and only those bytes make the checksum 163 (sum 256): the bytes are
    # right and the prose mixed up decimal 25 with hex 0x25. We test the bytes and the checksum.
    frame = bytes([19, 5, 29, 2, 25, 13, 0, 163])
    assert sum(frame) & 0xFF == 0
    assert codec.checksum(frame[:-1]) == 163
    assert codec.decode_value(29, frame[3:5]) == 537
    assert codec.decode_value(13, frame[6:7]) == 0
    assert codec.encode_stream_frame([29, 13], {29: 537, 13: 0}) == frame


@pytest.mark.parametrize(
    ("packet_id", "data", "value"),
    [
        (43, b"\xff\xff", -1),  # encoder counts are signed (pycreate2 decoded them unsigned)
        (44, b"\x80\x00", -32768),
        (22, b"\xff\xff", 65535),  # voltage is unsigned
        (23, b"\xfc\x18", -1000),  # current: negative while discharging
        (24, b"\xf6", -10),  # temperature, signed 1 byte
        (21, b"\x05", 5),
        (15, b"\xff", 255),  # dirt detect is unsigned (pycreate2 decoded it signed)
        (41, b"\xfe\x0c", -500),
        (31, b"\x0f\xff", 4095),
    ],
)
def test_signed_and_unsigned_fields(packet_id, data, value):
    assert codec.decode_value(packet_id, data) == value
    assert codec.encode_value(packet_id, value) == data


@pytest.mark.parametrize(
    ("group", "size"),
    [(0, 26), (1, 10), (2, 6), (3, 10), (4, 14), (5, 12), (6, 52), (100, 80), (101, 28), (106, 12), (107, 9)],
)
def test_group_sizes_of_the_spec(group, size):
    assert packet_size(group) == size
    values = codec.decode_packets(group, bytes(size))
    assert list(values) == list(GROUPS[group])


def test_unused_packets_32_and_33_are_one_and_two_bytes():
    assert PACKETS[32].size == 1 and PACKETS[33].size == 2  # pycreate2 sized both 3


def test_decode_packets_refuses_a_wrong_length():
    with pytest.raises(CodecError, match="packet 100 takes 80 bytes, got 79"):
        codec.decode_packets(100, bytes(79))


def test_stream_sizing():
    loop_stream = [7, 9, 10, 11, 12, 21, 22, 25, 26, 28, 29, 30, 31, 34, 35, 41, 42, 43, 44]
    assert codec.stream_frame_length(loop_stream) == 52  # n = 49
    assert codec.stream_frame_length([29, 13]) == 8
    assert codec.stream_frame_length([100]) == 84
    assert codec.slot_capacity(115200) == 172
    assert codec.slot_capacity(19200) == 28


# -- bit packets ---------------------------------------------------------------------------------------


def test_bumps_and_wheel_drops():
    fields = codec.decode_bits(7, 0b0101)
    assert fields == codec.BumpsWheelDrops(
        bump_right=True, bump_left=False, wheel_drop_right=True, wheel_drop_left=False
    )
    assert codec.decode_bits(7, 0b1010).wheel_drop_left and codec.decode_bits(7, 0b1010).bump_left


@pytest.mark.parametrize(
    ("value", "field"), [(0x01, "side_brush"), (0x04, "main_brush"), (0x08, "right_wheel"), (0x10, "left_wheel")]
)
def test_overcurrent_masks_of_the_spec(value, field):
    # pycreate2 used 0x01/0x02/0x04/0x08; the spec's masks are 0x01/0x04/0x08/0x10 (bit 1 unused)
    fields = codec.decode_bits(14, value)._asdict()
    assert [name for name, on in fields.items() if on] == [field]


def test_overcurrent_bit_1_is_unused():
    assert not any(codec.decode_bits(14, 0x02))


def test_buttons_chargers_light_bumper():
    assert codec.decode_bits(18, 0x04) == codec.Buttons(False, False, True, False, False, False, False, False)
    assert codec.decode_bits(18, 0x80).clock
    assert codec.decode_bits(34, 0x02) == codec.ChargingSources(internal_charger=False, home_base=True)
    assert codec.decode_bits(45, 0x20) == codec.LightBumper(False, False, False, False, False, True)
    assert codec.decode_bits(45, 0x01).left


def test_decode_bits_refuses_a_packet_without_bits():
    with pytest.raises(CodecError, match="not a bit packet"):
        codec.decode_bits(8, 1)
