"""The map family: valid by construction, named stably, the shapes the kinds promise, and the CLI around it."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
import shapely
import shapely.affinity
from hypothesis import example, given, settings
from hypothesis import strategies as st
from shapely.geometry import LinearRing, Polygon

from antnav.cli.main import main
from antnav.evaluation.bench import LocalizationRun, localization_run, summarize_localization
from antnav.evaluation.family_bench import family_row, family_totals, guarded_localization_run
from antnav.localization.boundary_map import load_map, map_from_geojson, polygon_turning_angles
from antnav.localization.geometry import rotation
from antnav.localization.map_analysis import analyze_map
from antnav.localization.maps.family import (
    BED_CLEARANCE,
    BED_SPACING,
    CURVED_VERTEX_COUNTS,
    KINDS,
    MIN_BEND_RADIUS,
    TURN_DIAMETER,
    FamilyError,
    family,
    generate,
    member,
    member_name,
    parse_name,
)

SEEDS = st.integers(min_value=0, max_value=100_000)


def rotated(points, angle, centre):
    return (points - centre) @ rotation(angle).T + centre


def maps_onto_itself(boundary, angle, tolerance):
    """Every vertex rotated about the centroid lands on a vertex (and so the ring on the ring)."""
    centre = np.array(boundary.polygon.centroid.coords[0])
    turned = rotated(boundary.vertices, angle, centre)
    gaps = np.hypot(*(turned[:, None, :] - boundary.vertices[None, :, :]).transpose(2, 0, 1)).min(axis=1)
    return bool(gaps.max() <= tolerance)


@pytest.mark.parametrize("kind", list(KINDS))
@settings(deadline=None, max_examples=15)
@given(seed=SEEDS)
@example(seed=22)  # garden_edge: 12 corners, no edge had room for the drawn bed
def test_every_kind_gives_a_valid_map_of_garden_or_room_size(kind, seed):
    m = generate(kind, seed)
    boundary = m.boundary
    assert m.name == f"{kind}-{seed}" and boundary.name == m.name
    assert 20.0 <= boundary.circumference <= 200.0
    outer = Polygon(boundary.vertices)
    assert outer.is_valid and LinearRing(boundary.vertices).is_simple and outer.exterior.is_ccw
    for hole in boundary.holes:
        assert outer.contains(Polygon(hole))
    for a, b in itertools.combinations(boundary.holes, 2):
        assert Polygon(a).distance(Polygon(b)) > 0.5
    assert np.allclose(boundary.bounds[:2], 0.0)  # the map frame's origin at the lower-left corner
    # What `--export` writes loads back as the same map, with the family's facts in its properties.
    again = map_from_geojson(json.loads(json.dumps(m.geojson())))
    assert np.array_equal(again.vertices, boundary.vertices) and len(again.holes) == len(boundary.holes)
    props = m.geojson()["features"][0]["properties"]
    assert props["family"]["kind"] == kind and props["family"]["symmetry_order"] == m.symmetry_order


@st.composite
def kinds_with_parameters(draw):
    """A kind and any subset of its size parameters, drawn over their whole ranges (vertex counts <= 5000)."""
    kind = draw(st.sampled_from(list(KINDS)))
    params = {}
    for p in KINDS[kind].params:
        high = min(p.high, 5000)
        value = st.integers(p.low, high) if p.type is int else st.floats(p.low, high, allow_nan=False)
        if draw(st.booleans()):
            params[p.name] = draw(value)
    return kind, params


@settings(deadline=None, max_examples=60)
@given(kind_params=kinds_with_parameters(), seed=SEEDS)
def test_any_parameters_in_range_give_a_valid_map_named_after_them(kind_params, seed):
    kind, params = kind_params
    m = generate(kind, seed, **params)
    assert Polygon(m.boundary.vertices).is_valid  # (explicit sizes may leave the 20-200 m of the defaults)
    for hole in m.boundary.holes:
        assert Polygon(m.boundary.vertices).contains(Polygon(hole))
    assert parse_name(m.name) == (kind, seed, params)
    assert np.array_equal(member(m.name).boundary.vertices, m.boundary.vertices)


@settings(deadline=None, max_examples=30)
@given(kind=st.sampled_from(list(KINDS)), seed=SEEDS)
def test_names_round_trip_to_the_same_map(kind, seed):
    m = generate(kind, seed)
    again = member(m.name)
    assert again.name == m.name and np.array_equal(again.boundary.vertices, m.boundary.vertices)
    assert member(f"family:{m.name}").name == m.name
    assert parse_name(m.name) == (kind, seed, {})


def test_parameters_are_part_of_the_name():
    name = member_name("garden", 3, {"beds": 1, "corners": 8})
    assert name == "garden-3:beds=1,corners=8"
    m = member(name)
    assert m.name == name and len(m.boundary.holes) == 1 and len(m.boundary.vertices) == 8
    assert parse_name(name) == ("garden", 3, {"beds": 1, "corners": 8})
    assert member("garden_edge-2:gap=1.5").name == "garden_edge-2:gap=1.5"
    assert generate("curved", 4, vertices=300).name == "curved-4:vertices=300"


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("garden", "KIND-SEED"),
        ("garden-x", "KIND-SEED"),
        ("lawn-3", "no kind 'lawn'"),
        ("garden-3:beds=9", "out of range"),
        ("garden-3:beds=one", "not an integer"),
        ("garden-3:colour=red", "not a parameter of garden"),
        ("u_shape-1:size=2", "takes no parameters"),
    ],
)
def test_bad_names_say_what_is_wrong(name, message):
    with pytest.raises(FamilyError, match=message):
        member(name)


@pytest.mark.parametrize("seed", range(12))
def test_symmetric_members_map_onto_themselves_by_their_order_only(seed):
    m = generate("symmetric", seed)
    k = m.symmetry_order
    assert m.symmetric and k >= 2
    assert maps_onto_itself(m.boundary, 2.0 * math.pi / k, 1e-6)
    assert not maps_onto_itself(m.boundary, math.pi / k, 0.05)  # the order is exact, not a divisor of it


@pytest.mark.parametrize(("kind", "seed"), [(k, s) for k in KINDS if k != "symmetric" for s in range(3)])
def test_other_members_have_no_rotational_symmetry(kind, seed):
    m = generate(kind, seed)
    assert not m.symmetric
    for k in range(2, 7):
        turned = shapely.affinity.rotate(m.boundary.polygon, 360.0 / k, origin="centroid")
        assert turned.hausdorff_distance(m.boundary.polygon) > 0.1


@pytest.mark.parametrize("seed", range(10))
def test_curved_members_have_no_corner_and_the_vertex_count_asked_for(seed):
    m = generate("curved", seed)
    vertices = m.boundary.vertices
    assert len(vertices) == CURVED_VERTEX_COUNTS[seed % len(CURVED_VERTEX_COUNTS)]
    turns = np.abs(polygon_turning_angles(vertices))
    # A chord of a curve bending no tighter than MIN_BEND_RADIUS turns by at most its length over that radius.
    assert turns.max() <= m.boundary.edge_lengths.max() / MIN_BEND_RADIUS
    assert turns.max() < 0.15


@pytest.mark.parametrize("vertices", [200, 777, 5000])
def test_curved_vertex_count_is_a_parameter(vertices):
    for seed in range(3):
        assert len(generate("curved", seed, vertices=vertices).boundary.vertices) == vertices


def test_a_hundred_thousand_vertex_lawn_for_the_size_limit():
    boundary = load_map("family:curved-1:vertices=100000")
    assert len(boundary.vertices) == 100_000 and boundary.name == "curved-1:vertices=100000"


@pytest.mark.parametrize("seed", range(8))
def test_garden_beds_are_well_inside_and_apart(seed):
    boundary = generate("garden", seed, beds=3).boundary
    ring = LinearRing(boundary.vertices)
    assert len(boundary.holes) == 3
    for hole in boundary.holes:
        assert ring.distance(Polygon(hole)) >= 0.98 * BED_CLEARANCE
    for a, b in itertools.combinations(boundary.holes, 2):
        assert Polygon(a).distance(Polygon(b)) >= 0.98 * BED_SPACING


@pytest.mark.parametrize("seed", range(8))
def test_garden_edge_has_a_bed_one_to_two_metres_from_the_boundary(seed):
    boundary = generate("garden_edge", seed).boundary
    gaps = [LinearRing(boundary.vertices).distance(Polygon(h)) for h in boundary.holes]
    assert 1.0 - 1e-6 <= min(gaps) <= 2.0 + 1e-6


@pytest.mark.parametrize(("kind", "seed"), [(k, s) for k in ("comb", "arches") for s in range(6)])
def test_combs_have_a_tooth_narrower_than_the_followers_turn(kind, seed):
    polygon = generate(kind, seed).boundary.polygon
    x, y = np.asarray(polygon.exterior.coords).T
    base_top = y[np.isclose(x, x.min())].max()  # the comb's base ends where its left side does
    teeth = polygon.intersection(shapely.box(x.min(), base_top + 0.01, x.max(), y.max() + 1.0))
    widths = [t.bounds[2] - t.bounds[0] for t in getattr(teeth, "geoms", [teeth])]
    assert len(widths) >= 2 and min(widths) < TURN_DIAMETER and min(widths) >= 0.5


@pytest.mark.parametrize("seed", range(6))
def test_corridor_rooms_hang_on_doors_narrower_than_the_turn(seed):
    m = generate("corridor", seed)
    polygon = m.boundary.polygon
    rooms = int(m.description.split(" of ")[1].split()[0])
    assert isinstance(polygon.buffer(-0.39), Polygon)  # every door and the corridor is at least 0.8 m wide
    eroded = polygon.buffer(-TURN_DIAMETER / 2.0)  # ... but a 1 m circle fits through no door
    assert len(getattr(eroded, "geoms", [eroded])) >= rooms


@pytest.mark.parametrize("seed", range(4))
def test_big_fields_and_the_wavy_hedge_are_big(seed):
    for kind in ("big_field", "wavy_hedge"):
        x0, y0, x1, y1 = generate(kind, seed).boundary.bounds
        assert x1 - x0 >= 40.0 - 4.0 and y1 - y0 >= 25.0 - 4.0  # corners jitter by up to 2 m


# -- the CLI ---------------------------------------------------------------------------------------------------


def test_maps_family_lists_every_kind_with_its_facts(capsys):
    assert main(["maps", "--family", "--per-kind", "2"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 * len(KINDS)
    names = [line.split("\t")[0] for line in lines]
    assert names[:2] == ["garden-0", "garden-1"] and {n.rsplit("-", 1)[0] for n in names} == set(KINDS)
    for line in lines:
        assert "circumference" in line and "vertices" in line and "hole" in line and "symmetr" in line
    assert any("symmetric (order 2)" in line for line in lines)


def test_maps_lists_the_shipped_maps_unless_the_family_is_asked_for(capsys):
    assert main(["maps"]) == 0
    assert "garden-0" not in capsys.readouterr().out
    assert main(["maps", "--kinds", "u_shape"]) == 0
    assert [line.split("\t")[0] for line in capsys.readouterr().out.splitlines()] == [
        "u_shape-0",
        "u_shape-1",
        "u_shape-2",
    ]


def test_maps_family_json_and_export(tmp_path, capsys):
    assert main(["maps", "--family", "--kinds", "garden,symmetric", "--per-kind", "2", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [m["name"] for m in listed] == ["garden-0", "garden-1", "symmetric-0", "symmetric-1"]
    assert listed[2]["symmetric"] and listed[2]["symmetry_order"] == 2 and not listed[0]["symmetric"]
    assert main(["maps", "--export", str(tmp_path / "out"), "--kinds", "comb", "--per-kind", "2"]) == 0
    files = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert files == ["comb-0.geojson", "comb-1.geojson"]
    exported = load_map(tmp_path / "out" / "comb-1.geojson")
    assert np.array_equal(exported.vertices, member("comb-1").boundary.vertices)


def test_family_map_works_wherever_a_map_does(capsys):
    args = ["bench", "localization", "--map", "family:garden-3", "--runs", "1", "--timeout", "5", "--json"]
    assert main([*args, "--processes", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["map"] == "garden-3"


@pytest.mark.parametrize("name", ["family:nope-3", "family:garden", "family:garden-3:beds=9"])
def test_unknown_family_names_are_one_line_errors_exit_2(name, capsys):
    assert main(["bench", "localization", "--map", name, "--runs", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--map" in err[0] and name.removeprefix("family:").split(":")[0] in err[0]


def test_unknown_kinds_are_one_line_errors_exit_2(capsys):
    for args in (["maps", "--family", "--kinds", "garden,lawn"], ["bench", "family", "--kinds", "lawn"]):
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--kinds" in err[0] and "lawn" in err[0]


# -- the family bench ------------------------------------------------------------------------------------------


def test_family_bench_rows_are_the_localization_bench_on_each_member(capsys):
    common = ["--runs", "2", "--seed", "4", "--timeout", "120", "--processes", "1", "--json"]
    assert main(["bench", "family", "--kinds", "u_shape,symmetric", "--per-kind", "1", *common]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert (doc["method"], doc["runs"], doc["seed"], doc["timeout"]) == ("antnav", 2, 4, 120.0)
    rows = {r["map"]: r for r in doc["maps"]}
    assert list(rows) == ["u_shape-0", "symmetric-0"]
    assert rows["symmetric-0"]["symmetric"] and rows["symmetric-0"]["symmetry_order"] == 2
    assert rows["symmetric-0"]["ambiguous"] and not rows["u_shape-0"]["ambiguous"]  # as `maps --analyze` says
    assert rows["u_shape-0"]["vertices"] == 8 and rows["u_shape-0"]["status"] == "ok"
    assert doc["totals"]["unique"]["maps"] == 1 and doc["totals"]["symmetric"]["maps"] == 1
    assert main(["bench", "localization", "--map", "family:u_shape-0", *common]) == 0
    alone = json.loads(capsys.readouterr().out)
    row = rows["u_shape-0"]
    rates = ("success_rate", "false_confident_rate", "timeout_rate", "ambiguous_rate")
    for key in ("runs", *rates, "first_estimate", "localized"):
        assert row[key] == alone[key]
    # The row carries `maps --analyze`'s information floor and expected time (the ratio: next test).
    assert main(["maps", "--analyze", "family:u_shape-0", "--json"]) == 0
    analysis = json.loads(capsys.readouterr().out)
    assert row["information_floor"] == analysis["information_floor"]
    assert row["expected_time_to_localize"] == analysis["expected_time_to_localize"]
    assert rows["symmetric-0"]["time_over_expected"] is None  # never localized: its places have twins


def test_family_bench_runs_in_the_world_asked_for_and_lists_each_run(capsys):
    """`--world create2` reaches every run (the rows equal bench localization's in that world, run for run)
    and `--per-run` gives each row its runs, as bench localization's --per-run does for the map alone."""
    paper = ["--runs", "2", "--timeout", "150", "--processes", "1", "--per-run", "--json"]
    common = [*paper, "--world", "create2"]
    assert main(["bench", "family", "--kinds", "u_shape", "--per-kind", "1", *common]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["world"]["name"] == "create2" and doc["world"]["settings"]["slip"] > 0.0
    (row,) = doc["maps"]
    assert main(["bench", "localization", "--map", "family:u_shape-0", *common]) == 0
    alone = json.loads(capsys.readouterr().out)
    assert alone["world"]["name"] == "create2"
    assert [r["index"] for r in row["per_run"]] == [0, 1]
    assert row["per_run"] == alone["per_run"]
    assert main(["bench", "localization", "--map", "family:u_shape-0", *paper]) == 0
    assert json.loads(capsys.readouterr().out)["per_run"] != row["per_run"]  # the paper world's are other runs


def test_family_rows_say_how_far_the_time_to_localized_is_from_the_information_floor():
    """Issue 11's "within 2x of the information floor's driving time plus convergence", per map and counted
    in the totals."""
    (u_shape,) = family(["u_shape"], 1)
    results = [
        localization_run(LocalizationRun("family:u_shape-0", "antnav", 0.1, 0, i, timeout=600.0)) for i in range(2)
    ]
    row = family_row(u_shape, results, method="antnav", noise=0.1, seed=0)
    measured, expected = row["localized"]["time_median"], row["expected_time_to_localize"]["median"]
    assert math.isfinite(measured)
    assert expected == analyze_map(u_shape.boundary).as_dict()["expected_time_to_localize"]["median"]
    assert row["time_over_expected"] == pytest.approx(measured / expected, abs=1e-3)
    late = dict(row, time_over_expected=2.5)
    totals = family_totals([row, late])
    assert totals["unique"]["maps_within_2x_expected_time"] == int(row["time_over_expected"] <= 2.0)


def test_a_bed_that_looks_the_same_all_round_leaves_the_map_unique():
    """garden_edge's beds are ambiguous on their own (the analysis finds their places alike), but a robot that
    meets one leaves it and localizes on the outer boundary: the bench pools the map with the unique ones,
    whose target is success, and the pond, whose outer boundary is nearly symmetric, with the twinned."""
    rows = {n: family_row(member(n), [], method="antnav", noise=0.1, seed=0) for n in ("garden_edge-0", "curved-0")}
    assert rows["garden_edge-0"]["ambiguous"] and not rows["garden_edge-0"]["ambiguous_outer"]
    assert rows["curved-0"]["ambiguous"] and rows["curved-0"]["ambiguous_outer"]
    totals = family_totals(list(rows.values()))
    assert totals["unique"]["maps"] == 1 and totals["symmetric"]["maps"] == 1


def test_a_rectangle_is_reported_ambiguous_and_the_bench_counts_it():
    """Issue 11's target for a symmetric map is "reported ambiguous" without false confidence: the bench
    counts the runs whose localizer said that its places look the same."""
    results = [
        localization_run(LocalizationRun("family:symmetric-0", "antnav", 0.1, 0, i, timeout=400.0)) for i in range(4)
    ]
    row = summarize_localization(results, map_name="symmetric-0", method="antnav", noise=0.1, seed=0)
    assert row["ambiguous_rate"] == sum(r.ambiguous for r in results) / 4 > 0.0
    assert row["false_confident_rate"] == 0.0


def test_family_bench_skips_maps_above_max_vertices(capsys):
    args = ["bench", "family", "--kinds", "curved", "--per-kind", "2", "--max-vertices", "100", "--runs", "3"]
    assert main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [r["status"] for r in doc["maps"]] == ["skipped", "skipped"]
    assert "200 vertices > --max-vertices 100" in doc["maps"][0]["error"]
    assert doc["totals"]["not_run"] == ["curved-0", "curved-1"]
    assert main(args) == 0
    assert "skipped: 5000 vertices" in capsys.readouterr().out


def test_a_map_the_localizer_cannot_start_on_is_an_error_row_not_a_crash():
    outcome = guarded_localization_run(LocalizationRun("family:lawn-1", "antnav", 0.1, seed=0, index=0))
    assert isinstance(outcome, str) and outcome.startswith("MapError:") and "lawn" in outcome


def test_a_robot_that_meets_an_elliptic_bed_first_leaves_it_and_localizes_on_the_outer_boundary():
    # garden_edge-0's bed looks the same from either side: following it, land navigation stays ambiguous
    # for ever (before: two hypotheses whose mean lay in the bed, diverged and reseeded until the timeout).
    from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS
    from antnav.localization.localizer import Localizer

    events = []

    def record(localizer: Localizer, world: object) -> None:
        def note(kind: str, pose: object = None, detail: str = "") -> None:
            original(kind, pose, detail)
            events.append((kind, detail))

        original = localizer._event
        localizer._event = note  # type: ignore[method-assign]

    run = LocalizationRun(
        "family:garden_edge-0",
        "antnav",
        0.1,
        seed=0,
        index=0,
        sensor_offset=CLIFF_SENSOR_POSITIONS["front-right"],
        start=(7.25, 11.0, math.pi / 2),  # 1.4 m south of the bed, heading for it
        timeout=600.0,
    )
    result = localization_run(run, record)
    kinds = [k for k, _ in events]
    assert kinds[:4] == ["contact", "ambiguous", "leave", "contact"]
    assert "ring 1" in events[1][1] and "ring 0" not in events[1][1]
    first = next(d for k, d in events if k == "first_estimate")
    assert first.startswith("ring 0")
    assert result.success
