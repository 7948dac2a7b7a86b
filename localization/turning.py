"""Turning functions on a fixed arc-length grid, and a path compared with a ring at every offset at once.

A closed ring of the map (the outer boundary, or a hole) and the robot's path are both reduced to their
*turning function*: the heading of travel as a function of arc length, averaged over cells of one fixed
length ``h``. A path of M cells is compared with a ring of N cells at all N offsets by FFT
cross-correlation, so a comparison costs O(N log N) however many vertices the map was drawn with (a
curved lawn of 5,000 vertices costs what its circumference costs), and memory is O(N).

The comparison is a least-squares fit that knows how a real robot's odometry goes wrong (UMBmark,
Borenstein & Feng 1996): the path's headings are the ring's, plus a constant (the unknown heading of the
odometry frame), plus a heading drift proportional to distance (a left/right wheel-radius ratio bends a
straight line), times a turning scale (a wheel-base error scales every turn). Drift and scale have
Gaussian priors, so a few percent of either costs little while a shape that only fits with a large
distortion pays for it. For every offset the fit gives a cost ``J`` (rad^2 m, penalties included) and
the fitted drift and scale, which are also what the localizer learns its odometry calibration from.

Conventions: the wall follower keeps the boundary on the robot's right, so it travels the outer ring
counter-clockwise and a hole clockwise; :class:`~antnav.localization.boundary_map.BoundaryMap` stores the
rings in exactly these orientations, so "forward along the ring" is the direction of travel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


def _cumulative_heading_integral(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Knots (arc length) and values of F(t) = integral of the unwrapped heading of an open polyline.

    The heading is constant along each segment, so F is piecewise linear between the vertices; cell
    averages of the heading are differences of F. Zero-length segments are dropped.
    """
    segments = np.diff(points, axis=0)
    lengths = np.hypot(segments[:, 0], segments[:, 1])
    keep = lengths > 1e-12
    segments, lengths = segments[keep], lengths[keep]
    heading = np.arctan2(segments[:, 1], segments[:, 0])
    turns = np.diff(heading)
    turns = np.pi - np.mod(np.pi - turns, 2.0 * np.pi)  # each turn wrapped to (-pi, pi]
    unwrapped = heading[0] + np.concatenate([[0.0], np.cumsum(turns)]) if len(heading) else heading
    knots = np.concatenate([[0.0], np.cumsum(lengths)])
    values = np.concatenate([[0.0], np.cumsum(unwrapped * lengths)])
    return knots, values


def cell_headings(points: ArrayLike, edges: ArrayLike) -> NDArray[np.float64]:
    """Mean unwrapped heading of an open polyline over each cell [edges[i], edges[i+1]] of arc length."""
    knots, values = _cumulative_heading_integral(np.asarray(points, dtype=float))
    e = np.asarray(edges, dtype=float)
    f = np.interp(e, knots, values)
    return np.diff(f) / np.diff(e)


def points_at_arc(points: ArrayLike, arc: ArrayLike) -> NDArray[np.float64]:
    """Points of an open polyline at arc lengths ``arc`` from its first point (clamped to its ends)."""
    p = np.asarray(points, dtype=float)
    knots = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
    a = np.asarray(arc, dtype=float)
    return np.stack([np.interp(a, knots, p[:, 0]), np.interp(a, knots, p[:, 1])], axis=-1)


@dataclass(frozen=True)
class Ring:
    """One closed ring of the map on the cell grid, ready for FFT comparisons.

    Cell i covers forward arc [i h, (i+1) h) from the ring's first vertex; ``points[i]`` is the ring
    point at arc i h. ``residual[i]`` is the cell-averaged heading minus the steady turning of
    2 pi winding / circumference per metre: a periodic function, which the FFT needs.
    """

    index: int
    circumference: float
    step: float
    winding: int
    points: NDArray[np.float64]
    residual: NDArray[np.float64]
    spectrum: NDArray[np.complex128]
    spectrum_squared: NDArray[np.complex128]

    @property
    def cells(self) -> int:
        return len(self.residual)

    @property
    def turn_rate(self) -> float:
        """Mean turning per metre along the ring (rad/m): 2 pi / C outside, -2 pi / C around a hole."""
        return 2.0 * math.pi * self.winding / self.circumference

    def point_at(self, arc: ArrayLike) -> NDArray[np.float64]:
        """Ring points at forward arc positions (any real number: taken modulo the circumference)."""
        a = np.mod(np.asarray(arc, dtype=float), self.circumference) / self.step
        i = np.floor(a).astype(np.intp) % self.cells
        t = (a - np.floor(a))[..., None]
        return self.points[i] * (1.0 - t) + self.points[(i + 1) % self.cells] * t

    def cells_near(self, arc: float, radius: float) -> NDArray[np.intp]:
        """Indices of the cells whose start lies within ``radius`` (m) of forward ``arc``, cyclically."""
        centre = round(arc / self.step)
        reach = max(0, math.floor(radius / self.step))
        return np.unique((centre + np.arange(-reach, reach + 1)) % self.cells)

    def window(self, start: float, stop: float) -> NDArray[np.float64]:
        """The ring as a polyline of its grid points from forward arc ``start`` to ``stop`` (stop > start)."""
        first = math.floor(start / self.step)
        last = math.ceil(stop / self.step)
        return self.points[np.arange(first, last + 1) % self.cells]


def gaussian_blur_cyclic(values: NDArray[np.float64], sigma_cells: float) -> NDArray[np.float64]:
    """A periodic signal blurred with a Gaussian of ``sigma_cells`` cells (exact, in the Fourier domain)."""
    if sigma_cells <= 0.0:
        return values
    frequency = np.fft.rfftfreq(len(values))
    return np.fft.irfft(np.fft.rfft(values) * np.exp(-2.0 * (math.pi * frequency * sigma_cells) ** 2), len(values))


def gaussian_blur(values: NDArray[np.float64], sigma_cells: float) -> NDArray[np.float64]:
    """An open signal blurred with a Gaussian of ``sigma_cells`` cells, its ends extended flat."""
    if sigma_cells <= 0.0 or len(values) < 2:
        return values
    reach = max(1, math.ceil(3.0 * sigma_cells))
    kernel = np.exp(-0.5 * (np.arange(-reach, reach + 1) / sigma_cells) ** 2)
    padded = np.concatenate([np.full(reach, values[0]), values, np.full(reach, values[-1])])
    return np.convolve(padded, kernel / kernel.sum(), mode="valid")


def make_ring(vertices: ArrayLike, index: int, winding: int, step: float, blur: float = 0.0) -> Ring:
    """Resample a closed ring (vertices in travel order, no closing vertex) onto cells of about ``step``.

    ``blur`` (m): the turning function is smoothed with a Gaussian of that width, as the path's is, so a
    corner a few centimetres off along the path (dominant points cut corners, odometry misjudges
    distance) costs in proportion to the square of the offset instead of the offset itself.
    """
    v = np.asarray(vertices, dtype=float)
    closed = np.vstack([v, v[:1]])
    circumference = float(np.hypot(*np.diff(closed, axis=0).T).sum())
    cells = max(8, round(circumference / step))
    h = circumference / cells
    edges = np.arange(cells + 1) * h
    edges[-1] = circumference  # exactly the knot's end, whatever the rounding
    headings = cell_headings(closed, edges)
    centres = (np.arange(cells) + 0.5) * h
    residual = headings - 2.0 * math.pi * winding * centres / circumference
    residual = gaussian_blur_cyclic(residual - residual.mean(), blur / h)
    points = points_at_arc(closed, edges[:-1])
    return Ring(
        index=index,
        circumference=circumference,
        step=h,
        winding=winding,
        points=points,
        residual=residual,
        spectrum=np.fft.rfft(residual),
        spectrum_squared=np.fft.rfft(residual * residual),
    )


@dataclass(frozen=True)
class PathCells:
    """A path (oldest point first, newest last) on cells of backward arc from its newest point.

    Cell j covers backward arc [j h, (j+1) h); ``headings[j]`` is the path's mean heading there and
    ``arcs[j]`` the cell's centre. Only whole cells are kept.
    """

    step: float
    headings: NDArray[np.float64]
    arcs: NDArray[np.float64]

    @property
    def length(self) -> float:
        return self.step * len(self.headings)


def path_cells(
    points: ArrayLike, step: float, max_length: float = math.inf, blur: float = 0.0, stretch: float = 0.0
) -> PathCells:
    """The path's turning function on backward cells of ``step`` metres of *map* arc (at most ``max_length``).

    ``stretch``: the path's arc length is taken to be (1 + stretch) times the map's (dominant points cut
    corners and make the path shorter, an odometry with a wheel-radius error misjudges distance), so a
    cell spans step * (1 + stretch) of the path. ``blur`` (m): Gaussian smoothing, as for the ring.
    """
    p = np.asarray(points, dtype=float)
    if len(p) < 2:
        return PathCells(step, np.zeros(0), np.zeros(0))
    length = float(np.hypot(*np.diff(p, axis=0).T).sum())
    own_step = step * (1.0 + stretch)
    count = int(min(length, max_length * (1.0 + stretch)) // own_step)
    if count == 0:
        return PathCells(step, np.zeros(0), np.zeros(0))
    backward_edges = np.arange(count + 1) * own_step  # backward arc along the path, newest first
    forward_edges = length - backward_edges[::-1]
    headings = gaussian_blur(cell_headings(p, forward_edges)[::-1], blur / step)  # newest cell first
    return PathCells(step, headings, (np.arange(count) + 0.5) * step)


@dataclass(frozen=True)
class Priors:
    """Gaussian priors of the fit's distortions and the cost scale ``temperature`` (rad^2 m).

    ``drift_sigma``: heading drift (rad/m) of odometry relative to the ring (a wheel-radius ratio r
    drifts by about (r - 1) / wheel base). ``scale_sigma``: relative error of every turn (the wheel-base
    error). The temperature turns costs into likelihoods, exp(-J / temperature); it is the noise model.
    """

    drift_sigma: float
    scale_sigma: float
    temperature: float

    @property
    def drift_penalty(self) -> float:
        return self.temperature / (2.0 * self.drift_sigma**2) if self.drift_sigma > 0 else math.inf

    @property
    def scale_penalty(self) -> float:
        return self.temperature / (2.0 * self.scale_sigma**2) if self.scale_sigma > 0 else math.inf


@dataclass(frozen=True)
class RingFit:
    """The path fitted at every end cell of one ring.

    ``cost[i]``: the fit's cost J (rad^2 m, priors included) when the path's newest point is at forward
    arc i * step of the ring; ``log_evidence[i]``: its log marginal likelihood (up to a constant shared by
    every ring and offset); ``drift[i]`` (rad/m, the path's heading minus the ring's, per metre of
    backward arc) and ``scale[i]`` (the path's turns are (1 + scale) times the ring's).
    """

    ring: Ring
    cost: NDArray[np.float64]
    log_evidence: NDArray[np.float64]
    drift: NDArray[np.float64]
    scale: NDArray[np.float64]
    #: The path's arc length is (1 + stretch) times the ring's (zeros where no stretches were tried).
    stretch: NDArray[np.float64]


def fit_ring(path: PathCells, ring: Ring, priors: Priors) -> RingFit:
    """Fit the path at every offset of ``ring`` (see the module docstring for the model).

    Model per path cell j: heading_j = c + a' u_j + (1 + g) (psi(s0 - u_j) - k u_j), with psi the ring's
    periodic residual, k its mean turn rate, c free, a' ~ N(0, drift_sigma) and g ~ N(0, scale_sigma).
    Writing theta'_j = heading_j + k u_j the model is linear in (c, a', g) with regressors (1, u, psi);
    every sum over the path that involves psi is an FFT correlation. The drift reported is a' (the
    prior's small coupling k * g is neglected: k g < 0.01 rad/m for fields over 20 m).
    """
    fit = fit_ring_batch([path], ring, priors)
    return RingFit(ring, fit.cost[0], fit.log_evidence[0], fit.drift[0], fit.scale[0], fit.stretch[0])


def fit_ring_batch(paths: list[PathCells], ring: Ring, priors: Priors) -> RingFit:
    """:func:`fit_ring` for several paths at once (rows of the result's arrays), in one set of FFTs.

    Path cell j lies in ring cell i - 1 - j when the path ends at the start of ring cell i, so every sum
    over the path involving psi is the circular convolution of a path signal with psi (or psi^2), read one
    cell on; a path longer than the ring is folded onto it (it went round more than once).
    """
    n = ring.cells
    rows = len(paths)
    folded = np.zeros((3, rows, n))
    path_sums = np.zeros((6, rows, 1))
    for row, path in enumerate(paths):
        _check_step(path, ring)
        u, theta, w = _path_terms(path, ring)
        cells = np.arange(len(u)) % n
        for k, signal in enumerate((w, w * u, w * theta)):
            folded[k, row] = np.bincount(cells, weights=signal, minlength=n)
        path_sums[:, row, 0] = _path_sums(u, theta, w)
    spectra = np.fft.rfft(folded, axis=-1)
    products = np.stack(
        [
            ring.spectrum * spectra[0],
            ring.spectrum * spectra[1],
            ring.spectrum_squared * spectra[0],
            ring.spectrum * spectra[2],
        ]
    )
    psi_sums = np.roll(np.fft.irfft(products, n, axis=-1), 1, axis=-1)
    return _solve(ring, path_sums, psi_sums, priors)


def fit_at(path: PathCells, ring: Ring, arc: float, priors: Priors) -> RingFit:
    """The same fit at the single offset nearest to forward ``arc`` (a place already known): O(path)."""
    _check_step(path, ring)
    u, theta, w = _path_terms(path, ring)
    end = round(arc / ring.step) % ring.cells
    psi = ring.residual[(end - 1 - np.arange(len(u))) % ring.cells]
    psi_sums = np.array([[w @ psi], [(w * u) @ psi], [w @ (psi * psi)], [(w * theta) @ psi]])
    return _solve(ring, np.array(_path_sums(u, theta, w))[:, None], psi_sums, priors)


def _check_step(path: PathCells, ring: Ring) -> None:
    if abs(path.step - ring.step) > 1e-9 * ring.step:
        raise ValueError(f"path cells of {path.step} m cannot be compared with ring cells of {ring.step} m")


def _path_terms(path: PathCells, ring: Ring) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Backward arcs u, detrended headings theta' = heading + k u and cell weights (their length)."""
    u = path.arcs
    return u, path.headings + ring.turn_rate * u, np.full(len(u), ring.step)


def _path_sums(u: NDArray[np.float64], theta: NDArray[np.float64], w: NDArray[np.float64]) -> tuple[float, ...]:
    """The sums over the path alone: w, w u, w u^2, w theta', w u theta', w theta'^2."""
    return w.sum(), w @ u, w @ (u * u), w @ theta, w @ (u * theta), w @ (theta * theta)


def _solve(ring: Ring, path_sums: NDArray[np.float64], psi_sums: NDArray[np.float64], priors: Priors) -> RingFit:
    """The ridge least-squares fit from the path's own sums and those with psi: (w psi, w u psi, w psi^2,
    w theta' psi) per offset (any shape the path sums broadcast against)."""
    s1, su, suu, st, sut, stt = path_sums
    s_psi, su_psi, s_psipsi, st_psi = psi_sums
    # y = theta' - psi, regressors (1, u, psi); the free constant is eliminated by centring.
    sy = st - s_psi
    syy = stt - 2.0 * st_psi + s_psipsi
    suy = sut - su_psi
    spy = st_psi - s_psipsi
    syy_c = syy - sy * sy / s1
    suy_c = suy - su * sy / s1
    spy_c = spy - s_psi * sy / s1
    suu_c = suu - su * su / s1 + priors.drift_penalty
    sup_c = su_psi - su * s_psi / s1
    spp_c = s_psipsi - s_psi * s_psi / s1 + priors.scale_penalty
    det = suu_c * spp_c - sup_c * sup_c
    drift = (spp_c * suy_c - sup_c * spy_c) / det
    scale = (suu_c * spy_c - sup_c * suy_c) / det
    cost = np.maximum(syy_c - (drift * suy_c + scale * spy_c), 0.0)
    # Marginalising (a', g) over their priors adds -1/2 log det of the posterior precision (relative to the
    # prior's): places whose shape pins the distortions down pay for the freedom the others do not need.
    log_det = np.log(det / (priors.drift_penalty * priors.scale_penalty))
    log_evidence = -cost / priors.temperature - 0.5 * log_det + math.log(ring.step)
    return RingFit(ring, cost, log_evidence, drift, scale, np.zeros_like(cost))


def self_match_cost(ring: Ring, other: Ring | None = None, upsample: int = 8) -> NDArray[np.float64]:
    """Cost (rad^2 m) of laying a whole lap of ``other`` (default: the ring itself) onto ``ring`` at every
    shift, without distortions: near zero at shifts where the two look the same all the way round.

    The shifts are ``upsample`` per cell (entry k: a shift of k * step / upsample), interpolated in the
    Fourier domain: a rectangle's half lap is rarely a whole number of cells, and half a cell off at four
    corners would hide its symmetry. Rings of different lengths never match (all inf).
    """
    other = ring if other is None else other
    if other.cells != ring.cells:
        return np.full(ring.cells * upsample, np.inf)
    a, b = ring.residual, other.residual
    # sum_i (a[i + k] - b[i])^2 = sum a^2 + sum b^2 - 2 corr(k), the means being zero by construction; the
    # zero-padded inverse transform evaluates corr between cells (irfft scales by 1 / its length).
    correlation = np.fft.irfft(ring.spectrum * np.conj(other.spectrum), ring.cells * upsample) * upsample
    return np.maximum(a @ a + b @ b - 2.0 * correlation, 0.0) * ring.step
