"""Entry point of the ``antnav`` console script.

Every failure a user can cause or meet (unknown map, missing file, bad option, robot not answering)
ends in one line on stderr and a non-zero exit status, never a traceback: usage and input errors exit 2.
"""

from __future__ import annotations

import importlib
import sys

import click

from antnav.cli.common import Group, ShowHelp
from antnav.driver.interface import RobotError
from antnav.localization.boundary_map import MapError

#: Subcommands and the modules that define them (one module per family).
SUBCOMMANDS: dict[str, str] = {
    "demo": "antnav.cli.demo",
    "run": "antnav.cli.run",
    "mock": "antnav.cli.mock",
    "replay": "antnav.cli.replay",
    "bench": "antnav.cli.bench",
    "tune": "antnav.cli.tune",
    "view": "antnav.cli.view",
    "calibrate": "antnav.cli.calibrate",
    "maps": "antnav.cli.maps",
    "map": "antnav.cli.map",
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
