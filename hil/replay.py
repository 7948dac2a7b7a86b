"""Re-run the localizer on a recorded run's per-tick inputs and compare with what it estimated then.

The localizer is pure and seeded, and the log stores its exact inputs (JSON floats round-trip bit for bit),
so with the recorded parameters and seed the replay must reproduce every recorded estimate exactly; any
difference is a determinism bug and is reported tick by tick. Exactly means on the same machine and
numpy: another CPU or C library rounds sin, cos and atan2 differently in the last bit (a log recorded on
the robot's laptop, replayed on a desktop), so the replay also reports the largest difference of any
recorded number, and a run that differs only by such rounding (:data:`ROUNDING`) still counts as
reproduced. With extra overrides the same inputs show
what other parameters would have done on a real log.

The log is streamed (:mod:`antnav.hil.log_reader`): memory stays that of one chunk whatever the log's
length. Ticks missing from the log (a damaged chunk skipped by the reader, records the recorder dropped)
are counted as ``ticks_lost``; the localizer cannot know what it missed, so from the first loss on it
goes on with the inputs that are there and its estimates are no longer compared with the recorded ones.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from antnav.hil.log_reader import Damage, truth_pose
from antnav.hil.loop import phase_name
from antnav.hil.runtime import localizer_from_run_info
from antnav.hil.state import calibration_message, odometry_calibration_of, pose_dict
from antnav.localization.boundary_map import BoundaryMap

#: Largest difference (m, rad, or whatever a number measures) that counts as floating-point rounding: a
#: few hundred ulps of the map's coordinates. A real difference of behaviour (another resampling, another
#: phase) is orders of magnitude larger or not a number at all.
ROUNDING = 1e-9


def largest_difference(recorded: Any, replayed: Any) -> float:
    """The largest absolute difference between two values of a state message (nested dicts, lists,
    numbers): infinite where they differ in anything but a number's value (a phase, a flag, a missing pose)."""
    if isinstance(recorded, dict) and isinstance(replayed, dict):
        if recorded.keys() != replayed.keys():
            return np.inf
        return max((largest_difference(v, replayed[k]) for k, v in recorded.items()), default=0.0)
    if isinstance(recorded, list) and isinstance(replayed, list):
        if len(recorded) != len(replayed):
            return np.inf
        return max((largest_difference(a, b) for a, b in zip(recorded, replayed, strict=True)), default=0.0)
    if isinstance(recorded, bool) or isinstance(replayed, bool):  # a flag, not the number 0 or 1
        return 0.0 if type(recorded) is type(replayed) and recorded == replayed else np.inf
    if isinstance(recorded, int | float) and isinstance(replayed, int | float):
        difference = abs(float(recorded) - float(replayed))
        return difference if np.isfinite(difference) else (0.0 if recorded == replayed else np.inf)
    return 0.0 if recorded == replayed else np.inf


@dataclass
class ReplayedTick:
    """One re-run step next to the recorded state of the same tick (None when the log lost it)."""

    tick: int
    robot_time: float
    state: dict[str, Any]  # the recorded state message with the replayed estimate, phase and command
    recorded: dict[str, Any] | None
    matches: bool
    truth: Any = None  # the last recorded true pose at or before this tick (a mock's), or None


@dataclass
class ReplayResult:
    ticks: int
    mismatches: int
    compared: int  # ticks before the first loss that had a recorded state to compare with
    first_mismatch: int | None
    localized: bool
    truncated: bool
    boundary: BoundaryMap
    final: dict[str, Any] | None
    #: Ticks missing from the log (damaged chunks, records the recorder dropped).
    ticks_lost: int = 0
    #: Damaged regions the reader skipped, and their bytes.
    damaged_chunks: int = 0
    bytes_skipped: int = 0
    #: Ticks re-run after the first loss: their estimates cannot be compared with the log.
    uncompared: int = 0
    #: The largest difference of any compared number (0 when identical; inf when something else differed).
    max_difference: float = 0.0

    @property
    def damaged(self) -> bool:
        return self.ticks_lost > 0 or self.damaged_chunks > 0

    @property
    def identical(self) -> bool:
        """Every recorded estimate before the first loss reproduced; a cut log may lack its last state."""
        return self._all_compared and self.mismatches == 0

    @property
    def reproduced(self) -> bool:
        """Identical, or different only by floating-point rounding (:data:`ROUNDING`: another machine)."""
        return self._all_compared and self.max_difference <= ROUNDING

    @property
    def _all_compared(self) -> bool:
        """Every tick before the first loss had its recorded state to compare with (a cut log may lack its last)."""
        missing = self.ticks - self.uncompared - self.compared
        return self.ticks > 0 and missing <= (1 if self.truncated else 0)


def _outputs(localizer: Any, command: Any, estimate: Any) -> dict[str, Any]:
    """The step's outputs in the recorded state's representation (same float conversions as the loop)."""
    cov = None
    if estimate is not None:
        cov = [[float(v) for v in row] for row in np.asarray(estimate.cov)]
    return {
        "phase": phase_name(localizer.phase),
        "localized": bool(localizer.localized),
        "pose": pose_dict(estimate.pose) if estimate is not None else None,
        "cov": cov,
        "command": {"v": float(command.v), "omega": float(command.omega)},
        "odometry_calibration": calibration_message(odometry_calibration_of(localizer)),
    }


#: What replay reads of a log: the localizer's inputs, the recorded states, a mock's truth.
REPLAY_TOPICS = frozenset({"/antnav/input", "/antnav/state", "/antnav/truth"})


class RecordedRun(Protocol):
    """A log to replay: :class:`antnav.hil.log_reader.LogReader` (streamed) or ``RunLog`` (in memory)."""

    metadata: dict[str, Any]
    truncated: bool
    damage: list[Damage]

    @property
    def bytes_skipped(self) -> int: ...

    def stream(self, topics: Collection[str] | None = None) -> Iterator[tuple[str, int, Any]]: ...


class _Comparison:
    """Pairs each re-run step with its recorded state, which the log holds right after the step's input."""

    def __init__(self, on_tick: Callable[[ReplayedTick, Any], None] | None) -> None:
        self.on_tick = on_tick
        self.ticks = self.compared = self.mismatches = self.lost = self.uncompared = 0
        self.first_mismatch: int | None = None
        self.max_difference = 0.0
        self.final: dict[str, Any] | None = None
        self.truth: Any = None
        self._expected_tick = 0  # a run's inputs count from tick 0
        self._pending: tuple[dict[str, Any], dict[str, Any]] | None = None  # (input, outputs) awaiting its state

    def stepped(self, message: dict[str, Any], outputs: dict[str, Any], localizer: Any) -> None:
        tick = int(message["tick"])
        if tick > self._expected_tick and self._pending is not None:
            # The step before the gap kept its input but its state lay in the lost region (a damaged chunk that
            # begins between the two): nothing to compare it with.
            self.uncompared += 1
        self.finish(localizer)
        if tick > self._expected_tick:
            self.lost += tick - self._expected_tick
        self._expected_tick = tick + 1
        self.ticks += 1
        if self.lost:
            self.uncompared += 1
        self._pending = (message, outputs)

    def recorded(self, state: dict[str, Any], localizer: Any) -> None:
        if self._pending is not None and self._pending[0]["tick"] == state.get("tick"):
            self.finish(localizer, state)

    def finish(self, localizer: Any, before: dict[str, Any] | None = None) -> None:
        """Close the pending step (with its recorded state, or without when the log lost it)."""
        if self._pending is None:
            return
        message, outputs = self._pending
        self._pending = None
        matches = True
        if before is not None and not self.lost:
            self.compared += 1
            # a field an older log does not have (odometry_calibration before 0.2) is not compared
            matches = all(before.get(k) == v for k, v in outputs.items() if k in before)
            if not matches:
                difference = max(largest_difference(before[k], v) for k, v in outputs.items() if k in before)
                self.max_difference = max(self.max_difference, difference)
                self.mismatches += 1
                if self.first_mismatch is None:
                    self.first_mismatch = message["tick"]
        base = before or {"tick": message["tick"], "robot_time": message["robot_time"], "floor": message["floor"]}
        self.final = {**base, **outputs}
        if self.on_tick is not None:
            replayed = ReplayedTick(message["tick"], message["robot_time"], self.final, before, matches, self.truth)
            self.on_tick(replayed, localizer)


def replay(
    log: RecordedRun,
    overrides: tuple[str, ...] = (),
    on_tick: Callable[[ReplayedTick, Any], None] | None = None,
) -> ReplayResult:
    """Step a freshly built localizer through every recorded input; ``on_tick(tick, localizer)`` each step.

    ``log`` is read once, message by message (:func:`antnav.hil.log_reader.open_log` streams a file).
    """
    localizer, boundary, _ = localizer_from_run_info(log.metadata, overrides)
    comparison = _Comparison(on_tick)
    for topic, _, message in log.stream(REPLAY_TOPICS):
        if topic == "/antnav/input":
            dx, dy, dtheta = message["odometry_delta"]
            command, estimate = localizer.step((dx, dy, dtheta), bool(message["floor"]))
            comparison.stepped(message, _outputs(localizer, command, estimate), localizer)
        elif topic == "/antnav/state":
            comparison.recorded(message, localizer)
        elif topic == "/antnav/truth":
            comparison.truth = truth_pose(message)
    comparison.finish(localizer)
    final = comparison.final
    return ReplayResult(
        ticks=comparison.ticks,
        mismatches=comparison.mismatches,
        compared=comparison.compared,
        first_mismatch=comparison.first_mismatch,
        localized=bool(final["localized"]) if final else False,
        truncated=log.truncated,
        boundary=boundary,
        final=final,
        ticks_lost=comparison.lost,
        damaged_chunks=len(log.damage),
        bytes_skipped=log.bytes_skipped,
        uncompared=comparison.uncompared,
        max_difference=comparison.max_difference,
    )
