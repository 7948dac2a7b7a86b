"""Dominant points (Algorithm 2): a hand-computed corner, a square lap, L_min, the O(1) line-fit error."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from antnav.localization.dominant_points import DominantPointConfig, DominantPoints


def test_hand_computed_corner():
    """(0,0) (1,0) (2,0) then (2,1): the chord (0,0)-(2,1) leaves (1,0) and (2,0) at squared distances
    1/5 and 4/5, mean 0.5 > e_max, so the previous point (2,0) becomes a DP."""
    dps = DominantPoints(DominantPointConfig(l_min=0.5, e_max=0.01))
    assert [dps.add(p) for p in [(0, 0), (1, 0), (2, 0)]] == [False, False, False]
    assert dps.add((2, 1)) is True
    np.testing.assert_allclose(dps.points, [[0, 0], [2, 0]])
    assert dps.length == pytest.approx(2.0)


def _square_lap(side: float, step: float) -> np.ndarray:
    corners = np.array([[0, 0], [side, 0], [side, side], [0, side], [0, 0]], dtype=float)
    pts = [np.linspace(a, b, round(side / step), endpoint=False) for a, b in itertools.pairwise(corners)]
    return np.vstack([*pts, corners[:1], np.linspace(corners[0], corners[1], 40)[1:]])


def test_square_path_gives_one_dp_just_past_each_corner():
    dps = DominantPoints(DominantPointConfig())
    for p in _square_lap(4.0, 0.01):
        dps.add(p)
    got = dps.points
    assert len(got) == 5  # the start (first contact) and the four corners
    np.testing.assert_allclose(got[0], [0, 0])
    corners = np.array([[4, 0], [4, 4], [0, 4], [0, 0]], dtype=float)
    outgoing = np.array([[0, 1], [-1, 0], [0, -1], [1, 0]], dtype=float)
    for dp, corner, direction in zip(got[1:], corners, outgoing, strict=True):
        past = dp - corner
        along = past @ direction
        # The previous point becomes the DP once the mean squared error passes 0.01 m^2: a little past the
        # corner along the outgoing edge, never before it.
        assert 0.0 < along < 0.35
        assert abs(past @ np.array([direction[1], -direction[0]])) < 1e-9


def test_no_dp_within_l_min():
    dps = DominantPoints(DominantPointConfig(l_min=0.5, e_max=0.01))
    angles = np.linspace(0, 6 * np.pi, 300)
    for a in angles:  # a tight zig-zag within 0.4 m of the first point
        dps.add((0.4 * np.cos(a) * np.sin(3 * a), 0.4 * np.sin(a) * np.abs(np.cos(a))))
    assert len(dps) == 1


def test_drop_oldest_keeps_the_path_within_the_length():
    dps = DominantPoints(DominantPointConfig())
    lap = _square_lap(4.0, 0.01)
    for p in np.vstack([lap, lap]):
        dps.add(p)
    newest = dps.points[-1].copy()
    assert dps.length > 20.0
    assert dps.drop_oldest(10.0, all_excess=False) == 1  # the reference code: one per new DP
    assert dps.drop_oldest(10.0) >= 1
    assert 10.0 - 4.5 < dps.length <= 10.0  # no more dropped than needed (DPs are ~4 m apart)
    np.testing.assert_allclose(dps.points[-1], newest)


points = st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=3, max_size=30)


@given(points)
def test_running_line_fit_error_equals_brute_force(pts):
    p = np.array(pts, dtype=float)
    chord = p[-1] - p[0]
    if np.hypot(*chord) < 1e-3:
        return
    dps = DominantPoints(DominantPointConfig())
    dps.add(p[0])
    for q in p[1:-1]:
        dps._append_to_run(*q)
    interior = p[1:-1] - p[0]
    brute = np.mean((chord[0] * interior[:, 1] - chord[1] * interior[:, 0]) ** 2) / (chord @ chord)
    assert dps._line_fit_error(*p[-1]) == pytest.approx(brute, rel=1e-6, abs=1e-9)
