"""The incremental stream-frame parser: golden frames, resynchronisation, and property tests.

The validity checker ``_is_valid_frame`` below is written from the spec text (p.22) on its own, so the
parser is not only checked against its own idea of a frame.
"""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from antnav.driver.oi.codec import encode_stream_frame
from antnav.driver.oi.spec import GROUPS, PACKETS
from antnav.driver.oi.stream import StreamParser

LOOP_STREAM = [7, 9, 10, 11, 12, 21, 22, 25, 26, 28, 29, 30, 31, 34, 35, 41, 42, 43, 44]
BANNER = b"bl-start\r\nSTR730\r\nbootloader id: #x47186549 82ECCFFF\r\nr3_robot/tags/release-3.3.0:6011 CLEAN\r\n"


def _is_valid_frame(raw: bytes, packet_ids: list[int]) -> bool:
    """Spec p.22: [19][n][id][data]...[checksum], n = bytes between n and the checksum, sum = 0 mod 256."""
    if len(raw) < 3 or raw[0] != 19 or raw[1] != len(raw) - 3 or sum(raw) % 256:
        return False
    pos = 2
    for pid in packet_ids:
        if raw[pos] != pid:
            return False
        members = GROUPS.get(pid, (pid,))
        pos += 1 + sum(PACKETS[m].size for m in members)
    return pos == len(raw) - 1


def _random_values(rng: random.Random) -> dict[int, int]:
    return {pid: rng.randint(spec.low, spec.high) for pid, spec in PACKETS.items()}


def _frames(packet_ids: list[int], count: int, seed: int) -> list[bytes]:
    rng = random.Random(seed)
    return [encode_stream_frame(packet_ids, _random_values(rng)) for _ in range(count)]


# -- golden frames ---------------------------------------------------------------------------------------


def test_spec_example_frame():
    parser = StreamParser([29, 13])
    (frame,) = parser.feed(bytes([19, 5, 29, 2, 25, 13, 0, 163]))
    assert frame.values == {29: 537, 13: 0}  # 2*256 + 25 (the spec's prose "549" is a hex/decimal slip)
    assert frame.raw == bytes([19, 5, 29, 2, 25, 13, 0, 163])
    assert frame.slot == 0
    assert (parser.frames_good, parser.frames_bad, parser.bytes_discarded) == (1, 0, 0)


def test_spec_example_with_a_wrong_checksum_is_never_yielded():
    parser = StreamParser([29, 13])
    assert parser.feed(bytes([19, 5, 29, 2, 25, 13, 0, 164])) == []
    assert parser.frames_good == 0


def test_byte_by_byte_feeding_gives_the_same_frames():
    frames = _frames(LOOP_STREAM, 20, seed=1)
    parser = StreamParser(LOOP_STREAM)
    out = [f for byte in b"".join(frames) for f in parser.feed(bytes([byte]))]
    assert [f.raw for f in out] == frames
    assert [f.slot for f in out] == list(range(20))


def test_group_packets_decode_every_member():
    values = {pid: 0 for pid in PACKETS} | {43: -5, 44: 1234, 58: 1}
    parser = StreamParser([101, 35])
    (frame,) = parser.feed(encode_stream_frame([101, 35], values))
    assert set(frame.values) == {*GROUPS[101], 35}
    assert frame.values[43] == -5 and frame.values[44] == 1234 and frame.values[58] == 1
    assert parser.frame_length == 3 + 1 + 28 + 2


def test_signed_and_unsigned_values_in_a_frame():
    values = {pid: 0 for pid in PACKETS} | {43: -1, 22: 65535, 23: -1500, 24: -3}
    parser = StreamParser([43, 22, 23, 24])
    (frame,) = parser.feed(encode_stream_frame([43, 22, 23, 24], values))
    assert frame.values == {43: -1, 22: 65535, 23: -1500, 24: -3}


# -- resynchronisation ---------------------------------------------------------------------------------


def test_boot_banner_and_charging_text_are_dropped_and_not_counted_as_bad():
    frames = _frames(LOOP_STREAM, 4, seed=2)
    charging = b"bat:   min 0  sec 12  mV 16208  mA 1050  tenths-deg-C 224  mAh 2400  state 3  mode 1\r\n"
    stream = BANNER + frames[0] + frames[1] + charging + frames[2] + frames[3]
    parser = StreamParser(LOOP_STREAM)
    out = parser.feed(stream)
    assert [f.raw for f in out] == frames
    assert [f.slot for f in out] == [0, 1, 2, 3]
    assert parser.frames_bad == 0 and parser.slots_lost == 0
    assert parser.text_bytes == len(BANNER) + len(charging)


def test_false_header_rescans_from_the_next_byte():
    frame = _frames([29, 13], 1, seed=3)[0]
    # a stray "19 5" right before a real frame: the window it opens covers the real header
    parser = StreamParser([29, 13])
    assert [f.raw for f in parser.feed(bytes([19, 5]) + frame)] == [frame]


def test_a_frame_that_lost_its_last_byte_does_not_swallow_the_next_header():
    # Packet 29 = 531 = bytes 2, 19, last in the frame. Deleting that 19 makes the window
    # [19 5 13 0 29 2 chk | 19] end in the next frame's header, and this window always passes the
    # checksum (a 19 replaces a 19). A parser that accepts it yields a corrupt value and loses the next
    # frame; ours yields the next frame.
    values = {pid: 0 for pid in PACKETS} | {29: 2 * 256 + 19}
    a = encode_stream_frame([13, 29], values)
    b = encode_stream_frame([13, 29], values | {29: 700})
    damaged = a[:6] + a[7:]
    window = damaged + b[:1]
    assert _is_valid_frame(window, [13, 29])  # the trap is real
    parser = StreamParser([13, 29])
    assert [f.raw for f in parser.feed(damaged + b)] == [b]


def test_a_frame_ending_like_a_header_waits_for_the_next_bytes():
    rng = random.Random(4)
    while True:  # find a frame whose checksum byte is 19 (1 in 256)
        frame = encode_stream_frame(LOOP_STREAM, _random_values(rng))
        if frame[-1] == 19:
            break
    parser = StreamParser(LOOP_STREAM)
    assert parser.feed(frame) == []  # it could be the start of the next frame: not decidable yet
    nxt = _frames(LOOP_STREAM, 1, seed=5)[0]
    assert [f.raw for f in parser.feed(nxt)] == [frame, nxt]


def test_lost_slots_are_estimated_from_the_damaged_bytes():
    frames = _frames(LOOP_STREAM, 10, seed=6)
    flipped = bytearray(frames[3])
    flipped[20] ^= 0x40
    stream = b"".join([*frames[:3], bytes(flipped), frames[4], frames[5][:30], *frames[6:]])
    parser = StreamParser(LOOP_STREAM)
    out = parser.feed(stream)
    assert [f.raw for f in out] == [*frames[:3], frames[4], *frames[6:]]
    assert [f.slot for f in out] == [0, 1, 2, 4, 6, 7, 8, 9]
    assert parser.frames_bad == 2 and parser.slots_lost == 2


def test_a_short_noise_burst_loses_no_slot_but_counts_as_bad():
    frames = _frames(LOOP_STREAM, 3, seed=7)
    parser = StreamParser(LOOP_STREAM)
    out = parser.feed(frames[0] + bytes([0xFF, 0x00, 0x80]) + frames[1] + frames[2])
    assert [f.slot for f in out] == [0, 1, 2]
    assert parser.frames_bad == 1 and parser.slots_lost == 0


def test_garbage_only_yields_nothing():
    rng = random.Random(8)
    parser = StreamParser(LOOP_STREAM)
    noise = bytes(rng.randrange(256) for _ in range(20_000))
    assert parser.feed(noise) == []
    assert parser.bytes_discarded > 19_000


# -- property tests ------------------------------------------------------------------------------------

packet_lists = st.one_of(
    st.just(LOOP_STREAM),
    st.lists(st.sampled_from([*PACKETS, 0, 1, 2, 3, 4, 5, 6, 100, 101, 106, 107]), min_size=1, max_size=6),
)


@st.composite
def damaged_streams(draw, anywhere: bool = False):
    """Genuine frames with random damage inside some of them and text or noise between them.

    Damage inside a frame: a flipped byte (anywhere), a deleted byte, an inserted byte, or the frame
    cut short. Deletions, insertions and cuts hit the frame before its last id byte unless
    ``anywhere``: one that shifts only the last field moves the end of the window, and then only the
    8-bit checksum stands between the parser and a wrong frame; it misses 1 time in 256 (for example a
    deleted last data byte equal to the byte that follows), which no parser of this protocol can avoid.
    A flip is always caught: any single changed byte changes the sum.
    """
    packet_ids = draw(packet_lists)
    seed = draw(st.integers(0, 2**32 - 1))
    frames = _frames(packet_ids, draw(st.integers(1, 12)), seed)
    last_id_index = 2 + _last_field_start(packet_ids)
    pieces, intact = [], []
    for frame in frames:
        between = draw(st.sampled_from(["none", "none", "text", "noise"]))
        if between == "text":
            pieces.append(draw(st.sampled_from([BANNER, b"charging 15.8V\r\n", b"OK\r\n"])))
        elif between == "noise":
            pieces.append(draw(st.binary(min_size=1, max_size=40)))
        damage = draw(st.sampled_from(["intact", "intact", "flip", "delete", "insert", "cut"]))
        raw = bytearray(frame)
        limit = len(raw) - 1 if anywhere else last_id_index
        if damage == "flip":
            raw[draw(st.integers(0, len(raw) - 1))] ^= draw(st.integers(1, 255))
        elif damage == "delete":
            del raw[draw(st.integers(0, limit))]
        elif damage == "insert":
            raw.insert(draw(st.integers(1, limit + 1 if anywhere else limit)), draw(st.integers(0, 255)))
        elif damage == "cut":
            raw = raw[: draw(st.integers(1, limit))]
        if frame in raw:  # e.g. a 19 inserted right after the header leaves the frame whole
            intact.append(frame)
        elif intact and pieces[-1] == intact[-1] and raw == frame[1:] and intact[-1][-1] == frame[0]:
            # This frame lost its header and the intact frame before it ends in 19: that 19 now heads a
            # complete copy of this frame overlapping the one before. The bytes are exactly those of a
            # frame whose last data byte was lost running into an intact next frame, where the later
            # frame is the right answer, so the parser keeps the later one and the earlier is lost.
            intact.pop()
        pieces.append(bytes(raw))
    stream = b"".join(pieces)
    cuts = sorted(draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    chunks = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)]
    return packet_ids, frames, intact, chunks


def _last_field_start(packet_ids: list[int]) -> int:
    """Offset (counted from the first id byte) of the last requested id."""
    pos = 0
    for pid in packet_ids[:-1]:
        pos += 1 + sum(PACKETS[m].size for m in GROUPS.get(pid, (pid,)))
    return pos


def _is_subsequence(items: list[bytes], of: list[bytes]) -> bool:
    remaining = iter(of)
    return all(item in remaining for item in items)


def _run(packet_ids, chunks):
    parser = StreamParser(packet_ids)
    return parser, [frame for chunk in chunks for frame in parser.feed(chunk)] + parser.flush()


@settings(max_examples=300, deadline=None)
@given(damaged_streams())
def test_every_intact_frame_is_recovered_and_no_damaged_one_is_yielded(case):
    packet_ids, frames, intact, chunks = case
    parser, out = _run(packet_ids, chunks)
    yielded = [f.raw for f in out]
    assert all(_is_valid_frame(raw, packet_ids) for raw in yielded)
    assert _is_subsequence(yielded, frames)  # only genuine frames come out, in order
    assert _is_subsequence(intact, yielded)  # and every intact one does
    assert parser.frames_good == len(yielded)


@settings(max_examples=200, deadline=None)
@given(damaged_streams(anywhere=True))
def test_with_damage_anywhere_only_valid_frames_come_out_and_every_intact_one_does(case):
    packet_ids, _, intact, chunks = case
    _, out = _run(packet_ids, chunks)
    yielded = [f.raw for f in out]
    assert all(_is_valid_frame(raw, packet_ids) for raw in yielded)
    assert _is_subsequence(intact, yielded)


@settings(max_examples=100, deadline=None)
@given(
    st.integers(0, 2**32 - 1), st.lists(st.sampled_from(["ok", "ok", "ok", "flip", "text"]), min_size=2, max_size=30)
)
def test_slots_count_the_robot_clock_through_damaged_frames(seed, events):
    frames = _frames(LOOP_STREAM, len(events), seed)
    rng = random.Random(seed)
    stream, expected = b"", []
    for index, (frame, event) in enumerate(zip(frames, events, strict=True)):
        if event == "flip" and index > 0:
            raw = bytearray(frame)
            raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
            stream += bytes(raw)
            continue
        if event == "text":
            stream += BANNER
        stream += frame
        expected.append(index)
    _, out = _run(LOOP_STREAM, [stream])
    assert [f.slot for f in out] == expected
