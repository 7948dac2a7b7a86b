"""Speed of the particle filter step and of the point-in-field test it relies on.

Run with ``pytest tests/test_particle_filter_bench.py --benchmark-enable``; in the default run the
benchmarks execute once as plain tests (``--benchmark-disable``), which still checks that they work.

The inside test compares shapely's ``contains_xy`` on the prepared polygon (what ``BoundaryMap.contains``
and the filter use) with a vectorised numpy even-odd crossing test over all ring edges. On this machine
shapely wins at every map size from 6 to 50+ edges (the numpy test builds an N x E array per operation),
which is why the filter uses shapely.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from antnav.localization.boundary_map import BoundaryMap, load_map, map_from_geojson
from antnav.localization.particle_filter import ParticleFilter, ParticleFilterConfig


def star_map(n_vertices: int, seed: int = 0) -> BoundaryMap:
    """A star-shaped (hence simple) field with ``n_vertices`` corners and one square hole in the middle."""
    rng = np.random.default_rng(seed)
    angles = np.sort(rng.uniform(0.0, 2.0 * math.pi, n_vertices))
    radii = 5.0 * (0.6 + 0.4 * rng.random(n_vertices))
    outer = np.column_stack([radii * np.cos(angles), radii * np.sin(angles)]).tolist()
    hole = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]
    return map_from_geojson({"type": "Polygon", "coordinates": [outer, hole]}, name=f"star-{n_vertices}")


def even_odd_inside(boundary: BoundaryMap, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Vectorised even-odd ray crossing over every edge of the outer ring and the holes.

    An edge (a, b) counts when it straddles the horizontal line through the point (half-open in y) and
    the point lies left of it: sign of the cross product (b - a) x (p - a), flipped for downward edges.
    Points exactly on the boundary are not treated specially (shapely counts them as outside).
    """
    rings = [boundary.vertices, *boundary.holes]
    a = np.vstack(rings)
    b = np.vstack([np.roll(r, -1, axis=0) for r in rings])
    px, py = x[:, None], y[:, None]
    straddles = (a[:, 1] > py) != (b[:, 1] > py)
    cross = (b[:, 0] - a[:, 0]) * (py - a[:, 1]) - (px - a[:, 0]) * (b[:, 1] - a[:, 1])
    left = (cross > 0.0) == (b[:, 1] > a[:, 1])
    return np.logical_xor.reduce(straddles & left, axis=1)


MAPS = {
    "paper-map-1": lambda: load_map("paper-map-1"),  # 6 edges
    "paper-map-2": lambda: load_map("paper-map-2"),  # 16 edges
    "star-50": lambda: star_map(50),  # 50 + 4 edges
}


def points_around(boundary: BoundaryMap, n: int, seed: int) -> np.ndarray:
    xmin, ymin, xmax, ymax = boundary.bounds
    return np.random.default_rng(seed).uniform((xmin - 1, ymin - 1), (xmax + 1, ymax + 1), size=(n, 2))


@pytest.mark.parametrize("name", MAPS)
def test_even_odd_candidate_agrees_with_boundary_map_contains(name):
    boundary = MAPS[name]()
    pts = points_around(boundary, 20_000, seed=1)
    expected = boundary.contains(pts)
    assert 0.1 < expected.mean() < 0.9
    np.testing.assert_array_equal(even_odd_inside(boundary, pts[:, 0], pts[:, 1]), expected)
    if name == "star-50":  # the hole really is outside for both
        in_hole = (np.abs(pts) < 1.0).all(axis=1)
        assert in_hole.any() and not expected[in_hole].any()


@pytest.mark.parametrize("name", MAPS)
@pytest.mark.parametrize("method", ["shapely", "numpy"])
def test_bench_inside_test_1000_points(benchmark, name, method):
    boundary = MAPS[name]()
    pts = points_around(boundary, 1000, seed=2)
    x, y = pts[:, 0].copy(), pts[:, 1].copy()
    if method == "shapely":
        import shapely

        result = benchmark(shapely.contains_xy, boundary.polygon, x, y)
    else:
        result = benchmark(even_odd_inside, boundary, x, y)
    np.testing.assert_array_equal(result, boundary.contains(pts))


def boundary_tracking_filter(boundary: BoundaryMap, n: int) -> ParticleFilter:
    """A filter in the state it is in during the systematic search: a cloud straddling the boundary."""
    pf = ParticleFilter(boundary, (0.3, 0.0), ParticleFilterConfig(n_particles=n), np.random.default_rng(0))
    start = boundary.vertices[0] + 0.5 * (boundary.vertices[1] - boundary.vertices[0])
    heading = math.atan2(*(boundary.vertices[1] - boundary.vertices[0])[::-1])
    pf.seed_gaussian((start[0] - 0.3, start[1], heading), (0.1, 0.1, 0.05))
    return pf


def weaving_step(pf: ParticleFilter, read_statistics: bool):
    """One 20 Hz filter step: predict with a wall-following increment, update with a weaving reading,
    and optionally read what a localizer reads afterwards (estimate, spreads, ESS, agreement)."""
    readings = np.random.default_rng(1).random(4096) < 0.5
    counter = iter(range(10**9))

    def step():
        k = next(counter)
        pf.predict((0.015, 0.0003, 0.03 * math.cos(2 * math.pi * k / 100)))
        pf.update(bool(readings[k % 4096]))
        if read_statistics:
            return pf.estimate(), pf.position_std, pf.heading_std, pf.ess, pf.agreement
        return None

    return step


@pytest.mark.parametrize("name", ["paper-map-1", "paper-map-2"])
@pytest.mark.parametrize("n", [500, 1000, 2000])
def test_bench_predict_update(benchmark, name, n):
    pf = boundary_tracking_filter(MAPS[name](), n)
    benchmark(weaving_step(pf, read_statistics=False))
    assert np.isfinite(pf.weights).all() and pf.weights.sum() == pytest.approx(1.0)


@pytest.mark.parametrize("n", [500, 1000, 2000])
def test_bench_step_with_statistics(benchmark, n):
    """The whole per-step cost of the filter inside a localizer, on paper-map-1."""
    pf = boundary_tracking_filter(MAPS["paper-map-1"](), n)
    (_, cov), pos_std, heading_std, _, agreement = benchmark(weaving_step(pf, read_statistics=True))
    assert cov.shape == (3, 3) and pos_std > 0 and heading_std > 0 and 0 < agreement < 1


#: A family member of each kind that stresses a different part: vertices (5,000), holes, size, narrow teeth.
FAMILY = ["family:curved-1", "family:garden_edge-1", "family:big_field-0", "family:corridor-0", "family:comb-1"]


@pytest.mark.parametrize("name", FAMILY)
def test_bench_step_with_statistics_on_the_family(benchmark, name):
    """The same with antnav's 1,000 particles on maps users bring (issue 11: median <= 300 us, p99 <= 2 ms
    with any family map): the cost grows with the particles, not with the map."""
    pf = boundary_tracking_filter(load_map(name), 1000)
    (_, cov), pos_std, heading_std, _, agreement = benchmark(weaving_step(pf, read_statistics=True))
    assert cov.shape == (3, 3) and pos_std > 0 and heading_std > 0 and 0 <= agreement <= 1


def test_bench_machine_floor(benchmark):
    """A fixed numpy workload about as long as a filter step (~200 us): its spread is what the machine and
    the other processes on it add to every step; compare the filter's p99 / median with this one's."""
    values = np.random.default_rng(3).random((1000, 3))

    def work() -> float:
        total = 0.0
        for _ in range(3):
            total += float(np.sort(np.sin(values) @ values.T[:, :8], axis=0).sum())
        return total

    assert math.isfinite(benchmark(work))
