"""`antnav calibrate` against the mock robot: a creep across the boundary gives a saved threshold."""

from __future__ import annotations

import math
import time
import tomllib

import pytest

from antnav.cli.main import main
from antnav.driver.floor_signal import CliffFloorSpec, parse_floor_spec
from antnav.firmware_mock.oi_robot import OIMode
from antnav.firmware_mock.server import serve_mock
from antnav.hil.runtime import load_settings
from antnav.localization.boundary_map import load_map

# Facing the y = 0 edge of paper-map-1; the right cliff sensor is 8 cm from it: it crosses after 1.6 s.
NEAR_EDGE = (1.0, 0.15, -math.pi / 2)


@pytest.fixture(scope="module")
def boundary():
    return load_map("paper-map-1")


def test_creep_across_the_boundary_writes_a_threshold(boundary, tmp_path, capsys):
    output = tmp_path / "antnav.toml"
    output.write_text('[localizer]\nmethod = "antnav"\n', encoding="utf-8")  # kept by calibrate
    with serve_mock(boundary, transport="pty", speed=10.0, seed=5, start=NEAR_EDGE) as mock:
        # the right cliff sensor: the one NEAR_EDGE puts over the field, the line ahead of it
        args = ["calibrate", "--port", mock.port, "--sensor", "cliff:right", "--creep", "--seconds", "6"]
        code = main([*args, "--output", str(output)])
        assert code == 0

        def stopped_in_passive() -> bool:
            with mock.lock:
                return (mock.oi.requested_left, mock.oi.requested_right) == (0, 0) and mock.oi.mode == OIMode.PASSIVE

        # the creep ended with the wheels stopped and the robot in Passive (the mock's thread may not have
        # read the last bytes yet when calibrate returns)
        deadline = time.monotonic() + 5.0
        while not stopped_in_passive() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert stopped_in_passive()
    out = capsys.readouterr().out
    assert "threshold" in out and "margin" in out and str(output) in out
    doc = tomllib.loads(output.read_text(encoding="utf-8"))
    floor = doc["floor"]
    assert doc["localizer"] == {"method": "antnav"}
    # the mock's levels: field 2600, outside 700, sigma 60
    assert floor["field_level"] == pytest.approx(2600, abs=40) and floor["outside_level"] == pytest.approx(700, abs=40)
    assert floor["margin_sigmas"] > 10
    threshold = int(floor["spec"].split("threshold=")[1].split(":")[0])
    assert 1400 < threshold < 1900
    assert floor["spec"] == f"cliff:right:threshold={threshold}:field=bright"
    settings = load_settings(output)  # what `antnav run --config` reads
    assert settings.floor_spec == floor["spec"]
    spec = parse_floor_spec(settings.floor_spec)
    assert isinstance(spec, CliffFloorSpec) and spec.threshold == threshold


def test_a_recording_of_one_level_is_refused(boundary, tmp_path, capsys):
    output = tmp_path / "antnav.toml"
    with serve_mock(boundary, transport="pty", speed=10.0, seed=5, start=(2.0, 2.0, 0.0), noise=0.0) as mock:
        code = main(["calibrate", "--port", mock.port, "--seconds", "2", "--output", str(output)])
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("antnav: error: only one level of signal seen (2")  # about 2600 +- 60
    assert "move the sensor across the boundary" in err[-1]
    assert not output.exists()


@pytest.mark.parametrize(
    ("sensor", "message"),
    [
        ("can:channel=x:interface=virtual", "only cliff sensors are calibrated"),
        ("cliff:middle", "unknown cliff sensor"),
    ],
)
def test_bad_sensor_is_a_usage_error(sensor, message, capsys):
    assert main(["calibrate", "--port", "/dev/null", "--sensor", sensor]) == 2
    assert message in capsys.readouterr().err
