"""What a run is made of, shared by `run`, `demo` and `replay`: the settings file, the localizer, the metadata.

Replay must rebuild exactly the localizer a run used, so the recipe lives in one place: the method, the
dotted overrides, the seed (a fresh ``numpy.random.default_rng(seed)``), the sensor offset and the map's
GeoJSON go into the log's metadata, and :func:`localizer_from_run_info` turns them back into a localizer.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np

from antnav.driver.floor_signal import DEFAULT_CLIFF_SENSOR
from antnav.inputs import InputFileError, read_text_file
from antnav.localization.boundary_map import BoundaryMap, MapError, map_from_geojson
from antnav.localization.marking import REGION, BoundaryMarking, MarkingError, parse_marking

DEFAULT_FLOOR_SPEC = f"cliff:{DEFAULT_CLIFF_SENSOR}"
DEFAULT_METHOD = "antnav"


class SettingsError(ValueError):
    """A settings file or override that cannot be used; one line naming the problem and the fix."""


@dataclass(frozen=True)
class RunSettings:
    """The ``--config`` TOML file: ``[floor] spec = "cliff:right:threshold=..."``, ``[floor] boundary =
    "line:0.05"`` (a field marked by tape, localization.marking) and ``[localizer]`` overrides."""

    floor_spec: str | None = None
    method: str | None = None
    overrides: tuple[str, ...] = ()
    marking: BoundaryMarking = REGION


def _flatten(table: dict[str, Any], prefix: str = "") -> list[str]:
    """``{"pf": {"n": 500}}`` -> ``["pf.n=500"]`` (values in the override syntax of localization.config)."""
    out: list[str] = []
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            out.extend(_flatten(value, dotted + "."))
        elif isinstance(value, bool):
            out.append(f"{dotted}={'true' if value else 'false'}")
        elif isinstance(value, list | tuple):
            out.append(f"{dotted}={','.join(str(v) for v in value)}")
        else:
            out.append(f"{dotted}={value}")
    return out


#: Largest settings file read (bytes): `antnav calibrate` writes a few hundred.
MAX_SETTINGS_BYTES = 2**20


def load_settings(path: str | Path | None) -> RunSettings:
    """Read and check a run settings file (as written by `antnav calibrate`); None gives the defaults.

    Everything in it is checked here, before a command opens a port: the floor sensor spec is parsed, the
    method and the ``[localizer]`` overrides are applied to a default configuration. A SettingsError
    names the file and the problem.
    """
    from antnav.driver.floor_signal import parse_floor_spec
    from antnav.localization.config import ConfigError, LocalizerConfig, Method, apply_overrides

    if path is None:
        return RunSettings()
    where = f"config file {str(path)!r}"
    try:
        text = read_text_file(path, MAX_SETTINGS_BYTES, "config file", "the TOML file `antnav calibrate` wrote")
        doc = tomllib.loads(text)
    except InputFileError as exc:
        raise SettingsError(str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(f"{where} is not valid TOML: {exc}") from None
    except RecursionError:
        raise SettingsError(f"{where} nests its tables too deeply to be a settings file") from None
    unknown = sorted(set(doc) - {"floor", "localizer", "odometry"})
    if unknown:
        raise SettingsError(f"{where}: unknown section(s) {unknown}; known: [floor], [localizer], [odometry]")
    odometry = doc.get("odometry", {})
    if not isinstance(odometry, dict):
        raise SettingsError(f"{where}: [odometry] must be a table (as `antnav run --save-calibration` writes it)")
    floor = doc.get("floor", {})
    localizer = dict(doc.get("localizer", {})) if isinstance(doc.get("localizer", {}), dict) else None
    if not isinstance(floor, dict) or localizer is None:
        raise SettingsError(f"{where}: [floor] and [localizer] must be tables")
    spec = floor.get("spec")
    if spec is not None and not isinstance(spec, str):
        raise SettingsError(f'{where}: [floor] spec must be a string like "cliff:right"')
    if spec is not None:
        try:
            parse_floor_spec(spec)
        except ValueError as exc:
            raise SettingsError(f"{where}: [floor] spec: {exc}") from None
    boundary = floor.get("boundary", "region")
    if not isinstance(boundary, str):
        raise SettingsError(f'{where}: [floor] boundary must be a string like "region" or "line:0.05"')
    try:
        marking = parse_marking(boundary)
    except MarkingError as exc:
        raise SettingsError(f"{where}: [floor] boundary: {exc}") from None
    method = localizer.pop("method", None)
    if method is not None and method not in [m.value for m in Method]:
        choices = ", ".join(m.value for m in Method)
        raise SettingsError(f"{where}: [localizer] method {method!r} is unknown; choose one of {choices}")
    # [odometry] (a saved calibration) is where the robot starts; [localizer] may still override it.
    overrides = tuple(_flatten({"odometry": odometry})) + tuple(_flatten(localizer))
    try:
        apply_overrides(LocalizerConfig(), overrides)
    except ConfigError as exc:
        raise SettingsError(f"{where}: [odometry] or [localizer] {exc}") from None
    return RunSettings(floor_spec=spec, method=method, overrides=overrides, marking=marking)


def save_calibration(path: Path, calibration: dict[str, Any], note: str) -> None:
    """Write the learned odometry calibration as the ``[odometry]`` section of a settings file; the next
    `antnav run --config` starts from these values."""
    table = {
        "wheel_base_scale": round(float(calibration["wheel_base_scale"]), 5),
        "wheel_ratio": round(float(calibration["wheel_ratio"]), 5),
    }
    write_settings_section(path, "odometry", table, note)


def write_settings_section(path: Path, section: str, table: dict[str, Any], note: str) -> None:
    """Write ``table`` as the ``[section]`` of a settings file, with ``note`` as its first comment.

    An existing settings file keeps its other sections (``[floor]`` from `antnav calibrate`, ``[odometry]``
    from `run --save-calibration`, ``[localizer]`` from `antnav tune`); ``[section]`` is replaced.
    """
    import tomli_w

    doc: dict[str, Any] = {}
    if path.exists():
        doc = tomllib.loads(read_text_file(path, MAX_SETTINGS_BYTES, "config file", "a TOML settings file"))
    doc[section] = table
    text = f"# {note}\n" + tomli_w.dumps(doc)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)  # a crash leaves the old file or the new one, never half of one


def package_version() -> str:
    try:
        return importlib_metadata.version("antnav")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def build_localizer(
    boundary: BoundaryMap,
    method: str,
    overrides: tuple[str, ...] | list[str],
    seed: int,
    sensor_offset: tuple[float, float],
) -> tuple[Any, dict[str, Any]]:
    """The localizer for a run and its resolved parameters (JSON-able, for the log).

    The method's defaults include the per-map table of ``boundary.name`` when it has one.
    """
    from antnav.localization.config import make_config

    try:
        config = make_config(method, list(overrides), map_name=boundary.name)
    except ValueError as exc:  # ConfigError: unknown method or key, unparsable value
        raise SettingsError(_one_line(exc)) from None
    return _localizer(boundary, config, seed, sensor_offset)


def _localizer(boundary: BoundaryMap, config: Any, seed: int, sensor_offset: Any) -> tuple[Any, dict[str, Any]]:
    from antnav.localization.config import config_to_dict
    from antnav.localization.localizer import Localizer

    offset = (float(sensor_offset[0]), float(sensor_offset[1]))
    localizer = Localizer(boundary, config, np.random.default_rng(int(seed)), sensor_offset=offset)
    return localizer, config_to_dict(config)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def run_info(
    boundary: BoundaryMap,
    *,
    method: str,
    overrides: tuple[str, ...] | list[str],
    params: dict[str, Any],
    seed: int,
    sensor_offset: tuple[float, float],
    **extra: Any,
) -> dict[str, Any]:
    """The metadata recorded with a run: enough to rebuild its localizer bit for bit."""
    return {
        "package_version": package_version(),
        "map_name": boundary.name,
        "map_geojson": boundary.to_geojson(),
        "method": method,
        "overrides": list(overrides),
        "params": params,
        "seed": int(seed),
        "sensor_offset": [float(v) for v in sensor_offset],
        **extra,
    }


@dataclass(frozen=True)
class RunRecipe:
    """What rebuilds a recorded run's localizer: the map, the resolved configuration, the seed, the offset."""

    boundary: BoundaryMap
    config: Any  # LocalizerConfig
    seed: int
    sensor_offset: tuple[float, float]
    #: Recorded parameters this version does not have (the log came from another version), left out.
    ignored_params: tuple[str, ...] = ()


def recipe_from_run_info(info: Any, extra_overrides: tuple[str, ...] | list[str] = ()) -> RunRecipe:
    """Check a log's metadata and turn it into a :class:`RunRecipe` (cheap: no localizer is built).

    A missing or damaged field is a SettingsError naming it, so a damaged log is refused before a replay
    starts publishing or plotting.
    """
    from antnav.localization.config import apply_overrides, config_from_dict, drop_keys, unknown_keys

    if not isinstance(info, dict):
        raise SettingsError("the log's metadata is not a JSON object: it was not written by `antnav run`")
    missing = [key for key in ("map_geojson", "params", "seed", "sensor_offset") if key not in info]
    if missing:
        raise SettingsError(f"the log's metadata lacks {missing[0]!r}: it was not written by `antnav run`")
    try:
        boundary = map_from_geojson(info["map_geojson"], name=str(info.get("map_name", "map")))
    except MapError as exc:
        raise SettingsError(f"the log's map is damaged: {exc}") from None
    seed, offset = info["seed"], info["sensor_offset"]
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise SettingsError(f"the log's seed {seed!r} is damaged: expected a non-negative integer")
    if not (
        isinstance(offset, list)
        and len(offset) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in offset)
    ):
        raise SettingsError(f"the log's sensor_offset {offset!r} is damaged: expected two finite numbers")
    if not isinstance(info["params"], dict):
        raise SettingsError("the log's params are damaged: expected a JSON object of localizer parameters")
    params = info["params"]
    ignored: list[str] = []
    if info.get("package_version") != package_version():
        # Another version recorded it: its parameters that this version no longer has are left out (the
        # replay then shows what this version makes of the recorded inputs, and says it is not identical).
        ignored = unknown_keys(params)
        params = drop_keys(params, ignored)
    try:
        config = apply_overrides(config_from_dict(params), list(extra_overrides))
    except ValueError as exc:
        raise SettingsError(f"the log's params do not rebuild a localizer: {_one_line(exc)}") from None
    return RunRecipe(boundary, config, seed, (float(offset[0]), float(offset[1])), tuple(ignored))


def localizer_from_run_info(
    info: dict[str, Any], extra_overrides: tuple[str, ...] | list[str] = ()
) -> tuple[Any, BoundaryMap, dict[str, Any]]:
    """Rebuild a recorded run's localizer from its resolved parameters (optionally with more overrides).

    The recorded parameter values are used, not the method's current defaults, so a log replays the same
    even after a new version retuned a preset. Returns the localizer, the map and the parameters used.
    """
    recipe = recipe_from_run_info(info, extra_overrides)
    localizer, used = _localizer(recipe.boundary, recipe.config, recipe.seed, recipe.sensor_offset)
    return localizer, recipe.boundary, used
