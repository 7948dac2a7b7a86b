"""What a run is made of, shared by `run`, `demo` and `replay`: the settings file, the localizer, the metadata.

Replay must rebuild exactly the localizer a run used, so the recipe lives in one place: the method, the
dotted overrides, the seed (a fresh ``numpy.random.default_rng(seed)``), the sensor offset and the map's
GeoJSON go into the log's metadata, and :func:`localizer_from_run_info` turns them back into a localizer.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import numpy as np

from antnav.localization.boundary_map import BoundaryMap, map_from_geojson

DEFAULT_FLOOR_SPEC = "cliff:right"
DEFAULT_METHOD = "antnav"


class SettingsError(ValueError):
    """A settings file or override that cannot be used; one line naming the problem and the fix."""


@dataclass(frozen=True)
class RunSettings:
    """The ``--config`` TOML file: ``[floor] spec = "cliff:right:threshold=..."`` and ``[localizer]`` overrides."""

    floor_spec: str | None = None
    method: str | None = None
    overrides: tuple[str, ...] = ()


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


def load_settings(path: str | Path | None) -> RunSettings:
    """Read a run settings file (as written by `antnav calibrate`); None gives the defaults."""
    if path is None:
        return RunSettings()
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SettingsError(f"config file {str(path)!r} not found: pass the file `antnav calibrate` wrote") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SettingsError(f"cannot read config file {str(path)!r}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(f"config file {str(path)!r} is not valid TOML: {exc}") from None
    unknown = sorted(set(doc) - {"floor", "localizer"})
    if unknown:
        raise SettingsError(f"config file {str(path)!r}: unknown section(s) {unknown}; known: [floor], [localizer]")
    floor = doc.get("floor", {})
    localizer = dict(doc.get("localizer", {}))
    if not isinstance(floor, dict) or not isinstance(localizer, dict):
        raise SettingsError(f"config file {str(path)!r}: [floor] and [localizer] must be tables")
    spec = floor.get("spec")
    if spec is not None and not isinstance(spec, str):
        raise SettingsError(f'config file {str(path)!r}: [floor] spec must be a string like "cliff:right"')
    method = localizer.pop("method", None)
    return RunSettings(floor_spec=spec, method=method, overrides=tuple(_flatten(localizer)))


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


def localizer_from_run_info(
    info: dict[str, Any], extra_overrides: tuple[str, ...] | list[str] = ()
) -> tuple[Any, BoundaryMap, dict[str, Any]]:
    """Rebuild a recorded run's localizer from its resolved parameters (optionally with more overrides).

    The recorded parameter values are used, not the method's current defaults, so a log replays the same
    even after a new version retuned a preset. Returns the localizer, the map and the parameters used.
    """
    from antnav.localization.config import apply_overrides, config_from_dict

    try:
        boundary = map_from_geojson(info["map_geojson"], name=str(info.get("map_name", "map")))
        params, seed, offset = info["params"], int(info["seed"]), info["sensor_offset"]
    except KeyError as exc:
        raise SettingsError(f"the log's metadata lacks {exc.args[0]!r}: it was not written by `antnav run`") from None
    try:
        config = apply_overrides(config_from_dict(params), list(extra_overrides))
    except ValueError as exc:
        raise SettingsError(_one_line(exc)) from None
    localizer, used = _localizer(boundary, config, seed, offset)
    return localizer, boundary, used
