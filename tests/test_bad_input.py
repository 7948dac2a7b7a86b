"""Every bad input of issue 12: exit status 2, one line on stderr naming the problem, no traceback, and the
robot untouched (its port never opened, no mock started, no Zenoh session opened).

The robot commands get ``--port`` pointing at a pseudo-terminal this test holds the other end of: had the
command opened it, the Create 2 driver's first bytes (the Open Interface's Start) would be waiting there.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from antnav.cli.main import main
from antnav.hil.recorder import Recorder
from antnav.hil.runtime import run_info
from antnav.localization.boundary_map import MAX_VERTICES, load_map
from antnav.localization.config import config_to_dict, make_config

SQUARE = [[0, 0], [10, 0], [10, 10], [0, 10], [0, 0]]
GARDEN_LON_LAT = [[8.5417, 47.3769], [8.5422, 47.3769], [8.5422, 47.3772], [8.5417, 47.3772], [8.5417, 47.3769]]


def _files(root: Path) -> dict[str, str]:
    """The bad (and a few good) input files the table refers to as @name, created under ``root``."""
    docs = {
        "features5.geojson": '{"type": "FeatureCollection", "features": 5}',
        "geometry-x.geojson": '{"type": "Feature", "geometry": "x"}',
        "properties5.geojson": json.dumps({"type": "Feature", "properties": 5, "geometry": _polygon(SQUARE)}),
        "digits.geojson": '{"type": "Polygon", "coordinates": [[[0, 0], [1' + "0" * 400 + ", 0], [0, 1]]]}",
        "nested.geojson": "[" * 100_000 + "]" * 100_000,
        "lonlat.geojson": json.dumps({"type": "Feature", "properties": {}, "geometry": _polygon(GARDEN_LON_LAT)}),
        "floor-bogus.toml": '[floor]\nspec = "bogus"\n',
        "period-zero.toml": "[localizer]\nperiod = 0\n",
        "method-magic.toml": '[localizer]\nmethod = "magic"\n',
        "broken.toml": "[floor\n",
        "zenoh-bad.json5": "{ mode: 'nonsense', }",
        "boundary-wide.toml": '[floor]\nboundary = "line:2"\n',
        "boundary-number.toml": "[floor]\nboundary = 0.05\n",
    }
    paths = {}
    for name, text in docs.items():
        (root / name).write_text(text)
        paths[name] = str(root / name)
    n = MAX_VERTICES + 1
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    big = np.c_[20 * np.cos(angles), 20 * np.sin(angles)].tolist()
    (root / "huge.geojson").write_text(json.dumps(_polygon(big)))
    paths["huge.geojson"] = str(root / "huge.geojson")
    os.mkfifo(root / "fifo.geojson")
    paths["fifo.geojson"] = str(root / "fifo.geojson")
    paths["missing/run.mcap"] = str(root / "missing" / "run.mcap")
    paths["new.geojson"] = str(root / "new.geojson")  # never created: a fine --output
    paths["missing/plot.png"] = str(root / "missing" / "plot.png")
    paths["missing/zenoh.json5"] = str(root / "missing" / "zenoh.json5")
    paths["good.mcap"] = _log(root / "good.mcap")
    paths["bad-json-metadata.mcap"] = _damaged(root / "good.mcap", root / "bad-json-metadata.mcap", b"seed", b"0", b"x")
    paths["bad-map-metadata.mcap"] = _damaged(
        root / "good.mcap", root / "bad-map-metadata.mcap", b"map_geojson", b'"Polygon"', b'"Polygom"'
    )
    return paths


def _polygon(ring):
    return {"type": "Polygon", "coordinates": [ring]}


def _log(path: Path) -> str:
    """A valid (empty) antnav log: what the damaged ones are made from."""
    boundary = load_map("paper-map-1")
    params = config_to_dict(make_config("antnav", map_name=boundary.name))
    info = run_info(boundary, method="antnav", overrides=[], params=params, seed=0, sensor_offset=(0.3, 0.0))
    with Recorder(path, info, boundary):
        pass
    return str(path)


def _damaged(source: Path, target: Path, key: bytes, old: bytes, new: bytes) -> str:
    """A copy of the log with bytes of one metadata value changed in place (same length: records stay whole)."""
    data = source.read_bytes()
    start = data.index(key)  # the metadata record is not compressed: its keys and values are plain bytes
    at = data.index(old, start)
    target.write_bytes(data[:at] + new + data[at + len(old) :])
    return str(target)


#: (arguments, a fragment of the one line of stderr). "@name" is a file of _files, "PTY" the robot's port.
RUN = ["run", "--port", "PTY"]
CASES: list[tuple[list[str], str]] = [
    # floor sensor specs
    ([*RUN, "--sensor", "bogus"], "unknown floor sensor kind 'bogus'"),
    ([*RUN, "--sensor", "cliff:middle"], "unknown cliff sensor 'middle'"),
    ([*RUN, "--sensor", "cliff:right:threshold=abc"], "threshold='abc'"),
    ([*RUN, "--sensor", "cliff:right:field=grey"], "field='grey'"),
    ([*RUN, "--sensor", "can:"], "needs channel=NAME"),
    ([*RUN, "--sensor", "can:channel=can0:bit=99"], "CAN bit must be 0-7"),
    ([*RUN, "--sensor", "can:channel=x:interface=nosuch"], "unknown python-can interface 'nosuch'"),
    # settings file, overrides, method
    ([*RUN, "--config", "@floor-bogus.toml"], "[floor] spec: unknown floor sensor kind 'bogus'"),
    ([*RUN, "--config", "@period-zero.toml"], "config key 'period': 0 is out of range"),
    ([*RUN, "--config", "@method-magic.toml"], "method 'magic' is unknown"),
    ([*RUN, "--config", "@broken.toml"], "not valid TOML"),
    ([*RUN, "--config", "/dev/zero"], "not a regular file"),
    ([*RUN, "--set", "period=0"], "config key 'period': 0 is out of range"),
    ([*RUN, "--set", "period=-1"], "config key 'period': -1 is out of range"),
    ([*RUN, "--set", "no_such.key=1"], "unknown config key 'no_such.key'"),
    ([*RUN, "--set", "particle_filter.n_particles=0"], "n_particles must be within"),
    ([*RUN, "--method", "magic"], "'magic' is not one of"),
    # maps
    ([*RUN, "--map", "@features5.geojson"], "'features' is not a list"),
    ([*RUN, "--map", "@geometry-x.geojson"], "no geometry object"),
    ([*RUN, "--map", "@properties5.geojson"], "'properties' is a int"),
    ([*RUN, "--map", "@digits.geojson"], "coordinates are not numbers"),
    ([*RUN, "--map", "@nested.geojson"], "nests its JSON too deeply"),
    ([*RUN, "--map", "/dev/zero"], "not a regular file"),
    ([*RUN, "--map", "@fifo.geojson"], "not a regular file"),
    ([*RUN, "--map", "@huge.geojson"], f"has {MAX_VERTICES + 1} vertices; antnav handles at most {MAX_VERTICES}"),
    ([*RUN, "--map", "@lonlat.geojson"], "looks like longitude/latitude degrees"),
    ([*RUN, "--map-crs", "gps", "--map", "@lonlat.geojson"], "'gps' is not one of"),
    # record path, robot id, zenoh, numbers
    ([*RUN, "--record", "/dev/full"], "'/dev/full' is not a regular file"),
    ([*RUN, "--record", "@missing/run.mcap"], "does not exist; create it first"),
    ([*RUN, "--record", "/sys/run.mcap"], "cannot write in the folder '/sys'"),
    ([*RUN, "--record", "@good.mcap"], "exists: pass --overwrite to replace it"),
    ([*RUN, "--allow-remote-control"], "authenticated Zenoh session"),
    ([*RUN, "--robot-id", "a/b"], "robot id 'a/b' is invalid"),
    ([*RUN, "--robot-id", "*"], "robot id '*' is invalid"),
    ([*RUN, "--robot-id", "$x"], "robot id '$x' is invalid"),
    ([*RUN, "--robot-id", "a?b"], "robot id 'a?b' is invalid"),
    ([*RUN, "--robot-id", "a#b"], "robot id 'a#b' is invalid"),
    ([*RUN, "--robot-id", ""], "robot id '' is invalid"),
    ([*RUN, "--zenoh-config", "@zenoh-bad.json5"], "unknown variant `nonsense`"),
    ([*RUN, "--zenoh-config", "@missing/zenoh.json5"], "not found"),
    ([*RUN, "--timeout", "nan"], "'nan' is not a finite number"),
    ([*RUN, "--timeout", "inf"], "'inf' is not a finite number"),
    ([*RUN, "--timeout", "0"], "--timeout"),
    ([*RUN, "--seed", "-1"], "--seed"),
    ([*RUN, "--foxglove", "8765"], "'8765' is not HOST:PORT"),
    (["demo", "--foxglove", "localhost:port"], "'localhost:port' is not HOST:PORT"),
    (["replay", "@good.mcap", "--publish", "--foxglove", "127.0.0.1:70000"], "is not HOST:PORT"),
    (["demo", "--seed", "-1"], "--seed"),
    (["bench", "localization", "--particles", "100000000"], "--particles"),
    # the other robot commands
    (["calibrate", "--port", "PTY", "--sensor", "can:channel=x"], "only cliff sensors are calibrated"),
    (["calibrate", "--port", "PTY", "--sensor", "cliff:middle"], "unknown cliff sensor 'middle'"),
    (["calibrate", "--port", "PTY", "--seconds", "nan"], "'nan' is not a finite number"),
    (["calibrate", "--port", "PTY", "--output", "/dev/full"], "is not a regular file"),
    (["calibrate", "--port", "PTY", "--baud", "0"], "'0' is not one of"),
    # the first day's options: rate, BRC line, speed cap, timeout; status, drive, the mock's robot
    ([*RUN, "--max-speed", "0.6"], "0.6 is not in the range 0.0<x<=0.5"),
    ([*RUN, "--max-speed", "nan"], "'nan' is not a finite number"),
    ([*RUN, "--timeout", "soon"], "'soon' is not a number of robot seconds or 'none'"),
    ([*RUN, "--timeout", "-5"], "give more than 0 robot seconds, or 'none' for no limit"),
    ([*RUN, "--baud", "9600"], "'9600' is not one of"),
    ([*RUN, "--brc", "cts"], "'cts' is not one of"),
    ([*RUN, "--brc", "rts"], "is a pseudo-terminal, which has no RTS line"),
    (["run", "--port", "socket://127.0.0.1:9", "--brc", "dtr"], "socket:// carries no control lines"),
    (["status", "--port", "PTY", "--samples", "0"], "--samples"),
    (["status", "--port", "PTY", "--brc", "rts"], "is a pseudo-terminal"),
    (["status", "--port", "PTY", "--baud", "57600"], "'57600' is not one of"),
    (["drive", "--port", "PTY"], "antnav drive reads the keyboard: run it in a terminal"),
    # a device path that does not exist is a typo or an unplugged cable, for every command that opens a robot
    (["run", "--port", "/dev/ttyUSB97"], "serial port /dev/ttyUSB97 does not exist"),
    (["status", "--port", "/dev/ttyUSB97"], "serial port /dev/ttyUSB97 does not exist"),
    (["drive", "--port", "/dev/ttyUSB97"], "serial port /dev/ttyUSB97 does not exist"),
    (["calibrate", "--port", "/dev/ttyUSB97"], "serial port /dev/ttyUSB97 does not exist"),
    (["drive", "--port", "PTY", "--max-speed", "0"], "--max-speed"),
    (["calibrate", "--port", "PTY", "--brc", "dtr"], "which has no DTR line"),
    (["mock", "--home-base", "1,2"], "is not a pose"),
    (["mock", "--baud", "9600"], "'9600' is not one of"),
    (["mock", "--rfc2217", "10.0.0.1:5"], "is not 127.0.0.1:PORT"),
    (["mock", "--tcp", "127.0.0.1:0", "--rfc2217", "127.0.0.1:0"], "choose one of --pty, --tcp and --rfc2217"),
    (["demo", "--speed", "nan"], "'nan' is not a finite number"),
    (["demo", "--timeout", "inf"], "'inf' is not a finite number"),
    (["demo", "--faults", "bogus=1"], "unknown key 'bogus'"),
    (["demo", "--record", "/dev/full"], "is not a regular file"),
    (["demo", "--record", "@good.mcap"], "exists: pass --overwrite to replace it"),
    (["demo", "--robot-id", "a/b"], "robot id 'a/b' is invalid"),
    (["demo", "--map", "/dev/zero"], "not a regular file"),
    (["demo", "--zenoh-config", "@zenoh-bad.json5"], "is invalid"),
    (["mock", "--can", "nosuch:x"], "unknown python-can interface 'nosuch'"),
    (["mock", "--noise", "nan"], "'nan' is not a finite number"),
    (["mock", "--speed", "inf"], "'inf' is not a finite number"),
    (["mock", "--faults", "drop=2"], "outside 0..1"),
    (["mock", "--truth-file", "@missing/run.mcap"], "does not exist"),
    (["mock", "--zenoh", "--robot-id", "a/b"], "robot id 'a/b' is invalid"),
    (["mock", "--map", "@fifo.geojson"], "not a regular file"),
    # map record: the output, the port, the simulated robot's options
    (["map", "record", "--port", "PTY", "--output", "@lonlat.geojson"], "exists: pass --overwrite to replace it"),
    (["map", "record", "--port", "PTY", "--output", "@missing/run.mcap"], "does not exist; create it first"),
    (["map", "record", "--port", "PTY", "--output", "/dev/full"], "is not a regular file"),
    (["map", "record", "--port", "/dev/ttyUSB97", "--output", "@new.geojson"], "serial port /dev/ttyUSB97 does not"),
    (["map", "record", "--port", "PTY", "--output", "@new.geojson", "--world", "create2"], "use with --port mock"),
    (["map", "record", "--port", "PTY", "--output", "@new.geojson", "--map", "paper-map-2"], "--map: only for a"),
    (["map", "record", "--port", "PTY", "--output", "@new.geojson", "--brc", "rts"], "which has no RTS line"),
    (["map", "record", "--port", "PTY", "--output", "@new.geojson", "--tolerance", "0"], "--tolerance"),
    (["map", "record", "--port", "PTY", "--output", "@new.geojson", "--timeout", "nan"], "not a finite number"),
    (["map", "record", "--port", "PTY", "--output", "@new.geojson", "--set", "period=0"], "out of range"),
    (["map", "record", "--port", "PTY", "--output", "@new.geojson", "--config", "@broken.toml"], "not valid TOML"),
    (["map", "record", "--port", "mock", "--output", "@new.geojson", "--map", "@fifo.geojson"], "not a regular file"),
    (["map", "record", "--port", "mock", "--output", "@new.geojson", "--speed", "0"], "--speed"),
    (["map", "record", "--port", "mock", "--output", "@new.geojson", "--world-set", "slip=9"], "slip"),
    (["bench", "map-record", "--tolerance", "0"], "--tolerance"),
    (["bench", "map-record", "--world-set", "bogus=1"], "bogus"),
    # replay, view, bench
    (["replay", "@good.mcap", "--plot", "@missing/plot.png"], "does not exist; create it first"),
    (["replay", "@bad-json-metadata.mcap"], "its antnav metadata is damaged"),
    (["replay", "@bad-map-metadata.mcap"], "the log's map is damaged"),
    (["replay", "@good.mcap", "--set", "period=0"], "config key 'period': 0 is out of range"),
    (["replay", "@good.mcap", "--rate", "nan"], "'nan' is not a finite number"),
    (["replay", "/dev/zero"], "is not a regular file"),
    (["view", "--connect", "garbage"], "'garbage' is not a Zenoh endpoint"),
    (["view", "--connect", "tcp/localhost"], "is HOST:PORT"),
    (["view", "--wait", "nan"], "'nan' is not a finite number"),
    (["view", "--robot-id", "a/b"], "robot id 'a/b' is invalid"),
    (["bench", "localization", "--set", "period=0"], "config key 'period': 0 is out of range"),
    (["bench", "localization", "--method", "magic"], "choose from paper, antnav, global-mcl"),
    (["bench", "localization", "--noise", "nan"], "'nan' is not a finite number"),
    (["bench", "localization", "--plot", "/dev/full"], "is not a folder"),
    (["bench", "localization", "--map", "@digits.geojson"], "coordinates are not numbers"),
    (["bench", "wall-follower", "--timeout", "nan"], "'nan' is not a finite number"),
    # tape boundaries: the same check on every command that takes --boundary, and in a settings file
    (["bench", "localization", "--boundary", "line:0"], "tape width 0 m in 'line:0' must be positive"),
    (["bench", "localization", "--boundary", "line:abc"], "tape width 'abc' in 'line:abc' is not a number"),
    (["bench", "localization", "--boundary", "line:-1"], "must be positive: give region or line:WIDTH"),
    (["bench", "localization", "--boundary", "line:0.5"], "wider than 0.3 m"),
    (["bench", "localization", "--boundary", "line:0.01"], "narrower than 0.02 m"),
    (["bench", "localization", "--boundary", "dots:1"], "unknown boundary kind 'dots:1'"),
    (
        ["bench", "localization", "--boundary", "line:0.05", "--world", "create2", "--world-set", "tape_level=2600"],
        "tape is invisible",
    ),
    ([*RUN, "--boundary", "line:0"], "must be positive"),
    ([*RUN, "--boundary", "stripe"], "unknown boundary kind 'stripe'"),
    ([*RUN, "--config", "@boundary-wide.toml"], "[floor] boundary: tape 2 m wide is wider than 0.3 m"),
    ([*RUN, "--config", "@boundary-number.toml"], "[floor] boundary must be a string"),
    (["mock", "--boundary", "line:abc"], "is not a number"),
    (["mock", "--boundary", "line:0.05", "--world", "create2", "--world-set", "tape_level=2600"], "tape is invisible"),
    (["demo", "--boundary", "line:-0.05"], "must be positive"),
]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return _files(tmp_path_factory.mktemp("bad-input"))


@pytest.fixture
def robot_port():
    """A pty whose far end this test holds: yields its path and a function telling whether bytes arrived."""
    master, slave = os.openpty()

    def received() -> bytes:
        ready, _, _ = select.select([master], [], [], 0)
        return os.read(master, 4096) if ready else b""

    try:
        yield os.ttyname(slave), received
    finally:
        os.close(slave)
        os.close(master)


@pytest.fixture
def untouchable(monkeypatch):
    """Opening a robot's serial session, starting a mock or opening Zenoh fails the test at once."""

    def touched(*args, **kwargs):
        raise AssertionError("a robot, mock or Zenoh session was touched before the input was checked")

    monkeypatch.setattr("antnav.driver.create2.SerialSession", touched)
    monkeypatch.setattr("antnav.firmware_mock.server.serve_mock", touched)
    monkeypatch.setattr("antnav.cli.mock.serve_mock", touched)
    monkeypatch.setattr("antnav.transport.zenoh_bus.Bus.__init__", touched)


def _argv(args, files, port):
    return [port if a == "PTY" else files[a[1:]] if a.startswith("@") else a for a in args]


@pytest.mark.parametrize(("args", "expected"), CASES, ids=[" ".join(args) for args, _ in CASES])
def test_bad_input_is_one_line_exit_2_before_the_robot_is_touched(
    args, expected, files, robot_port, untouchable, capsys, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)  # the demo's default log folder goes here, not into the repository
    port, received = robot_port
    code = main(_argv(args, files, port))
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert code == 2, captured.err
    assert len(lines) == 1, captured.err
    assert expected in lines[0]
    assert "Traceback" not in captured.err + captured.out
    assert received() == b"", "the robot's port was written to"


@pytest.mark.parametrize(
    "args",
    [
        [*RUN, "--sensor", "can:channel=can0:bit=99"],
        [*RUN, "--map", "/dev/zero"],
        [*RUN, "--set", "period=0"],
        [*RUN, "--timeout", "nan"],
        ["view", "--connect", "garbage"],
    ],
    ids=lambda args: " ".join(args),
)
def test_the_console_script_itself_exits_2_with_one_line(args, files, robot_port):
    """The same in a real process: nothing patched, the interpreter's own exit path included."""
    port, received = robot_port
    proc = subprocess.run(
        [sys.executable, "-m", "antnav", *_argv(args, files, port)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert received() == b""


def test_the_port_check_sees_what_a_driver_would_send(robot_port):
    """Control: the pty does show bytes written to the port (the Open Interface's Start opcode)."""
    import serial

    port, received = robot_port
    with serial.Serial(port, 115200) as link:
        link.write(b"\x80")
        link.flush()
    assert received() == b"\x80"
