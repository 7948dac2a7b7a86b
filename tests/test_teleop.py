"""Keyboard teleoperation: the key decoder and the hold-to-drive state machine fed key events, then `antnav drive`
itself on a pseudo-terminal standing in for the keyboard, and killed while it drives (the dead man stops the
wheels)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import pytest
from hypothesis import given
from hypothesis import strategies as st

from antnav.driver.oi.spec import OIMode
from antnav.evaluation.dead_man_bench import mock_process, moving, stop_latency, wait_for
from antnav.firmware_mock.server import serve_mock
from antnav.hil.teleop import ESCAPE_WAIT, FIRST_HOLD, REPEAT_HOLD, Key, KeyDecoder, Teleop
from antnav.localization.boundary_map import load_map

F, B, L, R = Key.FORWARD, Key.BACKWARD, Key.LEFT, Key.RIGHT


# -- the decoder ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("data", "keys"),
    [
        (b"w", [F]),
        (b"WasD", [F, L, B, R]),
        (b"\x1b[A\x1b[B\x1b[D\x1b[C", [F, B, L, R]),  # arrows
        (b"\x1bOA\x1bOC", [F, R]),  # arrows in application cursor mode
        (b" ", [Key.STOP]),
        (b"x1", [Key.STOP, Key.STOP]),
        (b"\x1b[1;5A", [Key.STOP]),  # Ctrl-Up: not a motion
        (b"\x1b[15~", [Key.STOP]),  # F5
        (b"q", [Key.QUIT]),
        (b"Q", [Key.QUIT]),
    ],
)
def test_bytes_to_keys(data, keys):
    assert KeyDecoder().feed(data, 0.0) == keys


def test_an_arrow_split_over_two_reads_is_one_key_and_a_lone_escape_is_a_stop():
    decoder = KeyDecoder()
    assert decoder.feed(b"\x1b", 0.0) == []
    assert decoder.feed(b"[", 0.01) == []
    assert decoder.feed(b"A", 0.02) == [F]
    assert decoder.feed(b"\x1b", 1.0) == []
    assert decoder.feed(b"", 1.0 + ESCAPE_WAIT / 2) == []
    assert decoder.feed(b"", 1.0 + ESCAPE_WAIT) == [Key.STOP]


# -- hold-to-drive ------------------------------------------------------------------------------------------------
def test_a_held_key_drives_through_the_repeat_delay_and_stops_when_the_repeats_end():
    teleop = Teleop(speed=0.2, turn_rate=1.0)
    teleop.key(F, 0.0)  # pressed; the terminal repeats it after 0.5 s, every 33 ms
    repeats = [0.5 + 0.033 * i for i in range(30)]
    for t in repeats:
        assert teleop.command(t - 0.001) == (0.2, 0.0)  # never a gap while the key is held
        teleop.key(F, t)
    last = repeats[-1]
    assert teleop.command(last + REPEAT_HOLD - 0.01) == (0.2, 0.0)
    assert teleop.command(last + REPEAT_HOLD) == (0.0, 0.0)  # let go: no more events, no motion


def test_a_tap_moves_at_most_the_first_hold_and_space_stops_at_once():
    teleop = Teleop(speed=0.2, turn_rate=1.0)
    teleop.key(L, 0.0)
    assert teleop.command(FIRST_HOLD - 0.01) == (0.0, 1.0)
    assert teleop.command(FIRST_HOLD) == (0.0, 0.0)
    teleop.key(B, 1.0)
    assert teleop.command(1.01) == (-0.2, 0.0)
    teleop.key(Key.STOP, 1.02)
    assert teleop.command(1.03) == (0.0, 0.0)
    teleop.key(R, 2.0)
    teleop.key(Key.QUIT, 2.01)
    assert teleop.quit and teleop.command(2.02) == (0.0, 0.0)


def test_switching_keys_is_a_new_press():
    teleop = Teleop(speed=0.2, turn_rate=1.0)
    teleop.key(F, 0.0)
    teleop.key(F, 0.5)  # a repeat
    teleop.key(L, 0.6)  # another key: its own repeat delay is waited for
    assert teleop.command(0.6 + FIRST_HOLD - 0.01) == (0.0, 1.0)


@given(
    st.lists(
        st.tuples(st.floats(0.0, 10.0), st.sampled_from([F, B, L, R, Key.STOP])),
        max_size=40,
    ),
    st.floats(0.0, 12.0),
)
def test_no_key_event_within_the_first_hold_no_motion(events, now):
    """Whatever the keys were: the robot moves at ``now`` only if a motion key came in (now - FIRST_HOLD, now]."""
    teleop = Teleop(speed=0.2, turn_rate=1.0)
    events = sorted((e for e in events if e[0] <= now), key=lambda e: e[0])
    for t, key in events:
        teleop.key(key, t)
    command = teleop.command(now)
    if command != (0.0, 0.0):
        assert events and events[-1][1] is not Key.STOP and now - events[-1][0] < FIRST_HOLD


# -- `antnav drive` on a pty --------------------------------------------------------------------------------------
@contextlib.contextmanager
def drive_on_a_terminal(port: str, *args: str) -> Iterator[tuple[subprocess.Popen[bytes], int, bytearray]]:
    """`antnav drive` with a pty as its terminal: the process, the keyboard end (write keys there) and what the
    terminal has shown so far."""
    master, slave = os.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "antnav", "drive", "--port", port, *args],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        start_new_session=True,
    )
    os.close(slave)
    shown = bytearray()
    screen = threading.Thread(target=_drain, args=(master, shown), daemon=True)  # it writes a status line
    screen.start()
    try:
        yield proc, master, shown
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)


def _drain(fd: int, shown: bytearray) -> None:
    with contextlib.suppress(OSError):
        while data := os.read(fd, 4096):
            shown += data


class KeyRepeat:
    """A held key: sent every 30 ms (a terminal's repeat rate) from a thread until stopped."""

    def __init__(self, fd: int, key: bytes) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(fd, key), daemon=True)
        self._thread.start()

    def _run(self, fd: int, key: bytes) -> None:
        while not self._stop.wait(0.03):
            with contextlib.suppress(OSError):
                os.write(fd, key)

    def release(self) -> None:
        self._stop.set()
        self._thread.join()


def test_antnav_drive_drives_while_a_key_is_held_stops_without_one_and_quits_to_passive():
    boundary = load_map("paper-map-1")
    with serve_mock(boundary, speed=1.0, seed=3, start=(2.0, 2.0, 0.0)) as mock:

        def wheels() -> tuple[int, int]:
            with mock.lock:
                return mock.oi.requested_left, mock.oi.requested_right

        with drive_on_a_terminal(mock.port, "--max-speed", "0.15") as (proc, keyboard, shown):
            held = KeyRepeat(keyboard, b"\x1b[A")  # the Up arrow, held
            try:
                wait_for(lambda: wheels() == (150, 150), 20, "the wheels to turn at 0.15 m/s")
            finally:
                held.release()
            released = time.monotonic()
            wait_for(lambda: wheels() == (0, 0), 5, "the wheels to stop when no key comes")
            assert time.monotonic() - released < REPEAT_HOLD + 0.5 and proc.poll() is None
            os.write(keyboard, b"q")
            assert proc.wait(20) == 0
            wait_for(lambda: b"stopped; the robot is in Passive" in shown, 5, "the goodbye on the terminal")
            assert b"arrows or WASD: drive while held" in shown and b"forward  v +0.15 m/s" in shown
        with mock.lock:
            assert mock.oi.mode == OIMode.PASSIVE and mock.oi.stream_paused


def test_a_safety_stop_ends_antnav_drive_with_the_wheels_stopped_in_passive():
    boundary = load_map("paper-map-1")
    with serve_mock(boundary, speed=1.0, seed=3, start=(2.0, 2.0, 0.0), faults="bump=1s@2s") as mock:
        with drive_on_a_terminal(mock.port) as (proc, keyboard, shown):
            held = KeyRepeat(keyboard, b"w")
            try:
                assert proc.wait(30) == 1
            finally:
                held.release()
            wait_for(lambda: b"safety stop: bumper pressed" in shown, 5, "the error on the terminal")
        with mock.lock:
            assert mock.oi.mode == OIMode.PASSIVE and mock.oi.wheel_speeds == (0.0, 0.0)


def test_antnav_drive_refuses_to_start_without_a_terminal():
    proc = subprocess.run(
        [sys.executable, "-m", "antnav", "drive", "--port", "socket://localhost:9"],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [
        "antnav drive: error: antnav drive reads the keyboard: run it in a terminal (stdin is not a terminal)"
    ]


def test_killing_antnav_drive_while_it_drives_stops_the_wheels_at_once(tmp_path):
    """The dead man covers `antnav drive` as it covers `run` (the same driver): SIGKILL, no handler runs, and
    the wheels stand still within 100 ms, far sooner than the hold-to-drive timeout would stop them."""
    with mock_process(tmp_path / "truth.jsonl") as (port, truth):
        with drive_on_a_terminal(port) as (proc, keyboard, _):
            held = KeyRepeat(keyboard, b"w")
            try:
                wait_for(lambda: any(moving(line) for line in truth.poll()), 30, "antnav drive to drive the mock")
                killed_at = time.monotonic()
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(10)
            finally:
                held.release()
        latency = stop_latency(truth, killed_at)
    assert latency < 0.1 and truth.lines[-1]["mode"] == OIMode.PASSIVE
