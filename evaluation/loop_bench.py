"""Benchmark of the onboard loop through the real serial path: `antnav bench loop`.

Runs the mock Create 2 on a pseudo-terminal at ``--speed`` N and, in this process, the serial driver, the
real localizer and the loop with Zenoh and MCAP recording (what `antnav run` does on the robot laptop),
and reports what the issue asks for: overruns, tick jitter and compute time per tick, wall time to
localized, estimate error. By default the mock runs in its own process (`antnav mock`), as a real robot
is a separate machine: in-process (``--mock in-process``, what `antnav demo` does) its simulation thread
competes with the loop for the GIL and the numbers measure the mock as much as the loop.
Targets: at speed 20 no overruns and a full localization on paper-map-1 in under 30 s of wall time; at
speed 1 tick jitter p99 under 5 ms. ``machine_sleep_late_ms_*`` in the summary is how late an otherwise
idle process woke from 15 ms sleeps during the runs: no loop on that machine can have less jitter.

``--foxglove off,idle,client`` runs every seed once per mode, interleaved, so the modes share the
machine's state: ``off`` without the Foxglove live server, ``idle`` with it and nobody connected,
``client`` with a WebSocket client in its own process subscribed to every topic (what the Foxglove app
does; needs the ``websockets`` package). Target: no more overruns with a client than without.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from antnav.cli.demo import DEMO_FLOOR_SPEC, TruthTrack, errors
from antnav.cli.run import RunOptions, execute
from antnav.driver.interface import RobotError
from antnav.evaluation.bench import within_bounds
from antnav.firmware_mock.profiles import PAPER, WorldProfile, assignments_of
from antnav.localization.boundary_map import BoundaryMap, load_map
from antnav.transport.foxglove_live import LIVE_TOPICS, LiveServer

FOXGLOVE_MODES = ("off", "idle", "client")


@contextlib.contextmanager
def antnav_mock(args: list[str]) -> Iterator[str]:
    """`antnav mock --pty ARGS` in a process of its own: yields its port; stopped with Ctrl-C (killed if stuck)."""
    cmd = [sys.executable, "-m", "antnav.cli.main", "mock", "--pty", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        if not line.startswith("port: "):
            raise RuntimeError(f"antnav mock did not start (printed {line!r})")
        yield line.removeprefix("port: ").strip()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextlib.contextmanager
def mock_process(
    map_name: str, speed: float, seed: int, truth_file: Path, world: WorldProfile = PAPER
) -> Iterator[tuple[str, TruthTrack]]:
    """`antnav mock --pty` in a subprocess: yields its port and its true poses, tailed from its truth file."""
    track = TruthTrack(history=1 << 16)
    stop = threading.Event()
    tail = threading.Thread(target=_tail_truth, args=(truth_file, track, stop), name="antnav-truth-tail", daemon=True)
    args = ["--map", map_name, "--speed", str(speed), "--seed", str(seed), "--truth-file", str(truth_file)]
    args += ["--world", world.name]
    for assignment in assignments_of(world):
        args += ["--world-set", assignment]
    try:
        with antnav_mock(args) as port:
            tail.start()
            yield port, track
    finally:
        stop.set()
        if tail.is_alive():
            tail.join()


def _tail_truth(path: Path, track: TruthTrack, stop: threading.Event, period: float = 0.02) -> None:
    """Feed the mock's truth lines (with their wall times) to ``track`` as they are flushed.

    On its own thread: reading a file another process appends to took up to 4 ms now and then, which on
    the loop's thread (at speed 20 a tick has 2.5 ms) counted as overruns of the loop itself.
    """
    with open(path, "rb") as f:
        pending = b""
        while not stop.wait(period):
            pending += f.read()
            *lines, pending = pending.split(b"\n")
            for raw in lines:
                doc = json.loads(raw)
                pose = np.array([doc["x"], doc["y"], doc["theta"]])
                track.add(float(doc["robot_time"]), pose, doc["wall_time"], doc.get("stream_time"))


@contextlib.contextmanager
def mock_in_process(
    map_name: str, speed: float, seed: int, world: WorldProfile = PAPER
) -> Iterator[tuple[str, TruthTrack]]:
    from antnav.firmware_mock.server import serve_mock

    with serve_mock(load_map(map_name), transport="pty", speed=speed, noise=0.1, seed=seed, world=world) as handle:
        track = TruthTrack()
        handle.add_truth_listener(track)
        yield handle.port, track


@contextlib.contextmanager
def foxglove_live(mode: str, boundary: BoundaryMap) -> Iterator[tuple[LiveServer | None, dict[str, Any]]]:
    """The live server of a ``--foxglove`` mode and, for ``client``, a subscribed client process; yields the
    server and a report the client's message counts are put into when the block ends."""
    report: dict[str, Any] = {}
    if mode == "off":
        yield None, report
        return
    with LiveServer("127.0.0.1", 0, boundary) as live:
        if mode == "idle":
            yield live, report
            return
        cmd = [sys.executable, "-m", "antnav.evaluation.foxglove_client", live.url]
        client = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
        try:
            line = client.stdout.readline() if client.stdout else ""
            if not line.startswith('{"subscribed"'):
                raise RuntimeError(f"the Foxglove client did not subscribe (printed {line!r})")
            deadline = time.monotonic() + 10
            while not all(live.has_subscribers(topic) for topic in LIVE_TOPICS):
                if time.monotonic() > deadline:
                    raise RuntimeError("the Foxglove client's subscriptions did not arrive")
                time.sleep(0.01)
            yield live, report
        finally:
            client.send_signal(signal.SIGTERM)
            out, _ = client.communicate(timeout=10)
        report["foxglove_received"] = json.loads(out.strip().splitlines()[-1])["received"]


def bench_once(
    map_name: str,
    speed: float,
    seed: int,
    timeout: float,
    until: str,
    record: bool,
    mock: str,
    foxglove: str = "off",
    world: WorldProfile = PAPER,
    keep_failed: Path | None = None,
) -> dict[str, Any]:
    """One session; ``until`` 'localized' or 'forever' (then it runs for ``timeout`` robot seconds). With
    ``keep_failed``, a run that did not end localized within the success bounds leaves its MCAP log and the
    mock's truth there (see :func:`keep_logs`): the serial path is not bit-reproducible, so a failure seen
    once is traced from its own log or not at all."""
    from antnav.driver.create2 import Create2

    boundary = load_map(map_name)
    run = {"map": map_name, "speed": speed, "seed": seed, "mock": mock, "foxglove": foxglove, "world": world.name}
    with tempfile.TemporaryDirectory() as tmp:
        options = RunOptions(
            boundary=boundary,
            robot_id=f"bench{seed}",
            seed=seed,
            record=Path(tmp) / "bench.mcap" if record else None,
            until=until,
            timeout=timeout,
            status=False,
        )
        if mock == "process":
            serving = mock_process(map_name, speed, seed, Path(tmp) / "truth.jsonl", world)
        else:
            serving = mock_in_process(map_name, speed, seed, world)
        stopped: dict[str, Any] | None = None
        with (
            foxglove_live(foxglove, boundary) as (live, client_report),
            serving as (port, track),
            Create2(port, floor=DEMO_FLOOR_SPEC) as robot,
        ):
            started = time.monotonic()
            try:
                result = execute(robot, options, backend=f"mock-pty-{mock}", truth=track.at, live=live)
            except RobotError as exc:  # a safety stop ends this run (wheels stopped), not the bench
                stopped = {"localized": False, "wall_s": round(time.monotonic() - started, 2), "safety_stop": str(exc)}
            wall = time.monotonic() - started
        # After the mock stopped: its last truth lines are flushed and tailed.
        report = {**run, **stopped} if stopped else {**run, **_scored(result, track, wall), **client_report}
        if keep_failed is not None and not succeeded(report):
            report["kept"] = keep_logs(Path(tmp), keep_failed, f"{boundary.name}-seed{seed}-{foxglove}")
    return report


def _scored(result: Any, track: TruthTrack, wall: float) -> dict[str, Any]:
    """A finished session's figures: localized, times, the loop's statistics and the errors against the
    truth of the moment the final estimate's sample was sent (and, the older pairing, read)."""
    last = result.last
    _, truth = track.of(last.robot_time, last.wall_time) if last else track.at(time.monotonic())
    _, truth_by_wall = track.at(last.wall_time if last else time.monotonic())
    report: dict[str, Any] = {"localized": result.localized, "wall_s": round(wall, 2)}
    report["robot_time"] = last.robot_time if last else 0.0
    report.update(result.stats.summary())
    err = errors(result, np.asarray(truth))
    report["pos_err"], report["heading_err"] = err["pos_err"], err["heading_err"]
    # What pairing by reception time alone (before stream times) called the error: the difference is how
    # late the laptop read the final sample, times how fast the robot moved.
    report["pos_err_by_wall_time"] = errors(result, np.asarray(truth_by_wall))["pos_err"]
    return report


def succeeded(run: dict[str, Any]) -> bool:
    """Did the run end localized within the bench's success bounds (no safety stop, no timeout)?"""
    return bool(run["localized"]) and within_bounds(run["pos_err"], run["heading_err"])


def keep_logs(folder: Path, into: Path, stem: str) -> list[str]:
    """Copy a run's MCAP log (``bench.mcap``) and the mock's truth (``truth.jsonl``) from its temporary
    ``folder`` to ``into`` as STEM.mcap and STEM.truth.jsonl; the paths copied (a run without the recorder,
    or with the mock in-process, has no log or truth file)."""
    into.mkdir(parents=True, exist_ok=True)
    kept = []
    for name, suffix in (("bench.mcap", ".mcap"), ("truth.jsonl", ".truth.jsonl")):
        if (folder / name).exists():
            target = into / f"{stem}{suffix}"
            shutil.copyfile(folder / name, target)
            kept.append(str(target))
    return kept


#: A process that does nothing but sleep 15 ms at a time and reports how late it woke: the floor that the
#: machine itself (scheduler, hypervisor) puts under any tick jitter measured next to it.
_SLEEPER = """
import json, signal, sys, time
late = []
signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
try:
    while True:
        start = time.monotonic()
        time.sleep(0.015)
        late.append(time.monotonic() - start - 0.015)
finally:
    print(json.dumps(late))
"""


@contextlib.contextmanager
def machine_timer_lateness() -> Iterator[dict[str, Any]]:
    """Measure, in a process of its own, how late a 15 ms sleep wakes during the block (ms, p50/p99/max)."""
    proc = subprocess.Popen([sys.executable, "-c", _SLEEPER], stdout=subprocess.PIPE, text=True)
    report: dict[str, Any] = {}
    try:
        yield report
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        late = np.asarray(json.loads(out or "[]")) * 1e3
        if late.size:
            report.update(
                machine_sleep_late_ms_p50=round(float(np.percentile(late, 50)), 3),
                machine_sleep_late_ms_p99=round(float(np.percentile(late, 99)), 3),
                machine_sleep_late_ms_max=round(float(late.max()), 3),
            )


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Totals and medians over the runs of one mode."""

    def median(key: str) -> float | None:
        values = [r[key] for r in runs if r.get(key) is not None]
        return float(np.median(values)) if values else None

    return {
        "runs": len(runs),
        "localized": sum(r["localized"] for r in runs),
        "false_confident": sum(r["localized"] and not succeeded(r) for r in runs),
        "safety_stops": sum("safety_stop" in r for r in runs),
        "overruns_total": sum(r.get("overruns") or 0 for r in runs),
        "overruns_median": median("overruns"),
        "wall_s_median": median("wall_s"),
        "wall_s_max": max(r["wall_s"] for r in runs),
        "jitter_ms_p99_median": median("jitter_ms_p99"),
        "jitter_ms_p99_max": max((r.get("jitter_ms_p99") or 0.0) for r in runs),
        "stream_jitter_ms_p99_median": median("stream_jitter_ms_p99"),
        "latency_ms_p99_median": median("latency_ms_p99"),
        "compute_ms_p50_median": median("compute_ms_p50"),
        "busy_ms_p50_median": median("busy_ms_p50"),
        "busy_ms_p99_median": median("busy_ms_p99"),
        "pos_err_median": median("pos_err"),
        "heading_err_median": median("heading_err"),
    }


def loop_bench(
    map_name: str,
    speed: float,
    seeds: int,
    timeout: float,
    until: str,
    record: bool,
    mock: str,
    foxglove: list[str],
    world: WorldProfile,
    progress: Callable[[dict[str, Any]], None] = lambda run: None,
    keep_failed: Path | None = None,
) -> dict[str, Any]:
    """Every seed 0..``seeds``-1 once per Foxglove mode, interleaved; the summary (``progress`` gets each run)."""
    runs: dict[str, list[dict[str, Any]]] = {mode: [] for mode in foxglove}
    with machine_timer_lateness() as machine:
        for seed in range(seeds):
            for mode in foxglove:
                run = bench_once(map_name, speed, seed, timeout, until, record, mock, mode, world, keep_failed)
                progress(run)
                runs[mode].append(run)
    summary: dict[str, Any] = {"map": map_name, "speed": speed, "mock": mock}
    summary["world"] = {"name": world.name, "settings": world.as_dict}
    if len(runs) == 1:
        summary.update(foxglove=foxglove[0], **summarize(runs[foxglove[0]]))
    else:
        summary["foxglove"] = {mode: summarize(mode_runs) for mode, mode_runs in runs.items()}
    summary.update(machine)
    return summary


if __name__ == "__main__":
    from antnav.cli.bench import loop_command

    loop_command(prog_name="python -m antnav.evaluation.loop_bench")
