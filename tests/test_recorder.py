"""MCAP recording: Foxglove-valid messages, metadata, crash safety, truncated and foreign files."""

from __future__ import annotations

import base64
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest
from foxglove import messages as sdk_messages
from mcap.reader import make_reader
from mcap.records import Schema
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory

from antnav.driver.interface import RobotSample
from antnav.hil import foxglove
from antnav.hil.log_reader import LogFormatError, read_run
from antnav.hil.recorder import TOPICS, Recorder, RecorderError
from antnav.hil.state import TickRecord, particles_from_message
from antnav.localization.boundary_map import load_map

RUN_INFO = {"package_version": "0.1.0", "map_name": "paper-map-1", "seed": 7, "params": {"method": "antnav"}}


def tick_record(i: int, pose=None) -> TickRecord:
    return TickRecord(
        tick=i,
        robot_time=0.05 * (i + 1),
        wall_time=100.0 + 0.05 * i,
        odometry_delta=(0.01 * i, -0.001, 0.1 / 3),
        floor=i % 2 == 0,
        odom_pose=(0.1 * i, 0.0, 0.2),
        command=(0.2, -0.5),
        phase="wall_following",
        localized=False,
        pose=pose,
        cov=((0.1, 0.0, 0.0), (0.0, 0.2, 0.0), (0.0, 0.0, 0.3)) if pose is not None else None,
        frames_good=3 * i,
        frames_bad=0,
        compute_time=0.0004,
        overruns=0,
    )


def sample(t: float, raw: bytes = b"\x13\x05\x2b\x00\x10\x2c\x00\x20\xe0") -> RobotSample:
    return RobotSample(
        robot_time=t, wall_time=t + 5.0, left_counts=16, right_counts=32, floor=True, packets={43: 16, 44: 32}, raw=raw
    )


@pytest.fixture
def boundary():
    return load_map("paper-map-1")


@pytest.fixture
def recorded(tmp_path, boundary):
    path = tmp_path / "run.mcap"
    with Recorder(path, RUN_INFO, boundary, robot_id="r1", time_base_ns=1_700_000_000_000_000_000) as rec:
        rec.log(0.0, foxglove.LogLevel.Info, "started")
        for i in range(40):
            rec.samples([sample(0.05 * i - 0.03), sample(0.05 * i - 0.015, raw=b"\x13")] if i else [])
            rec.tick(tick_record(i, pose=(1.0 + i, 2.0, math.pi - 0.01 * i) if i >= 10 else None))
        rec.particles(1.0, np.random.default_rng(0).normal(size=(1200, 3)), np.ones(1200))
        rec.truth(1.0, (1.0, 2.0, 3.0))
        rec.localizer_state(1.0, "tracking", {"n_particles": 1200})
    return path


def decode(message) -> object:
    """An SDK message back through the protobuf descriptors of its schema (what the Foxglove app does)."""
    schema = type(message).get_schema()
    record = Schema(id=1, name=schema.name, encoding=schema.encoding, data=schema.data)
    return DecoderFactory().decoder_for("protobuf", record)(message.encode())


def test_every_message_validates_against_its_registered_schema(recorded, validate_message):
    with open(recorded, "rb") as f:
        reader = make_reader(f)  # a complete file also reads with the indexed reader
        counts: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages():
            assert schema.name == TOPICS[channel.topic]
            validate_message(schema, channel, message.data)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts == {
        "/antnav/boundary": 1,
        "/antnav/log": 1,
        "/antnav/sensors": 39,
        "/antnav/serial": 39,
        "/antnav/input": 40,
        "/antnav/state": 40,
        "/antnav/command": 40,
        "/tf": 30,
        "/antnav/pose": 30,
        "/antnav/particles": 1,
        "/antnav/particle_poses": 1,
        "/antnav/truth": 1,
        "/antnav/localizer": 1,
    }


def test_foxglove_schemas_are_the_sdks_by_exact_name(recorded):
    with open(recorded, "rb") as f:
        summary = make_reader(f).get_summary()
    names = {s.name for s in summary.schemas.values()}
    assert {"foxglove.FrameTransform", "foxglove.PoseInFrame", "foxglove.PosesInFrame", "foxglove.SceneUpdate"} <= names
    assert "foxglove.Log" in names
    for s in summary.schemas.values():
        if s.name.startswith("foxglove."):
            official = getattr(sdk_messages, s.name.removeprefix("foxglove.")).get_schema()
            assert (s.encoding, s.data) == (official.encoding, official.data)
        else:
            assert s.data.decode() == foxglove.schema_text(s.name)


def test_read_back_metadata_and_exact_floats(recorded, boundary):
    log = read_run(recorded)
    assert not log.truncated
    assert log.metadata["seed"] == 7 and log.metadata["params"] == {"method": "antnav"}
    assert log.metadata["time_base_ns"] == 1_700_000_000_000_000_000
    inputs = log.topic("/antnav/input")
    assert [m["tick"] for m in inputs] == list(range(40))
    assert inputs[3]["odometry_delta"] == [0.03, -0.001, 0.1 / 3]  # shortest repr round-trips bit for bit
    states = log.topic("/antnav/state")
    assert states[12]["pose"] == {"x": 13.0, "y": 2.0, "theta": math.pi - 0.12}
    assert states[12]["robot_id"] == "r1" and states[0]["pose"] is None
    # Log time = time base + robot time; the Foxglove timestamp equals the log time.
    log_time, tf = log.messages["/tf"][0]
    assert log_time == 1_700_000_000_000_000_000 + round(0.55e9)
    assert (tf.timestamp.seconds, tf.timestamp.nanos) == (1_700_000_000, 550_000_000)
    assert (tf.parent_frame_id, tf.child_frame_id) == ("map", "base_link")
    assert tf.rotation.z == pytest.approx(math.sin((math.pi - 0.1) / 2))
    scene = log.topic("/antnav/boundary")[0]
    line = scene.entities[0].lines[0]
    assert line.type == foxglove.LinePrimitiveLineType.LineLoop.value
    assert [[p.x, p.y] for p in line.points] == boundary.vertices.tolist()
    assert len(log.topic("/antnav/particle_poses")[0].poses) == 100  # 1200 subsampled with stride 12
    assert [m.message for m in log.topic("/antnav/log")] == ["started"]
    particles, weights = particles_from_message(log.topic("/antnav/particles")[0])
    np.testing.assert_allclose(particles, np.random.default_rng(0).normal(size=(1200, 3)), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(weights, np.full(1200, 1 / 1200), rtol=1e-6)
    serial = log.topic("/antnav/serial")[0]
    assert [base64.b64decode(d) for d in serial["data"]] == [sample(0.0).raw, b"\x13"]
    sensors = log.topic("/antnav/sensors")[0]
    assert sensors["robot_time"] == [0.05 - 0.03, 0.05 - 0.015]
    assert sensors["packets"] == {"43": [16, 16], "44": [32, 32]}
    assert sensors["wall_time"] == serial["wall_time"] == [0.05 - 0.03 + 5.0, 0.05 - 0.015 + 5.0]


def test_a_log_cut_anywhere_reads_up_to_the_cut(tmp_path, boundary):
    path = tmp_path / "run.mcap"
    with Recorder(path, RUN_INFO, boundary, flush_interval=0.0) as rec:  # a chunk per record: many cut points
        for i in range(60):
            rec.tick(tick_record(i))
    data = path.read_bytes()
    recovered = []
    for fraction in np.linspace(0.05, 0.999, 40):
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        log = read_run(cut)
        ticks = [m["tick"] for m in log.topic("/antnav/input")]
        assert ticks == list(range(len(ticks)))  # a clean prefix, never a gap
        assert log.truncated == (len(ticks) < 60)  # cut in the summary section: every message is there
        if log.truncated:
            assert log.truncation_reason
        recovered.append(len(ticks))
    assert recovered == sorted(recovered) and recovered[-1] == 60
    assert len({n for n in recovered if 0 < n < 60}) >= 5  # many cut points inside the data section


@pytest.fixture
def chunked_log(tmp_path, boundary):
    """300 ticks, a chunk per record (flush_interval 0): many chunks to damage."""
    path = tmp_path / "chunked.mcap"
    with Recorder(path, RUN_INFO, boundary, flush_interval=0.0) as rec:
        for i in range(300):
            rec.tick(tick_record(i))
    with open(path, "rb") as f:
        chunks = sorted((c.chunk_start_offset, c.chunk_length) for c in make_reader(f).get_summary().chunk_indexes)
    return path, chunks


def _input_ticks(path) -> list[int]:
    return [m["tick"] for m in read_run(path).topic("/antnav/input")]


def test_a_flipped_byte_in_a_chunk_costs_that_chunk_only(tmp_path, chunked_log):
    path, chunks = chunked_log
    data = bytearray(path.read_bytes())
    offset, length = chunks[len(chunks) // 2]
    data[offset + length // 2] ^= 0x10  # inside the compressed data of a chunk in the middle
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    log = read_run(damaged)
    ticks = [m["tick"] for m in log.topic("/antnav/input")]
    lost = sorted(set(range(300)) - set(ticks))
    assert ticks == sorted(ticks) and ticks[-1] == 299 and not log.truncated  # it goes on to the end
    assert 1 <= len(lost) <= 2 and lost == list(range(lost[0], lost[-1] + 1))  # one chunk's worth, contiguous
    assert len(log.damage) == 1 and log.damage[0].offset == offset and "chunk" in log.damage[0].reason


#: Offsets in a chunk record: opcode, record length (low and high bytes), uncompressed size, CRC, compression
#: string length. (Its message start and end times, at 9 and 17, are not needed to read it.)
@pytest.mark.parametrize("field_offset", [0, 1, 4, 25, 33, 37])
def test_damaged_chunk_framing_is_skipped_by_finding_the_next_sound_chunk(tmp_path, chunked_log, field_offset):
    path, chunks = chunked_log
    data = bytearray(path.read_bytes())
    offset, _ = chunks[100]
    data[offset + field_offset] ^= 0xFF
    damaged = tmp_path / "framing.mcap"
    damaged.write_bytes(bytes(data))
    log = read_run(damaged)
    ticks = [m["tick"] for m in log.topic("/antnav/input")]
    lost = set(range(300)) - set(ticks)
    assert ticks == sorted(ticks) and ticks[-1] == 299 and not log.truncated
    assert 1 <= len(lost) <= 2 and log.damage


def test_flipped_bits_anywhere_cost_at_most_one_chunk(tmp_path, chunked_log):
    """One bit flipped at 100 places across the file (every record type, every field): a one-line error
    when it hit the header or the metadata, else every tick but those of at most one chunk, in order, and
    the reading reaches the end of the data (a damaged length must not swallow the chunks after it)."""
    path, _ = chunked_log
    data = path.read_bytes()
    damaged = tmp_path / "flipped.mcap"
    for k, position in enumerate(np.linspace(len(b"\x89MCAP0\r\n"), len(data) - 1, 100).astype(int)):
        flipped = bytearray(data)
        flipped[position] ^= 1 << (k % 8)
        damaged.write_bytes(bytes(flipped))
        try:
            log = read_run(damaged)
        except LogFormatError as exc:  # the header or metadata record itself
            assert "damaged" in str(exc) and "\n" not in str(exc)
            continue
        ticks = [m["tick"] for m in log.topic("/antnav/input")]
        assert ticks == sorted(set(ticks)) and len(ticks) >= 299 and not log.truncated, (position, len(ticks))


def test_the_channel_table_in_the_metadata_decodes_messages_whose_channel_chunk_was_lost(tmp_path, boundary):
    """The first chunk holds every Schema and Channel record (and the boundary). With it lost, the JSON topics
    decode by the metadata's channel table, the protobuf ones with foxglove-sdk's schema of the table's name."""
    path = tmp_path / "run.mcap"
    with Recorder(path, RUN_INFO, boundary, flush_interval=0.0) as rec:
        for i in range(50):
            rec.tick(tick_record(i, pose=(1.0, 2.0, 0.02 * i)))
            rec.truth(0.05 * (i + 1), (1.0 + 0.01 * i, 2.0, 0.3))
    with open(path, "rb") as f:
        offset, length = min((c.chunk_start_offset, c.chunk_length) for c in make_reader(f).get_summary().chunk_indexes)
    data = bytearray(path.read_bytes())
    data[offset + length - 10] ^= 0x40
    damaged = tmp_path / "first-chunk.mcap"
    damaged.write_bytes(bytes(data))
    log = read_run(damaged)
    assert len(log.damage) == 1 and log.damage[0].offset == offset and log.topic("/antnav/boundary") == []
    assert [m["tick"] for m in log.topic("/antnav/input")] == list(range(50))
    assert log.metadata["format_version"] == 4
    assert log.metadata["channels"]["1"] == {
        "topic": "/antnav/input",
        "message_encoding": "json",
        "schema": "antnav.TickInput",
    }
    truths = log.truths()
    assert len(truths) == 50 and truths[-1][1] == pytest.approx([1.49, 2.0, 0.3])
    assert [tf.child_frame_id for tf in log.topic("/tf")] == ["base_link"] * 50
    assert log.schemas["/antnav/truth"] == "foxglove.PoseInFrame"


def test_a_long_log_gives_up_its_chunk_index_instead_of_growing_memory(tmp_path, boundary, monkeypatch):
    """Past CHUNK_INDEX_LIMIT chunks the writer holds no index entries; the file stays readable by mcap's own
    reader (linearly) and ours, every message there."""
    import antnav.hil.recorder as recorder_module

    monkeypatch.setattr(recorder_module, "CHUNK_INDEX_LIMIT", 20)
    path = tmp_path / "long.mcap"
    with Recorder(path, RUN_INFO, boundary, flush_interval=0.0) as rec:
        for i in range(100):
            rec.tick(tick_record(i))
        deadline = time.monotonic() + 10
        while not rec.chunk_index_dropped and time.monotonic() < deadline:
            time.sleep(0.01)
        assert rec.chunk_index_dropped
    assert len(rec._writer._Writer__chunk_indices) <= 20
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary().chunk_indexes == []
        ticks = [json.loads(m.data)["tick"] for _, c, m in reader.iter_messages() if c.topic == "/antnav/input"]
    assert ticks == list(range(100)) == _input_ticks(path)


def test_an_existing_log_is_refused_unless_overwrite(tmp_path, boundary):
    path = tmp_path / "run.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(RecorderError, match="exists: pass --overwrite"):
        Recorder(path, RUN_INFO, boundary)
    assert path.read_bytes() == b"precious"
    with Recorder(path, RUN_INFO, boundary, overwrite=True) as rec:
        rec.tick(tick_record(0))
    assert _input_ticks(path) == [0]


def test_a_full_queue_drops_records_counts_them_and_says_so_in_the_log(tmp_path, boundary):
    path = tmp_path / "slow-disk.mcap"
    gate = threading.Event()
    rec = Recorder(path, RUN_INFO, boundary, queue_limit=10)
    rec._put(gate.wait)  # a disk that hangs: the writer thread blocks on the first record
    for i in range(50):
        rec.tick(tick_record(i))
    assert rec.dropped >= 40  # 10 fit the queue (one may already be taken by the writer)
    gate.set()
    rec.close()
    log = read_run(path)
    ticks = [m["tick"] for m in log.topic("/antnav/input")]
    assert len(ticks) == 50 - rec.dropped and ticks == list(range(len(ticks)))
    (warning,) = [m for m in log.topic("/antnav/log") if "dropped" in m.message]
    assert f"{rec.dropped} in all" in warning.message and warning.level == foxglove.LogLevel.Warning.value


def test_a_lossless_recorder_waits_for_a_slow_disk_and_keeps_every_record(tmp_path, boundary):
    path = tmp_path / "simulated.mcap"
    gate = threading.Event()
    rec = Recorder(path, RUN_INFO, boundary, queue_limit=10, lossless=True)
    rec._put(gate.wait)  # the writer hangs on its first record until the loop has filled the queue
    writer = threading.Thread(target=lambda: [rec.tick(tick_record(i)) for i in range(50)])
    writer.start()
    deadline = time.monotonic() + 10.0
    while rec._queue.qsize() < 10 and time.monotonic() < deadline:  # the loop is now waiting on the full queue
        time.sleep(0.01)
    assert writer.is_alive() and rec.dropped == 0
    gate.set()
    writer.join(10.0)
    rec.close()
    assert rec.dropped == 0 and _input_ticks(path) == list(range(50))


def test_a_lossless_recorder_whose_writer_failed_raises_instead_of_waiting_forever(tmp_path, boundary):
    rec = Recorder(tmp_path / "broken.mcap", RUN_INFO, boundary, queue_limit=2, lossless=True)

    def fail() -> None:
        raise OSError("disk gone")

    rec._put(fail)
    with pytest.raises(RecorderError, match="disk gone"):
        for i in range(100):
            rec.tick(tick_record(i))
    with pytest.raises(RecorderError):
        rec.close()


def test_not_mcap_and_foreign_mcap_give_one_line_errors(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    with pytest.raises(LogFormatError, match="not an MCAP file"):
        read_run(text)
    with pytest.raises(LogFormatError, match="not found"):
        read_run(tmp_path / "missing.mcap")
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2")
        writer.finish()
    with pytest.raises(LogFormatError, match="not an antnav log") as err:
        read_run(foreign)
    assert "\n" not in str(err.value)


def test_an_unwritable_path_is_a_recorder_error(tmp_path, boundary):
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(RecorderError, match="cannot write the log"):
        Recorder(blocker / "run.mcap", RUN_INFO, boundary)


def test_sigkill_loses_at_most_about_a_second(tmp_path):
    """A recorder killed mid-run leaves a readable prefix that reaches within ~1 flush of the kill."""
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(
        f"""
        import sys, time
        from antnav.hil.recorder import Recorder
        from antnav.localization.boundary_map import load_map
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_recorder import tick_record
        rec = Recorder({str(path)!r}, {{"seed": 1}}, load_map("paper-map-1"), flush_interval=0.2)
        i = 0
        while True:
            rec.tick(tick_record(i))
            if i % 20 == 0:
                print(i, flush=True)
            i += 1
            time.sleep(0.002)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        written = 0
        while written < 400:
            line = proc.stdout.readline()
            assert line, "recording subprocess died"
            written = int(line)
        time.sleep(0.5)  # more than two flush intervals since tick 400 was queued
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    log = read_run(path)
    assert log.truncated
    ticks = [m["tick"] for m in log.topic("/antnav/input")]
    assert ticks == list(range(len(ticks))) and len(ticks) >= 400


def test_foxglove_builders():
    pose = decode(foxglove.pose_in_frame(1_500_000_001, (1.0, 2.0, math.pi / 2)))
    assert (pose.timestamp.seconds, pose.timestamp.nanos, pose.frame_id) == (1, 500_000_001, "map")
    q = pose.pose.orientation
    assert (q.x, q.y, q.z, q.w) == pytest.approx((0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)))
    poses = np.array([[1.0, 2.0, 0.3], [-1.0, 0.5, -3.0]])
    many = [p.SerializeToString() for p in decode(foxglove.particle_poses(5, poses)).poses]
    assert many == [decode(foxglove.pose_in_frame(5, p)).pose.SerializeToString() for p in poses]
    assert len(decode(foxglove.particle_poses(5, np.zeros((1001, 3)))).poses) == 91  # stride 11
    tf = decode(foxglove.frame_transform(5, (1.0, 2.0, 0.0)))
    assert (tf.translation.x, tf.translation.y, tf.translation.z) == (1.0, 2.0, 0.0)
    assert tf.child_frame_id == "base_link"
    entry = decode(foxglove.log(5, foxglove.LogLevel.Warning, "stall"))
    assert (entry.level, entry.message, entry.name) == (foxglove.LogLevel.Warning.value, "stall", "antnav")


@pytest.mark.parametrize("theta", [0.0, 1.0, -2.5, math.pi, -math.pi + 1e-9])
def test_planar_pose_inverts_pose3d(theta):
    decoded = decode(foxglove.pose_in_frame(0, (1.5, -2.0, theta))).pose
    q = decoded.orientation
    as_json = {"position": {"x": decoded.position.x, "y": decoded.position.y}, "orientation": {"z": q.z, "w": q.w}}
    for pose in (decoded, as_json):  # a protobuf message, or the JSON of a format-2 log
        back = foxglove.planar_pose(pose)
        assert back[:2] == pytest.approx([1.5, -2.0])
        assert math.cos(back[2] - theta) == pytest.approx(1.0) and -math.pi < back[2] <= math.pi


def test_truths_come_back_on_robot_time(recorded):
    ((t, pose),) = read_run(recorded).truths()
    assert t == pytest.approx(1.0) and pose == pytest.approx([1.0, 2.0, 3.0])
