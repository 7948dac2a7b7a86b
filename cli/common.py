"""Pieces shared by the subcommands: parameter types that check input while click parses it.

Every value a command is given is checked here, during parsing, so that a bad one is a one-line usage
error (exit status 2) before the command has opened a port or commanded a robot: maps, numbers (finite;
click's FloatRange lets nan and inf through), output paths (writable before a run starts, not after it),
robot ids (one Zenoh key chunk), Zenoh config files and endpoints, localizer overrides, settings files
floor sensor specs, the Foxglove live address, the simulated world (``--world``/``--world-set``) and the
Dask cluster of the benches (``--cluster``, reached before any run).
"""

from __future__ import annotations

import contextlib
import math
import re
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from antnav.localization.boundary_map import BoundaryMap, MapError, load_map
from antnav.localization.lonlat import CRS_CHOICES

if TYPE_CHECKING:
    from distributed import Client


class ShowHelp(click.UsageError):
    """A group called without a subcommand: its help text, as a usage error (exit status 2)."""


class Group(click.Group):
    """A click group that shows its help on no arguments the same way on click 8.1 (which exits 0 and
    prints to stdout) and 8.2+ (which raises its NoArgsIsHelpError): as :class:`ShowHelp`."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if not args and self.no_args_is_help and not ctx.resilient_parsing:
            raise ShowHelp(ctx.get_help(), ctx=ctx)
        return super().parse_args(ctx, args)


#: Where the eager ``--map-crs`` leaves its value for ``--map`` (click converts eager options first).
_MAP_CRS_KEY = "antnav.map_crs"


class MapType(click.ParamType):
    """``--map``: a shipped map name (``paper-map-1``), a family member (``family:garden-3``) or a GeoJSON
    path, read as ``--map-crs`` says."""

    name = "MAP"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> BoundaryMap:
        if isinstance(value, BoundaryMap):
            return value
        crs = ctx.meta.get(_MAP_CRS_KEY, "auto") if ctx is not None else "auto"
        try:
            return load_map(value, crs=crs)
        except MapError as exc:
            self.fail(str(exc), param, ctx)


MAP = MapType()


class Number(click.FloatRange):
    """A finite number, optionally within a range (nan passes every comparison of click's FloatRange)."""

    name = "number"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> float:
        number = super().convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return number


#: A strictly positive finite number (speeds, robot-second timeouts).
POSITIVE = Number(min=0, min_open=True)
#: A probability or fraction.
FRACTION = Number(min=0.0, max=1.0)


def _writable_folder_problem(folder: Path) -> str | None:
    """Why no file can be created in ``folder`` (None: one can); tried for real, as root passes os.access."""
    try:
        with tempfile.TemporaryFile(dir=folder):
            return None
    except OSError as exc:
        return f"cannot write in the folder {str(folder)!r} ({exc.strerror or exc}); choose another path"


def output_file_problem(path: Path) -> str | None:
    """Why ``path`` cannot be written as a new or replaced regular file (None: it can)."""
    if path.is_dir():
        return f"{str(path)!r} is a folder; give a file name in it"
    if path.exists() or path.is_symlink():
        if not path.is_file():
            return f"{str(path)!r} is not a regular file (a device, pipe or dangling link); give a file path"
        try:
            with open(path, "ab"):  # append mode: opened for writing, content untouched
                pass
        except OSError as exc:
            return f"cannot write {str(path)!r} ({exc.strerror or exc}); choose another path"
        return None
    folder = path.parent
    if not folder.is_dir():
        return f"the folder {str(folder)!r} does not exist; create it first or choose another path"
    return _writable_folder_problem(folder)


class OutputFile(click.ParamType):
    """A file the command will write: checked before the command starts (not after an hour of run)."""

    name = "FILE"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Path:
        path = Path(value).expanduser()
        problem = output_file_problem(path)
        if problem is not None:
            self.fail(problem, param, ctx)
        return path


class OutputFolder(click.ParamType):
    """A folder the command will write files into, created if missing (its nearest parent must be writable)."""

    name = "DIR"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Path:
        path = Path(value).expanduser()
        existing = path
        while not existing.exists() and existing != existing.parent:
            existing = existing.parent
        if not existing.is_dir():
            self.fail(f"{str(existing)!r} is not a folder; choose another path", param, ctx)
        problem = _writable_folder_problem(existing)
        if problem is not None:
            self.fail(problem, param, ctx)
        return path


OUTPUT_FILE = OutputFile()
OUTPUT_FOLDER = OutputFolder()


#: Zenoh locators whose address is host:port.
_HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_OTHER_PROTOCOLS = ("unixsock-stream", "unixpipe", "serial", "vsock")


class ZenohEndpoint(click.ParamType):
    """A Zenoh endpoint ``<protocol>/<address>``, e.g. ``tcp/127.0.0.1:7447``."""

    name = "ENDPOINT"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> str:
        text = str(value)
        protocol, slash, address = text.partition("/")
        address = address.split("?")[0].split("#")[0]
        example = "e.g. tcp/127.0.0.1:7447"
        if not slash or protocol not in (*_HOST_PORT_PROTOCOLS, *_OTHER_PROTOCOLS) or not address:
            known = ", ".join((*_HOST_PORT_PROTOCOLS, *_OTHER_PROTOCOLS))
            self.fail(f"{text!r} is not a Zenoh endpoint <protocol>/<address> ({known}; {example})", param, ctx)
        if protocol in _HOST_PORT_PROTOCOLS:
            host, colon, port = address.rpartition(":")
            if not colon or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
                self.fail(f"{text!r}: the address of a {protocol} endpoint is HOST:PORT ({example})", param, ctx)
        return text


class Checked(click.ParamType):
    """A value checked (and maybe parsed) by ``parse``; its ValueError becomes the one-line usage error.

    ``parse`` imports what it needs when called, so that `antnav maps` does not load zenoh or python-can.
    A value that is not a string is a default already in its final form and is passed through.
    """

    def __init__(self, name: str, parse: Callable[[str], Any]) -> None:
        self.name = name
        self.parse = parse

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if not isinstance(value, str):
            return value
        try:
            return self.parse(value)
        except ValueError as exc:
            self.fail(str(exc), param, ctx)


def _robot_id(text: str) -> str:
    """One Zenoh key chunk: no '/', wildcards '*' '$', '?', '#', nor empty."""
    from antnav.transport.zenoh_bus import BusError, validate_robot_id

    try:
        return validate_robot_id(text)
    except BusError as exc:
        raise ValueError(str(exc)) from None


def _zenoh_config_file(text: str) -> Path:
    """A Zenoh config file, parsed now (a bad one must not wait for the robot)."""
    from antnav.transport.zenoh_bus import BusError, make_config

    path = Path(text).expanduser()
    try:
        make_config(path)
    except BusError as exc:  # zenoh's messages name the Rust source file of the check: not for users
        raise ValueError(re.sub(r" at \S+\.rs:\d+\.?", "", str(exc))) from None
    return path


def _override(text: str) -> str:
    """One localizer parameter ``KEY=VALUE``, checked against the configuration's keys and ranges."""
    from antnav.localization.config import LocalizerConfig, apply_overrides

    apply_overrides(LocalizerConfig(), [text])  # ConfigError is a ValueError
    return text


def _settings_file(text: str) -> Any:
    """A run settings file (TOML), read and checked now: a RunSettings."""
    from antnav.hil.runtime import load_settings

    return load_settings(Path(text).expanduser())  # SettingsError is a ValueError


def _floor_sensor(text: str) -> Any:
    """A floor sensor spec, parsed (not opened: a CAN bus stays closed until the run)."""
    from antnav.driver.floor_signal import parse_floor_spec

    return parse_floor_spec(text)


def _faults(text: str) -> str:
    """A mock fault spec (see firmware_mock.faults), checked now and kept as written (for the log)."""
    from antnav.firmware_mock.faults import parse_faults

    parse_faults(text)  # FaultSpecError is a ValueError
    return text


def _foxglove_address(text: str) -> tuple[str, int]:
    """``--foxglove HOST:PORT``: where to serve Foxglove live, as (host, port)."""
    from antnav.transport.foxglove_live import parse_address

    return parse_address(text)


ROBOT_ID = Checked("ID", _robot_id)
ZENOH_CONFIG_FILE = Checked("FILE", _zenoh_config_file)
OVERRIDE = Checked("KEY=VALUE", _override)


def _settings_output(text: str) -> Path:
    """Where a command writes a settings section (`run --save-calibration`, `tune --output`): a new file, or
    a settings file whose other sections are kept."""
    from antnav.hil.runtime import load_settings

    path = Path(text).expanduser()
    problem = output_file_problem(path)
    if problem is not None:
        raise ValueError(problem)
    if path.exists():
        load_settings(path)  # its other sections are kept: it must be a settings file already
    return path


def _cluster_address(text: str) -> str:
    from antnav.evaluation.cluster import check_address

    return check_address(text)  # ClusterError is a ValueError


SETTINGS_FILE = Checked("FILE", _settings_file)
SETTINGS_OUTPUT = Checked("FILE", _settings_output)
FLOOR_SENSOR = Checked("SPEC", _floor_sensor)
FAULTS = Checked("SPEC", _faults)
FOXGLOVE_ADDRESS = Checked("HOST:PORT", _foxglove_address)
CLUSTER_ADDRESS = Checked("tcp://HOST:PORT", _cluster_address)


def _remember_map_crs(ctx: click.Context, param: click.Parameter, value: str) -> str:
    ctx.meta[_MAP_CRS_KEY] = value
    return value


def map_option(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``--map`` and the ``--map-crs`` it is read with."""
    fn = click.option(
        "--map",
        "boundary",
        type=MAP,
        default="paper-map-1",
        show_default=True,
        help="Shipped map name (see `antnav maps`), family:KIND-SEED (see `antnav maps --family`) or path to a "
        "GeoJSON polygon in metres (see --map-crs).",
    )(fn)
    return click.option(
        "--map-crs",
        type=click.Choice(CRS_CHOICES),
        default="auto",
        show_default=True,
        is_eager=True,
        expose_value=False,
        callback=_remember_map_crs,
        help="How to read the map's coordinates: auto (metres, or WGS84 degrees when the file's crs or "
        "units say so), wgs84 (longitude/latitude degrees, projected to metres about the field's centre), "
        "metres.",
    )(fn)


#: Seeds of numpy's generators: non-negative integers.
SEED = click.IntRange(min=0)
seed_option = click.option("--seed", type=SEED, default=0, show_default=True, help="Random seed.")
json_option = click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout.")
zenoh_config_option = click.option(
    "--zenoh-config",
    type=ZENOH_CONFIG_FILE,
    default=None,
    help="A standard Zenoh config file (router/client mode, TLS, access control) instead of the loopback peer default.",
)
overrides_option = click.option(
    "--set",
    "overrides",
    type=OVERRIDE,
    multiple=True,
    metavar="KEY=VALUE",
    help="Localizer parameter override (dotted key), e.g. --set particle_filter.n_particles=500.",
)


def robot_id_option(default: str | None, help: str = "Zenoh keys live under antnav/<robot-id>/.") -> Any:
    """``--robot-id`` of a command that publishes on (or listens to) Zenoh under ``antnav/<robot-id>/``."""
    return click.option("--robot-id", type=ROBOT_ID, default=default, show_default=default is not None, help=help)


def _family_kinds(ctx: click.Context, param: click.Parameter, value: str | None) -> list[str]:
    from antnav.localization.maps.family import kinds_from_text

    try:
        return kinds_from_text(value)
    except MapError as exc:
        raise click.BadParameter(str(exc), ctx, param) from None


#: ``--kinds``: family kinds (antnav.localization.maps.family), comma-separated; all when not given.
family_kinds_option = click.option(
    "--kinds",
    default=None,
    metavar="LIST",
    callback=_family_kinds,
    help="Family kinds, comma-separated (see `antnav maps --family`) [all].",
)
foxglove_option = click.option(
    "--foxglove",
    "foxglove_address",
    type=FOXGLOVE_ADDRESS,
    default=None,
    help="Serve the run live to the Foxglove app at ws://HOST:PORT; usually 127.0.0.1:8765 (loopback: nothing "
    "leaves the laptop; another host's address serves that network). Port 0 picks a free one.",
)


overwrite_option = click.option("--overwrite", is_flag=True, help="Replace the --record file if it exists.")


def refuse_existing_record(path: Path | None, overwrite: bool) -> None:
    """``--record`` never silently replaces a log: checked before any port is opened."""
    from antnav.hil.recorder import existing_log_message

    if path is not None and path.exists() and not overwrite:
        raise click.BadParameter(existing_log_message(path), param_hint="--record")


def settings_options(
    kind: str,
    choices: tuple[str, ...],
    default: str,
    resolve: Callable[[str, tuple[str, ...]], Any],
    name_help: str,
    set_help: str,
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--KIND NAME`` and ``--KIND-set KEY=VALUE``: the command gets ``KIND``, ``resolve(name, assignments)``.

    ``--KIND`` is eager and leaves its name in ``ctx.meta`` for ``--KIND-set`` (like ``--map-crs`` for
    ``--map``), so a bad setting is a usage error while click parses, naming the option.
    """
    from antnav.firmware_mock.settings import SettingError

    key = f"antnav.{kind}"

    def remember(ctx: click.Context, param: click.Parameter, value: str) -> str:
        ctx.meta[key] = value
        return value

    def settings(ctx: click.Context, param: click.Parameter, value: tuple[str, ...]) -> Any:
        try:
            return resolve(ctx.meta.get(key, default), value)
        except SettingError as exc:
            raise click.BadParameter(str(exc), ctx, param) from None

    def decorate(fn: Callable[..., Any]) -> Callable[..., Any]:
        fn = click.option(f"--{kind}-set", kind, multiple=True, metavar="KEY=VALUE", callback=settings, help=set_help)(
            fn
        )
        return click.option(
            f"--{kind}",
            f"{kind}_name",
            type=click.Choice(choices),
            default=default,
            show_default=True,
            is_eager=True,
            expose_value=False,
            callback=remember,
            help=name_help,
        )(fn)

    return decorate


def _world_options() -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    from antnav.firmware_mock.profiles import DEFAULT_PROFILE, PROFILE_NAMES, profile_help, world_profile

    return settings_options(
        "world",
        PROFILE_NAMES,
        DEFAULT_PROFILE,
        world_profile,
        name_help="The simulated world: paper (the paper's model, exact map, coin-flip noise) or create2 (a real "
        "Create 2 on a real lawn: wheel errors, slip, sensor mounting and survey errors, bursty floor).",
        set_help="A setting of the create2 world (repeatable); an ..._error is a bound drawn within per run, its "
        "twin fixes the value. " + profile_help("create2"),
    )


#: ``--world NAME --world-set KEY=VALUE``: the command gets ``world``, a resolved WorldProfile.
world_options = _world_options()


def drawn_text(drawn: dict[str, float]) -> str:
    """The world's values drawn for this robot, for a status line ("" for the paper world)."""
    return "".join(f", {key} {value:.4g}" for key, value in drawn.items())


# -- the robot's serial link: rate, BRC line, speed cap ------------------------------------------------------
def _baud(ctx: click.Context, param: click.Parameter, value: str) -> int:
    return int(value)


baud_option = click.option(
    "--baud",
    type=click.Choice(["115200", "19200"]),
    default="115200",
    show_default=True,
    callback=_baud,
    help="The rate the robot talks at now: 115200, or 19200 after Clean was held 10 s at power-off. At 19200 "
    "antnav switches the robot to 115200 with the Baud command (the sensor stream needs it) until its next "
    "power cycle.",
)


def _brc(ctx: click.Context, param: click.Parameter, value: str) -> str | None:
    return None if value == "none" else value


brc_option = click.option(
    "--brc",
    type=click.Choice(["rts", "dtr", "none"]),
    default="none",
    show_default=True,
    callback=_brc,
    help="The cable's control line wired to the robot's BRC pin: antnav pulses it to wake a sleeping robot "
    "and, in Passive, once a minute to keep it awake. FTDI cables made for the Create 2 use rts; iRobot's own "
    "cable reportedly wires none (docs/first-day.md).",
)


def check_brc(port: str, brc: str | None) -> None:
    """A BRC line on a port that cannot carry one (a pty, socket://) is a usage error before it is opened."""
    from antnav.driver.brc import brc_problem

    problem = brc_problem(port, brc)
    if problem is not None:
        raise click.BadParameter(problem, param_hint="--brc")


def max_speed_option(default: float | None, what: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--max-speed``: m/s, up to the Create 2's wheel limit of 0.5 m/s."""
    return click.option(
        "--max-speed",
        type=Number(min=0.0, min_open=True, max=0.5),
        default=default,
        show_default=default is not None,
        help=f"{what} (m/s, at most the wheels' 0.5).",
    )


def _robot_timeout(text: str) -> float | None:
    """Robot seconds (finite, more than 0), or ``none`` for no limit."""
    if text.strip().lower() == "none":
        return None
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{text!r} is not a number of robot seconds or 'none'") from None
    if not math.isfinite(value):
        raise ValueError(f"{text!r} is not a finite number")
    if value <= 0.0:
        raise ValueError(f"{text!r}: give more than 0 robot seconds, or 'none' for no limit")
    return value


#: ``--timeout SECONDS|none``.
ROBOT_TIMEOUT = Checked("SECONDS|none", _robot_timeout)


# -- simulated runs: the sensor, the cluster, progress and JSON ----------------------------------------------
def _marking(text: str) -> Any:
    from antnav.localization.marking import parse_marking

    return parse_marking(text)


#: ``--boundary region|line:WIDTH``: how the field's boundary is marked (localization.marking).
MARKING = Checked("region|line:WIDTH", _marking)


def boundary_option(default: str | None = "region") -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--boundary``: a change of floor (``region``) or a tape WIDTH metres wide (``line:0.05``); the command
    gets ``boundary_marking``, a BoundaryMarking (None when ``default`` is None and the option not given)."""
    return click.option(
        "--boundary",
        "boundary_marking",
        type=MARKING,
        default=default,
        show_default=default is not None,
        help="How the boundary is marked: region (floor changes at the map's rings) or line:WIDTH (tape of "
        "WIDTH metres centred on them, e.g. line:0.05): the world renders it, the wall follower follows the "
        "tape's inner edge, the filter reads 'tape' within WIDTH/2 of a ring.",
    )


def check_world_marking(world: Any, marking: Any) -> None:
    """The world can show the marking (a create2 tape must differ from the floor); a usage error if not."""
    from antnav.firmware_mock.profiles import check_marking
    from antnav.firmware_mock.settings import SettingError

    try:
        check_marking(world, marking)
    except SettingError as exc:
        raise click.UsageError(str(exc)) from None


def marking_overrides(marking: Any) -> list[str]:
    """The localizer overrides that tell it the marking (a tape's width; none for a region)."""
    return [f"tape_width={marking.width!r}"] if marking is not None and marking.tape else []


def sensor_position_option(help: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--sensor``: where a simulated robot's binary sensor sits, a Create 2 cliff sensor (by default
    `antnav run`'s) or the paper's; the command gets the name (see :func:`sensor_offset`)."""
    from antnav.driver.floor_signal import DEFAULT_CLIFF_SENSOR
    from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS

    return click.option(
        "--sensor",
        type=click.Choice(["paper", *CLIFF_SENSOR_POSITIONS]),
        default=DEFAULT_CLIFF_SENSOR,
        show_default=True,
        help=help,
    )


def sensor_offset(name: str) -> tuple[float, float]:
    """The base_link position (m) of the ``--sensor`` called ``name``."""
    from antnav.driver.robot_model import CLIFF_SENSOR_POSITIONS
    from antnav.firmware_mock.sim_robot import PAPER_SENSOR_OFFSET

    return PAPER_SENSOR_OFFSET if name == "paper" else CLIFF_SENSOR_POSITIONS[name]


cluster_option = click.option(
    "--cluster",
    type=CLUSTER_ADDRESS,
    default=None,
    help="Run on the Dask cluster whose scheduler listens there (what `dask scheduler` prints; see the README) "
    "[this machine's processes].",
)


@contextlib.contextmanager
def cluster_client(address: str | None) -> Iterator[Client | None]:
    """The Dask client of ``--cluster`` (None without it), reached before any run: a scheduler that does not
    answer, has no workers or runs other versions is a usage error (exit 2)."""
    if address is None:
        yield None
        return
    from antnav.evaluation.cluster import ClusterError, connect

    try:
        client = connect(address)
    except ClusterError as exc:
        raise click.BadParameter(str(exc), param_hint="--cluster") from None
    with client:
        yield client


def progress_bar(total: int, what: str, unit: str = "run") -> Any:
    """A tqdm bar on stderr, so that --json output on stdout stays clean; off when stderr is not a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, desc=what, unit=unit, file=sys.stderr, disable=None, dynamic_ncols=True)


def json_safe(obj: Any) -> Any:
    """NaN and inf are not JSON: they become null (in nested dicts and lists too)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [json_safe(v) for v in obj]
    return None if isinstance(obj, float) and not math.isfinite(obj) else obj


def robot_port_problem(port: str) -> str | None:
    """Why ``port`` names no serial port the driver could open (None: it may): a device path that does not
    exist. URLs (socket://, rfc2217://) are tried when opened."""
    from antnav.driver.errors import port_not_found

    if "://" in port or Path(port).exists():
        return None
    return str(port_not_found(port))


def _robot_port(port: str) -> str:
    if (problem := robot_port_problem(port)) is not None:
        raise ValueError(problem)
    return port


#: ``--port`` of a command that opens a real robot: a device path that exists, or a pyserial URL.
ROBOT_PORT = Checked("PORT", _robot_port)
