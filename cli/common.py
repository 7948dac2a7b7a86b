"""Pieces shared by the subcommands: parameter types that turn bad input into one-line errors."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from antnav.localization.boundary_map import BoundaryMap, MapError, load_map


class MapType(click.ParamType):
    """``--map``: a shipped map name (``paper-map-1``) or a path to a GeoJSON file."""

    name = "MAP"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> BoundaryMap:
        if isinstance(value, BoundaryMap):
            return value
        try:
            return load_map(value)
        except MapError as exc:
            self.fail(str(exc), param, ctx)


MAP = MapType()
#: A strictly positive number (speeds, robot-second timeouts).
POSITIVE = click.FloatRange(min=0, min_open=True)

map_option = click.option(
    "--map",
    "boundary",
    type=MAP,
    default="paper-map-1",
    show_default=True,
    help="Shipped map name (see `antnav maps`) or path to a GeoJSON polygon in metres.",
)
seed_option = click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
json_option = click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout.")
zenoh_config_option = click.option(
    "--zenoh-config",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="A standard Zenoh config file (router/client mode, TLS, access control) instead of the loopback peer default.",
)


def robot_id_option(default: str) -> Any:
    """``--robot-id`` of a command that publishes on Zenoh under ``antnav/<robot-id>/``."""
    return click.option(
        "--robot-id", default=default, show_default=True, help="Zenoh keys live under antnav/<robot-id>/."
    )


overwrite_option = click.option("--overwrite", is_flag=True, help="Replace the --record file if it exists.")


def refuse_existing_record(path: Path | None, overwrite: bool) -> None:
    """``--record`` never silently replaces a log: checked before any port is opened."""
    from antnav.hil.recorder import existing_log_message

    if path is not None and path.exists() and not overwrite:
        raise click.BadParameter(existing_log_message(path), param_hint="--record")
