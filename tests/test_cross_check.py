"""Land navigation's cross-checks of a running filter: when they reseed it and when they confirm it.

Land navigation is replaced by a stub that reports a chosen outcome, so that each rule is seen on its own;
the localizer, its filter and its supervision are the real ones.
"""

from __future__ import annotations

import numpy as np
import pytest

from antnav.localization.boundary_map import map_from_geojson
from antnav.localization.config import make_config
from antnav.localization.land_navigation import MatchStatus
from antnav.localization.localizer import Localizer, Phase
from antnav.localization.place_matcher import Place, PlaceMatch

SIDE = 6.0
#: The filter's (and the truth's) pose: on the square's bottom edge, heading along it.
POSE = np.array([3.0, 0.2, 0.0])


class StubNavigator:
    """Land navigation that is sure (or not) of the filter's place and fits ``pose`` there."""

    def __init__(self, status: MatchStatus, pose: np.ndarray) -> None:
        self.status = status
        self.pose = np.asarray(pose, dtype=float)

    def match(self, path: np.ndarray) -> PlaceMatch:
        place = Place(ring=0, arc=3.0, probability=1.0, drift=0.0, scale=0.0, cost=0.0)
        places = (place,) if self.status == MatchStatus.MATCHED else (place, place)
        return PlaceMatch(self.status, places, path_length=5.0)

    def place_of(self, point: np.ndarray) -> tuple[int, float]:
        return 0, 3.0

    def mass_near(self, match: PlaceMatch, ring: int, arc: float) -> float:
        return 1.0  # the filter's place is land navigation's

    def estimate(self, points, place, odom, trace):
        return self.pose.copy(), np.eye(3)


def _localizer(phase: Phase) -> Localizer:
    """A localizer whose filter sits tight on POSE, in ``phase``, on a 6 m square, after 20 s of search (no
    odometry learning: the stub has no rings to fit the path on)."""
    ring = [[0, 0], [SIDE, 0], [SIDE, SIDE], [0, SIDE], [0, 0]]
    boundary = map_from_geojson({"type": "Polygon", "coordinates": [ring]}, name="square")
    config = make_config("antnav", ["odometry.learn=false"])
    loc = Localizer(boundary, config, np.random.default_rng(0), sensor_offset=(0.15, -0.04))
    loc.filter.seed_gaussian(POSE, np.array([0.02, 0.02, 0.01]))
    loc.filter_active = True
    loc.phase = phase
    loc.time = 20.0
    loc._seeded_at = 0.0
    loc._trace.append((0.0, 0.0, 0.0))
    return loc


def _walk(loc: Localizer, metres: float) -> None:
    """The sensor trace grows by ``metres`` along the boundary (the cross-check's odometer)."""
    x, y, arc = loc._trace[-1]
    loc._trace.append((x + metres, y, arc + metres))


def _reseeds(loc: Localizer) -> int:
    return sum(e.kind == "diverged" for e in loc.events)


def _declares(loc: Localizer) -> bool:
    """Would the supervision declare the converged, tight filter localized now (a corner just passed)?"""
    loc._last_corner = loc.time
    loc._converged_for = 60.0
    loc._supervise_filter()
    return loc.localized


def test_a_filter_waits_for_land_navigation_to_be_sure_again_on_the_current_path():
    """A filter confirmed by a match of the current path, whose place land navigation is no longer sure of
    as that path grows, does not declare "localized" until land navigation is sure (and agrees) again."""
    loc = _localizer(Phase.SYSTEMATIC_SEARCH)
    loc._confirmed = True
    path = np.zeros((3, 2))
    loc._cross_check(StubNavigator(MatchStatus.NO_MATCH, POSE), path, compare_pose=True)
    assert not _declares(loc)
    loc._cross_check(StubNavigator(MatchStatus.MATCHED, POSE), path, compare_pose=True)
    assert _declares(loc) and _reseeds(loc) == 0


def test_a_path_begun_at_a_later_contact_is_unsure_without_withdrawing_the_confirmation():
    """After the boundary was lost and found again the new path is short and unsure for a while: that says
    nothing against the filter (withdrawing then cost kidnapped runs their relocalization)."""
    loc = _localizer(Phase.SYSTEMATIC_SEARCH)
    loc._confirmed = True
    loc._episode += 1  # a new contact (Localizer._observe_boundary follows the wall follower's episodes)
    loc._cross_check(StubNavigator(MatchStatus.NO_MATCH, POSE), np.zeros((3, 2)), compare_pose=True)
    assert _declares(loc)


@pytest.mark.parametrize(
    ("phase", "offset"),
    [
        (Phase.SYSTEMATIC_SEARCH, np.array([0.5, 0.0, 0.0])),
        (Phase.SYSTEMATIC_SEARCH, np.array([0.0, 0.0, 0.3])),
        (Phase.LOCALIZED, np.array([0.5, 0.0, 0.0])),
    ],
    ids=["searching, along the edge", "searching, in heading", "localized, along the edge"],
)
def test_a_pose_disagreement_at_the_same_place_reseeds_only_once_it_persisted(phase, offset):
    """Land navigation's rigid fit just after a corner can be decimetres along the edge or 0.1-0.15 rad in
    heading off on a biased robot while the filter is right: a disagreement at the same place reseeds only
    after it held for cross_check_persistence metres of boundary (create2 paper-map-1 run 90 was reseeded
    four times from a worse fit and declared 0.39 m off)."""
    loc = _localizer(phase)
    navigator = StubNavigator(MatchStatus.MATCHED, POSE + offset)
    persistence = loc.config.search.cross_check_persistence
    path = np.zeros((3, 2))
    loc._cross_check(navigator, path, compare_pose=True)
    _walk(loc, 0.5 * persistence)
    loc._cross_check(navigator, path, compare_pose=True)
    assert _reseeds(loc) == 0
    _walk(loc, 0.5 * persistence)
    loc._cross_check(navigator, path, compare_pose=True)
    assert _reseeds(loc) == 1


def test_a_localized_filter_whose_heading_land_navigation_disputes_is_reseeded_at_once():
    """Once localized, a heading disagreement is a kidnap or a slip, not a corner's fit: no waiting."""
    loc = _localizer(Phase.LOCALIZED)
    loc._cross_check(StubNavigator(MatchStatus.MATCHED, POSE + np.array([0.0, 0.0, 0.3])), np.zeros((3, 2)), True)
    assert _reseeds(loc) == 1


def test_an_agreement_in_between_restarts_the_persistence():
    """The disagreement must hold all along: one agreeing comparison in between starts the count again."""
    loc = _localizer(Phase.LOCALIZED)
    persistence = loc.config.search.cross_check_persistence
    far = StubNavigator(MatchStatus.MATCHED, POSE + np.array([0.5, 0.0, 0.0]))
    near = StubNavigator(MatchStatus.MATCHED, POSE)
    path = np.zeros((3, 2))
    for navigator in (far, near, far):
        loc._cross_check(navigator, path, compare_pose=True)
        _walk(loc, 0.6 * persistence)
    loc._cross_check(far, path, compare_pose=True)
    assert _reseeds(loc) == 0


def test_a_disagreement_waiting_to_persist_holds_the_declaration_back():
    """Before localization a disagreement no longer reseeds at once, but while it waits a converged filter
    is not declared localized on the disputed pose; an agreement releases it."""
    loc = _localizer(Phase.SYSTEMATIC_SEARCH)
    loc._confirmed = True
    path = np.zeros((3, 2))
    loc._cross_check(StubNavigator(MatchStatus.MATCHED, POSE + np.array([0.5, 0.0, 0.0])), path, compare_pose=True)
    loc.time += 1.0  # a corner after the disagreement (what pins a filter along the edge)
    assert _reseeds(loc) == 0 and not _declares(loc)
    loc._cross_check(StubNavigator(MatchStatus.MATCHED, POSE), path, compare_pose=True)
    loc.time += 1.0
    assert _declares(loc) and _reseeds(loc) == 0


def test_after_land_navigation_disputed_the_pose_a_later_corner_does_not_settle_it():
    """A pose land navigation put 0.2 m from the filter's (too close to reseed, too far to confirm) stays
    disputed until land navigation agrees: a corner passed later, on a new contact's path too short to
    compare, does not declare the filter localized (loop bench, create2, seed 13: declared 0.42 m off)."""
    loc = _localizer(Phase.SYSTEMATIC_SEARCH)
    loc._confirmed = True
    path = np.zeros((3, 2))
    loc._cross_check(StubNavigator(MatchStatus.MATCHED, POSE + np.array([0.2, 0.0, 0.0])), path, compare_pose=True)
    loc.time += 1.0
    loc._episode += 1  # the boundary lost and found again: the new path is too short to compare
    loc._cross_check(StubNavigator(MatchStatus.TOO_SHORT, POSE), path, compare_pose=True)
    loc.time += 1.0
    assert _reseeds(loc) == 0 and not _declares(loc)  # _declares passes a corner after the dispute
    loc._cross_check(StubNavigator(MatchStatus.MATCHED, POSE), path, compare_pose=True)
    loc.time += 1.0
    assert _declares(loc) and _reseeds(loc) == 0
