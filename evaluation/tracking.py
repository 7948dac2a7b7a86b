"""Scoring a localizer after it first said "localized": tracking over time, and kidnapping.

The bench stops at the first "localized" unless told to go on. ``--track SECONDS`` keeps running and
scores every step of that time: declared localized and within the success bounds (correct), declared
localized but outside them (false-confident), or not declaring itself localized. ``--kidnap T``
teleports the robot, T robot seconds after the first "localized", to a random pose inside the field (the
localizer is not told) and measures whether the localizer notices (leaves the localized phases or
reports a divergence) and whether its next "localized" is right about the new pose, within the run's
remaining time (the ``window``: ``--track`` minus T, both counted from the first "localized").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Robot seconds a kidnapped localizer is given to relocalize when ``--track`` is not given.
RELOCALIZE_WINDOW = 600.0


@dataclass
class TrackingScore:
    """Robot seconds after the first "localized", split by what the localizer declared and how right it was."""

    tracked: float = 0.0
    correct: float = 0.0
    false_confident: float = 0.0

    def add(self, dt: float, declared_localized: bool, within_bounds: bool) -> None:
        self.tracked += dt
        if declared_localized:
            if within_bounds:
                self.correct += dt
            else:
                self.false_confident += dt


@dataclass
class KidnapScore:
    """One kidnapping: when, where to, and what the localizer made of it (delays from the kidnap, s)."""

    time: float
    pose: tuple[float, float, float]
    #: Robot seconds the run goes on after the kidnap: the time the localizer has to relocalize. ``--track``
    #: counts from the first "localized", so a kidnap T s after it leaves track - T.
    window: float = math.nan
    detect_delay: float = math.nan
    relocalize_delay: float = math.nan
    #: The first "localized" after the kidnap: its errors against the new truth and whether they pass.
    relocalized: bool = False
    relocalize_pos_err: float = math.nan
    relocalize_heading_err: float = math.nan

    @property
    def detected(self) -> bool:
        return not math.isnan(self.detect_delay)

    @property
    def declared_again(self) -> bool:
        return not math.isnan(self.relocalize_pos_err)

    def observe(self, time: float, declared_localized: bool, diverged: bool) -> None:
        """A step after the kidnap: detected once the localizer stops declaring itself localized."""
        if not self.detected and (diverged or not declared_localized):
            self.detect_delay = time - self.time

    def localized_again(self, time: float, pos_err: float, heading_err: float, within_bounds: bool) -> None:
        """The localizer declared "localized" after the kidnap; only the first declaration counts."""
        if self.declared_again:
            return
        self.relocalize_pos_err, self.relocalize_heading_err = pos_err, heading_err
        self.relocalized = within_bounds
        if within_bounds:
            self.relocalize_delay = time - self.time


def _median(values: Sequence[float]) -> float:
    v = [x for x in values if not math.isnan(x)]
    return float(np.median(v)) if v else math.nan


def summarize_kidnap(scores: Sequence[KidnapScore | None], runs: int) -> dict[str, Any]:
    """The ``kidnap`` object of the bench JSON: rates over the runs that were kidnapped."""
    done = [s for s in scores if s is not None]
    n = len(done)
    return {
        "runs": runs,
        "kidnapped": n,
        "window": min((s.window for s in done), default=math.nan),
        "detected_rate": sum(s.detected for s in done) / n if n else math.nan,
        "detect_time_median": _median([s.detect_delay for s in done]),
        "relocalized_rate": sum(s.relocalized for s in done) / n if n else math.nan,
        "relocalize_time_median": _median([s.relocalize_delay for s in done]),
        "false_relocalized_rate": sum(s.declared_again and not s.relocalized for s in done) / n if n else math.nan,
        "relocalize_pos_err_median": _median([s.relocalize_pos_err for s in done if s.relocalized]),
    }


def summarize_tracking(scores: Sequence[TrackingScore | None]) -> dict[str, Any]:
    """The ``tracking`` object of the bench JSON: fractions of all tracked robot time, over all runs."""
    done = [s for s in scores if s is not None and s.tracked > 0.0]
    total = sum(s.tracked for s in done)
    return {
        "runs": len(done),
        "tracked_time": total,
        "time_fraction_correct": sum(s.correct for s in done) / total if total else math.nan,
        "time_fraction_false_confident": sum(s.false_confident for s in done) / total if total else math.nan,
        "runs_ever_false_confident": sum(s.false_confident > 0.0 for s in done),
    }
