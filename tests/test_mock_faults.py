"""Fault injection: the spec parser, each fault kind as configured, reproducibility with the seed."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from antnav.firmware_mock.faults import KNOWN_KEYS, FaultInjector, FaultSpec, FaultSpecError, parse_faults
from antnav.firmware_mock.server import build_session, serve_mock
from antnav.localization.boundary_map import load_map

START, FULL, SAFE, DRIVE_DIRECT, STREAM, SENSORS = 128, 132, 131, 145, 148, 142
#: mode (35) and both encoders (43, 44): n = 2 + 3 + 3 = 8, frame 11 bytes.
STREAM_CMD = bytes([STREAM, 3, 35, 43, 44])
FRAME_LEN = 11


@pytest.fixture(scope="module")
def field():
    return load_map("paper-map-1")


def faulty_session(field, spec: str, seed: int = 3):
    s = build_session(field, seed=seed, noise=0.0, start=(3.0, 3.0, 0.0), faults=spec)
    s.receive(bytes([START, FULL, DRIVE_DIRECT, 0, 100, 0, 100]) + STREAM_CMD)
    return s


def run_slots(s, seconds: float) -> list:
    return [s.slot() for _ in range(round(seconds / 0.015))]


# -- parser -------------------------------------------------------------------------------------------
def test_parse_the_full_example():
    spec = parse_faults("drop=0.01,flip=0.002,garbage=0.05,stall=2s@60s,disconnect@120s,mode_drop@90s,wheel_drop@150s")
    assert spec == FaultSpec(
        drop=0.01,
        flip=0.002,
        garbage=0.05,
        stalls=((60.0, 2.0),),
        disconnects=(120.0,),
        mode_drops=(90.0,),
        wheel_drops=(150.0,),
    )


def test_parse_units_repeats_and_blanks():
    spec = parse_faults(" stall=500ms@1.5 , stall=1s@0.5s,bump@3,bump=0.2s@4s,, ")
    assert spec.stalls == ((0.5, 1.0), (1.5, 0.5))
    assert spec.bumps == ((3.0, 1.0), (4.0, 0.2))
    assert parse_faults("").empty and parse_faults(None).empty


def test_unknown_key_lists_the_known_ones():
    with pytest.raises(FaultSpecError) as info:
        parse_faults("drop=0.1,jitter=0.2")
    message = str(info.value)
    assert "jitter" in message and all(key in message for key in KNOWN_KEYS)
    assert isinstance(info.value, ValueError) and "\n" not in message


@pytest.mark.parametrize(
    "bad",
    ["drop=1.5", "drop=x", "drop", "drop@3s", "drop=0.1,drop=0.2", "stall@60s", "stall=2s", "stall=0s@1s",
     "disconnect=3@5", "disconnect", "mode_drop@soon", "wheel_drop@-1"],
)  # fmt: skip
def test_bad_specs_are_one_line_errors(bad):
    with pytest.raises(FaultSpecError) as info:
        parse_faults(bad)
    assert "known keys" in str(info.value) and "\n" not in str(info.value)


_FAULT_PARTS = st.sampled_from(
    [*KNOWN_KEYS, "=", "@", ",", "s", "ms", "0.5", "1", "-1", "2", "nan", "inf", "1e400", "9" * 400, ".", " ", ""]
)


@settings(deadline=None, max_examples=300)
@given(
    st.one_of(st.text(max_size=30), st.lists(st.one_of(_FAULT_PARTS, st.text(max_size=3)), max_size=10).map("".join))
)
def test_fuzz_fault_specs_give_a_spec_or_a_one_line_fault_spec_error(text):
    try:
        spec = parse_faults(text)
    except FaultSpecError as exc:
        assert "\n" not in str(exc) and "known keys" in str(exc)
        return
    assert all(0.0 <= p <= 1.0 for p in (spec.drop, spec.flip, spec.garbage))
    times = [
        *spec.disconnects,
        *spec.mode_drops,
        *spec.wheel_drops,
        *(v for pair in spec.stalls + spec.bumps for v in pair),
    ]
    assert all(math.isfinite(t) and t >= 0.0 for t in times)
    assert all(duration > 0.0 for _, duration in spec.stalls + spec.bumps)


# -- byte faults ----------------------------------------------------------------------------------------
def test_drop_loses_the_configured_fraction_reproducibly():
    data = bytes(range(256)) * 400
    out_a = FaultInjector(parse_faults("drop=0.1"), np.random.default_rng(1)).corrupt(data)
    out_b = FaultInjector(parse_faults("drop=0.1"), np.random.default_rng(1)).corrupt(data)
    out_c = FaultInjector(parse_faults("drop=0.1"), np.random.default_rng(2)).corrupt(data)
    assert out_a == out_b and out_a != out_c
    assert 1.0 - len(out_a) / len(data) == pytest.approx(0.1, abs=0.005)


def test_flip_changes_exactly_one_bit_of_the_chosen_bytes():
    data = bytes(range(256)) * 400
    injector = FaultInjector(parse_faults("flip=0.05"), np.random.default_rng(1))
    out = injector.corrupt(data)
    assert len(out) == len(data)
    diff = np.frombuffer(out, np.uint8) ^ np.frombuffer(data, np.uint8)
    changed = diff[diff != 0]
    assert all(bin(int(d)).count("1") == 1 for d in changed)
    assert len(changed) / len(data) == pytest.approx(0.05, abs=0.004)
    assert injector.counts["flip"] == len(changed)


def test_garbage_bursts_come_between_frames(field):
    s = faulty_session(field, "garbage=0.3")
    out = b"".join(r.data for r in run_slots(s, 3.0))
    frames = 200
    assert len(out) > frames * FRAME_LEN
    bursts = s.faults.counts["garbage"]
    assert 0.2 * frames < bursts < 0.4 * frames
    # Every clean frame is still there, in order, after the garbage is cut out.
    clean = faulty_session(field, "")
    clean_out = b"".join(r.data for r in run_slots(clean, 3.0))
    assert len(out) - len(clean_out) == pytest.approx(bursts * 16.5, rel=0.25)
    for start in range(0, len(clean_out), FRAME_LEN):
        assert clean_out[start : start + FRAME_LEN] in out


def test_session_faults_are_reproducible_with_the_seed(field):
    spec = "drop=0.02,flip=0.02,garbage=0.1"
    out = [b"".join(r.data for r in run_slots(faulty_session(field, spec, seed), 2.0)) for seed in (5, 5, 6)]
    assert out[0] == out[1] and out[0] != out[2]


# -- timed faults ---------------------------------------------------------------------------------------
def test_stall_silences_the_robot_for_its_duration(field):
    s = faulty_session(field, "stall=0.3s@0.6s")
    results = run_slots(s, 1.5)
    silent = [k for k, r in enumerate(results) if not r.data]
    times = [(k + 1) * 0.015 for k in silent]
    assert min(times) >= 0.6 - 1e-9 and max(times) < 0.9 and len(silent) == 20
    # answers to queries are lost during the stall too
    s2 = faulty_session(field, "stall=1s@0s")
    s2.slot()
    assert s2.receive(bytes([SENSORS, 35])) == b""


def test_disconnect_fires_once_at_its_time(field):
    s = faulty_session(field, "disconnect@0.3s")
    flags = [r.disconnect for r in run_slots(s, 1.0)]
    assert flags.count(True) == 1 and flags.index(True) == 19  # slot 20 ends at 0.300 s


def test_mode_drop_goes_to_passive_and_stops(field):
    s = faulty_session(field, "mode_drop@0.45s")
    run_slots(s, 0.42)
    assert s.robot.mode == 3
    run_slots(s, 0.06)
    assert s.robot.mode == 1 and s.robot.world.command == (0.0, 0.0)
    s.receive(bytes([FULL, DRIVE_DIRECT, 0, 100, 0, 100]))  # the client can take control again
    run_slots(s, 0.3)
    assert s.robot.mode == 3


def test_wheel_drop_lifts_the_robot(field):
    s = faulty_session(field, "wheel_drop@0.3s")
    run_slots(s, 0.3)
    assert s.robot.values()[7] & 0b1100 == 0b1100 and s.robot.world.lifted
    pose, counts = s.robot.world.pose.copy(), s.robot.world.encoder_counts
    run_slots(s, 0.5)
    assert np.array_equal(s.robot.world.pose, pose)  # lifted: no motion ...
    assert s.robot.world.encoder_counts != counts  # ... while the wheels spin on in Full


def test_bump_sets_the_bumper_bits_for_its_duration(field):
    s = faulty_session(field, "bump=0.3s@0.15s")
    history = []
    for _ in range(40):
        s.slot()
        history.append(s.robot.values()[7])
    on = [round((k + 1) * 0.015, 3) for k, bits in enumerate(history) if bits == 0b11]
    assert on[0] == 0.15 and on[-1] == 0.435 and len(on) == 20
    assert set(history) == {0, 0b11}


# -- over the transports --------------------------------------------------------------------------------
def test_disconnect_on_the_pty_breaks_the_clients_reads(field):
    with serve_mock(field, speed=5.0, seed=1, start=(3.0, 3.0, 0.0), faults="disconnect@0.5s") as mock:
        port = serial.serial_for_url(mock.port, baudrate=115200, timeout=0.05)
        port.write(bytes([START]) + STREAM_CMD)
        with pytest.raises(serial.SerialException):
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                port.read(100)
        port.close()
        assert mock.running  # the robot lives on


def test_disconnect_on_tcp_drops_the_client_and_allows_reconnect(field):
    with serve_mock(field, transport="tcp", speed=5.0, seed=1, faults="disconnect@0.5s") as mock:
        host, port = mock.port.removeprefix("socket://").split(":")
        with socket.create_connection((host, int(port)), timeout=2.0) as first:
            first.sendall(bytes([START]) + STREAM_CMD)
            received = b""
            while chunk := first.recv(4096):
                received += chunk
            assert len(received) > FRAME_LEN  # frames until the cut, then EOF
        with socket.create_connection((host, int(port)), timeout=2.0) as second:
            second.sendall(bytes([SENSORS, 35]))
            assert second.recv(16)[:1] == bytes([1])


def test_tcp_serves_one_client_at_a_time(field):
    with serve_mock(field, transport="tcp", speed=5.0, seed=1) as mock:
        host, port = mock.port.removeprefix("socket://").split(":")
        with socket.create_connection((host, int(port)), timeout=2.0) as first:
            first.sendall(bytes([START]))
            time.sleep(0.05)
            with socket.create_connection((host, int(port)), timeout=2.0) as second:
                assert second.recv(16) == b""  # closed at once
            first.sendall(bytes([SENSORS, 35]))
            assert first.recv(16) == bytes([1])


def test_tcp_refuses_non_loopback_hosts(field):
    with pytest.raises(ValueError, match=r"127\.0\.0\.1 only"), serve_mock(field, transport="tcp", host="0.0.0.0"):
        pass
