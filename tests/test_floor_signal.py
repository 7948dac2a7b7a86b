"""The binary floor signal: spec parsing, cliff thresholds (given and learned), and the CAN source."""

from __future__ import annotations

import math
import threading
import uuid

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from antnav.driver import floor_signal
from antnav.driver.floor_signal import (
    CanFloorSignal,
    CanFloorSpec,
    CliffFloorSignal,
    CliffFloorSpec,
    FloorSignal,
    calibrate_threshold,
    histogram,
    parse_floor_spec,
    two_level_split,
)
from antnav.driver.interface import RobotError, RobotTimeout

# -- the spec ---------------------------------------------------------------------------------------------


def test_a_cliff_spec_names_its_sensor_and_learns_a_threshold():
    spec = parse_floor_spec("cliff:right")
    assert spec == CliffFloorSpec("right")
    signal = spec.open()
    assert isinstance(signal, CliffFloorSignal) and isinstance(signal, FloorSignal)
    assert signal.offset == (0.07, -0.14)
    assert signal.packet_ids == (31,)
    assert signal.fixed_threshold is None and signal.field == "bright"
    assert parse_floor_spec("cliff").sensor == "front-right"  # the default: it localizes fastest (measured)


def test_full_cliff_spec():
    signal = parse_floor_spec("cliff:front-left:threshold=1400:field=bright:hysteresis=60:debounce=3").open()
    assert (signal.sensor, signal.offset, signal.packet_ids) == ("front-left", (0.15, 0.04), (29,))
    assert (signal.fixed_threshold, signal.field, signal.hysteresis, signal.debounce) == (1400, "bright", 60, 3)
    dark = parse_floor_spec("cliff:left:field=dark").open()
    assert (dark.sensor, dark.field, dark.packet_ids, dark.offset) == ("left", "dark", (28,), (0.07, 0.14))
    assert parse_floor_spec("cliff:threshold=900").sensor == "front-right"


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("cliff:centre", r"unknown cliff sensor 'centre'.*valid: left, front-left, front-right, right"),
        ("cliff:right:thresh=5", r"unknown key 'thresh'.*valid: threshold, field, hysteresis, debounce"),
        ("cliff:right:field=grey", r"field='grey'.*bright or dark"),
        ("cliff:right:threshold=abc", r"threshold='abc'.*not a number"),
        ("cliff:right:threshold=5000", r"threshold must be within 0-4095"),
        ("cliff:right:debounce=0", r"debounce must be at least 1"),
        ("cliff:right:field=dark:field=bright", r"given twice"),
        ("cliff:right:dark", r"'dark'.*not key=value"),
        ("lidar:front", r"unknown floor sensor kind 'lidar'.*valid: cliff, can"),
        ("can:interface=virtual", r"needs channel=NAME"),
        ("can:channel=x:colour=red", r"unknown key 'colour'.*valid: channel, interface, id, byte, bit, timeout"),
        ("can:channel=x:interface=virtual:bit=8", r"CAN bit must be 0-7"),
        ("can:channel=x:interface=virtual:id=zz", r"id='zz'.*not a number"),
        ("can:channel=x:interface=virtual:inside=2", r"inside must be 0 or 1"),
        ("bogus", r"unknown floor sensor kind 'bogus'"),
        ("cliff:middle", r"unknown cliff sensor 'middle'"),
        ("can:", r"needs channel=NAME"),
        ("can:channel=x:bit=99", r"CAN bit must be 0-7, got 99 \(in floor sensor 'can:channel=x:bit=99'\)"),
        ("can:channel=x:interface=nosuch", r"unknown python-can interface 'nosuch'; valid: .*socketcan"),
        ("can:channel=x:timeout=inf", r"timeout='inf'.*not a finite number"),
        ("can:channel=x:x=nan", r"x='nan'.*not a finite number"),
        ("can:channel=x:y=5", r"within \+-2.0"),
        ("cliff:right:hysteresis=nan", r"hysteresis='nan'.*not a finite number"),
        ("cliff:right:hysteresis=-1", r"hysteresis must be within 0-4095"),
    ],
)
def test_bad_specs_name_the_problem_and_the_valid_choices(spec, message):
    with pytest.raises(ValueError, match=message) as info:
        parse_floor_spec(spec)  # pure: a can: spec opens no bus
    assert "\n" not in str(info.value)


_SPEC_PARTS = st.sampled_from(
    [
        "cliff",
        "can",
        "left",
        "right",
        "front-left",
        "threshold=",
        "field=",
        "dark",
        "bright",
        "hysteresis=",
        "debounce=",
        "channel=",
        "interface=",
        "virtual",
        "socketcan",
        "id=",
        "byte=",
        "bit=",
        "timeout=",
        "inside=",
        "x=",
        "y=",
        "0x120",
        "1e400",
        "nan",
        "-1",
        "99",
        "=",
        ":",
        "",
    ]
)


@settings(deadline=None, max_examples=300)
@given(st.one_of(st.text(max_size=40), st.lists(st.one_of(_SPEC_PARTS, st.text(max_size=4)), max_size=8).map("".join)))
def test_fuzz_any_spec_gives_a_spec_or_a_one_line_value_error(text):
    try:
        spec = parse_floor_spec(text)
    except ValueError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert isinstance(spec, CliffFloorSpec | CanFloorSpec)
    assert all(math.isfinite(v) for v in spec.offset)
    assert parse_floor_spec(str(spec)) == spec  # what a log records reads back as the same sensor


# -- given threshold ------------------------------------------------------------------------------------------


def _run(signal, values):
    return [signal.update({signal.packet_ids[0]: v}, 0.015 * i) for i, v in enumerate(values)]


def test_fixed_threshold_with_hysteresis():
    signal = CliffFloorSignal("right", threshold=1000, hysteresis=100, debounce=1)
    # over the field (bright) it stays True down to 950, turns False below it, back True above 1050
    values = [2000, 1000, 951, 949, 1000, 1049, 1051, 990]
    assert _run(signal, values) == [True, True, True, False, False, False, True, True]


def test_debounce_ignores_single_frame_spikes():
    signal = CliffFloorSignal("right", threshold=1000, hysteresis=0, debounce=2)
    values = [2000, 500, 2000, 500, 500, 500, 2000, 500, 2000, 2000]
    assert _run(signal, values) == [True, True, True, True, False, False, False, False, False, True]


def test_dark_field_is_mirrored():
    signal = CliffFloorSignal("left", field="dark", threshold=1000, hysteresis=100, debounce=1)
    values = [500, 1049, 1051, 1000, 949, 951]
    assert _run(signal, values) == [True, True, False, False, True, True]


# -- learned threshold ----------------------------------------------------------------------------------------


def _readings(truth, field_level, outside_level, rng, sigma=60.0, noise_factor=0.1):
    """The mock's sensor model: two levels, Gaussian noise, and a fraction of coin-flip readings."""
    truth = np.asarray(truth, dtype=bool)
    flip = rng.random(truth.size) < noise_factor
    seen = np.where(flip, rng.random(truth.size) < 0.5, truth)
    level = np.where(seen, field_level, outside_level)
    return np.clip(np.rint(level + rng.normal(0, sigma, truth.size)), 0, 4095).astype(int)


def _boundary_walk(rng, frames=6000):
    """Search phase on the field, then following the boundary: stretches in and out of the field."""
    truth = [True] * 800
    while len(truth) < frames:
        truth += [True] * int(rng.integers(20, 80)) + [False] * int(rng.integers(20, 80))
    return np.array(truth[:frames])


@pytest.mark.parametrize(
    ("field", "field_level", "outside_level"),
    [("bright", 2600, 700), ("dark", 700, 2600), ("bright", 1700, 1200)],
)
def test_learned_threshold_separates_an_unknown_floor(field, field_level, outside_level):
    rng = np.random.default_rng(1)
    truth = _boundary_walk(rng)
    values = _readings(truth, field_level, outside_level, rng, sigma=40.0 if field_level == 1700 else 60.0)
    signal = CliffFloorSignal("right", field=field)
    out = np.array(_run(signal, values))
    assert signal.threshold == pytest.approx(0.5 * (field_level + outside_level), abs=80)
    later = slice(1500, None)
    # 5 % of the readings are wrong coin flips; debouncing removes most of them, transitions lag 1-2 frames
    assert np.mean(out[later] == truth[later]) > 0.97
    assert np.mean(out[:800]) > 0.99  # the search phase: only two coin flips in a row (0.25 %) fool it


def test_before_the_second_cluster_the_prior_keeps_the_start_on_the_field():
    rng = np.random.default_rng(2)
    values = _readings([True] * 2000, 2600, 700, rng, noise_factor=0.0)
    signal = CliffFloorSignal("right")
    assert all(_run(signal, values))
    assert signal.threshold is None  # one cluster only: nothing learned yet


def test_the_first_boundary_crossing_is_seen_before_any_split_exists():
    rng = np.random.default_rng(3)
    values = _readings([True] * 500 + [False] * 4, 2600, 700, rng, noise_factor=0.0)
    signal = CliffFloorSignal("right")
    out = _run(signal, values)
    assert all(out[:500]) and out[-3:] == [False] * 3  # debounced: the second outside frame flips it
    assert signal.learner.split is None  # the prior did it


def test_two_level_split_statistics():
    rng = np.random.default_rng(4)
    values = np.concatenate([rng.normal(700, 50, 3000), rng.normal(2600, 80, 1000)])
    split = two_level_split(histogram(values))
    assert split is not None
    assert split.low_level == pytest.approx(700, abs=10) and split.high_level == pytest.approx(2600, abs=10)
    assert split.low_sigma == pytest.approx(50, abs=5) and split.high_sigma == pytest.approx(80, abs=8)
    assert split.low_fraction == pytest.approx(0.75, abs=0.01)
    # equal distance in standard deviations: 700 + 1900 * 50/130
    assert split.threshold == pytest.approx(700 + 1900 * 50 / 130, abs=15)
    assert split.margin_sigmas == pytest.approx(1900 / 130, rel=0.1)


@pytest.mark.parametrize(
    "values",
    [
        np.full(1000, 2000),  # one level
        np.random.default_rng(5).normal(2000, 300, 5000),  # one broad cluster
        np.concatenate([np.full(1000, 2000), np.full(5, 500)]),  # a handful of outliers is not a cluster
        np.concatenate([np.full(1000, 2000), np.full(1000, 2100)]),  # too little contrast
    ],
)
def test_two_level_split_refuses_a_single_cluster(values):
    assert two_level_split(histogram(values)) is None


# -- CAN --------------------------------------------------------------------------------------------------------


class _FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class _Sender:
    """A line-sensor node on a virtual bus: sends its frame every few ms until stopped."""

    def __init__(self, channel: str, can_id: int, data: bytes) -> None:
        import can

        self.bus = can.Bus(interface="virtual", channel=channel)
        self.can_id, self.data = can_id, data
        self.sent = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import can

        while not self._stop.is_set():
            self.bus.send(can.Message(arbitration_id=self.can_id, data=self.data, is_extended_id=False))
            self.bus.send(can.Message(arbitration_id=self.can_id + 1, data=bytes(8), is_extended_id=False))
            self.sent.set()
            self._stop.wait(0.002)

    def set_data(self, data: bytes) -> None:
        self.data = data
        self.sent.clear()
        self.sent.wait(1.0)
        self.sent.clear()
        self.sent.wait(1.0)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        self.bus.shutdown()


@pytest.fixture
def channel():
    return f"antnav-test-{uuid.uuid4().hex}"


def _wait_for(signal: CanFloorSignal, expected: bool) -> bool:
    for _ in range(500):
        if signal.update({}, 0.0) == expected:
            return True
        threading.Event().wait(0.002)
    return False


def test_can_bit_is_the_floor_signal(channel):
    sender = _Sender(channel, 0x123, bytes([0, 0b1000, 0, 0, 0, 0, 0, 0]))
    signal = parse_floor_spec(f"can:channel={channel}:interface=virtual:id=0x123:byte=1:bit=3:x=0.2:y=-0.05").open()
    try:
        assert isinstance(signal, CanFloorSignal) and isinstance(signal, FloorSignal)
        assert signal.offset == (0.2, -0.05) and signal.packet_ids == ()
        assert _wait_for(signal, True)
        sender.set_data(bytes(8))
        assert _wait_for(signal, False)  # frames of id 0x124 with a zero byte 1 around it change nothing
    finally:
        signal.close()
        sender.stop()


def test_can_inside_zero_inverts(channel):
    sender = _Sender(channel, 0x120, bytes(8))
    signal = parse_floor_spec(f"can:channel={channel}:interface=virtual:inside=0").open()
    try:
        assert _wait_for(signal, True)
    finally:
        signal.close()
        sender.stop()


def test_a_silent_can_sensor_is_an_error_not_a_zero(channel):
    clock = _FakeClock()
    sender = _Sender(channel, 0x120, bytes([1] + [0] * 7))
    signal = CanFloorSignal(channel, interface="virtual", timeout=0.2, clock=clock)
    try:
        assert signal.update({}, 0.0) is True
        sender.stop()
        clock.now += 0.25
        with pytest.raises(RobotTimeout, match=r"went silent: last frame 0\.25 s ago \(timeout 0\.2 s\)"):
            signal.update({}, 0.0)
    finally:
        signal.close()


def test_a_can_sensor_that_never_sends_fails_at_start(channel, monkeypatch):
    monkeypatch.setattr(floor_signal, "STARTUP_WAIT", 0.05)
    with pytest.raises(RobotTimeout, match=r"no frame from the CAN floor sensor .*channel .*id 0x120"):
        CanFloorSignal(channel, interface="virtual", timeout=0.05)


def test_a_can_frame_too_short_for_the_byte_is_an_error(channel):
    sender = _Sender(channel, 0x120, bytes([1, 1]))
    try:
        with pytest.raises(RobotError, match=r"has 2 data bytes, so byte=5 does not exist"):
            signal = CanFloorSignal(channel, interface="virtual", byte=5, timeout=0.05)
            signal.close()
    finally:
        sender.stop()


def test_bus_errors_reach_the_driver_instead_of_killing_the_notifier(channel):
    sender = _Sender(channel, 0x120, bytes([1] + [0] * 7))
    signal = CanFloorSignal(channel, interface="virtual")
    try:
        signal.listener.on_error(OSError("bus off"))  # what the notifier thread calls on a receive error
        with pytest.raises(RobotError, match="CAN bus error: bus off"):
            signal.update({}, 0.0)
    finally:
        signal.close()
        sender.stop()


def test_unknown_can_interface_is_an_input_error_and_a_missing_bus_a_robot_error(channel):
    with pytest.raises(ValueError, match=r"unknown python-can interface 'nosuchbus'; valid: .*virtual"):
        CanFloorSignal(channel, interface="nosuchbus")
    with pytest.raises(RobotError, match=r"cannot open the CAN floor sensor \(interface socketcan, channel nosuch0"):
        CanFloorSignal("nosuch0", interface="socketcan")


# -- calibration ------------------------------------------------------------------------------------------------


def test_calibration_takes_the_starting_side_as_the_field():
    rng = np.random.default_rng(6)
    truth = [True] * 300 + [False] * 300
    bright = calibrate_threshold(_readings(truth, 2600, 700, rng, noise_factor=0.0), "right")
    assert (bright.field, bright.sensor, bright.frames) == ("bright", "right", 600)
    assert bright.field_level == pytest.approx(2600, abs=10) and bright.outside_level == pytest.approx(700, abs=10)
    assert bright.threshold == pytest.approx(1650, abs=30)
    assert bright.spec == f"cliff:right:threshold={bright.threshold}:field=bright"
    assert bright.margin == pytest.approx(950, abs=30) and bright.margin_sigmas > 10
    dark = calibrate_threshold(_readings(truth, 700, 2600, rng, noise_factor=0.0), "left")
    assert dark.field == "dark" and dark.field_level == pytest.approx(700, abs=10)
    assert dark.spec.startswith("cliff:left:threshold=") and dark.spec.endswith(":field=dark")


def test_calibration_honours_a_given_field_side():
    rng = np.random.default_rng(7)
    values = _readings([False] * 300 + [True] * 300, 2600, 700, rng, noise_factor=0.0)
    calibration = calibrate_threshold(values, "front-right", field="bright")  # started outside
    assert calibration.field == "bright" and calibration.field_level == pytest.approx(2600, abs=10)


def test_calibration_refuses_one_cluster():
    rng = np.random.default_rng(8)
    with pytest.raises(ValueError, match=r"only one level of signal seen \(2\d{3} \+- [56]\d over 500 frames\): move"):
        calibrate_threshold(_readings([True] * 500, 2600, 700, rng, noise_factor=0.0), "right")
    with pytest.raises(ValueError, match="only 10 readings recorded"):
        calibrate_threshold([2600] * 10, "right")


def test_a_learned_split_is_kept_through_minutes_on_one_side():
    """Five minutes outside the field: the histogram forgets the field, the split it learned stays."""
    rng = np.random.default_rng(5)
    truth = np.array([True] * 800 + ([True] * 30 + [False] * 30) * 10 + [False] * 20000)
    values = _readings(truth, 2600, 700, rng, noise_factor=0.0)
    signal = CliffFloorSignal("right")
    out = np.array(_run(signal, values))
    assert two_level_split(signal.learner.counts) is None  # one cluster left in the memory ...
    assert signal.threshold == pytest.approx(1650, abs=80)  # ... and the split found before it
    assert not out[-5000:].any()  # still outside (the prior would take the outside level for the field)
