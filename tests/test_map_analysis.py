"""`antnav maps --analyze`: the information floor, symmetry, warnings."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from antnav.cli.main import main
from antnav.localization.boundary_map import load_map, map_from_geojson
from antnav.localization.map_analysis import analyze_map


def polygon(outer, holes=()):
    return map_from_geojson({"type": "Polygon", "coordinates": [[*r, r[0]] for r in (outer, *holes)]}, name="test")


def test_an_l_shape_is_unique_after_some_metres_of_boundary():
    analysis = analyze_map(load_map("paper-map-1"))
    assert not analysis.symmetric
    floors = np.concatenate(analysis.floors)
    assert np.isfinite(floors).all()
    # one corner looks like any other convex corner: more than a corner's worth of boundary is needed,
    # and never more than the whole 40 m lap
    assert 4.0 < analysis.floor_percentile(50) < 20.0 and floors.max() < 40.0


def test_a_rectangle_and_a_square_are_ambiguous_everywhere():
    for outer in ([[0, 0], [8, 0], [8, 4], [0, 4]], [[0, 0], [5.13, 0], [5.13, 5.13], [0, 5.13]]):
        analysis = analyze_map(polygon(outer))
        assert analysis.symmetric and np.isinf(np.concatenate(analysis.floors)).all()
        assert any("symmetric" in w for w in analysis.warnings)


def test_two_identical_beds_in_an_irregular_garden_are_ambiguous_only_around_the_beds():
    def bed(cx, cy):
        return [
            [cx + 1.2 * math.cos(a) + 0.3 * math.cos(3 * a), cy + 1.2 * math.sin(a)]
            for a in np.linspace(0, 2 * math.pi, 40, endpoint=False)
        ]

    garden = polygon([[0, 0], [20, 0], [23, 9], [9, 12], [0, 8]], holes=[bed(6, 5), bed(14, 5)])
    analysis = analyze_map(garden)
    assert analysis.symmetric
    assert np.isfinite(analysis.floors[0]).all()  # the outer boundary is unique
    assert np.isinf(analysis.floors[1]).all() and np.isinf(analysis.floors[2]).all()


def test_the_cli_reports_the_analysis_as_json(capsys):
    assert main(["maps", "--analyze", "paper-map-2", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["map"] == "paper-map-2" and report["vertices"] == 16 and report["ambiguous"] is False
    assert report["circumference"] == pytest.approx(53.236, abs=1e-3)
    floor = report["information_floor"]
    assert 0 < floor["median"] <= floor["p95"] <= floor["max"]
    assert report["expected_time_to_localize"]["median"] > floor["median"] / 0.5


def test_a_big_field_is_slow_and_says_so(capsys):
    assert main(["maps", "--analyze", "family:big_field-0"]) == 0
    captured = capsys.readouterr()
    assert "information floor" in captured.out and "slow to localize" in captured.err


def test_a_nearly_symmetric_pond_is_ambiguous_and_a_symmetric_bed_only_sends_the_robot_elsewhere(capsys):
    pond = analyze_map(load_map("family:curved-0"))
    assert pond.symmetric and any("outer boundary" in w for w in pond.warnings)
    garden = analyze_map(load_map("family:garden_edge-0"))  # an elliptic bed 1-2 m from the boundary
    assert garden.symmetric and np.isfinite(garden.floors[0]).all() and np.isinf(garden.floors[1]).all()
    assert [w for w in garden.warnings if "leaves it" in w] and not [w for w in garden.warnings if "outer" in w]
    # more than 5 % of its places never become unique: the p95 is "never", not a crash
    assert main(["maps", "--analyze", "family:garden_edge-0"]) == 0
    assert "p95 never" in capsys.readouterr().out
