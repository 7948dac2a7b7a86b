"""Land navigation's evidence for a seed's hypotheses, multiplied over the paths of separate contacts.

One contact's path is often too short to make land navigation sure of the place: in a corridor narrower
than the wall follower's turn the follower loses the wall at every doorway and meets the opposite one, and
each new contact starts the path over (family corridor-0: contacts of 4-12 m, where look-alike places
need more). Each path still says something: the first narrowed the place down to two or three hypotheses
(the seed), a later one rules some of them out. Paths of different contacts cover different stretches of
boundary, so their posteriors are independent given the place, and the evidence for hypothesis h is the
product over paths of the posterior mass each gives the place h has come to by then. What the hypotheses
do not cover ("elsewhere") is bounded by the product of the mass each path leaves outside them
(sum_h prod_k p_k(h) <= prod_k sum_h p_k(h)), so a hypothesis that holds ``decide_probability`` of the
product against its rivals and that bound is as sure as one path's unique match.

The hypotheses move with the robot: the particle filter runs on the one it has converged to, and the
others are carried by the same motion in their own frames (the filter's estimate of it, corrected by the
readings, rather than the raw odometry, which drifts by metres over a few minutes of following).

Pure code over numpy arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from antnav.localization.geometry import compose, relative

__all__ = ["HypothesisEvidence"]

#: The smallest mass a path gives a place (its log keeps a zero-mass place from making the sum -inf).
MASS_FLOOR = 1e-9


def _log_masses(masses: NDArray[np.float64]) -> NDArray[np.float64]:
    """The log of each hypothesis's mass and, last, of the mass outside all of them."""
    m = np.clip(masses, 0.0, 1.0)
    outside = max(1.0 - float(m.sum()), 0.0)
    return np.log(np.maximum(np.append(m, outside), MASS_FLOOR))


class HypothesisEvidence:
    """The hypotheses of one seeding and the evidence the paths since have given each of them.

    ``observe`` replaces the current path's evidence (a path grown longer says more, and the same path is
    not counted twice); ``new_path`` commits it when the path starts over at a new contact.
    """

    def __init__(self, poses: ArrayLike, probabilities: ArrayLike) -> None:
        self.poses = np.atleast_2d(np.asarray(poses, dtype=float))
        self._committed = np.zeros(len(self.poses) + 1)
        self._current = _log_masses(np.asarray(probabilities, dtype=float))

    @property
    def count(self) -> int:
        return len(self.poses)

    def carried(self, own: int, pose: ArrayLike) -> NDArray[np.float64]:
        """Every hypothesis's pose now, if the robot is at ``pose`` and started from hypothesis ``own``: the
        same motion since the seeding, applied in each hypothesis's frame."""
        motion = relative(self.poses[own], pose)
        return np.array([compose(start, motion) for start in self.poses])

    def observe(self, masses: ArrayLike) -> None:
        """The current path's posterior mass at each hypothesis's place now."""
        masses = np.asarray(masses, dtype=float)
        if masses.shape != (self.count,):
            raise ValueError(f"need one mass per hypothesis ({self.count}), got shape {masses.shape}")
        self._current = _log_masses(masses)

    def withdraw_current(self) -> None:
        """The current path no longer looks like boundary: what it said before is not evidence either."""
        self._current = np.zeros(self.count + 1)

    def new_path(self) -> None:
        """The path starts over: what the last one said is kept, the next one is independent of it."""
        self._committed = self._committed + self._current
        self._current = np.zeros(self.count + 1)

    def shares(self) -> NDArray[np.float64]:
        """Each hypothesis's share of the evidence so far and, last, the bound on what lies elsewhere."""
        total = self._committed + self._current
        weights = np.exp(total - total.max())
        return weights / weights.sum()
