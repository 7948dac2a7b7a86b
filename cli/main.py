"""Entry point of the ``antnav`` console script.

Every failure a user can cause or meet (unknown map, missing file, bad option, robot not answering)
ends in one line on stderr and a non-zero exit status, never a traceback: usage and input errors exit 2.
"""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import click
from click.core import ParameterSource

from antnav.cli.common import Group, ShowHelp, family_kinds_option
from antnav.driver.interface import RobotError
from antnav.localization.boundary_map import MapError, shipped_maps

#: Subcommands and the modules that define them (one module per family).
SUBCOMMANDS: dict[str, str] = {
    "demo": "antnav.cli.demo",
    "run": "antnav.cli.run",
    "mock": "antnav.cli.mock",
    "replay": "antnav.cli.replay",
    "bench": "antnav.cli.bench",
    "view": "antnav.cli.view",
    "calibrate": "antnav.cli.calibrate",
    "status": "antnav.cli.status",
    "drive": "antnav.cli.drive",
}


class AntnavGroup(Group):
    """Loads subcommand modules on demand, so `antnav maps` does not import matplotlib or zenoh."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted([*super().list_commands(ctx), *SUBCOMMANDS])

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in SUBCOMMANDS:
            module = importlib.import_module(SUBCOMMANDS[cmd_name])
            return module.command
        return super().get_command(ctx, cmd_name)


@click.group(cls=AntnavGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="antnav")
def cli() -> None:
    """antnav: find where a robot with one binary floor sensor is, on a known boundary map."""


@cli.command("maps")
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
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list of the maps and their facts.")
def maps_command(list_family: bool, kinds: list[str], per_kind: int, export_dir: Path | None, as_json: bool) -> None:
    """List the maps that ship with antnav (use them with --map NAME), or the generated map family.

    --kinds or --per-kind alone list the family too; --export alone writes it without listing it.
    """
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


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; turn every expected failure into one line on stderr and an exit status."""
    prog = "antnav"
    try:
        rv = cli.main(args=argv, prog_name=prog, standalone_mode=False)
    except ShowHelp as exc:
        click.echo(exc.message, err=True)
        return 2
    except click.UsageError as exc:
        cmd = exc.ctx.command_path if exc.ctx else prog
        click.echo(f"{cmd}: error: {exc.format_message()}", err=True)
        return 2
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.exceptions.Abort:
        click.echo(f"{prog}: interrupted", err=True)
        return 130
    except click.ClickException as exc:
        click.echo(f"{prog}: error: {exc.format_message()}", err=True)
        return exc.exit_code
    except MapError as exc:
        click.echo(f"{prog}: error: {exc}", err=True)
        return 2
    except RobotError as exc:
        click.echo(f"{prog}: error: {exc}", err=True)
        return 1
    except KeyboardInterrupt:
        click.echo(f"{prog}: interrupted", err=True)
        return 130
    return rv if isinstance(rv, int) else 0


if __name__ == "__main__":
    sys.exit(main())
