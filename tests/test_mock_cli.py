"""`antnav mock` as a process: the port on the first line, serving raw OI bytes, clean exit on SIGTERM."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time

import pytest
import serial

from antnav.cli.main import main
from antnav.transport.zenoh_bus import Bus, make_config

START, SENSORS = 128, 142


def start_mock(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "antnav.cli.main", "mock", "--map", "paper-map-1", "--speed", "10", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def stop_mock(proc: subprocess.Popen) -> tuple[int, str]:
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()  # never leak a mock into the rest of the run
        proc.communicate()
        raise
    return proc.returncode, err


@pytest.mark.parametrize(
    ("args", "pattern"),
    [(("--pty",), r"port: (/dev/pts/\d+)"), (("--tcp", "127.0.0.1:0"), r"port: (socket://127\.0\.0\.1:\d+)")],
)
def test_first_line_is_the_port_and_sigterm_exits_cleanly(args, pattern, tmp_path):
    truth_file = tmp_path / "truth.jsonl"
    proc = start_mock(*args, "--seed", "2", "--start", "3,3,0", "--truth-file", str(truth_file))
    try:
        first = proc.stdout.readline().strip()
        match = re.fullmatch(pattern, first)
        assert match, first
        with serial.serial_for_url(match.group(1), baudrate=115200, timeout=2.0) as port:
            port.write(bytes([START, SENSORS, 35]))
            assert port.read(1) == bytes([1])  # Passive after Start
        time.sleep(0.2)  # 2 s of robot time
    finally:
        code, err = stop_mock(proc)
    assert code == 0, err
    lines = [json.loads(line) for line in truth_file.read_text().splitlines()]
    first_pose = {k: lines[0][k] for k in ("robot_time", "x", "y", "theta")}
    assert first_pose == {"robot_time": 0.0, "x": 3.0, "y": 3.0, "theta": 0.0}
    walls = [line["wall_time"] for line in lines]  # this machine's monotonic clock: pairs with another process
    assert walls == sorted(walls) and abs(walls[-1] - time.monotonic()) < 5.0
    assert len(lines) > 10


@pytest.mark.parametrize(
    ("args", "word"),
    [
        (["--faults", "jitter=0.1"], "known keys"),
        (["--faults", "stall@3s"], "stall"),
        (["--start", "1,2"], "x,y,theta"),
        (["--start", "a,b,c"], "x,y,theta"),
        (["--tcp", "10.0.0.1:5000"], "127.0.0.1"),
        (["--pty", "--tcp", "127.0.0.1:0"], "one of"),
        (["--speed", "0"], "speed"),
    ],
)
def test_bad_options_are_one_line_errors_with_status_2(args, word, capsys):
    assert main(["mock", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0]


def test_zenoh_publishes_the_truth():
    proc = start_mock("--pty", "--zenoh", "--robot-id", "cli-test", "--start", "3,3,0")
    try:
        assert proc.stdout.readline().startswith("port: /dev/pts/")
        zenoh_line = proc.stdout.readline()
        endpoint = re.match(r"zenoh: (tcp/127\.0\.0\.1:\d+)", zenoh_line).group(1)
        got = threading.Event()
        messages = []

        def on_truth(message):
            messages.append(message)
            got.set()

        with Bus("cli-test", make_config(connect=[endpoint])) as bus:
            bus.declare_subscriber("truth", on_truth)
            assert got.wait(10.0)
    finally:
        code, err = stop_mock(proc)
    assert code == 0, err
    assert set(messages[0]) == {"robot_time", "pose"} and set(messages[0]["pose"]) == {"x", "y", "theta"}


def test_a_burst_of_sigterms_still_exits():
    """A handler that took the wait's lock deadlocked when SIGTERM landed while the main thread held it."""
    for _ in range(5):
        proc = start_mock("--pty", "--speed", "5")
        try:
            assert proc.stdout.readline().startswith("port: ")
            for _ in range(20):
                proc.send_signal(signal.SIGTERM)
                time.sleep(0.001)
            proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode in (0, -signal.SIGTERM)  # exited, or a later SIGTERM cut the shutdown: never hung


STATUS_ARGS = ("--baud", "19200", "--brc", "rts", "--json")


def test_the_first_day_options_as_a_user_meets_them(capsys):
    """`antnav mock --rfc2217 ... --baud 19200 --charger` with `antnav status --baud 19200 --brc rts --json`
    against it, each in its own process: the robot at 19200 is switched, the charger is reported."""
    proc = start_mock("--rfc2217", "127.0.0.1:0", "--baud", "19200", "--charger", "--home-base", "1,1,0")
    try:
        first = proc.stdout.readline().strip()
        assert re.fullmatch(r"port: rfc2217://127\.0\.0\.1:\d+", first), first
        status = subprocess.run(
            [sys.executable, "-m", "antnav", "status", "--port", first.removeprefix("port: "), *STATUS_ARGS],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        code, err = stop_mock(proc)
    assert code == 0, err
    assert status.returncode == 0, status.stderr
    report = json.loads(status.stdout)
    assert report["baud"] == 115200 and report["connected_at_baud"] == 19200
    assert report["charging"]["internal_charger"] and report["charging"]["state"] == "Full Charging"


def test_the_mock_serves_a_field_marked_by_tape():
    """The front-right cliff sensor stands 1.5 cm inside the map's edge y = 0, on the tape's inner half: it reads
    the tape's dark level, 700, where a region boundary would show the field's 2600."""
    proc = start_mock("--pty", "--boundary", "line:0.05", "--noise", "0", "--start", "5.04,0.165,-1.5707963")
    try:
        port_name = re.fullmatch(r"port: (/dev/pts/\d+)", proc.stdout.readline().strip()).group(1)
        status = proc.stderr.readline()
        with serial.serial_for_url(port_name, baudrate=115200, timeout=2.0) as port:
            port.write(bytes([START, SENSORS, 30]))  # packet 30: cliff front right signal, 2 bytes
            signal_level = int.from_bytes(port.read(2), "big")
    finally:
        code, err = stop_mock(proc)
    assert code == 0, err
    assert "antnav mock: paper-map-1 (line:0.05)" in status
    assert abs(signal_level - 700) < 400
