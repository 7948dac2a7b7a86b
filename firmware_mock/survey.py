"""The survey error: the true boundary a simulated robot meets is not exactly the map its owner drew.

A map is surveyed with a tape, a phone's GNSS or by pacing it off; its corners are a few centimetres off
and its straight edges are not quite straight on the ground. The true boundary is the map's rings (outer
ring and holes), each point displaced along the ring's normal by a smooth random function of the arc
length: a sum of sines whose wavelengths are no shorter than ``wavelength``, amplitudes falling as
1/harmonic, scaled so that the largest displacement is exactly ``amplitude``. Corners are displaced
along their bisector, so they stay corners. The localizer keeps the map file; only the world uses this.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from shapely.geometry import Polygon

from antnav.localization.boundary_map import BoundaryMap

#: Spacing (m) of the points the displaced ring is sampled at (straight edges become slightly wavy).
SAMPLE_SPACING = 0.05


def ring_samples(ring: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Points along a closed ring every <= SAMPLE_SPACING (its vertices included), their arc length and
    unit normals pointing to the ring's right-hand side (outward for a counter-clockwise ring)."""
    edges = np.roll(ring, -1, axis=0) - ring
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    edge_normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1) / lengths[:, None]
    corner_normals = edge_normals + np.roll(edge_normals, 1, axis=0)
    corner_normals /= np.hypot(corner_normals[:, 0], corner_normals[:, 1])[:, None]
    points, arcs, normals = [], [], []
    start = 0.0
    for i, (vertex, edge, length) in enumerate(zip(ring, edges, lengths, strict=True)):
        steps = max(1, math.ceil(length / SAMPLE_SPACING))
        fractions = np.arange(steps) / steps
        points.append(vertex + fractions[:, None] * edge)
        arcs.append(start + fractions * length)
        edge_normal = np.repeat(edge_normals[i][None, :], steps, axis=0)
        edge_normal[0] = corner_normals[i]
        normals.append(edge_normal)
        start += length
    return np.vstack(points), np.concatenate(arcs), np.vstack(normals)


def smooth_displacement(
    arcs: NDArray[np.float64], circumference: float, amplitude: float, wavelength: float, rng: np.random.Generator
) -> NDArray[np.float64]:
    """A periodic random function of arc length, no wavelength below ``wavelength``, max |value| = amplitude."""
    harmonics = max(1, int(circumference // wavelength))
    k = np.arange(1, harmonics + 1)
    weights = rng.normal(0.0, 1.0, harmonics) / k
    phases = rng.uniform(0.0, 2.0 * math.pi, harmonics)
    wave = np.sin(2.0 * math.pi * np.outer(arcs / circumference, k) + phases) @ weights
    peak = float(np.abs(wave).max())
    return wave * (amplitude / peak) if peak > 0.0 else wave


def true_boundary(surveyed: BoundaryMap, amplitude: float, wavelength: float, rng: np.random.Generator) -> BoundaryMap:
    """The boundary on the ground, given the map and a survey error of at most ``amplitude`` metres.

    ValueError (one line) when the displaced rings cross themselves: the map has parts narrower than the
    survey error, so give a smaller ``survey_error``.
    """
    if amplitude <= 0.0:
        return surveyed.copy()
    rings = []
    for ring in (surveyed.vertices, *surveyed.holes):
        points, arcs, normals = ring_samples(ring)
        circumference = float(np.hypot(*(np.roll(ring, -1, axis=0) - ring).T).sum())
        rings.append(points + smooth_displacement(arcs, circumference, amplitude, wavelength, rng)[:, None] * normals)
    polygon = Polygon(rings[0], rings[1:])
    if not polygon.is_valid:
        raise ValueError(
            f"a survey error of {amplitude:g} m makes map {surveyed.name!r} cross itself: give a smaller survey_error"
        )
    return BoundaryMap(surveyed.name, rings[0], tuple(rings[1:]), surveyed.geojson)
