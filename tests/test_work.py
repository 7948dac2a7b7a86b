"""Working away from the boundary: waypoints and lines keep clear of the boundary and of flower beds, and
the way back heads for the nearest boundary, a bed's included."""

from __future__ import annotations

import math

import numpy as np
import shapely

from antnav.localization.boundary_map import map_from_geojson
from antnav.localization.config import WorkConfig
from antnav.localization.work import RandomWaypoints, boundary_approach

BED = [[8.0, 4.0], [10.0, 4.0], [10.0, 6.0], [8.0, 6.0]]
GARDEN = map_from_geojson(
    {"type": "Polygon", "coordinates": [[[0, 0], [20, 0], [20, 10], [0, 10], [0, 0]], [*BED, BED[0]]]}, name="garden"
)


def test_waypoints_and_the_lines_to_them_keep_out_of_the_bed():
    pattern = RandomWaypoints(GARDEN, WorkConfig(), np.random.default_rng(0))
    bed = shapely.Polygon(BED).buffer(WorkConfig().margin * 0.5)
    here = np.array([2.0, 5.0])
    for _ in range(50):
        target = pattern._next_target(here)
        assert GARDEN.contains(target) and not bed.contains(shapely.Point(target))
        assert not shapely.LineString([here, target]).intersects(shapely.Polygon(BED))
        here = target


def test_the_way_back_heads_for_the_nearest_boundary_even_a_bed():
    # 0.5 m left of the bed, 7 m from the outer boundary's left edge: the bed is the boundary to go to
    command = boundary_approach(GARDEN, np.array([7.5, 5.0, 0.0]), WorkConfig())
    assert command.v > 0.0 and abs(command.omega) < 1e-6  # straight on, east, into the bed
    command = boundary_approach(GARDEN, np.array([7.5, 5.0, math.pi]), WorkConfig())
    assert abs(command.omega) > 0.1  # facing away from it: turns round first
