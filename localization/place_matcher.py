"""antnav's land navigation: where on the map's rings is the robot, as a probability over places.

The robot's path (dominant points plus its current sensor point, in the odometry frame) is compared with
every ring of the map (the outer boundary and each hole: a robot whose first contact is a flower bed
follows the bed) at every offset, with :mod:`antnav.localization.turning`. Each offset's cost becomes a
likelihood through the noise model's temperature, and the posterior over *places* (ring, arc position)
decides: a place is *matched* once the posterior mass within ``place_radius`` of it passes
``decide_probability``. There are no thresholds in fractions of the circumference: the decision comes as
soon as the boundary seen so far is unique, on a map of corners and on a smooth pond alike.

Places the map cannot tell apart (a rectangle's four corners, any offset of a circle) are found once,
from the rings' own turning functions compared with themselves (*twins*). Mass spread over twins is an
*ambiguous* answer, reported as such instead of guessed.

The pose of a matched place comes from a rigid fit of the path, first undistorted with the fit's own
drift and turn scale, onto the ring around that place: arc-length correspondences, then point-to-line
iterations on the path and on the raw sensor trace (which wiggles evenly about the boundary).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.geometry import rotation, wrap_angle
from antnav.localization.land_navigation import MatchStatus
from antnav.localization.turning import (
    PathCells,
    Priors,
    Ring,
    RingFit,
    fit_ring_batch,
    make_ring,
    path_cells,
    self_match_cost,
)


@dataclass(frozen=True)
class PlaceMatchConfig:
    """Parameters of antnav's land navigation (see the module docstring)."""

    #: Cell length of the turning functions (m): the grid of offsets and the resolution of a place.
    cell: float = 0.1
    #: Gaussian smoothing (m) of both turning functions, so corners a little off along the path cost little.
    blur: float = 0.25
    #: Path arc-length stretches tried (the path's arc is (1 + stretch) times the map's: dominant points
    #: cut corners, a wheel-radius error misjudges distance); the posterior sums over them.
    stretches: tuple[float, ...] = (-0.045, -0.03, -0.015, 0.0, 0.015, 0.03, 0.045)
    #: Compare only paths at least this long (m): a metre or two fits anywhere.
    min_length: float = 4.0
    #: Compare again after this much more path (m), and at every new dominant point.
    interval: float = 0.5
    #: A path whose best fit costs more than this per metre (rad^2 m / m) does not look like any boundary
    #: (along the boundary it costs 0.001-0.02): its newest half is compared instead.
    max_cost_rate: float = 0.02
    #: The current sensor point ends the compared path only while the robot still runs straight on from the
    #: newest dominant point: while it turns a corner that has no DP yet, the chord to the current point
    #: would cut the corner. Straight: the robot's heading, averaged over a wiggle period of the wall
    #: follower, points along that chord within this angle (rad). (The DP fit error told it before, below a
    #: quarter of e_max; the wiggle alone kept it there only half the time along an edge with the
    #: front-right cliff sensor, 0.0022 m^2 median, 0.0069 p99, and the path ended at the newest corner, so
    #: the matcher could not see an edge run on past where a look-alike place turns: one run waited 73 s
    #: on a 10 m edge.)
    straight_heading: float = 0.2
    #: Prior of the odometry's heading drift (rad/m): a 1 % wheel-radius ratio on a Create 2 is 0.043.
    drift_sigma: float = 0.05
    #: Prior of the odometry's turn scale error (the wheel-base error, a few percent).
    scale_sigma: float = 0.03
    #: Noise model of the match: cost (rad^2 m) per unit of log likelihood. Calibrated on simulated runs
    #: (``antnav bench matcher``) so that a place declared at ``decide_probability`` is right that often.
    temperature: float = 0.05
    #: Posterior mass within this arc distance (m) of the best place counts for that place, and so does the
    #: rest of its hill up to max_spread (along a smooth curve the posterior spreads along the track).
    place_radius: float = 1.0
    max_spread: float = 5.0
    #: Declare a place once its mass passes this.
    decide_probability: float = 0.999
    #: Several places that together pass ``decide_probability`` become hypotheses, at most this many,
    #: each with at least ``hypothesis_probability`` of the mass.
    max_hypotheses: int = 3
    hypothesis_probability: float = 0.02
    #: Rigid fit: a path point s metres back weighs exp(-s / path_decay); the sensor trace refines it with
    #: weights exp(-s / trace_decay); trace points farther than trace_outlier from the ring are ignored.
    path_decay: float = 20.0
    trace_decay: float = 5.0
    trace_outlier: float = 0.5
    fit_iterations: int = 8
    fit_spacing: float = 0.2

    @property
    def priors(self) -> Priors:
        return Priors(self.drift_sigma, self.scale_sigma, self.temperature)

    @property
    def twin_cost(self) -> float:
        """Two places whose whole laps differ by less than this (rad^2 m) are twins: the cost a place must
        beat its look-alike by to pass ``decide_probability`` against it (temperature times the log odds).
        The matcher compares at most one lap, so however long the robot follows, such places are never
        told apart: a rectangle's corners (a lap cost of 0), and a pond whose halves differ by an RMS
        heading of 0.08 rad (0.19 rad^2 m, where the decision needs 0.35: its posterior stayed at 0.95)."""
        return self.temperature * math.log(self.decide_probability / (1.0 - self.decide_probability))


@dataclass(frozen=True)
class Place:
    """A position on one ring of the map: ``ring`` 0 is the outer boundary, 1.. the holes."""

    ring: int
    arc: float  # forward arc from the ring's first vertex (m)
    probability: float
    drift: float  # fitted odometry heading drift there (rad/m of backward arc)
    scale: float  # fitted turn scale error there
    cost: float  # fit cost (rad^2 m)
    spread: float = 0.0  # standard deviation (m) of the posterior along the ring around the place
    #: The path's arc length is (1 + stretch) times the ring's there (estimate does not apply it; the filter's
    #: distance guesses start from it).
    stretch: float = 0.0


@dataclass(frozen=True)
class PlaceMatch:
    """The outcome of one comparison: status, the places (best first) and what was compared."""

    status: MatchStatus
    places: tuple[Place, ...] = ()
    path_length: float = 0.0
    #: Posterior mass of the best place's twins besides itself (ambiguity).
    twin_probability: float = 0.0
    #: The posterior per ring cell (sums to 1 over all rings); empty when not compared.
    probability: tuple[NDArray[np.float64], ...] = field(default=(), repr=False, compare=False)

    @property
    def best(self) -> Place | None:
        return self.places[0] if self.places else None


@dataclass(frozen=True)
class Twin:
    """Ring ``other`` at arc s + ``shift`` looks like ring ``ring`` at arc s, all the way round."""

    ring: int
    other: int
    shift: float


def _cyclic_distance(a: NDArray[np.float64], b: float, period: float) -> NDArray[np.float64]:
    d = np.mod(a - b, period)
    return np.minimum(d, period - d)


def find_twins(rings: list[Ring], tolerance: float, exclude: float, upsample: int = 8) -> list[Twin]:
    """Pairs of places that no path can tell apart: whole laps that coincide after a shift.

    A ring is its own twin at shift 0; other shifts closer than ``exclude`` (m) to 0 are the same place.
    Only local minima of the lap cost count, so a smooth near-circle yields its symmetric shifts, not
    every shift next to them.
    """
    twins: list[Twin] = []
    for a in rings:
        for b in rings:
            cost = self_match_cost(a, b, upsample)  # small at k: ring a at arc s + k h / u looks like ring b at s
            minima = (cost <= np.roll(cost, 1)) & (cost <= np.roll(cost, -1)) & (cost < tolerance)
            for k in np.flatnonzero(minima):
                shift = float(k * a.step / upsample)
                if a.index == b.index and min(shift, a.circumference - shift) < exclude:
                    continue
                twins.append(Twin(b.index, a.index, shift))
    return twins


class PlaceMatcher:
    """Compares robot paths with one map; holds what can be precomputed from the map alone."""

    def __init__(self, boundary: BoundaryMap, config: PlaceMatchConfig, sensor_offset: tuple[float, float]) -> None:
        self.boundary = boundary
        self.config = config
        self.sensor_offset = sensor_offset
        rings_vertices = [boundary.vertices, *boundary.holes]
        self.rings = [
            make_ring(v, i, 1 if i == 0 else -1, config.cell, config.blur) for i, v in enumerate(rings_vertices)
        ]
        self.twins = find_twins(self.rings, config.twin_cost, config.place_radius)
        self.circumference = sum(r.circumference for r in self.rings)

    @property
    def symmetric(self) -> bool:
        """True when some places can never be told apart (rotational symmetry, congruent beds)."""
        return bool(self.twins)

    def path_cells(self, points: NDArray[np.float64], ring: Ring, stretch: float = 0.0) -> PathCells:
        """The path on ``ring``'s cells (at most as long as all the rings together), smoothed like the rings."""
        return path_cells(points, ring.step, self.circumference, self.config.blur, stretch)

    def fit(self, points: NDArray[np.float64], ring: Ring, priors: Priors) -> RingFit:
        """The path fitted on ``ring`` at every offset, summed over the stretches: the evidence of an offset is
        the sum over stretches (uniform prior); its cost is the best stretch's, and its drift, scale and
        stretch the averages over the stretches weighted by their evidence (a path that fits several
        stretches alike gets a moderate one, not the grid's extreme)."""
        stretches = np.asarray(self.config.stretches)
        fits = fit_ring_batch([self.path_cells(points, ring, s) for s in stretches], ring, priors)
        evidence = fits.log_evidence
        top = evidence.max(axis=0)
        weights = np.exp(evidence - top)
        total = weights.sum(axis=0)
        log_evidence = top + np.log(total / len(stretches))
        weights /= total

        def average(values: NDArray[np.float64]) -> NDArray[np.float64]:
            return (weights * values).sum(axis=0)

        return RingFit(
            ring,
            fits.cost.min(axis=0),
            log_evidence,
            average(fits.drift),
            average(fits.scale),
            average(np.broadcast_to(stretches[:, None], fits.cost.shape)),
        )

    def posterior(
        self, points: NDArray[np.float64], priors: Priors | None = None
    ) -> tuple[list[RingFit], list[NDArray[np.float64]]]:
        """The fits of the path on every ring and the posterior probability of each ring cell (sums to 1)."""
        priors = priors or self.config.priors
        fits = [self.fit(points, ring, priors) for ring in self.rings]
        top = max(float(f.log_evidence.max()) for f in fits)
        weights = [np.exp(f.log_evidence - top) for f in fits]
        total = sum(float(w.sum()) for w in weights)
        return fits, [w / total for w in weights]

    def match(self, points: NDArray[np.float64]) -> PlaceMatch:
        """Where the newest point of the path (oldest first, odometry frame) lies on the map.

        A path that fits nowhere as well as a path along the boundary does (its best cost per metre above
        ``max_cost_rate``) holds something that is no boundary: the robot was carried, slipped, or a
        floor patch faked a stretch. Its newest half is compared instead, down to ``min_length``; a short
        one that still fits nowhere is no match, however its posterior is spread (the noise model behind
        the posterior holds only for a path along the boundary).
        """
        cfg = self.config
        length = path_length(points)
        if length < cfg.min_length:
            return PlaceMatch(MatchStatus.TOO_SHORT, path_length=length)
        fits, probability = self.posterior(points)
        places, hills = self._modes(fits, probability)
        best = places[0]
        if best.cost > cfg.max_cost_rate * length:  # not a boundary, or not all of it
            if length >= 2.0 * cfg.min_length:
                return self.match(newest_part(points, 0.5 * length))
            return PlaceMatch(MatchStatus.NO_MATCH, tuple(places), length, 0.0, tuple(probability))
        twin_mass, twins = self._twin_mass(places, hills, probability)
        status, kept = MatchStatus.NO_MATCH, places
        held = [p for p in places if p.probability >= cfg.hypothesis_probability]
        if best.probability >= cfg.decide_probability:
            status, kept = MatchStatus.MATCHED, [best]
        elif best.probability + twin_mass >= cfg.decide_probability:
            status, kept = MatchStatus.AMBIGUOUS, [best, *twins]
        elif 2 <= len(held) <= cfg.max_hypotheses and sum(p.probability for p in held) >= cfg.decide_probability:
            status, kept = MatchStatus.MULTIPLE, held
        return PlaceMatch(status, tuple(kept), length, twin_mass, tuple(probability))

    def place_of(self, point: NDArray[np.float64]) -> tuple[int, float]:
        """The ring and forward arc of the ring grid point nearest to ``point`` (map frame)."""
        best = (0, 0.0, math.inf)
        for ring in self.rings:
            d2 = ((ring.points - point) ** 2).sum(axis=1)
            k = int(np.argmin(d2))
            if d2[k] < best[2]:
                best = (ring.index, k * ring.step, float(d2[k]))
        return best[0], best[1]

    def mass_near(self, match: PlaceMatch, ring: int, arc: float, radius: float | None = None) -> float:
        """Posterior mass of ``match`` within ``radius`` (default place_radius) of forward ``arc`` on ``ring``."""
        if not match.probability:
            return 0.0
        grid = self.rings[ring]
        arcs = np.arange(grid.cells) * grid.step
        reach = self.config.place_radius if radius is None else radius
        return float(match.probability[ring][_cyclic_distance(arcs, arc, grid.circumference) <= reach].sum())

    def _modes(
        self, fits: list[RingFit], probability: list[NDArray[np.float64]]
    ) -> tuple[list[Place], list[NDArray[np.intp]]]:
        """The best places, best first (up to max_hypotheses + 1), each with the mass of its hill, and the
        cells of each hill (on the place's ring)."""
        cfg = self.config
        remaining = [p.copy() for p in probability]
        places: list[Place] = []
        hills: list[NDArray[np.intp]] = []
        for _ in range(cfg.max_hypotheses + 1):
            ring_index = int(np.argmax([r.max() for r in remaining]))
            cell = int(np.argmax(remaining[ring_index]))
            if remaining[ring_index][cell] <= 0.0 and places:
                break
            ring, fit = self.rings[ring_index], fits[ring_index]
            hill = self._hill(ring, remaining[ring_index], cell)
            mass = remaining[ring_index][hill]
            offsets = (hill - cell + ring.cells // 2) % ring.cells - ring.cells // 2
            spread = float(np.sqrt(mass @ (offsets * ring.step) ** 2 / mass.sum())) if mass.sum() > 0 else 0.0
            remaining[ring_index][hill] = 0.0
            hills.append(hill)
            places.append(
                Place(
                    ring_index,
                    _refine_arc(fit, cell),
                    float(mass.sum()),
                    float(fit.drift[cell]),
                    float(fit.scale[cell]),
                    float(fit.cost[cell]),
                    spread,
                    float(fit.stretch[cell]),
                )
            )
        return places, hills

    def _hill(self, ring: Ring, probability: NDArray[np.float64], peak: int) -> NDArray[np.intp]:
        """The cells of the posterior's hill around ``peak``: within place_radius, and on along the ring while
        the posterior keeps falling (a smooth curve spreads a place along the track), at most max_spread."""
        cfg = self.config
        n = ring.cells
        tail = probability[peak] * 1e-3
        reach = min(n // 2, round(cfg.max_spread / ring.step))
        radius = round(cfg.place_radius / ring.step)
        sides = []
        for direction in (1, -1):
            walk = probability[(peak + direction * np.arange(reach + 1)) % n]
            rising = (walk[1:] > walk[:-1]) & (walk[1:] > tail)
            rising[:radius] = False
            stops = np.flatnonzero(rising)
            sides.append(int(stops[0]) if len(stops) else reach)
        return np.unique((peak + np.arange(-sides[1], sides[0] + 1)) % n)

    def _twins(self, a: Place, b: Place) -> bool:
        """Are the two places ones the map cannot tell apart?"""
        other = self.rings[b.ring]
        return any(
            t.ring == a.ring
            and t.other == b.ring
            and _cyclic_distance(np.array([a.arc + t.shift]), b.arc, other.circumference)[0] <= self.config.place_radius
            for t in self.twins
        )

    def _twin_mass(
        self, places: list[Place], hills: list[NDArray[np.intp]], probability: list[NDArray[np.float64]]
    ) -> tuple[float, list[Place]]:
        """Posterior mass at the places that look like the best one (``places[0]``), and those of the other
        places that are its twins: its hill carried over to
        every twin, and the hills of the other modes that are its twins, each cell counted once and none of
        the best's own. On a small symmetric bed (an ellipse of 4.7 m) the hill spans most of a half lap,
        and on a nearly symmetric pond the twin's hill lies up to a metre off the shifted one (a mode whose
        peak lies in the shifted one is a twin): a twin counted only within place_radius left mass out, and
        the twins became hypotheses instead of an ambiguity."""
        best, hill = places[0], hills[0]
        arcs = hill * self.rings[best.ring].step
        counted = [np.zeros(r.cells, dtype=bool) for r in self.rings]
        for twin in self.twins:
            if twin.ring == best.ring:
                other = self.rings[twin.other]
                cells = np.floor((arcs + twin.shift) / other.step + 0.5).astype(np.intp)  # not np.round: half-cell
                counted[twin.other][cells % other.cells] = True  # shifts would round every other cell to the same
        twins = []
        for place, cells in zip(places[1:], hills[1:], strict=True):
            ring = self.rings[place.ring]
            peak = math.floor(place.arc / ring.step + 0.5) % ring.cells
            if self._twins(best, place) or counted[place.ring][peak]:
                counted[place.ring][cells] = True
                twins.append(place)
        counted[best.ring][hill] = False
        return float(sum(p[c].sum() for p, c in zip(probability, counted, strict=True))), twins

    # -- the pose of a place -------------------------------------------------------------------------------
    def estimate(
        self,
        points: NDArray[np.float64],
        place: Place,
        odom_pose: NDArray[np.float64],
        trace: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.float64], float]:
        """The current robot pose in the map if the path's newest point is at ``place``, and the fit's RMS
        residual (m). ``points`` and ``trace`` are the path and the raw sensor trace (odometry frame,
        oldest first); both end at the current sensor point."""
        cfg = self.config
        ring = self.rings[place.ring]
        # Drift and turn scale, not the stretch: the fitted stretch is partly the wall follower's, not the
        # odometry's. Its path runs long around convex corners and short across concave ones, so a garden
        # of 20-45 degree corners fits +2-3 % where the odometry's distance scale was 1.000; shrinking the
        # path by it shrank the newest straight leg too and put the pose 0.1-0.2 m further behind.
        path = undistort(points, place.drift, place.scale)
        length = min(path_length(path), ring.circumference)
        s = np.arange(0.0, length, cfg.fit_spacing)
        source = _points_back(path, s)
        weights = np.exp(-s / cfg.path_decay)
        lead = 0.0  # how far the trace (to the current sensor point) runs on past the path's end
        if trace is not None and len(trace):
            lead = float(np.hypot(*(trace[-1] - points[-1])))
        target_ring = ring.window(place.arc - length - 2.0, place.arc + lead + 2.0)
        angle, translation = weighted_rigid_transform(source, ring.point_at(place.arc - s), weights)
        angle, translation, residual = point_to_line_fit(
            target_ring, source, weights, angle, translation, cfg.fit_iterations
        )
        if trace is not None and len(trace) >= 3:
            straight = undistort(trace, place.drift, place.scale)
            arc = _arc_back(straight)
            wanted = np.arange(0.0, min(length, float(arc[0])), cfg.fit_spacing)
            pick = np.unique(len(arc) - 1 - np.searchsorted(arc[::-1], wanted, side="left"))
            angle, translation, residual = point_to_line_fit(
                target_ring,
                straight[pick],
                np.exp(-arc[pick] / cfg.trace_decay),
                angle,
                translation,
                cfg.fit_iterations,
                cfg.trace_outlier,
            )
        return map_pose(angle, translation, odom_pose), residual


def newest_part(points: NDArray[np.float64], length: float) -> NDArray[np.float64]:
    """The newest ``length`` metres of a polyline (oldest first), cut at an interpolated point."""
    back = _arc_back(points)
    keep = back < length
    first = int(np.argmax(keep))
    if first == 0:
        return points
    cut = _points_back(points, np.array([length]))
    return np.vstack([cut, points[first:]])


def _refine_arc(fit: RingFit, cell: int) -> float:
    """Sub-cell position of a cost minimum (a parabola through the cell and its neighbours)."""
    ring = fit.ring
    n = ring.cells
    left, mid, right = fit.cost[(cell - 1) % n], fit.cost[cell], fit.cost[(cell + 1) % n]
    curvature = left - 2.0 * mid + right
    shift = 0.5 * (left - right) / curvature if curvature > 1e-12 else 0.0
    return float((cell + max(-0.5, min(0.5, shift))) * ring.step % ring.circumference)


def path_length(points: NDArray[np.float64]) -> float:
    return float(np.hypot(*np.diff(points, axis=0).T).sum()) if len(points) > 1 else 0.0


def _arc_back(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Arc length of each polyline point measured back from the newest (last) point."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    return np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])


def _points_back(points: NDArray[np.float64], s: NDArray[np.float64]) -> NDArray[np.float64]:
    """Points of a polyline (oldest first) at arc lengths s measured back from its newest point."""
    rev = points[::-1]
    knots = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(rev, axis=0).T))])
    return np.stack([np.interp(s, knots, rev[:, 0]), np.interp(s, knots, rev[:, 1])], axis=-1)


def undistort(points: NDArray[np.float64], drift: float, scale: float) -> NDArray[np.float64]:
    """The polyline (oldest first) with the fitted odometry distortion taken out, newest point and heading kept.

    Relative to its newest segment, a segment u metres back turned by (1 + scale) times the truth plus
    ``drift`` * u; the inverse is applied to every segment and the polyline rebuilt backwards (lengths kept).
    """
    p = np.asarray(points, dtype=float)
    if len(p) < 2 or (drift == 0.0 and scale == 0.0):
        return p
    segments = np.diff(p, axis=0)[::-1]  # newest first
    lengths = np.hypot(segments[:, 0], segments[:, 1])
    heading = np.arctan2(segments[:, 1], segments[:, 0])
    relative = np.concatenate([[0.0], np.cumsum(wrap_angle(np.diff(heading)))])
    u = np.cumsum(lengths) - 0.5 * lengths
    corrected = heading[0] + (relative - drift * u) / (1.0 + scale)
    steps = np.stack([np.cos(corrected), np.sin(corrected)], axis=1) * lengths[:, None]
    rebuilt = p[-1] - np.concatenate([[[0.0, 0.0]], np.cumsum(steps, axis=0)])
    return rebuilt[::-1]


# -- rigid fits ---------------------------------------------------------------------------------------------

#: A closest-point iteration that moves the fit by less than this (rad or m) ends the refinement.
FIT_TOLERANCE = 1e-4
#: Ridge of a point-to-line step, relative to the total weight (m^2 per m^2 of squared distance).
RIDGE = 1e-4


def weighted_rigid_transform(
    source: NDArray[np.float64], target: NDArray[np.float64], weights: NDArray[np.float64]
) -> tuple[float, NDArray[np.float64]]:
    """Rotation angle and translation minimising sum w |R source + t - target|^2 (2-D Kabsch)."""
    w = weights / weights.sum()
    mu_s = w @ source
    mu_t = w @ target
    a = source - mu_s
    b = target - mu_t
    cross = float(w @ (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    dot = float(w @ (a * b).sum(axis=1))
    angle = float(np.arctan2(cross, dot))
    return angle, mu_t - rotation(angle) @ mu_s


def closest_points_on_polyline(polyline: NDArray[np.float64], points: NDArray[np.float64]) -> NDArray[np.float64]:
    """For each point (M, 2) the closest point on an open polyline (K, 2), vectorised over both.

    Works on (M, K-1) arrays of x and y separately: a few microseconds per operation instead of the
    (M, K, 2) temporaries of the obvious formulation (this runs in every closest-point iteration).
    """
    return _closest_on_polyline(polyline, points)[0]


def _closest_on_polyline(
    polyline: NDArray[np.float64], points: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """The closest points on the polyline and the index of the segment each lies on."""
    start = polyline[:-1]
    edge = np.diff(polyline, axis=0)
    inv_len2 = 1.0 / np.maximum((edge * edge).sum(axis=1), 1e-18)
    dx = points[:, 0, None] - start[None, :, 0]
    dy = points[:, 1, None] - start[None, :, 1]
    t = np.clip((dx * edge[:, 0] + dy * edge[:, 1]) * inv_len2, 0.0, 1.0)
    rx = dx - t * edge[:, 0]
    ry = dy - t * edge[:, 1]
    k = np.argmin(rx * rx + ry * ry, axis=1)
    tk = t[np.arange(len(points)), k]
    return start[k] + tk[:, None] * edge[k], k


def point_to_line_fit(
    polyline: NDArray[np.float64],
    source: NDArray[np.float64],
    weights: NDArray[np.float64],
    angle: float,
    translation: NDArray[np.float64],
    iterations: int,
    outlier: float = np.inf,
) -> tuple[float, NDArray[np.float64], float]:
    """:func:`closest_point_fit` with point-to-line steps: each iteration minimises the distances of the points
    to the lines of their closest segments (Gauss-Newton on the rotation about the points' centroid and the
    translation), not to the closest points themselves. Along an edge a point-to-point step moves the fit
    only by a fraction of the way the corners ask for (the closest points slide with it): eight of them left
    the pose on a garden of shallow corners 0.12 m behind along the edge, a hundred 0.04 m. A point-to-line
    step goes the whole way; a small ridge keeps a direction no segment constrains (a straight edge's own)
    where the previous fit had it."""
    for _ in range(iterations):
        moved = source @ rotation(angle).T + translation
        target, segment = _closest_on_polyline(polyline, moved)
        w = weights * (np.hypot(*(moved - target).T) < outlier)
        if w.sum() <= 0.0:
            break
        edge = np.diff(polyline, axis=0)[segment]
        normal = np.stack([-edge[:, 1], edge[:, 0]], axis=1) / np.maximum(np.hypot(*edge.T), 1e-12)[:, None]
        centre = (w @ moved) / w.sum()
        arm = moved - centre
        jacobian = np.stack([arm[:, 0] * normal[:, 1] - arm[:, 1] * normal[:, 0], normal[:, 0], normal[:, 1]], axis=1)
        error = ((moved - target) * normal).sum(axis=1)
        normal_matrix = (jacobian * w[:, None]).T @ jacobian + RIDGE * w.sum() * np.eye(3)
        d_angle, dx, dy = np.linalg.solve(normal_matrix, -(jacobian * w[:, None]).T @ error)
        angle = float(wrap_angle(angle + d_angle))
        translation = rotation(d_angle) @ (translation - centre) + centre + np.array([dx, dy])
        if max(abs(d_angle), abs(dx), abs(dy)) < FIT_TOLERANCE:
            break
    moved = source @ rotation(angle).T + translation
    d2 = ((moved - closest_points_on_polyline(polyline, moved)) ** 2).sum(axis=1)
    return angle, translation, float(np.sqrt(weights @ d2 / weights.sum()))


def closest_point_fit(
    polyline: NDArray[np.float64],
    source: NDArray[np.float64],
    weights: NDArray[np.float64],
    angle: float,
    translation: NDArray[np.float64],
    iterations: int,
    outlier: float = np.inf,
) -> tuple[float, NDArray[np.float64], float]:
    """Iterate rigid fits of ``source`` to its closest points on ``polyline``; returns the weighted RMS residual.

    Stops early once an iteration moves the fit by less than FIT_TOLERANCE (radians or metres).
    """
    for _ in range(iterations):
        moved = source @ rotation(angle).T + translation
        target = closest_points_on_polyline(polyline, moved)
        w = weights * (np.hypot(*(moved - target).T) < outlier)
        if w.sum() <= 0.0:
            break
        new_angle, new_translation = weighted_rigid_transform(source, target, w)
        step = max(abs(new_angle - angle), float(np.abs(new_translation - translation).max()))
        angle, translation = new_angle, new_translation
        if step < FIT_TOLERANCE:
            break
    moved = source @ rotation(angle).T + translation
    d2 = ((moved - closest_points_on_polyline(polyline, moved)) ** 2).sum(axis=1)
    return angle, translation, float(np.sqrt(weights @ d2 / weights.sum()))


def map_pose(angle: float, translation: NDArray[np.float64], odom_pose: NDArray[np.float64]) -> NDArray[np.float64]:
    """An odometry-frame pose expressed in the map frame through the transform (angle, translation)."""
    xy = rotation(angle) @ np.asarray(odom_pose[:2], dtype=float) + translation
    return np.array([xy[0], xy[1], wrap_angle(odom_pose[2] + angle)])
