"""Pieces shared by the subcommands: parameter types that turn bad input into one-line errors."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from antnav.localization.boundary_map import BoundaryMap, MapError, load_map


class MapType(click.ParamType):
    """``--map``: a shipped map name (``paper-map-1``), a family member (``family:garden-3``) or a GeoJSON path."""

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
    help="Shipped map name (see `antnav maps`), family:KIND-SEED (see `antnav maps --family`) or path to a "
    "GeoJSON polygon in metres.",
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


def _family_kinds(ctx: click.Context, param: click.Parameter, value: str | None) -> list[str]:
    from antnav.evaluation.map_family import kinds_from_text

    try:
        return kinds_from_text(value)
    except MapError as exc:
        raise click.BadParameter(str(exc), ctx, param) from None


#: ``--kinds``: family kinds (antnav.evaluation.map_family), comma-separated; all when not given.
family_kinds_option = click.option(
    "--kinds",
    default=None,
    metavar="LIST",
    callback=_family_kinds,
    help="Family kinds, comma-separated (see `antnav maps --family`) [all].",
)
