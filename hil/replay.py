"""Re-run the localizer on a recorded run's per-tick inputs and compare with what it estimated then.

The localizer is pure and seeded, and the log stores its exact inputs (JSON floats round-trip bit for bit),
so with the recorded parameters and seed the replay must reproduce every recorded estimate exactly; any
difference is a determinism bug and is reported tick by tick. With extra overrides the same inputs show
what other parameters would have done on a real log.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from antnav.hil.loop import phase_name
from antnav.hil.recorder import RunLog
from antnav.hil.runtime import localizer_from_run_info
from antnav.hil.state import pose_dict
from antnav.localization.boundary_map import BoundaryMap


@dataclass
class ReplayedTick:
    """One re-run step next to the recorded state of the same tick (None when the log lost it)."""

    tick: int
    robot_time: float
    state: dict[str, Any]  # the recorded state message with the replayed estimate, phase and command
    recorded: dict[str, Any] | None
    matches: bool


@dataclass
class ReplayResult:
    ticks: int
    mismatches: int
    compared: int  # ticks that had a recorded state to compare with
    first_mismatch: int | None
    localized: bool
    truncated: bool
    boundary: BoundaryMap
    final: dict[str, Any] | None
    states: list[dict[str, Any]] = field(default_factory=list)

    @property
    def identical(self) -> bool:
        """Every recorded estimate reproduced; a cut log may lack the state of its very last input."""
        missing = self.ticks - self.compared
        return self.ticks > 0 and self.mismatches == 0 and missing <= (1 if self.truncated else 0)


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
    }


def replay(
    log: RunLog,
    overrides: tuple[str, ...] = (),
    on_tick: Callable[[ReplayedTick, Any], None] | None = None,
) -> ReplayResult:
    """Step a freshly built localizer through every recorded input; ``on_tick(tick, localizer)`` each step."""
    localizer, boundary, _ = localizer_from_run_info(log.metadata, overrides)
    recorded = {m["tick"]: m for m in log.topic("/antnav/state")}
    mismatches = compared = 0
    first_mismatch = None
    final = None
    states = []
    inputs = log.topic("/antnav/input")
    for message in inputs:
        dx, dy, dtheta = message["odometry_delta"]
        command, estimate = localizer.step((dx, dy, dtheta), bool(message["floor"]))
        outputs = _outputs(localizer, command, estimate)
        before = recorded.get(message["tick"])
        matches = True
        if before is not None:
            compared += 1
            matches = all(before.get(k) == v for k, v in outputs.items())
            if not matches:
                mismatches += 1
                if first_mismatch is None:
                    first_mismatch = message["tick"]
        base = before or {"tick": message["tick"], "robot_time": message["robot_time"], "floor": message["floor"]}
        final = {**base, **outputs}
        states.append(final)
        if on_tick is not None:
            on_tick(ReplayedTick(message["tick"], message["robot_time"], final, before, matches), localizer)
    return ReplayResult(
        ticks=len(inputs),
        mismatches=mismatches,
        compared=compared,
        first_mismatch=first_mismatch,
        localized=bool(final["localized"]) if final else False,
        truncated=log.truncated,
        boundary=boundary,
        final=final,
        states=states,
    )
