"""Fault injection for the mock robot: a small spec language and a deterministic injector.

Spec: a comma list, times in robot seconds (``s`` or ``ms`` suffix optional)::

    drop=P         each byte the robot sends is lost with probability P
    flip=P         each byte the robot sends has one random bit flipped with probability P
    garbage=P      before each stream frame, with probability P, a burst of 1-32 random bytes
    stall=D@T      the robot sends nothing (frames and answers are lost) from T for D seconds
    disconnect@T   the connection is cut at T (pty: master closed; TCP: client dropped)
    mode_drop@T    an unrequested drop to Passive at T (as when docking or on a low battery)
    wheel_drop@T   both wheel-drop bits set from T on, and the robot is lifted (its wheels spin freely)
    bump@T         both bumper bits set for 1 s from T (``bump=D@T`` for D seconds)

Timed keys may repeat; probabilities may not. Everything random comes from the injector's own
Generator, so a given seed and byte sequence always gives the same faults.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from antnav.firmware_mock.oi_robot import BUMP_LEFT, BUMP_RIGHT, WHEEL_DROP_LEFT, WHEEL_DROP_RIGHT, OIRobot

KNOWN_KEYS: tuple[str, ...] = ("drop", "flip", "garbage", "stall", "disconnect", "mode_drop", "wheel_drop", "bump")
_PROBABILITY_KEYS = ("drop", "flip", "garbage")
_INSTANT_KEYS = ("disconnect", "mode_drop", "wheel_drop")
_DURATION_KEYS = ("stall", "bump")
DEFAULT_BUMP_DURATION = 1.0
GARBAGE_MAX_BYTES = 32
_TIME = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*(ms|s)?\s*$")


class FaultSpecError(ValueError):
    """A --faults spec that cannot be parsed; the message names the problem and the known keys."""


@dataclass(frozen=True)
class FaultSpec:
    drop: float = 0.0
    flip: float = 0.0
    garbage: float = 0.0
    #: (start, duration) pairs in robot seconds.
    stalls: tuple[tuple[float, float], ...] = ()
    bumps: tuple[tuple[float, float], ...] = ()
    disconnects: tuple[float, ...] = ()
    mode_drops: tuple[float, ...] = ()
    wheel_drops: tuple[float, ...] = ()

    @property
    def empty(self) -> bool:
        return self == FaultSpec()


def _fail(item: str, why: str) -> FaultSpecError:
    return FaultSpecError(f"fault {item!r}: {why} (known keys: {', '.join(KNOWN_KEYS)}; e.g. drop=0.01,stall=2s@60s)")


def _seconds(text: str, item: str) -> float:
    match = _TIME.match(text)
    if not match:
        raise _fail(item, f"{text!r} is not a time like 60s, 1.5 or 500ms")
    value = float(match.group(1))
    if not math.isfinite(value):
        raise _fail(item, f"{text!r} is not a finite time")
    return value / 1000.0 if match.group(2) == "ms" else value


def parse_faults(spec: str | None) -> FaultSpec:
    """Parse a fault spec string (see the module text); an empty or None spec means no faults."""
    values: dict[str, object] = {}
    timed: dict[str, list] = {key: [] for key in (*_INSTANT_KEYS, *_DURATION_KEYS)}
    for raw in (spec or "").split(","):
        item = raw.strip()
        if not item:
            continue
        key, at, when = item.partition("@")
        key, eq, arg = key.partition("=")
        key = key.strip()
        if key not in KNOWN_KEYS:
            raise _fail(item, f"unknown key {key!r}")
        if key in _PROBABILITY_KEYS:
            if at or not eq:
                raise _fail(item, f"{key} takes a probability: {key}=P")
            if key in values:
                raise _fail(item, f"{key} is given twice")
            try:
                p = float(arg)
            except ValueError:
                raise _fail(item, f"{arg!r} is not a probability") from None
            if not 0.0 <= p <= 1.0:
                raise _fail(item, f"probability {p} is outside 0..1")
            values[key] = p
            continue
        if not at:
            raise _fail(item, f"{key} needs a time: {key}{'=D' if key in _DURATION_KEYS else ''}@T")
        start = _seconds(when, item)
        if key in _INSTANT_KEYS:
            if eq:
                raise _fail(item, f"{key} takes no value: {key}@T")
            timed[key].append(start)
        elif eq:
            duration = _seconds(arg, item)
            if duration <= 0.0:
                raise _fail(item, "the duration must be positive")
            timed[key].append((start, duration))
        elif key == "bump":
            timed[key].append((start, DEFAULT_BUMP_DURATION))
        else:
            raise _fail(item, f"{key} needs a duration: {key}=D@T")
    return FaultSpec(
        drop=float(values.get("drop", 0.0)),  # type: ignore[arg-type]
        flip=float(values.get("flip", 0.0)),  # type: ignore[arg-type]
        garbage=float(values.get("garbage", 0.0)),  # type: ignore[arg-type]
        stalls=tuple(sorted(timed["stall"])),
        bumps=tuple(sorted(timed["bump"])),
        disconnects=tuple(sorted(timed["disconnect"])),
        mode_drops=tuple(sorted(timed["mode_drop"])),
        wheel_drops=tuple(sorted(timed["wheel_drop"])),
    )


@dataclass
class FaultInjector:
    """Applies a :class:`FaultSpec` to the robot's state and to the bytes it sends."""

    spec: FaultSpec
    rng: np.random.Generator
    #: Counts of what was injected, for tests and logs.
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KNOWN_KEYS, 0))
    _done: set[tuple[str, float]] = field(default_factory=set)

    def stalled(self, robot_time: float) -> bool:
        return any(start <= robot_time < start + duration for start, duration in self.spec.stalls)

    def apply_events(self, robot: OIRobot, robot_time: float) -> bool:
        """Fire the timed events due by ``robot_time``; True when the connection must be cut now."""
        for start in self.spec.mode_drops:
            if self._due("mode_drop", start, robot_time):
                robot.drop_to_passive()
        for start in self.spec.wheel_drops:
            if self._due("wheel_drop", start, robot_time):
                robot.bumps_and_drops |= WHEEL_DROP_LEFT | WHEEL_DROP_RIGHT
                robot.world.lifted = True
        bumped = any(start <= robot_time < start + duration for start, duration in self.spec.bumps)
        for start, _ in self.spec.bumps:
            self._due("bump", start, robot_time)
        if self.spec.bumps:
            bits = BUMP_LEFT | BUMP_RIGHT
            robot.bumps_and_drops = (robot.bumps_and_drops | bits) if bumped else (robot.bumps_and_drops & ~bits)
        return any([self._due("disconnect", start, robot_time) for start in self.spec.disconnects])

    def _due(self, kind: str, start: float, robot_time: float) -> bool:
        if robot_time < start or (kind, start) in self._done:
            return False
        self._done.add((kind, start))
        self.counts[kind] += 1
        return True

    def garbage(self) -> bytes:
        """The burst to send before a stream frame (usually nothing)."""
        if self.spec.garbage <= 0.0 or self.rng.random() >= self.spec.garbage:
            return b""
        self.counts["garbage"] += 1
        size = int(self.rng.integers(1, GARBAGE_MAX_BYTES + 1))
        return self.rng.integers(0, 256, size, dtype=np.uint8).tobytes()

    def corrupt(self, data: bytes) -> bytes:
        """Per-byte faults on bytes the robot sends: flipped bits, then lost bytes."""
        if not data or (self.spec.drop <= 0.0 and self.spec.flip <= 0.0):
            return data
        raw = np.frombuffer(data, dtype=np.uint8).copy()
        if self.spec.flip > 0.0:
            flip = self.rng.random(raw.size) < self.spec.flip
            bits = self.rng.integers(0, 8, raw.size, dtype=np.uint8)
            raw[flip] ^= (np.uint8(1) << bits[flip]).astype(np.uint8)
            self.counts["flip"] += int(flip.sum())
        if self.spec.drop > 0.0:
            keep = self.rng.random(raw.size) >= self.spec.drop
            self.counts["drop"] += int(raw.size - keep.sum())
            raw = raw[keep]
        return raw.tobytes()
