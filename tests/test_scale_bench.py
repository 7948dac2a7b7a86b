"""Speed and memory of antnav on maps users bring (issue 11): a 5,000-vertex lawn, 100,000 vertices, the family.

Run with ``pytest tests/test_scale_bench.py --benchmark-enable`` (add ``--benchmark-json FILE
--benchmark-save-data`` for every round's time, from which percentiles follow); in the default run the
benchmarks execute once as plain tests. Memory is no timing: the peak-memory test asserts its bound always.
The filter step on the family's maps is in test_particle_filter_bench.py.
"""

from __future__ import annotations

import json
import math
import tracemalloc

import numpy as np
import pytest

from antnav.localization.boundary_map import BoundaryMap, load_map, map_from_text
from antnav.localization.config import make_config
from antnav.localization.localizer import Localizer
from antnav.localization.place_matcher import MatchStatus

#: The round lawn of the map family, drawn with 5,000 vertices.
LAWN = "family:curved-1"
FRONT_RIGHT = (0.15, -0.04)


def circle_text(n_vertices: int, radius: float = 20.0) -> str:
    angles = np.linspace(0.0, 2.0 * math.pi, n_vertices, endpoint=False)
    ring = np.c_[radius * np.cos(angles), radius * np.sin(angles)]
    return json.dumps({"type": "Polygon", "coordinates": [[*ring.tolist(), ring[0].tolist()]]})


def build(text: str) -> Localizer:
    """What `antnav run` does before the robot moves: read the map, build the localizer (and its matcher)."""
    boundary = map_from_text(text, name="bench")
    return Localizer(boundary, make_config("antnav", map_name=boundary.name), np.random.default_rng(0), FRONT_RIGHT)


def lawn_text() -> str:
    return json.dumps(load_map(LAWN).to_geojson())


def test_bench_start_up_5000_vertices(benchmark):
    text = lawn_text()
    localizer = benchmark.pedantic(build, args=(text,), rounds=3, iterations=1)
    assert len(localizer.boundary.vertices) == 5000 and localizer.navigator is not None


def test_bench_start_up_100000_vertices(benchmark):
    text = circle_text(100_000)
    localizer = benchmark.pedantic(build, args=(text,), rounds=1, iterations=1)
    assert len(localizer.boundary.vertices) == 100_000


@pytest.mark.parametrize("n_vertices", [5000, 100_000])
def test_a_big_map_starts_within_300_mb(n_vertices):
    """Issue 11: a 5,000-vertex map starts in at most 300 MB (the old matcher's vertex table wanted 37 GiB);
    100,000 vertices (the most a map may have) too."""
    text = lawn_text() if n_vertices == 5000 else circle_text(n_vertices)
    tracemalloc.start()
    try:
        build(text)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak <= 300e6, f"{peak / 1e6:.0f} MB"


def boundary_path(boundary: BoundaryMap, start: float, length: float, seed: int) -> np.ndarray:
    """A dominant-point-like path along the outer ring: points every 0.5 m from arc ``start`` for ``length``
    metres, 2 cm of noise, in an odometry frame rotated and shifted from the map's."""
    ring = boundary.polygon.exterior
    arcs = (start + np.arange(0.0, length, 0.5)) % ring.length
    points = np.array([ring.interpolate(a).coords[0] for a in arcs])
    points += np.random.default_rng(seed).normal(0.0, 0.02, points.shape)
    c, s = math.cos(0.7), math.sin(0.7)
    return points @ np.array([[c, s], [-s, c]]) + (3.0, -2.0)


def test_bench_one_match_5000_vertices(benchmark):
    """One land-navigation match on the 42 m lawn with 35 m of boundary seen: it finds the place where the
    path ends (7 + 34.5 m along the ring)."""
    localizer = build(lawn_text())
    path = boundary_path(localizer.boundary, 7.0, 35.0, seed=3)
    match = benchmark(localizer.navigator.match, path)
    assert match.status == MatchStatus.MATCHED
    assert match.places[0].ring == 0 and match.places[0].arc == pytest.approx(41.5, abs=0.3)
