"""How fast the wheels stop when `antnav run` is killed: `antnav bench dead-man`.

Runs `antnav mock --pty` and, again and again, `antnav run --until forever` on it in processes of their
own, as a user would; once the mock's wheels turn, sends the signal to the pid of `antnav run` and reads
the mock's truth file (wheel speeds, OI mode and the monotonic wall time of every 50 ms of robot time) for
the moment from which both wheels stand still. Reports the latency distribution per signal and whether
every run left the robot in Passive. The tests use the same helpers (tests/test_dead_man.py).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from antnav.driver.oi.spec import OIMode
from antnav.evaluation.loop_bench import antnav_mock

#: The mock's robot time runs this much faster than real time: a truth line every 5 ms of wall time.
SPEED = 10
T = TypeVar("T")


def wait_for(predicate: Callable[[], T], timeout: float, what: str) -> T:
    """Poll ``predicate`` until it returns something true; AssertionError naming ``what`` after ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class TruthTail:
    """The mock's truth lines as they are flushed (it flushes every 20 lines; a line may be half written)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.lines: list[dict[str, Any]] = []
        self._pending = b""
        self._offset = 0

    def poll(self) -> list[dict[str, Any]]:
        if self.path.exists():
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                data = f.read()
            self._offset += len(data)
            *complete, self._pending = (self._pending + data).split(b"\n")
            self.lines.extend(json.loads(raw) for raw in complete if raw.strip())
        return self.lines


def moving(line: dict[str, Any]) -> bool:
    return line["left"] != 0 or line["right"] != 0


def stop_latency(truth: TruthTail, killed_at: float, settle: float = 0.3) -> float:
    """Wall seconds from ``killed_at`` to the first truth line from which on both wheels stand still
    (judged on ``settle`` seconds of truth after the kill)."""
    wait_for(lambda: any(line["wall_time"] > killed_at + settle for line in truth.poll()), 20, "truth after the kill")
    after = [line for line in truth.lines if line["wall_time"] >= killed_at]
    still_from = max((i + 1 for i, line in enumerate(after) if moving(line)), default=0)
    if still_from >= len(after):
        raise AssertionError("the wheels never stopped")
    return after[still_from]["wall_time"] - killed_at


@contextlib.contextmanager
def mock_process(truth_file: Path, speed: float = SPEED) -> Iterator[tuple[str, TruthTail]]:
    """`antnav mock --pty` in a process of its own: its port and the tail of its truth file."""
    with antnav_mock(["--speed", str(speed), "--truth-file", str(truth_file)]) as port:
        yield port, TruthTail(truth_file)


def start_driving_run(port: str, truth: TruthTail, robot_id: str) -> subprocess.Popen[str]:
    """`antnav run` on the mock, returned once the mock's wheels turn under its commands."""
    seen = len(truth.poll())
    cmd = [sys.executable, "-m", "antnav.cli.main", "run", "--port", port, "--until", "forever"]
    run = subprocess.Popen([*cmd, "--robot-id", robot_id], stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: any(moving(line) for line in truth.poll()[seen:]), 60, "antnav run to drive the mock")
    except BaseException:
        run.kill()
        run.wait()
        raise
    return run


def kill_and_measure(port: str, truth: TruthTail, signum: int, robot_id: str) -> dict[str, Any]:
    """One run killed by ``signum`` once it drives: stop latency, exit status, the robot's mode after."""
    run = start_driving_run(port, truth, robot_id)
    killed_at = time.monotonic()
    os.kill(run.pid, signum)  # the pid a user sees for `antnav run`
    _, err = run.communicate(timeout=20)
    latency = stop_latency(truth, killed_at)
    return {"latency": latency, "returncode": run.returncode, "mode": truth.lines[-1]["mode"], "stderr": err}


def dead_man_bench(
    kills: int, speed: float, signals: list[str], progress: Callable[[dict[str, Any]], None] = lambda line: None
) -> dict[str, Any]:
    """``kills`` runs killed by each of ``signals`` (names without SIG); the latency report per signal."""
    report: dict[str, Any] = {"speed": speed, "kills": kills}
    with tempfile.TemporaryDirectory() as tmp, mock_process(Path(tmp) / "truth.jsonl", speed) as (port, truth):
        for name in signals:
            signum = signal.Signals[f"SIG{name}"]
            runs = [kill_and_measure(port, truth, signum, f"bench-{name}-{i}") for i in range(kills)]
            ms = np.array([r["latency"] for r in runs]) * 1e3
            report[name] = {
                "latency_ms_p50": round(float(np.median(ms)), 1),
                "latency_ms_max": round(float(ms.max()), 1),
                "latency_ms_min": round(float(ms.min()), 1),
                "all_passive": all(r["mode"] == OIMode.PASSIVE for r in runs),
                "returncodes": sorted({r["returncode"] for r in runs}),
            }
            progress({name: report[name]})
    return report


if __name__ == "__main__":
    from antnav.cli.bench import dead_man_command

    dead_man_command(prog_name="python -m antnav.evaluation.dead_man_bench")
