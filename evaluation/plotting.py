"""Matplotlib drawing shared by the live viewer and ``antnav replay --plot``.

Artists are created once and updated in place (the viewer redraws at 10 Hz; re-creating artists would
leak and slow down), and both commands draw a run the same way: boundary, particles, estimated path and
pose, ground truth when a mock provided it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from antnav.localization.boundary_map import BoundaryMap

ARROW_LENGTH = 0.4  # m


class RunArtists:
    """The artists of one run on one axes; :meth:`update` moves them to new data."""

    def __init__(self, ax: Any, boundary: BoundaryMap) -> None:
        self.ax = ax
        for ring in (boundary.vertices, *boundary.holes):
            closed = np.vstack([ring, ring[:1]])
            ax.plot(closed[:, 0], closed[:, 1], color="tab:green", lw=2)
        xmin, ymin, xmax, ymax = boundary.bounds
        pad = 0.1 * max(xmax - xmin, ymax - ymin)
        ax.set_xlim(xmin - pad, xmax + pad)
        ax.set_ylim(ymin - pad, ymax + pad)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m] (map)")
        ax.set_ylabel("y [m]")
        (self.particles,) = ax.plot([], [], ".", color="tab:gray", ms=2, alpha=0.5, label="particles")
        (self.path,) = ax.plot([], [], color="tab:blue", lw=1.2, label="estimate")
        (self.truth_path,) = ax.plot([], [], color="black", lw=1.0, ls="--", label="truth")
        (self.pose_arrow,) = ax.plot([], [], color="tab:blue", lw=2.5, marker="o", markevery=[0])
        (self.truth_arrow,) = ax.plot([], [], color="black", lw=2.0, marker="o", markevery=[0])
        self.title = ax.set_title("", fontsize="small", family="monospace")
        ax.legend(loc="upper right", fontsize="small")

    def update(
        self,
        *,
        estimates: Sequence[ArrayLike] = (),
        truths: Sequence[ArrayLike] = (),
        particles: ArrayLike | None = None,
        title: str = "",
    ) -> None:
        _set_line(self.path, estimates)
        _set_line(self.truth_path, truths)
        p = np.asarray(particles, dtype=float).reshape(-1, 3) if particles is not None else np.zeros((0, 3))
        self.particles.set_data(p[:, 0], p[:, 1])
        _set_arrow(self.pose_arrow, estimates[-1] if len(estimates) else None)
        _set_arrow(self.truth_arrow, truths[-1] if len(truths) else None)
        self.title.set_text(title)


def _set_line(line: Any, poses: Sequence[ArrayLike]) -> None:
    p = np.asarray(poses, dtype=float).reshape(-1, 3) if len(poses) else np.zeros((0, 3))
    line.set_data(p[:, 0], p[:, 1])


def _set_arrow(arrow: Any, pose: ArrayLike | None) -> None:
    """A pose as a dot with a heading stroke (Line2D, so it can be emptied and refilled)."""
    if pose is None:
        arrow.set_data([], [])
        return
    x, y, theta = np.asarray(pose, dtype=float)
    arrow.set_data([x, x + ARROW_LENGTH * np.cos(theta)], [y, y + ARROW_LENGTH * np.sin(theta)])
