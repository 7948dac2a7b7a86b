"""The first day's commands against the mock: `status` field by field, and `run` with a charger, --dock, a low
battery, --max-speed, --baud 19200 and its default timeout.

The commands run in this process (cli.main.main) on a mock served from it, so the test reads the mock's
own state to know what every field must say.
"""

from __future__ import annotations

import json
import math
import threading
import time

import pytest

from antnav.cli.main import main
from antnav.driver.oi.spec import INTERNAL_CHARGER, OIMode
from antnav.evaluation.dead_man_bench import wait_for
from antnav.firmware_mock.dock import in_contact
from antnav.firmware_mock.oi_robot import BUMP_LEFT, FIRMWARE_VERSION, WHEEL_DROP_RIGHT, FirmwareConfig
from antnav.firmware_mock.power import BatteryConfig
from antnav.firmware_mock.sensors import CliffSensorConfig
from antnav.firmware_mock.server import serve_mock
from antnav.localization.boundary_map import load_map

#: Facing +y on the left edge of paper-map-1: the left cliff sensor (0.07, 0.14 in base_link) is 4 cm outside.
EDGE = (0.1, 2.0, math.pi / 2)
EXACT_CLIFFS = CliffSensorConfig(sigma=0.0, noise_factor=0.0)


@pytest.fixture(scope="module")
def boundary():
    return load_map("paper-map-1")


def _run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


# -- status -------------------------------------------------------------------------------------------------------
def test_status_json_reports_every_field_with_the_mocks_values(boundary, capsys):
    battery = BatteryConfig(initial_charge_mah=1234.0, temperature_c=30.0)
    firmware = FirmwareConfig(charging_sources=INTERNAL_CHARGER)
    with serve_mock(boundary, seed=2, start=EDGE, cliff=EXACT_CLIFFS, battery=battery, firmware=firmware) as mock:
        with mock.lock:  # drive a little (encoders off zero), stop in Passive, press a bumper, lift a wheel
            mock.oi.feed(bytes([128, 132, 145, 0, 50, 0, 50]), mock.robot_time)
        wait_for(lambda: mock.oi.world.encoder_counts[0] > 20, 10, "the encoders to count")
        with mock.lock:
            mock.oi.feed(bytes([128]), mock.robot_time)
            mock.oi.bumps_and_drops = BUMP_LEFT | WHEEL_DROP_RIGHT
        code, out, err = _run(capsys, "status", "--port", mock.port, "--json", "--reset", "--samples", "5")
        assert code == 0, err
        with mock.lock:
            values = mock.oi.values()
    report = json.loads(out)
    assert report["port"] == mock.port and report["baud"] == 115200 and report["connected_at_baud"] == 115200
    assert report["oi_mode"] == "passive" and report["oi_mode_before"] == "passive"
    assert report["battery"] == {
        "charge_mah": pytest.approx(values[25], abs=1),
        "capacity_mah": 2600,
        "percent": pytest.approx(100 * values[25] / 2600, abs=0.1),
        "voltage_v": pytest.approx(values[22] / 1000, abs=0.002),
        "current_a": 1.5,  # charging: Passive on the internal charger
        "temperature_c": values[24],
    }
    assert values[24] == round(30 + 5 * (1 - 1234 / 2600))
    assert report["charging"] == {
        "state": "Full Charging",
        "state_code": 2,
        "charger_present": True,
        "home_base": False,
        "internal_charger": True,
    }
    assert report["cliff"] == {
        "left": {"cliff": True, "signal": [700] * 5},  # over the outside
        "front_left": {"cliff": False, "signal": [2600] * 5},
        "front_right": {"cliff": False, "signal": [2600] * 5},
        "right": {"cliff": False, "signal": [2600] * 5},
    }
    assert report["encoders"] == {"left": values[43], "right": values[44]} and values[43] > 20
    assert report["bumps"] == {"left": True, "right": False}
    assert report["wheel_drops"] == {"left": False, "right": True}
    assert report["firmware"]["version"] == FIRMWARE_VERSION and "bl-start" in report["firmware"]["banner"]
    assert report["samples"] == 5
    assert mock.oi.mode == OIMode.PASSIVE  # it still charges


def test_status_at_19200_switches_the_robot_to_115200_and_says_so(boundary, capsys):
    with serve_mock(boundary, seed=2, start=(2.0, 2.0, 0.0), firmware=FirmwareConfig(baud=19200)) as mock:
        code, out, err = _run(capsys, "status", "--port", mock.port, "--json", "--baud", "19200")
        assert code == 0, err
        assert mock.baud == 115200
    report = json.loads(out)
    assert report["baud"] == 115200 and report["connected_at_baud"] == 19200 and report["firmware"] is None
    assert report["oi_mode_before"] == "off"  # power-on: the OI answers nothing until Start


def test_status_text_is_readable(boundary, capsys):
    with serve_mock(boundary, seed=2, start=EDGE, cliff=EXACT_CLIFFS) as mock:
        code, out, _ = _run(capsys, "status", "--port", mock.port)
    assert code == 0
    assert "Not charging" in out and "left 700-700 CLIFF" in out and "none pressed, wheels down" in out


# -- run ------------------------------------------------------------------------------------------------------------
def test_run_refuses_a_robot_on_its_home_base_before_anything_moves(boundary, capsys):
    start = (2.0, 2.0, 0.0)
    with serve_mock(boundary, seed=2, start=start, firmware=FirmwareConfig(home_base=start)) as mock:
        code, _, err = _run(capsys, "run", "--port", mock.port, "--robot-id", "charger-test")
        with mock.lock:
            assert mock.oi.mode == OIMode.PASSIVE and mock.oi.requested_right == 0
            assert in_contact(mock.world.pose, start)  # not moved off its dock
    assert code == 1
    assert err.strip().splitlines()[-1].startswith("antnav: error: the robot on ")
    assert "on a powered charger (home base" in err


def test_run_with_dock_ends_by_seeking_the_dock_and_the_robot_docks(boundary, capsys):
    home = (2.5, 2.5, 0.0)
    with serve_mock(
        boundary, speed=5.0, seed=2, start=(2.0, 2.0, 0.0), firmware=FirmwareConfig(home_base=home)
    ) as mock:
        code, out, err = _run(
            capsys, "run", "--port", mock.port, "--timeout", "3", "--dock", "--json", "--robot-id", "dock-test"
        )
        assert code == 1 and json.loads(out.splitlines()[-1])["reason"] == "timeout", err
        wait_for(lambda: in_contact(mock.world.pose, home), 30, "the robot to dock")  # by itself, after antnav
        assert mock.oi.charging_state == 2


def test_low_battery_stops_the_run_and_with_dock_the_robot_seeks_its_dock(boundary, capsys):
    home = (2.5, 2.5, 0.0)
    battery = BatteryConfig(initial_charge_mah=200.0)
    firmware = FirmwareConfig(home_base=home)
    with serve_mock(boundary, speed=5.0, seed=2, start=(2.0, 2.0, 0.0), battery=battery, firmware=firmware) as mock:
        code, _, err = _run(capsys, "run", "--port", mock.port, "--dock", "--robot-id", "battery-test")
        assert code == 1 and "battery low (8 % of 2600 mAh)" in err and "seeking its dock" in err
        wait_for(lambda: in_contact(mock.world.pose, home), 30, "the robot to dock")


def test_run_max_speed_caps_every_command_sent(boundary, capsys):
    with serve_mock(boundary, speed=5.0, seed=2, start=(2.0, 2.0, 0.0)) as mock:
        fastest = [0.0]
        done = threading.Event()

        def watch() -> None:
            while not done.is_set():
                with mock.lock:
                    fastest[0] = max(fastest[0], *(abs(w) for w in mock.oi.wheel_speeds))
                time.sleep(0.002)

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        try:
            code, _, err = _run(
                capsys, "run", "--port", mock.port, "--timeout", "20", "--max-speed", "0.1", "--robot-id", "cap-test"
            )
        finally:
            done.set()
            watcher.join()
    assert code == 1, err  # not localized in 20 s
    assert 0.09 < fastest[0] <= 0.1  # the wall follower asked for 0.3 m/s: capped, and the cap was reached


def test_run_gives_up_after_1800_robot_seconds_by_default_and_none_lifts_it(boundary, capsys, monkeypatch):
    seen: list[float | None] = []

    def record(robot, options, **kwargs):
        seen.append(options.timeout)
        raise KeyboardInterrupt  # end the run at once: only the options matter here

    monkeypatch.setattr("antnav.cli.run.execute", record)
    with serve_mock(boundary, seed=2, start=(2.0, 2.0, 0.0)) as mock:
        for extra in ([], ["--timeout", "none"], ["--timeout", "60"], ["--until", "forever"]):
            assert main(["run", "--port", mock.port, "--robot-id", "timeout-test", *extra]) == 130
    assert seen == [1800.0, None, 60.0, None]
