"""How the field's boundary is marked on the floor: a change of floor (``region``) or a strip of tape (``line:W``).

``--boundary region`` (the default) is the paper's field: one surface inside the polygon, another outside,
and the binary sensor reads "field" over the inside. ``--boundary line:WIDTH`` is a lab field marked by a
tape WIDTH metres wide laid centred on the polygon's rings (outer ring and holes): the floor is the same on
both sides, and the sensor reads "tape" within WIDTH/2 of a ring, "floor" everywhere else, inside and outside
alike.

One convention carries the binary signal through the whole stack: **True means the sensor sees the floor
surface, False the boundary's marking**. For a region the marking is the outside surface, so True is "over
the field", as it always was; for tape, True is "floor" (either side) and False is "on the tape". The
floor signals of driver.floor_signal need no change: ``field=bright`` says the floor is the brighter of the
two surfaces, whichever marks the boundary. The wall follower turns "floor beyond the tape" back into
"outside" with its side memory (localization.tape_side), and the particle filter's sensor model asks "is
the sensor point within WIDTH/2 of a ring" instead of "inside the polygon".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Narrower tape can fall between two readings: at the search speed (0.3 m/s, 20 Hz) the sensor moves
#: 1.5 cm per reading, and the follower needs a couple of readings on the tape to notice it.
MIN_TAPE_WIDTH = 0.02
#: Wider than this the strip is a floor change the robot fits on (a Create 2 is 0.34 m across): a wide band
#: is a region boundary (``--boundary region``), with the band's inner edge as the polygon.
MAX_TAPE_WIDTH = 0.3

KINDS = ("region", "line")


class MarkingError(ValueError):
    """A ``--boundary`` value that cannot be used; the message names the problem and the fix."""


@dataclass(frozen=True)
class BoundaryMarking:
    """``width`` 0: a region boundary (floor change); > 0: a tape of that width (m) centred on the rings."""

    width: float = 0.0

    @property
    def tape(self) -> bool:
        return self.width > 0.0

    @property
    def half_width(self) -> float:
        return 0.5 * self.width

    @property
    def spec(self) -> str:
        """The ``--boundary`` text that gives this marking back (``region``, ``line:0.05``)."""
        return f"line:{self.width:g}" if self.tape else "region"

    def as_dict(self) -> dict[str, object]:
        """For the bench JSON and logs: ``{"kind": "line", "width": 0.05, "spec": "line:0.05"}``."""
        return {"kind": "line" if self.tape else "region", "width": self.width, "spec": self.spec}

    def __str__(self) -> str:
        return self.spec


REGION = BoundaryMarking()


def parse_marking(text: str) -> BoundaryMarking:
    """``region`` or ``line:WIDTH`` (metres); :class:`MarkingError` with a one-line fix otherwise."""
    spec = str(text).strip()
    kind, sep, value = spec.partition(":")
    kind = kind.strip().lower()
    if kind == "region" and not sep:
        return REGION
    fix = "give region or line:WIDTH in metres, e.g. line:0.05 for 5 cm tape"
    if kind != "line":
        raise MarkingError(f"unknown boundary kind {spec!r}: {fix}")
    if not sep or not value.strip():
        raise MarkingError(f"boundary {spec!r} has no tape width: {fix}")
    try:
        width = float(value)
    except ValueError:
        raise MarkingError(f"tape width {value.strip()!r} in {spec!r} is not a number: {fix}") from None
    if not math.isfinite(width) or width <= 0.0:
        raise MarkingError(f"tape width {value.strip()} m in {spec!r} must be positive: {fix}")
    if width < MIN_TAPE_WIDTH:
        raise MarkingError(
            f"tape {width:g} m wide is narrower than {MIN_TAPE_WIDTH:g} m, which the sensor can miss between two "
            f"readings: use wider tape (e.g. line:0.05)"
        )
    if width > MAX_TAPE_WIDTH:
        raise MarkingError(
            f"tape {width:g} m wide is wider than {MAX_TAPE_WIDTH:g} m, a strip the robot fits on: use --boundary "
            "region with the strip's inner edge as the map"
        )
    return BoundaryMarking(width)
