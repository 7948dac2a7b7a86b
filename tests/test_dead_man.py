"""The dead man: whatever kills or freezes the process that drives the robot, the wheels stop within 100 ms.

The end-to-end tests run the real commands as a user would (`antnav mock --pty` and `antnav run` in their
own processes), kill `antnav run` by its pid and read the mock's truth file, which records the wheel speeds
and the OI mode with the monotonic wall time of every 50 ms of robot time.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from antnav.driver.create2 import DEAD_MAN_STOP, Create2
from antnav.driver.dead_man import FREEZE_TIMEOUT, DeadMan
from antnav.driver.interface import RobotTimeout, SafetyStop
from antnav.driver.oi import codec
from antnav.driver.oi.spec import OIMode
from antnav.evaluation.dead_man_bench import (
    SPEED,
    kill_and_measure,
    mock_process,
    start_driving_run,
    stop_latency,
    wait_for,
)
from antnav.firmware_mock.server import serve_mock
from antnav.localization.boundary_map import load_map

STOP_LATENCY = 0.1
KILLS_PER_SIGNAL = 3


@pytest.fixture
def mock(tmp_path):
    with mock_process(tmp_path / "truth.jsonl") as (port, truth):
        yield port, truth


@pytest.mark.parametrize(
    ("signum", "exit_status", "kills"),
    [
        (signal.SIGKILL, -signal.SIGKILL, KILLS_PER_SIGNAL),  # no handler runs: the dead man stops the robot
        (signal.SIGHUP, 128 + signal.SIGHUP, KILLS_PER_SIGNAL),  # the terminal closed: handled like SIGTERM
        (signal.SIGTERM, 128 + signal.SIGTERM, 1),
        (signal.SIGQUIT, 128 + signal.SIGQUIT, 1),
    ],
)
def test_killing_antnav_run_stops_the_wheels_within_100_ms_and_leaves_passive(mock, signum, exit_status, kills):
    port, truth = mock
    runs = [kill_and_measure(port, truth, signum, f"dead-man-{signum}-{i}") for i in range(kills)]
    assert all(r["returncode"] == exit_status for r in runs), [r["stderr"] for r in runs]
    assert all(r["mode"] == OIMode.PASSIVE for r in runs)
    assert max(r["latency"] for r in runs) < STOP_LATENCY, [r["latency"] for r in runs]


def test_a_frozen_antnav_run_is_stopped_and_ends_its_run_when_it_wakes(mock):
    """Ctrl-Z (here SIGSTOP) or a suspended laptop: the wheels stop after the freeze timeout; on waking up
    the loop finds the robot in Passive and ends the run instead of driving on."""
    port, truth = mock
    run = start_driving_run(port, truth, "dead-man-frozen")
    try:
        frozen_at = time.monotonic()
        run.send_signal(signal.SIGSTOP)
        latency = stop_latency(truth, frozen_at, settle=FREEZE_TIMEOUT + 0.5)
        assert latency < FREEZE_TIMEOUT + STOP_LATENCY and truth.lines[-1]["mode"] == OIMode.PASSIVE
    finally:
        run.send_signal(signal.SIGCONT)
    _, err = run.communicate(timeout=20)
    assert run.returncode == 1 and "safety stop" in err and "frozen" in err, err


def test_the_watcher_stops_the_wheels_when_its_owner_is_killed_and_when_it_freezes(tmp_path):
    """The watcher alone, on a pty: SIGKILL of the owner writes the stop at once; SIGSTOP after the timeout."""
    master, slave = os.openpty()
    owner_script = textwrap.dedent(
        f"""
        import os, sys, time
        from antnav.driver.dead_man import DeadMan
        port = os.open({os.ttyname(slave)!r}, os.O_RDWR | os.O_NOCTTY)
        dead_man = DeadMan(port, b"STOP", on_death=lambda: None)
        print(dead_man.pid, flush=True)
        while True:  # the serial reader's heartbeat
            dead_man.beat()
            time.sleep(0.01)
        """
    )
    received = bytearray()

    def read_until(needle: bytes, timeout: float) -> float:
        deadline = time.monotonic() + timeout
        while needle not in received:
            remaining = deadline - time.monotonic()
            assert remaining > 0, f"no {needle!r} on the port within {timeout} s (got {bytes(received)!r})"
            os.set_blocking(master, False)
            try:
                received.extend(os.read(master, 1024))
            except BlockingIOError:
                time.sleep(0.002)
        return time.monotonic()

    for trigger in ("kill", "freeze"):
        received.clear()
        owner = subprocess.Popen([sys.executable, "-c", owner_script], stdout=subprocess.PIPE, text=True)
        watcher_pid = int(owner.stdout.readline())
        try:
            time.sleep(0.2)  # a few heartbeats arm the freeze timer
            if trigger == "freeze":
                owner.send_signal(signal.SIGSTOP)
                started = time.monotonic()
                stopped = read_until(b"STOP", 10 * FREEZE_TIMEOUT)
                assert stopped - started >= FREEZE_TIMEOUT / 2  # not at once: after the owner missed its heartbeats
                owner.send_signal(signal.SIGCONT)
            else:
                started = time.monotonic()
                owner.kill()
                stopped = read_until(b"STOP", 5)
                assert stopped - started < STOP_LATENCY
        finally:
            owner.kill()
            owner.wait()
        wait_for(lambda pid=watcher_pid: not _alive(pid), 5, "the watcher to exit after its owner died")
    os.close(master)
    os.close(slave)


def test_a_disarmed_watcher_exits_without_writing_and_lets_go_of_the_port():
    master, slave = os.openpty()
    died = threading.Event()
    dead_man = DeadMan(slave, b"STOP", on_death=died.set)
    dead_man.disarm()
    assert dead_man.process.returncode == 0 and not died.is_set()
    os.set_blocking(master, False)
    with pytest.raises(BlockingIOError):
        os.read(master, 64)
    os.close(master)
    os.close(slave)


def test_the_stop_is_the_codecs_stop_and_passive():
    assert DEAD_MAN_STOP.endswith(codec.drive_direct(left=0, right=0) + codec.start())


def test_a_killed_watcher_stops_the_robot_and_ends_the_run():
    """The other way round: the driver's process lives, its watcher is killed; driving must not go on."""
    with (
        serve_mock(load_map("paper-map-1"), transport="pty", speed=SPEED, seed=1) as mock,
        Create2(mock.port, floor="cliff:front-right") as robot,
    ):
        robot.drive(0.2, 0.0)
        wait_for(lambda: mock.oi.wheel_speeds != (0.0, 0.0), 5, "the wheels to turn")
        os.kill(robot._dead_man.pid, signal.SIGKILL)
        wait_for(lambda: mock.oi.wheel_speeds == (0.0, 0.0), 5, "the wheels to stop")
        with pytest.raises(SafetyStop, match="dead man"):
            while True:
                try:
                    robot.next_sample(1.0)
                except RobotTimeout:  # a loaded machine may starve the mock's stream first: the wheels stop too
                    continue
        with pytest.raises(SafetyStop):
            robot.drive(0.2, 0.0)
    assert mock.oi.mode == OIMode.PASSIVE


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie waits for init to reap it: it is gone for our purposes.
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (FileNotFoundError, IndexError):
        return False
