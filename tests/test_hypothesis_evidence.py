"""The evidence of several contacts' paths for a seed's hypotheses (localization.hypothesis_evidence), and the
localizer confirming a filter by it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from antnav.localization.boundary_map import map_from_geojson
from antnav.localization.config import make_config
from antnav.localization.geometry import compose
from antnav.localization.hypothesis_evidence import HypothesisEvidence
from antnav.localization.land_navigation import MatchStatus
from antnav.localization.localizer import Localizer, Phase
from antnav.localization.place_matcher import Place, PlaceMatch

DECIDE = 0.999


def test_paths_of_separate_contacts_multiply():
    """The seed's path: 0.6 / 0.4 between two places; the next contact's: 0.97 at the first's place now, none
    at the second's. Neither alone is sure; together the first holds 0.6 * 0.97 against 0.4 * 0 and an
    elsewhere of at most (1 - 1) * 0.03."""
    evidence = HypothesisEvidence([[0, 0, 0], [10, 0, 0]], [0.6, 0.4])
    assert evidence.shares()[0] == pytest.approx(0.6, abs=1e-6)
    evidence.new_path()
    evidence.observe([0.97, 0.0])
    shares = evidence.shares()
    assert shares[0] >= DECIDE
    assert shares.sum() == pytest.approx(1.0)


def test_a_path_grown_longer_replaces_its_own_evidence():
    """The same contact's path compared again says more, but is not a second, independent path."""
    evidence = HypothesisEvidence([[0, 0, 0], [10, 0, 0]], [0.6, 0.4])
    for _ in range(5):
        evidence.observe([0.6, 0.4])
    assert evidence.shares()[0] == pytest.approx(0.6, abs=1e-6)
    evidence.observe([0.9, 0.1])  # the grown path, not 0.6 * 0.9
    assert evidence.shares()[0] == pytest.approx(0.9, abs=1e-6)


def test_mass_outside_the_hypotheses_keeps_them_unsure():
    """Two paths that each leave 10 % of their mass outside both hypotheses: the bound on what lies elsewhere
    (0.1 * 0.1) keeps the best one below the decision, however little its rival gets."""
    evidence = HypothesisEvidence([[0, 0, 0], [10, 0, 0]], [0.9, 0.0])
    evidence.new_path()
    evidence.observe([0.9, 0.0])
    shares = evidence.shares()
    assert shares[0] == pytest.approx(0.81 / 0.82, abs=1e-6)
    assert shares[-1] == pytest.approx(0.01 / 0.82, abs=1e-6)
    assert shares[0] < DECIDE


def test_rivals_are_carried_by_the_filters_motion_in_their_own_frames():
    """The robot drove 2 m ahead and turned left by 90 degrees since the seeding, seen from hypothesis 0: a
    rival seeded facing the other way has driven 2 m its own way and turned left too."""
    seeds = np.array([[1.0, 1.0, 0.0], [5.0, 3.0, math.pi]])
    evidence = HypothesisEvidence(seeds, [0.5, 0.5])
    motion = np.array([2.0, 0.0, math.pi / 2])
    now = evidence.carried(0, compose(seeds[0], motion))
    np.testing.assert_allclose(now[0], [3.0, 1.0, math.pi / 2], atol=1e-12)
    np.testing.assert_allclose(now[1], [3.0, 3.0, -math.pi / 2], atol=1e-12)
    with pytest.raises(ValueError, match="one mass per hypothesis"):
        evidence.observe([1.0])


# -- the localizer ------------------------------------------------------------------------------------------

SIDE = 6.0
#: The truth and the filter's first hypothesis: on the square's bottom edge, heading along it; the rival is
#: on the top edge, heading the other way.
POSES = [np.array([3.0, 0.2, 0.0]), np.array([3.0, SIDE - 0.2, math.pi])]
ARCS = {0: 3.0, 1: 15.0}  # their places' arcs on the ring


class PosteriorNavigator:
    """Land navigation whose comparisons give the posterior mass ``masses`` (one per hypothesis, at its place)
    and report ``status``: MULTIPLE (never sure of one place) unless a test makes it sure and fit ``pose``."""

    def __init__(self) -> None:
        self.masses = (0.6, 0.4)
        self.cost = 0.0  # of the best fit (rad^2 m): above 0.02 per metre the path is no boundary
        self.status = MatchStatus.MULTIPLE
        self.pose = POSES[0]
        self.spread = 0.0  # of the posterior along the ring at each place (m)

    def match(self, path: np.ndarray) -> PlaceMatch:
        places = tuple(
            Place(ring=0, arc=ARCS[i], probability=m, drift=0.0, scale=0.0, cost=self.cost, spread=self.spread)
            for i, m in enumerate(self.masses)
        )
        cells = np.zeros(240)  # 24 m of ring in 0.1 m cells
        for i, mass in enumerate(self.masses):
            cells[int(ARCS[i] / 0.1)] = mass
        return PlaceMatch(self.status, places, path_length=5.0, probability=(cells,))

    def estimate(self, points, place, odom, trace):
        return self.pose.copy(), np.eye(3)

    def place_of(self, point: np.ndarray) -> tuple[int, float]:
        return 0, ARCS[0] if point[1] < SIDE / 2 else ARCS[1]

    def mass_near(self, match: PlaceMatch, ring: int, arc: float, radius: float | None = None) -> float:
        return float(match.probability[ring][round(arc / 0.1)])


def _seeded_localizer(*overrides: str) -> tuple[Localizer, PosteriorNavigator]:
    """A localizer seeded from the two hypotheses (0.6 / 0.4), its filter converged on the first."""
    ring = [[0, 0], [SIDE, 0], [SIDE, SIDE], [0, SIDE], [0, 0]]
    boundary = map_from_geojson({"type": "Polygon", "coordinates": [ring]}, name="square")
    config = make_config("antnav", ["odometry.learn=false", *overrides])
    loc = Localizer(boundary, config, np.random.default_rng(0))
    navigator = PosteriorNavigator()
    loc.navigator = navigator  # type: ignore[assignment]
    places = tuple(
        Place(ring=0, arc=ARCS[i], probability=p, drift=0.0, scale=0.0, cost=0.0) for i, p in enumerate((0.6, 0.4))
    )
    loc._trace.append((0.0, 0.0, 0.0))
    loc._seed(POSES, confirmed=False, detail="two places", places=places)
    loc.filter.weights = (loc.filter.particles[:, 1] < SIDE / 2).astype(float)  # the rival's particles died
    return loc, navigator


def _compare(loc: Localizer, navigator: PosteriorNavigator, masses: tuple[float, float]) -> None:
    navigator.masses = masses
    loc._cross_check(navigator, np.zeros((2, 2)), compare_pose=False)  # type: ignore[arg-type]


def test_a_filter_is_confirmed_by_two_contacts_that_together_are_sure():
    loc, navigator = _seeded_localizer()
    assert loc.phase == Phase.SYSTEMATIC_SEARCH and not loc._confirmed
    _compare(loc, navigator, (0.6, 0.4))  # the seed's path, grown: still unsure
    assert not loc._confirmed
    loc._forget_path()  # a new contact: the path starts over
    _compare(loc, navigator, (0.95, 0.0))
    assert loc._confirmed
    first = loc.first_event("first_estimate")  # the first unique answer land navigation gave
    assert first is not None and first.pose[1] < SIDE / 2


def test_one_contact_compared_again_and_again_confirms_nothing():
    loc, navigator = _seeded_localizer()
    for _ in range(10):
        _compare(loc, navigator, (0.95, 0.0))
    assert not loc._confirmed  # 0.95 of one path, however often compared


def test_a_second_contact_that_favours_the_rival_confirms_nothing():
    loc, navigator = _seeded_localizer()
    loc._forget_path()
    _compare(loc, navigator, (0.05, 0.95))
    assert not loc._confirmed


def test_a_path_that_stops_looking_like_boundary_takes_back_what_it_said():
    """A filter seeded from a unique match whose path, grown, fits nowhere (create2 after a kidnap): the
    confirmation is withdrawn and the seed's evidence with it (kept, it re-confirmed the filter at once and
    it was declared 8.8 m off)."""
    loc, navigator = _seeded_localizer()
    place = Place(ring=0, arc=ARCS[0], probability=1.0, drift=0.0, scale=0.0, cost=0.0)
    loc._seed([POSES[0]], confirmed=True, detail="one place", places=(place,))
    assert loc._confirmed
    navigator.cost = 1.0  # 0.2 per metre of the 5 m path
    _compare(loc, navigator, (1.0,))
    assert not loc._confirmed
    navigator.cost = 0.0
    _compare(loc, navigator, (1.0,))  # the same path's own evidence: as sure as a unique match, no surer
    assert loc._confirmed


def test_a_pending_pose_disagreement_holds_the_confirmation_back():
    """Land navigation sure of the filter's place but far from its pose, waiting to see whether that persists
    (create2 paper-map-1 after a kidnap: confirmed on a look-alike 6.5 m off while it waited)."""
    loc, navigator = _seeded_localizer()
    loc._forget_path()
    loc._far_since = 0.0  # a disagreement seen at arc 0, not yet persisted
    _compare(loc, navigator, (0.95, 0.0))
    assert not loc._confirmed


def test_a_place_confirmed_over_several_contacts_is_declared_only_on_a_pose_agreement():
    """Several contacts' paths together say where along the boundary the robot is, not that the filter's pose
    is right there: the corner that pins a filter seeded from a unique match does not declare it; land
    navigation's pose at the filter's place, once it agrees, does, even where land navigation is not sure of
    that place on the current path alone (loop bench, create2, seed 15: a filter 0.25-0.4 m off on paths
    too short to compare, confirmed over several contacts, declared 0.60 m off at the next corner)."""
    loc, navigator = _seeded_localizer("search.seed_sigma=0.02,0.02,0.01")  # a filter converged on its place
    loc.time = 20.0  # searched long enough
    loc._forget_path()  # a new contact
    loc._trace.append((0.0, 0.0, 0.0))
    _compare(loc, navigator, (0.95, 0.0))
    assert loc._confirmed

    def declares() -> bool:
        loc.time += 1.0
        loc._last_corner = loc.time  # a corner just passed
        loc._converged_for = 60.0
        loc._supervise_filter()
        return loc.localized

    assert not declares()
    mean = loc.filter.estimate()[0]
    # Land navigation's fit there: 0.3 m ahead; at the filter's pose but free to lie 0.4 m either way along
    # the boundary (create2 paper-map-1 run 48); at it and pinned down.
    for offset, spread, declared in ((0.3, 0.0, False), (0.0, 0.4, False), (0.0, 0.1, True)):
        navigator.pose, navigator.spread = mean + np.array([offset, 0.0, 0.0]), spread
        loc._cross_check(navigator, np.zeros((2, 2)), compare_pose=True)  # type: ignore[arg-type]
        assert declares() == declared
