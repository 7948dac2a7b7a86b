"""End to end through the real serial path: mock Create 2 on a pty -> serial driver -> loop -> localizer.

These are the README's main command and its failure modes, run at high speed (robot time 20x real time).
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from driver.create2 import Create2
from firmware_mock.server import serve_mock
from hil.cli.demo import DEMO_FLOOR_SPEC, TruthTrack, private_copy
from hil.cli.main import main
from hil.cli.run import RunOptions, execute
from hil.recorder import read_run
from localization.boundary_map import load_map

#: A start from which the localizer finishes in a few hundred robot seconds (~15-25 s of wall time here).
E2E_SEED = 1
SPEED = 20


def test_demo_localizes_through_the_serial_path_and_its_log_replays_exactly(tmp_path, capsys):
    record = tmp_path / "demo.mcap"
    code = main(["demo", "--json", "--seed", str(E2E_SEED), "--speed", str(SPEED), "--record", str(record)])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["localized"] is True, out
    assert out["pos_err"] < 0.3 and out["heading_err"] < 0.3, out
    assert set(out) >= {"phase", "pose", "cov", "robot_time", "ticks", "frames_good", "frames_bad", "truth", "record"}
    assert out["frames_good"] > 10 * out["ticks"] / 4 and out["record"] == str(record)
    # The estimate printed is the last one logged; the log replays to the same estimates bit for bit.
    assert read_run(record).topic("/antnav/state")[-1]["pose"] == out["pose"]
    assert main(["replay", str(record), "--json"]) == 0
    replayed = json.loads(capsys.readouterr().out)
    assert replayed["identical"] is True and replayed["ticks"] == out["ticks"]


def test_faults_never_crash_and_a_stalled_stream_stops_the_wheels():
    """Dropped and flipped bytes and a 1 s stall: the run goes on or stops safely; no driving blind."""
    boundary = load_map("paper-map-1")
    faults = "drop=0.0005,flip=0.0005,stall=1s@30s"
    track = TruthTrack()
    with serve_mock(private_copy(boundary), transport="pty", speed=SPEED, noise=0.1, seed=2, faults=faults) as mock:
        mock.add_truth_listener(track)
        with Create2(mock.port, floor=DEMO_FLOOR_SPEC) as robot:
            options = RunOptions(boundary=boundary, seed=2, until="forever", timeout=60.0, status=False)
            result = execute(robot, options, backend="mock-pty", truth=track.at)
    assert result.reason == "timeout" and result.last is not None
    assert result.last.frames_bad > 0  # the damage reached the parser, which dropped the bad frames
    assert result.stats.stalls >= 1  # the loop noticed the silence ...
    # ... and stopped the wheels well before the stream came back: the robot stood still for the last
    # half of the stall (driving on would have covered about 0.15 m).
    late = [float(np.hypot(*(b[:2] - a[:2]))) for (_, a), (_, b) in itertools.pairwise(track.window(30.5, 31.0))]
    assert len(late) >= 5 and max(late) < 1e-3, late


@pytest.mark.parametrize("spec", ["nonsense=1", "drop=2"])
def test_bad_fault_specs_are_one_line_errors(spec, capsys):
    assert main(["demo", "--faults", spec, "--speed", "20"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--faults" in err[0]


def test_heading_error_is_wrapped():
    from hil.cli.demo import errors
    from hil.loop import LoopResult, LoopStats
    from hil.state import TickRecord

    last = TickRecord(
        0, 1.0, 1.0, (0, 0, 0), True, (0, 0, 0), (0, 0), "localized", True, (1.0, 2.0, math.pi - 0.05), None, 0, 0, 0, 0
    )
    out = errors(LoopResult("localized", last, LoopStats()), (1.3, 2.4, -math.pi + 0.05))
    assert out["pos_err"] == pytest.approx(0.5) and out["heading_err"] == pytest.approx(0.1)
