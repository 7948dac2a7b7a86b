"""Pieces shared by the subcommands: parameter types that turn bad input into one-line errors."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from antnav.firmware_mock.profiles import DEFAULT_PROFILE, PROFILE_NAMES, WorldProfile, profile_help, world_profile
from antnav.firmware_mock.settings import SettingError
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


def world_options(function: Any) -> Any:
    """``--world NAME`` and ``--world-set KEY=VALUE`` (resolve them with :func:`resolve_world`)."""
    function = click.option(
        "--world-set",
        "world_set",
        multiple=True,
        metavar="KEY=VALUE",
        help="A setting of the create2 world (repeatable); an ..._error is a bound drawn within per run, its "
        "twin fixes the value. " + profile_help("create2"),
    )(function)
    return click.option(
        "--world",
        "world_name",
        type=click.Choice(PROFILE_NAMES),
        default=DEFAULT_PROFILE,
        show_default=True,
        help="The simulated world: paper (the paper's model, exact map, coin-flip noise) or create2 (a real "
        "Create 2 on a real lawn: wheel errors, slip, sensor mounting and survey errors, bursty floor).",
    )(function)


def resolve_world(name: str, assignments: tuple[str, ...]) -> WorldProfile:
    """The profile of ``--world``/``--world-set``; a bad setting is a usage error (one line, exit 2)."""
    try:
        return world_profile(name, assignments)
    except SettingError as exc:
        raise click.BadParameter(str(exc), param_hint="--world-set") from None


def drawn_text(drawn: dict[str, float]) -> str:
    """The world's values drawn for this robot, for a status line ("" for the paper world)."""
    return "".join(f", {key} {value:.4g}" for key, value in drawn.items())
