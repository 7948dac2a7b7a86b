"""Named, bounded settings given as ``KEY=VALUE`` on the command line (``--world-set``, ``--backend-set``).

A :class:`Setting` knows its default, its range (or its choices) and a one-line description; :func:`resolve`
turns a list of assignments into a :class:`Settings` (picklable, hashable) or raises :class:`SettingError`
with one line that names the key, the problem and what is allowed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

Value = float | str | None


class SettingError(ValueError):
    """A ``KEY=VALUE`` that cannot be used; the message is one line naming the fix."""


@dataclass(frozen=True)
class Setting:
    """One named quantity with a default and what it may be."""

    name: str
    #: ``None``: not set (e.g. a fixed value that, unset, is drawn within a bound).
    default: Value
    low: float = -math.inf
    high: float = math.inf
    help: str = ""
    integer: bool = False
    #: Words it may take instead of a number.
    choices: tuple[str, ...] = ()

    def parse(self, text: str, option: str) -> Value:
        where = f"{option} {self.name}={text}"
        if self.choices:
            if text not in self.choices:
                raise SettingError(f"{where}: choose from {', '.join(self.choices)} ({self.help})")
            return text
        try:
            value = float(text)
        except ValueError:
            raise SettingError(f"{where}: not a number ({self.help})") from None
        if not math.isfinite(value) or not self.low <= value <= self.high:
            raise SettingError(f"{where}: must be within {self.low:g}..{self.high:g} ({self.help})")
        if self.integer:
            if value != int(value):
                raise SettingError(f"{where}: must be a whole number ({self.help})")
            value = float(int(value))
        return value

    def describe(self) -> str:
        if self.choices:
            default = "|".join(self.choices) + f", default {self.default}"
        else:
            default = "unset" if self.default is None else f"{self.default:g}"
        return f"{self.name} ({default}): {self.help}"


@dataclass(frozen=True)
class Settings:
    """A name (a world profile, a backend) and all its settings resolved."""

    name: str
    values: tuple[tuple[str, Value], ...] = ()

    def __getitem__(self, key: str) -> Value:
        for name, value in self.values:
            if name == key:
                return value
        raise KeyError(f"{self.name!r} has no setting {key!r}")

    def number(self, key: str) -> float:
        """A numeric setting that always has a value."""
        value = self[key]
        assert isinstance(value, float | int), key
        return float(value)

    def count(self, key: str) -> int:
        return int(self.number(key))

    @property
    def as_dict(self) -> dict[str, Value]:
        return dict(self.values)


def resolve(
    kind: str, name: str, tables: Mapping[str, tuple[Setting, ...]], assignments: Iterable[str], option: str
) -> Settings:
    """``--KIND NAME``: the defaults of ``tables[name]`` overridden by ``KEY=VALUE`` ``assignments`` (each key
    at most once), e.g. ``resolve("world", "create2", PROFILE_SETTINGS, ["slip=0.03"], "--world-set")``."""
    if name not in tables:
        raise SettingError(f"unknown {kind} {name!r}: choose from {', '.join(tables)}")
    table = {s.name: s for s in tables[name]}
    values: dict[str, Value] = {s.name: s.default for s in table.values()}
    seen: set[str] = set()
    for raw in assignments:
        key, eq, text = str(raw).partition("=")
        key, text = key.strip(), text.strip()
        if not table:
            with_settings = ", ".join(n for n, t in tables.items() if t)
            raise SettingError(f"{option} {raw!r}: {kind} {name!r} has no settings (use --{kind} {with_settings})")
        if not eq or not key or not text:
            raise SettingError(f"{option} {raw!r} is not KEY=VALUE (known keys: {', '.join(table)})")
        if key not in table:
            raise SettingError(f"{option} {key}: {kind} {name!r} has no such setting (known: {', '.join(table)})")
        if key in seen:
            raise SettingError(f"{option} {key} is given twice")
        seen.add(key)
        values[key] = table[key].parse(text, option)
    return Settings(name, tuple(values.items()))


def changed(settings: Settings, known: Iterable[Setting]) -> list[str]:
    """``KEY=VALUE`` strings of the values that differ from the defaults (to rebuild ``settings`` elsewhere)."""
    defaults = {s.name: s.default for s in known}
    return [f"{k}={v}" for k, v in settings.values if v is not None and v != defaults[k]]
