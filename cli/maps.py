"""`antnav maps`: the shipped maps, the generated family, and what a map promises before driving it."""

from __future__ import annotations

import json
from pathlib import Path

import click
from click.core import ParameterSource

from antnav.cli.common import MAP, family_kinds_option
from antnav.localization.boundary_map import BoundaryMap, shipped_maps


@click.command("maps")
@click.option(
    "--family",
    "list_family",
    is_flag=True,
    help="List the generated map family instead (use a member with --map family:NAME).",
)
@family_kinds_option
@click.option(
    "--per-kind",
    type=click.IntRange(min=1),
    default=3,
    show_default=True,
    help="Family members (seeds 0..N-1) per kind.",
)
@click.option(
    "--export",
    "export_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Write the family members as GeoJSON files NAME.geojson into this directory.",
)
@click.option(
    "--analyze",
    "analyze",
    type=MAP,
    default=None,
    metavar="MAP",
    help="Analyze a map before driving it: circumference, vertices, symmetry (ambiguous places), the information "
    "floor (boundary needed before a place is unique) and the expected time to localize.",
)
@click.option("--json", "as_json", is_flag=True, help="Print JSON (a list of maps, or the analysis).")
def command(
    list_family: bool,
    kinds: list[str],
    per_kind: int,
    export_dir: Path | None,
    analyze: BoundaryMap | None,
    as_json: bool,
) -> None:
    """List the maps that ship with antnav (use them with --map NAME), or the generated map family, or
    analyze one map.

    --kinds or --per-kind alone list the family too; --export alone writes it without listing it.
    """
    if analyze is not None:
        _print_analysis(analyze, as_json)
        return
    ctx = click.get_current_context()
    asked = {ctx.get_parameter_source(name) for name in ("kinds", "per_kind")} - {ParameterSource.DEFAULT}
    if not (list_family or export_dir or asked):
        if as_json:
            click.echo(json.dumps([{"name": k, "description": v} for k, v in shipped_maps().items()]))
            return
        for name, description in shipped_maps().items():
            click.echo(f"{name}\t{description}")
        return
    from antnav.localization.maps.family import family

    members = family(kinds, per_kind)
    if export_dir is not None:
        export_dir.mkdir(parents=True, exist_ok=True)
        for m in members:
            path = export_dir / f"{m.name}.geojson"
            path.write_text(json.dumps(m.geojson(), indent=1))
            click.echo(f"wrote {path}", err=True)
        if not list_family:
            return
    if as_json:
        click.echo(json.dumps([m.metadata() for m in members]))
        return
    for m in members:
        click.echo(f"{m.name}\t{m.summary()}")


def _print_analysis(boundary: BoundaryMap, as_json: bool) -> None:
    from antnav.localization.map_analysis import analyze_map

    report = analyze_map(boundary).as_dict()
    if as_json:
        click.echo(json.dumps(report))
        return
    floor, expected = report["information_floor"], report["expected_time_to_localize"]
    click.echo(
        f"map {report['map']}: circumference {report['circumference']:.1f} m, {report['vertices']} vertices, "
        f"{report['holes']} holes"
    )
    if report["ambiguous"]:
        click.echo(f"ambiguous: {len(report['ambiguous_places'])} pairs of places look the same (symmetric map)")
    if floor["median"] is not None:
        # p95 is None (never) when more than 5 % of the places are ambiguous, e.g. around a symmetric bed.
        p95 = "never" if floor["p95"] is None else f"{floor['p95']:.1f} m"
        p95_time = "never" if expected["p95"] is None else f"{expected['p95']:.0f} s"
        click.echo(
            f"information floor: median {floor['median']:.1f} m, p95 {p95} of boundary before a place "
            f"is unique; expected time to localize about {expected['median']:.0f} s (p95 {p95_time})"
        )
    for warning in report["warnings"]:
        click.echo(f"warning: {warning}", err=True)
