"""Calibrate land navigation's noise model: how sure may the place matcher be, given how far it is off?

The place matcher turns fit costs into a posterior with one constant, its temperature (see
:class:`~antnav.localization.place_matcher.PlaceMatchConfig`). Too low and it declares wrong places with
a confidence of 0.999; too high and it waits long after the boundary seen was unique. This runs simulated
localizations (any world), records every comparison the localizer made together with the true place of
the path's end, and then asks the matcher again at other temperatures: how many declared places were
wrong, in how many runs, and how much boundary the first declaration needed.

``antnav bench matcher`` is the command; the temperature antnav ships with was chosen with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from antnav.evaluation.bench import LocalizationRun, load_boundary, localization_run
from antnav.firmware_mock.world import World
from antnav.localization.config import make_config
from antnav.localization.land_navigation import MatchStatus
from antnav.localization.localizer import Localizer
from antnav.localization.place_matcher import PlaceMatch, PlaceMatcher

#: A declared place within this arc distance (m) of the true one is right.
RIGHT_PLACE = 1.0


@dataclass(frozen=True)
class Comparison:
    """One comparison a localizer made: the path it compared and where the path's end truly was."""

    run: int
    time: float
    points: NDArray[np.float64]
    ring: int
    arc: float


class RecordingMatcher:
    """Stands in for a localizer's place matcher: answers as it does and records each comparison with the
    true place of the path's end (the true sensor point, less what the robot drove since the path's end)."""

    def __init__(self, matcher: PlaceMatcher, localizer: Localizer, world: World, run: int) -> None:
        self.matcher, self.localizer, self.world, self.run = matcher, localizer, world, run
        self.comparisons: list[Comparison] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.matcher, name)

    def match(self, points: NDArray[np.float64]) -> PlaceMatch:
        result = self.matcher.match(points)
        if result.status != MatchStatus.TOO_SHORT:
            ring, arc = self.matcher.place_of(self.world.sensor_position(self.localizer.sensor_offset))
            trace = self.localizer.trace
            behind = float(np.hypot(*(trace[-1] - points[-1]))) if len(trace) else 0.0
            arc = (arc - behind) % self.matcher.rings[ring].circumference
            self.comparisons.append(Comparison(self.run, self.world.time, points.copy(), ring, arc))
        return result


def record_comparisons(run: LocalizationRun) -> list[Comparison]:
    """Every comparison of one simulated run (until its first "localized", or tracking if asked)."""
    recorders: list[RecordingMatcher] = []

    def instrument(localizer: Localizer, world: World) -> None:
        if isinstance(localizer.navigator, PlaceMatcher):
            recorder = RecordingMatcher(localizer.navigator, localizer, world, run.index)
            localizer.navigator = recorder  # type: ignore[assignment]
            recorders.append(recorder)

    localization_run(run, instrument)
    return [c for r in recorders for c in r.comparisons]


def _distance(a: float, b: float, period: float) -> float:
    d = (a - b) % period
    return min(d, period - d)


def score(comparisons: list[Comparison], matcher: PlaceMatcher, runs: int) -> dict[str, Any]:
    """How the matcher (at its configured temperature) decides on the recorded comparisons."""
    decided = wrong = 0
    first_lengths: list[float] = []
    runs_wrong: set[int] = set()
    decided_runs: set[int] = set()
    for c in comparisons:
        match = matcher.match(c.points)
        if match.status != MatchStatus.MATCHED:
            continue
        best = match.places[0]
        circumference = matcher.rings[best.ring].circumference
        right = best.ring == c.ring and _distance(best.arc, c.arc, circumference) <= RIGHT_PLACE
        decided += 1
        if not right:
            wrong += 1
            runs_wrong.add(c.run)
        if c.run not in decided_runs:
            decided_runs.add(c.run)
            first_lengths.append(match.path_length)
    return {
        "temperature": matcher.config.temperature,
        "comparisons": len(comparisons),
        "decisions": decided,
        "wrong_decisions": wrong,
        "wrong_rate": wrong / decided if decided else math.nan,
        "runs_with_a_wrong_decision": len(runs_wrong) / runs if runs else math.nan,
        "runs_decided": len(decided_runs) / runs if runs else math.nan,
        "first_decision_path_median": float(np.median(first_lengths)) if first_lengths else math.nan,
    }


def calibrate(
    comparisons: list[Comparison], map_source: str, temperatures: list[float], runs: int, method: str = "antnav"
) -> list[dict[str, Any]]:
    """The :func:`score` of each temperature on the same recorded comparisons."""
    boundary = load_boundary(map_source)
    places = make_config(method, map_name=boundary.name).places
    rows = []
    for temperature in temperatures:
        matcher = PlaceMatcher(boundary, replace(places, temperature=temperature), (0.0, 0.0))
        rows.append(score(comparisons, matcher, runs))
    return rows
