"""The binary floor signal: is the boundary sensor over the field? One interface, two sources.

- ``cliff``: one of the Create 2's four cliff sensors (signal strength 0-4095, packets 28-31), thresholded
  with hysteresis and debounce. The threshold is given (``antnav calibrate`` measures one) or learned
  online from the two clusters of signal strength the robot sees while it looks for and follows the
  boundary: a 2-means (Otsu) split of a running histogram. Until both clusters have been seen, the prior
  is the localizer's own assumption that the robot starts over the field: the first readings define the
  field's level, and only a reading far from it, on the outside's side, counts as outside.
- ``can``: an external line or boundary-wire sensor that sends its bit in a CAN frame (python-can, any
  interface). A sensor that falls silent is an error (:class:`RobotTimeout`), never a silent "outside".

:func:`parse_floor_spec` turns a command-line string such as ``cliff:right``,
``cliff:front-left:threshold=1400:field=bright`` or ``can:channel=can0:id=0x120:bit=0`` into a
:class:`CliffFloorSpec` or :class:`CanFloorSpec`: pure validation, no bus opened, so that a command checks
its whole input before it touches a robot. ``spec.open()`` (or :func:`open_floor_signal`) builds the signal.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from antnav.driver.interface import RobotError, RobotTimeout
from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS

if TYPE_CHECKING:
    import can

#: Cliff signal packet per sensor (spec p.29), and the sensors in the order of packets 28-31.
CLIFF_SIGNAL_PACKETS: dict[str, int] = {"left": 28, "front-left": 29, "front-right": 30, "right": 31}
#: The cliff sensor antnav uses unless told otherwise. Measured (bench, 40 runs, paper-map-1): median time
#: to localized 432 s with the right cliff sensor against 234 s with the front-right one, whose lever arm
#: ahead of the wheel axis sweeps it across the boundary line when the robot turns.
DEFAULT_CLIFF_SENSOR = "front-right"
SIGNAL_MAX = 4095
FIELDS = ("bright", "dark")


@runtime_checkable
class FloorSignal(Protocol):
    """A binary floor sensor as the driver uses it."""

    #: Position (x, y) in base_link, metres, of the sensor (the localizer's sensor offset).
    offset: tuple[float, float]
    #: Sensor packets the Create 2 must stream for this signal (empty for an external sensor).
    packet_ids: tuple[int, ...]

    def update(self, packets: Mapping[int, int], robot_time: float) -> bool:
        """Take one stream frame's decoded packets; True when the sensor is over the field."""
        ...

    def close(self) -> None: ...


# -- two clusters of signal strength ---------------------------------------------------------------------

BIN_WIDTH = 16
N_BINS = (SIGNAL_MAX + 1) // BIN_WIDTH
#: The histogram is halved when it holds this many readings: a memory of about a minute of frames.
HISTOGRAM_MEMORY = 4000
#: Two clusters count as seen when the smaller holds this fraction of the readings ...
MIN_CLUSTER_FRACTION = 0.02
#: ... their means are at least this many counts apart ...
MIN_CONTRAST = 200.0
#: ... and the gap is this many times the wider cluster's standard deviation.
MIN_SEPARATION_SIGMAS = 4.0


@dataclass(frozen=True)
class Split:
    """Two clusters of signal strength and the threshold between them."""

    low_level: float
    low_sigma: float
    high_level: float
    high_sigma: float
    low_fraction: float
    threshold: float

    @property
    def contrast(self) -> float:
        return self.high_level - self.low_level

    @property
    def margin_sigmas(self) -> float:
        """Distance from the threshold to the nearer cluster, in that cluster's standard deviations."""
        return min(
            (self.threshold - self.low_level) / self.low_sigma, (self.high_level - self.threshold) / self.high_sigma
        )


def histogram(values: ArrayLike) -> NDArray[np.float64]:
    """Counts of signal strengths in :data:`N_BINS` bins of :data:`BIN_WIDTH`."""
    bins = np.clip(np.asarray(values, dtype=int) // BIN_WIDTH, 0, N_BINS - 1)
    return np.bincount(bins, minlength=N_BINS).astype(float)


def two_level_split(counts: NDArray[np.float64]) -> Split | None:
    """Otsu's 2-means split of a histogram; None unless it shows two distinct clusters.

    The threshold sits where both clusters are equally many of their own standard deviations away.
    """
    total = counts.sum()
    if total <= 0:
        return None
    centres = (np.arange(N_BINS) + 0.5) * BIN_WIDTH
    w0 = np.cumsum(counts)[:-1]
    s0 = np.cumsum(counts * centres)[:-1]
    q0 = np.cumsum(counts * centres**2)[:-1]
    w1, s1, q1 = total - w0, s0[-1] + counts[-1] * centres[-1] - s0, q0[-1] + counts[-1] * centres[-1] ** 2 - q0
    with np.errstate(divide="ignore", invalid="ignore"):
        m0, m1 = s0 / w0, s1 / w1
        between = np.where((w0 > 0) & (w1 > 0), w0 * w1 * (m1 - m0) ** 2, -1.0)
    k = int(np.argmax(between))
    if between[k] <= 0:
        return None
    quantisation = BIN_WIDTH**2 / 12.0
    sigma0 = float(np.sqrt(max(q0[k] / w0[k] - m0[k] ** 2, 0.0) + quantisation))
    sigma1 = float(np.sqrt(max(q1[k] / w1[k] - m1[k] ** 2, 0.0) + quantisation))
    low, high = float(m0[k]), float(m1[k])
    fraction = float(w0[k] / total)
    gap = high - low
    if min(fraction, 1.0 - fraction) < MIN_CLUSTER_FRACTION or gap < MIN_CONTRAST:
        return None
    if gap < MIN_SEPARATION_SIGMAS * max(sigma0, sigma1):
        return None
    threshold = low + gap * sigma0 / (sigma0 + sigma1)
    return Split(low, sigma0, high, sigma1, fraction, threshold)


class ThresholdLearner:
    """A running histogram of one sensor's signal and its two-cluster split.

    A split once found is kept until a new one replaces it. The histogram forgets (it is halved every
    HISTOGRAM_MEMORY readings), and a robot that spends minutes on one side, or a lawn whose reflectance
    varies so much that the clusters fail the separation test now and then, would otherwise lose the split
    and fall back to the start-up prior: a robot outside the field would then go on reading "field".
    """

    #: Re-split every this many readings (a split costs a few numpy passes over 256 bins).
    SPLIT_EVERY = 8

    def __init__(self) -> None:
        self.counts = np.zeros(N_BINS)
        self.readings = 0
        self.split: Split | None = None

    def add(self, value: int) -> None:
        self.counts[min(max(int(value), 0) // BIN_WIDTH, N_BINS - 1)] += 1.0
        self.readings += 1
        if self.counts.sum() >= HISTOGRAM_MEMORY:
            self.counts *= 0.5
        if self.readings % self.SPLIT_EVERY == 0:
            self.split = two_level_split(self.counts) or self.split

    def median_and_spread(self) -> tuple[float, float]:
        """Median and a robust standard deviation (from the interquartile range) of the readings."""
        cdf = np.cumsum(self.counts) / self.counts.sum()
        edges = np.arange(N_BINS) * BIN_WIDTH
        q25, q50, q75 = (float(edges[np.searchsorted(cdf, q)]) + BIN_WIDTH / 2 for q in (0.25, 0.5, 0.75))
        return q50, max((q75 - q25) / 1.349, BIN_WIDTH / np.sqrt(12.0))


#: Calibration: the first readings tell which cluster is the field (the robot starts over it).
START_READINGS = 20
#: Calibration: a threshold closer than this (in the nearer cluster's standard deviations) is reported as weak.
WEAK_MARGIN_SIGMAS = 3.0


@dataclass(frozen=True)
class Calibration:
    """A threshold proposed from a recording of one cliff sensor's signal over field and outside."""

    sensor: str
    field: str  # bright or dark
    threshold: int
    field_level: float
    field_sigma: float
    outside_level: float
    outside_sigma: float
    frames: int

    @property
    def margin(self) -> float:
        """Counts between the threshold and the nearer cluster's level."""
        return min(abs(self.field_level - self.threshold), abs(self.outside_level - self.threshold))

    @property
    def margin_sigmas(self) -> float:
        """The margin in standard deviations of the cluster on that side."""
        return min(
            abs(self.field_level - self.threshold) / self.field_sigma,
            abs(self.outside_level - self.threshold) / self.outside_sigma,
        )

    @property
    def spec(self) -> str:
        return f"cliff:{self.sensor}:threshold={self.threshold}:field={self.field}"


def calibrate_threshold(values: ArrayLike, sensor: str, field: str | None = None) -> Calibration:
    """Propose a threshold from a recording; ``field`` None: the side the recording starts on is the field.

    ValueError (one line, with what was seen and what to do) when the recording shows one cluster only.
    """
    readings = np.asarray(values, dtype=int)
    if readings.size < 2 * START_READINGS:
        raise ValueError(f"only {readings.size} readings recorded: record for longer (--seconds)")
    split = two_level_split(histogram(readings))
    if split is None:
        mean, sigma = float(readings.mean()), float(readings.std())
        raise ValueError(
            f"only one level of signal seen ({mean:.0f} +- {sigma:.0f} over {readings.size} frames): move the "
            "sensor across the boundary, over field and outside, during the recording (or use --creep)"
        )
    if field is None:
        start = float(np.median(readings[:START_READINGS]))
        field = "bright" if start > split.threshold else "dark"
    bright = field == "bright"
    high = (split.high_level, split.high_sigma)
    low = (split.low_level, split.low_sigma)
    (field_level, field_sigma), (outside_level, outside_sigma) = (high, low) if bright else (low, high)
    return Calibration(
        sensor, field, round(split.threshold), field_level, field_sigma, outside_level, outside_sigma, readings.size
    )


# -- the cliff source ------------------------------------------------------------------------------------

#: Readings before the prior trusts its estimate of the field's level (the robot starts on the field).
WARMUP_READINGS = 10
#: Prior: a reading this many robust standard deviations (at least MIN_CONTRAST) off the field's level,
#: on the outside's side, is outside.
PRIOR_SIGMAS = 6.0
#: Hysteresis band of a learned threshold, as a fraction of the contrast between the two clusters.
LEARNED_HYSTERESIS = 0.1
DEFAULT_HYSTERESIS = 40
DEFAULT_DEBOUNCE = 2


@dataclass(frozen=True)
class CliffFloorSpec:
    """What a ``cliff:...`` spec asks for (see :class:`CliffFloorSignal`); validated on construction.

    ``field`` None: not given; the signal takes the field for the bright side, `antnav calibrate` for the
    side the robot starts on.
    """

    sensor: str = DEFAULT_CLIFF_SENSOR
    field: str | None = None
    threshold: float | None = None
    hysteresis: float | None = None
    debounce: int = DEFAULT_DEBOUNCE

    def __post_init__(self) -> None:
        if self.sensor not in CLIFF_SIGNAL_PACKETS:
            raise ValueError(f"cliff sensor must be one of {', '.join(CLIFF_SIGNAL_PACKETS)}, got {self.sensor!r}")
        if self.field is not None and self.field not in FIELDS:
            raise ValueError(f"field must be bright or dark, got {self.field!r}")
        if self.threshold is not None and not 0 <= self.threshold <= SIGNAL_MAX:
            raise ValueError(f"threshold must be within 0-{SIGNAL_MAX}, got {self.threshold}")
        if self.hysteresis is not None and not 0 <= self.hysteresis <= SIGNAL_MAX:
            raise ValueError(f"hysteresis must be within 0-{SIGNAL_MAX} counts, got {self.hysteresis}")
        if self.debounce < 1:
            raise ValueError(f"debounce must be at least 1 frame, got {self.debounce}")

    def __str__(self) -> str:
        """The spec in :func:`parse_floor_spec`'s syntax (what a log records)."""
        text = f"cliff:{self.sensor}"
        if self.threshold is not None:
            text += f":threshold={self.threshold:.10g}"
        if self.field is not None:
            text += f":field={self.field}"
        if self.hysteresis is not None:
            text += f":hysteresis={self.hysteresis:.10g}"
        if self.debounce != DEFAULT_DEBOUNCE:
            text += f":debounce={self.debounce}"
        return text

    @property
    def offset(self) -> tuple[float, float]:
        return CLIFF_SENSOR_POSITIONS[self.sensor]

    @property
    def packet_ids(self) -> tuple[int, ...]:
        return (CLIFF_SIGNAL_PACKETS[self.sensor],)

    def open(self) -> CliffFloorSignal:
        return CliffFloorSignal(
            self.sensor,
            field=self.field or "bright",
            threshold=self.threshold,
            hysteresis=self.hysteresis,
            debounce=self.debounce,
        )


class CliffFloorSignal:
    """One cliff sensor's signal strength, thresholded with hysteresis and debounce.

    ``field``: ``bright`` when the field reflects more light than the outside (higher signal), ``dark``
    otherwise. ``threshold`` None learns it online (see the module docstring). ``hysteresis`` is the width
    in counts of the band around the threshold the signal must cross (default: 40 counts for a given
    threshold, 10 % of the contrast for a learned one). ``debounce``: frames in a row the new side must be
    seen before the state changes.
    """

    def __init__(
        self,
        sensor: str = DEFAULT_CLIFF_SENSOR,
        *,
        field: str = "bright",
        threshold: float | None = None,
        hysteresis: float | None = None,
        debounce: int = DEFAULT_DEBOUNCE,
    ) -> None:
        self.spec = CliffFloorSpec(sensor, field, threshold, hysteresis, debounce)  # validates
        self.sensor = sensor
        self.field = field
        self.fixed_threshold = threshold
        self.hysteresis = hysteresis
        self.debounce = debounce
        self.offset = self.spec.offset
        self.packet_ids = self.spec.packet_ids
        self.learner = ThresholdLearner()
        self.state = True  # the robot starts over the field
        self._pending = 0

    @property
    def threshold(self) -> float | None:
        """The threshold in use: given, learned, or None while the prior is in use."""
        if self.fixed_threshold is not None:
            return self.fixed_threshold
        return self.learner.split.threshold if self.learner.split is not None else None

    def _band(self) -> tuple[float, float] | None:
        """(threshold, hysteresis width) in use, or None while only the prior is available."""
        if self.fixed_threshold is not None:
            width = DEFAULT_HYSTERESIS if self.hysteresis is None else self.hysteresis
            return self.fixed_threshold, width
        split = self.learner.split
        if split is None:
            return None
        width = LEARNED_HYSTERESIS * split.contrast if self.hysteresis is None else self.hysteresis
        return split.threshold, width

    def _reading_side(self, value: int) -> bool:
        """Over the field (True) or not by this reading alone, given the current state (hysteresis)."""
        sign = 1.0 if self.field == "bright" else -1.0  # positive: towards the field
        band = self._band()
        if band is None:
            if self.learner.readings < WARMUP_READINGS:
                return True
            level, spread = self.learner.median_and_spread()
            return sign * (value - level) > -max(MIN_CONTRAST, PRIOR_SIGMAS * spread)
        threshold, width = band
        edge = threshold - sign * width / 2 if self.state else threshold + sign * width / 2
        return sign * (value - edge) > 0

    def update(self, packets: Mapping[int, int], robot_time: float) -> bool:
        value = packets[self.packet_ids[0]]
        side = self._reading_side(value)
        if self.fixed_threshold is None:
            self.learner.add(value)
        if side == self.state:
            self._pending = 0
        else:
            self._pending += 1
            if self._pending >= self.debounce:
                self.state, self._pending = side, 0
        return self.state

    def close(self) -> None:
        """Nothing to release: the cliff signal comes in the robot's own stream."""


# -- the CAN source ----------------------------------------------------------------------------------------

DEFAULT_CAN_ID = 0x120
DEFAULT_CAN_TIMEOUT = 0.2
#: Wall seconds a CAN sensor may take to send its first frame after the bus opens.
STARTUP_WAIT = 1.0
#: The paper's sensor position, 0.3 m ahead of the wheel axle (also the mock's line sensor).
DEFAULT_CAN_OFFSET = (0.3, 0.0)
#: A sensor farther than this from the wheel axle (m) is not on a robot the size of a Create 2.
MAX_SENSOR_OFFSET = 2.0


class _BitListener:
    """python-can listener keeping the latest bit of one frame id, and any error, for the driver thread."""

    def __init__(self, can_id: int, byte: int, bit: int, clock: Callable[[], float]) -> None:
        self.can_id, self.byte, self.bit, self.clock = can_id, byte, bit, clock
        self.latest: tuple[int, float] | None = None  # (bit value, monotonic time): replaced atomically
        self.error: str | None = None
        self.arrived = threading.Event()

    def __call__(self, message: can.Message) -> None:
        self.on_message_received(message)

    def on_message_received(self, message: can.Message) -> None:
        if message.arbitration_id != self.can_id or message.is_error_frame or message.is_remote_frame:
            return
        if self.byte >= len(message.data):
            self.error = (
                f"CAN frame {self.can_id:#x} has {len(message.data)} data bytes, so byte={self.byte} does not exist"
            )
            return
        self.latest = ((message.data[self.byte] >> self.bit) & 1, self.clock())
        self.arrived.set()

    def on_error(self, exc: Exception) -> None:
        # The default re-raises and kills the notifier thread with only a printed traceback.
        self.error = f"CAN bus error: {exc}"

    def stop(self) -> None:
        pass


@dataclass(frozen=True)
class CanFloorSpec:
    """What a ``can:...`` spec asks for (see :class:`CanFloorSignal`); validated on construction, no bus opened."""

    channel: str
    interface: str = "socketcan"
    can_id: int = DEFAULT_CAN_ID
    byte: int = 0
    bit: int = 0
    timeout: float = DEFAULT_CAN_TIMEOUT
    inside: int = 1
    offset: tuple[float, float] = DEFAULT_CAN_OFFSET
    packet_ids: tuple[int, ...] = dataclass_field(default=(), init=False)

    def __post_init__(self) -> None:
        if not self.channel:
            raise ValueError("a CAN floor sensor needs a channel name, e.g. channel=can0")
        if not 0 <= self.can_id <= 0x1FFFFFFF:
            raise ValueError(f"CAN id must be 0-0x1FFFFFFF, got {self.can_id:#x}")
        if not 0 <= self.byte <= 63:
            raise ValueError(f"CAN byte must be 0-63, got {self.byte}")
        if not 0 <= self.bit <= 7:
            raise ValueError(f"CAN bit must be 0-7, got {self.bit}")
        if not (math.isfinite(self.timeout) and self.timeout > 0):
            raise ValueError(f"CAN timeout must be a positive number of seconds, got {self.timeout}")
        if self.inside not in (0, 1):
            raise ValueError(f"inside must be 0 or 1 (the bit value over the field), got {self.inside}")
        if len(self.offset) != 2 or not all(math.isfinite(v) and abs(v) <= MAX_SENSOR_OFFSET for v in self.offset):
            raise ValueError(
                f"the sensor position x, y must be finite metres within +-{MAX_SENSOR_OFFSET}, got {self.offset}"
            )
        known = can_interfaces()
        if self.interface not in known:
            raise ValueError(f"unknown python-can interface {self.interface!r}; valid: {', '.join(sorted(known))}")
        object.__setattr__(self, "offset", (float(self.offset[0]), float(self.offset[1])))

    def __str__(self) -> str:
        """The spec in :func:`parse_floor_spec`'s syntax (what a log records)."""
        return (
            f"can:channel={self.channel}:interface={self.interface}:id={self.can_id:#x}:byte={self.byte}:"
            f"bit={self.bit}:timeout={self.timeout:.10g}:inside={self.inside}:x={self.offset[0]:.10g}:"
            f"y={self.offset[1]:.10g}"
        )

    def open(self, clock: Callable[[], float] = time.monotonic) -> CanFloorSignal:
        """Open the bus and wait for the sensor's first frame (RobotError/RobotTimeout when it cannot)."""
        return CanFloorSignal(
            self.channel,
            interface=self.interface,
            can_id=self.can_id,
            byte=self.byte,
            bit=self.bit,
            timeout=self.timeout,
            inside=self.inside,
            offset=self.offset,
            clock=clock,
        )


def can_interfaces() -> frozenset[str]:
    """The interface names python-can knows (its own and those of installed plugins)."""
    import can  # python-can is slow to import: only when a CAN sensor is used

    return frozenset(can.interfaces.VALID_INTERFACES)


class CanFloorSignal:
    """The bit of an external sensor's CAN frame; stale (no frame within ``timeout`` wall s) is an error.

    The constructor opens the bus and waits for the sensor's first frame, so that every ``update`` has a
    reading; python-can delivers frames on its notifier thread, ``update`` only looks at the latest one.
    """

    def __init__(
        self,
        channel: str,
        *,
        interface: str = "socketcan",
        can_id: int = DEFAULT_CAN_ID,
        byte: int = 0,
        bit: int = 0,
        timeout: float = DEFAULT_CAN_TIMEOUT,
        inside: int = 1,
        offset: tuple[float, float] = DEFAULT_CAN_OFFSET,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        spec = CanFloorSpec(channel, interface, can_id, byte, bit, timeout, inside, offset)  # validates
        import can

        self.channel, self.interface, self.can_id, self.timeout, self.inside = (
            channel,
            interface,
            can_id,
            timeout,
            inside,
        )
        self.offset = spec.offset
        self.packet_ids: tuple[int, ...] = ()
        self.clock = clock
        self._describe = f"CAN floor sensor (interface {interface}, channel {channel}, id {can_id:#x})"
        try:
            self.bus = can.Bus(interface=interface, channel=channel)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise RobotError(
                f"cannot open the {self._describe}: {exc} (check --sensor interface= and channel=)"
            ) from None
        self.listener = _BitListener(can_id, byte, bit, clock)
        self.notifier = can.Notifier(self.bus, [self.listener], timeout=0.05)
        self._wait_first_frame()

    def _wait_first_frame(self) -> None:
        """Block until the sensor's first frame; RobotTimeout if it stays silent through start-up."""
        wait = max(self.timeout, STARTUP_WAIT)
        if self.listener.arrived.wait(wait):
            return
        error = self.listener.error
        self.close()
        if error is not None:
            raise RobotError(f"{self._describe}: {error}")
        raise RobotTimeout(
            f"no frame from the {self._describe} within {wait} s: check the sensor's power and cable, the "
            "bus bitrate and termination, and id="
        )

    def update(self, packets: Mapping[int, int], robot_time: float) -> bool:
        if self.listener.error is not None:
            raise RobotError(f"{self._describe}: {self.listener.error}")
        latest = self.listener.latest
        assert latest is not None  # the constructor waited for the first frame
        value, received = latest
        age = self.clock() - received
        if age > self.timeout:
            raise RobotTimeout(
                f"the {self._describe} went silent: last frame {age:.2f} s ago (timeout {self.timeout} s); "
                "check its power and cable"
            )
        return value == self.inside

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()


# -- the command-line spec --------------------------------------------------------------------------------

_CLIFF_KEYS = ("threshold", "field", "hysteresis", "debounce")
_CAN_KEYS = ("channel", "interface", "id", "byte", "bit", "timeout", "inside", "x", "y")


def _number(key: str, text: str, kind: Callable[[str], Any], spec: str) -> Any:
    try:
        value = kind(text)
    except ValueError:
        raise ValueError(f"{key}={text!r} in floor sensor {spec!r} is not a number") from None
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{key}={text!r} in floor sensor {spec!r} is not a finite number")
    return value


def _options(tokens: list[str], valid: tuple[str, ...], what: str, spec: str) -> dict[str, str]:
    options: dict[str, str] = {}
    for token in tokens:
        key, eq, value = token.partition("=")
        if not eq or not value:
            raise ValueError(f"{token!r} in floor sensor {spec!r} is not key=value (valid keys: {', '.join(valid)})")
        if key not in valid:
            raise ValueError(f"unknown key {key!r} for a {what} floor sensor in {spec!r} (valid: {', '.join(valid)})")
        if key in options:
            raise ValueError(f"key {key!r} given twice in floor sensor {spec!r}")
        options[key] = value
    return options


#: What :func:`parse_floor_spec` gives: the floor sensor a spec describes, not yet opened.
FloorSpec = CliffFloorSpec | CanFloorSpec


def parse_floor_spec(spec: str) -> FloorSpec:
    """The floor sensor described by ``cliff[:SENSOR][:key=value...]`` or ``can:channel=NAME[:key=value...]``.

    cliff: SENSOR is left, front-left, front-right or right (default right); keys threshold (0-4095;
    absent = learned online), field (bright|dark, default bright), hysteresis (counts), debounce (frames).
    can: keys channel (required), interface (python-can interface, default socketcan), id (default
    0x120), byte (0), bit (0), timeout (wall seconds, 0.2), inside (bit value over the field, 1), x and y
    (the sensor's position in base_link, m, default 0.3, 0). Errors are one-line ValueErrors naming the
    valid keys or values. Nothing is opened: ``.open()`` the result to get the :class:`FloorSignal`.
    """
    kind, _, rest = spec.strip().partition(":")
    tokens = [t for t in rest.split(":") if t] if rest else []
    try:
        if kind == "cliff":
            return _cliff_spec(tokens, spec)
        if kind == "can":
            return _can_spec(tokens, spec)
    except ValueError as exc:
        message = str(exc)
        raise ValueError(message if repr(spec) in message else f"{message} (in floor sensor {spec!r})") from None
    raise ValueError(f"unknown floor sensor kind {kind!r} in {spec!r} (valid: cliff, can; e.g. cliff:right)")


def _cliff_spec(tokens: list[str], spec: str) -> CliffFloorSpec:
    sensor = DEFAULT_CLIFF_SENSOR
    if tokens and "=" not in tokens[0]:
        sensor = tokens.pop(0)
        if sensor not in CLIFF_SIGNAL_PACKETS:
            raise ValueError(f"unknown cliff sensor {sensor!r} in {spec!r} (valid: {', '.join(CLIFF_SIGNAL_PACKETS)})")
    opts = _options(tokens, _CLIFF_KEYS, "cliff", spec)
    field = opts.get("field")
    if field is not None and field not in FIELDS:
        raise ValueError(f"field={field!r} in {spec!r} must be bright or dark")
    threshold = _number("threshold", opts["threshold"], float, spec) if "threshold" in opts else None
    hysteresis = _number("hysteresis", opts["hysteresis"], float, spec) if "hysteresis" in opts else None
    debounce = _number("debounce", opts.get("debounce", str(DEFAULT_DEBOUNCE)), int, spec)
    return CliffFloorSpec(sensor, field, threshold, hysteresis, debounce)


def _can_spec(tokens: list[str], spec: str) -> CanFloorSpec:
    opts = _options(tokens, _CAN_KEYS, "can", spec)
    if "channel" not in opts:
        raise ValueError(f"a can floor sensor needs channel=NAME, e.g. can:channel=can0 (got {spec!r})")
    return CanFloorSpec(
        opts["channel"],
        interface=opts.get("interface", "socketcan"),
        can_id=_number("id", opts.get("id", str(DEFAULT_CAN_ID)), lambda t: int(t, 0), spec),
        byte=_number("byte", opts.get("byte", "0"), int, spec),
        bit=_number("bit", opts.get("bit", "0"), int, spec),
        timeout=_number("timeout", opts.get("timeout", str(DEFAULT_CAN_TIMEOUT)), float, spec),
        inside=_number("inside", opts.get("inside", "1"), int, spec),
        offset=(
            _number("x", opts.get("x", str(DEFAULT_CAN_OFFSET[0])), float, spec),
            _number("y", opts.get("y", str(DEFAULT_CAN_OFFSET[1])), float, spec),
        ),
    )


def open_floor_signal(floor: FloorSignal | FloorSpec | str) -> FloorSignal:
    """The floor signal for a spec string, a parsed spec, or an already built signal (returned as is)."""
    if isinstance(floor, str):
        floor = parse_floor_spec(floor)
    return floor.open() if isinstance(floor, CliffFloorSpec | CanFloorSpec) else floor
