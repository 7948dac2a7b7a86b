"""All parameters of the localizer in one typed, documented object.

Field defaults are the paper's values (or, where the paper is silent, those of the authors' paper-era
code). A *method* is a set of dotted overrides on top of them:

* ``paper``: faithful to the paper, with its table of trained parameters per map;
* ``antnav`` (the default): the fixes and improvements (see :data:`METHOD_PRESETS`), and gates derived
  from the map itself so that a map nobody tuned works too;
* ``global-mcl``: the baseline a user would otherwise pick, particles spread over the whole map.

Overrides are ``"section.field=value"`` strings (``antnav replay --set``) or nested/dotted mappings
(config files); unknown keys and bad values raise :class:`ConfigError` with a one-line explanation. Every
number set that way is checked against its range in :data:`FIELD_RULES` (one table for all sections, so
that the checks live in one place; the particle filter's section also checks itself on construction).
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from typing import Any

from antnav.localization.dominant_points import DominantPointConfig
from antnav.localization.land_navigation import LandNavigationConfig
from antnav.localization.marking import MAX_TAPE_WIDTH
from antnav.localization.odometry_calibration import OdometryConfig
from antnav.localization.particle_filter import ParticleFilterConfig
from antnav.localization.place_matcher import PlaceMatchConfig
from antnav.localization.wall_follower import WallFollowerConfig


class ConfigError(ValueError):
    """A parameter that does not exist or has an unusable value; the message says which and why."""


@dataclass(frozen=True)
class Bound:
    """The values a numeric parameter (or each element of a tuple parameter) may take."""

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    #: ``inf`` means something for this parameter ("never", "no limit") and is allowed.
    infinite: bool = False

    def allows(self, value: float) -> bool:
        if isinstance(value, float) and math.isnan(value):
            return False
        if isinstance(value, float) and math.isinf(value):
            return self.infinite and value > 0
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def describe(self, integer: bool = False) -> str:
        parts = []
        if self.low > -math.inf:
            parts.append(f"{'>' if self.low_open else '>='} {self.low:g}")
        if self.high < math.inf:
            parts.append(f"{'<' if self.high_open else '<='} {self.high:g}")
        kind = "an integer" if integer else "a number" if self.infinite else "a finite number"
        return f"{kind} {' and '.join(parts)}" + (" (or inf)" if self.infinite else "")


POSITIVE = Bound(0.0, low_open=True)
POSITIVE_OR_INF = Bound(0.0, low_open=True, infinite=True)
NON_NEGATIVE = Bound(0.0)
NON_NEGATIVE_OR_INF = Bound(0.0, infinite=True)
UNIT = Bound(0.0, 1.0)
#: Exponential smoothing factors: 1 would freeze the average forever.
SMOOTHING = Bound(0.0, 1.0, high_open=True)
COUNT = Bound(1.0)
#: A factor "this many times the best" that is no gate below 1.
FACTOR = Bound(1.0)

#: The range of every numeric parameter, by dotted key. Sections that validate themselves on construction
#: (``particle_filter``, see ParticleFilterConfig) are not repeated here; tests/test_config.py checks that
#: every other numeric parameter has a rule, so a new parameter cannot go unchecked.
FIELD_RULES: dict[str, Bound] = {
    "period": POSITIVE,
    "tape_width": Bound(0.0, MAX_TAPE_WIDTH),
    "wall_follower.a_mu": SMOOTHING,
    "wall_follower.a_v": SMOOTHING,
    "wall_follower.K": COUNT,
    "wall_follower.v0": POSITIVE,
    "wall_follower.omega0": POSITIVE,
    "wall_follower.contact_threshold": UNIT,
    "wall_follower.contact_steps": COUNT,
    "wall_follower.initial_relative_velocity": UNIT,
    "wall_follower.lost_timeout": POSITIVE_OR_INF,
    "wall_follower.lost_window": POSITIVE,
    "wall_follower.lost_level": Bound(0.5, 1.0, low_open=True),
    "wall_follower.spiral_speed": Bound(0.0, 1.0, low_open=True),
    "wall_follower.search_speed": Bound(0.0, 1.0, low_open=True),
    "wall_follower.spiral_radius": POSITIVE,
    "wall_follower.spiral_growth": NON_NEGATIVE,
    "wall_follower.recover_turn": NON_NEGATIVE,
    "wall_follower.recover_straight": NON_NEGATIVE,
    "dominant_points.l_min": POSITIVE,
    "dominant_points.e_max": POSITIVE,
    "dominant_points.start_delay": NON_NEGATIVE,
    "dominant_points.corner_min_angle": Bound(0.0, math.pi / 2, low_open=True),
    "dominant_points.corner_max_shift": POSITIVE,
    "dominant_points.corner_trim": NON_NEGATIVE,
    "land_navigation.n_samples": Bound(2.0, 100_000.0),
    "land_navigation.u_min": NON_NEGATIVE,
    "land_navigation.c_min": NON_NEGATIVE,
    "land_navigation.margin": NON_NEGATIVE,
    "land_navigation.symmetry_tolerance": NON_NEGATIVE,
    "places.cell": Bound(0.01, 1.0),
    "places.blur": NON_NEGATIVE,
    "places.stretches": Bound(-0.2, 0.2),
    "places.min_length": POSITIVE,
    "places.interval": POSITIVE,
    "places.straight_heading": NON_NEGATIVE,
    "places.max_cost_rate": POSITIVE_OR_INF,
    "places.drift_sigma": POSITIVE,
    "places.scale_sigma": POSITIVE,
    "places.temperature": POSITIVE,
    "places.place_radius": POSITIVE,
    "places.max_spread": POSITIVE,
    "places.decide_probability": Bound(0.5, 1.0, low_open=True, high_open=True),
    "places.max_hypotheses": COUNT,
    "places.hypothesis_probability": UNIT,
    "places.path_decay": POSITIVE,
    "places.trace_decay": POSITIVE,
    "places.trace_outlier": POSITIVE,
    "places.fit_iterations": COUNT,
    "places.fit_spacing": POSITIVE,
    "odometry.wheel_base": POSITIVE,
    "odometry.wheel_base_scale": Bound(0.5, 1.5),
    "odometry.wheel_ratio": Bound(0.5, 1.5),
    "odometry.min_path": POSITIVE,
    "odometry.max_window": POSITIVE,
    "odometry.max_step": POSITIVE,
    "odometry.max_error": Bound(0.0, 0.5, low_open=True),
    "odometry.max_cost_rate": POSITIVE,
    "search.seed_sigma": NON_NEGATIVE,
    "search.converge_heading_std": POSITIVE_OR_INF,
    "search.converge_position_std": POSITIVE_OR_INF,
    "search.converge_agreement": UNIT,
    "search.converge_hold": NON_NEGATIVE,
    "search.min_search_time": NON_NEGATIVE,
    "search.converge_window": POSITIVE_OR_INF,
    "search.divergence_agreement": UNIT,
    "search.divergence_evidence": POSITIVE_OR_INF,
    "search.divergence_grace": NON_NEGATIVE,
    "search.divergence_outside": NON_NEGATIVE_OR_INF,
    "search.divergence_position_std": POSITIVE_OR_INF,
    "search.search_timeout": POSITIVE_OR_INF,
    "search.cross_check_distance": POSITIVE,
    "search.cross_check_persistence": NON_NEGATIVE,
    "search.cross_check_heading": POSITIVE,
    "search.confirm_distance": NON_NEGATIVE,
    "search.confirm_heading": NON_NEGATIVE,
    "search.first_estimate_position_std": POSITIVE,
    "work.speed": POSITIVE,
    "work.max_turn_rate": POSITIVE,
    "work.margin": NON_NEGATIVE,
    "work.waypoint_tolerance": POSITIVE,
    "work.return_position_std": POSITIVE_OR_INF,
    "work.return_heading_std": POSITIVE_OR_INF,
    "work.min_boundary_time": NON_NEGATIVE,
}


class Method(StrEnum):
    PAPER = "paper"
    ANTNAV = "antnav"
    GLOBAL_MCL = "global-mcl"


@dataclass(frozen=True)
class SearchConfig:
    """Systematic search and tracking with the particle filter: seeding, convergence, divergence."""

    #: Seeding spread (x, y, theta std in m, m, rad) around a land-navigation estimate. The paper uses
    #: mu + 3 sigma of its measured first-estimate errors (map 1: 0.13 + 3*0.06 m, 0.55 + 3*0.09 rad).
    seed_sigma: tuple[float, float, float] = (0.31, 0.31, 0.82)
    #: Converged when the heading std is below this (paper: 0.2 rad) ...
    converge_heading_std: float = 0.2
    #: ... and the position std (RMS distance of the particles from their mean, m) below this ...
    converge_position_std: float = math.inf
    #: ... and the filter predicts the readings at least this well (see ParticleFilter.agreement) ...
    converge_agreement: float = 0.0
    #: ... all of it for this long (s), and at least this long (s) after seeding.
    converge_hold: float = 0.0
    min_search_time: float = 0.0
    #: Declare convergence only within this many seconds after passing a corner (a new DP) since seeding
    #: (inf: anywhere). Along a straight edge a binary sensor says nothing about the position along it,
    #: yet the cloud keeps shrinking by resampling (sample impoverishment), so a tight cloud far from the
    #: last corner is not evidence; right after a corner it is.
    converge_window: float = math.inf
    #: Divergence detection: send the localizer back to land navigation instead of staying confidently
    #: wrong (the paper has none: its 3 % failures stay wrong).
    detect_divergence: bool = False
    #: Diverged when the smoothed agreement drops below this ...
    divergence_agreement: float = 0.6
    #: ... or the readings' evidence for the filter (ParticleFilter.evidence, the log-likelihood ratio of the
    #: filter against the reading rate) drops below minus this (inf: never) ...
    divergence_evidence: float = math.inf
    #: ... (both checked only after this many seconds since seeding, when they mean something) ...
    divergence_grace: float = 10.0
    #: ... or the estimated robot position lies farther than this outside the field (m), beyond the distance
    #: the robot has come since its sensor was last over the field (Localizer._off_field_reach) ...
    divergence_outside: float = 0.5
    #: ... or, while still searching, the cloud spreads wider than this (m) ...
    divergence_position_std: float = 2.0
    #: ... or the search takes longer than this (s).
    search_timeout: float = math.inf
    #: Keep comparing shapes while the filter runs: land navigation sure that the robot is at a place the
    #: filter's estimate is not (less than 1 - decide_probability of its posterior there), or at the same
    #: place but with a pose farther than cross_check_distance (m) or cross_check_heading (rad) from the
    #: filter's, means the filter is wrong (or drifting along a straight edge); it is seeded there again.
    #: A pose disagreement at the same place must persist for cross_check_persistence metres along the
    #: boundary: a rigid fit as the robot turns a corner can be a few decimetres off along the edge and
    #: 0.1-0.15 rad off in heading on a robot with biased odometry, while a filter that slid along an edge
    #: is set right by the corner anyway. Once localized, a heading disagreement reseeds at once.
    #: A filter seeded from several hypotheses declares convergence only after such a comparison
    #: confirmed it (resampling can let the true hypothesis die out before the evidence arrives).
    cross_check: bool = False
    cross_check_distance: float = 1.0
    cross_check_heading: float = 0.5
    cross_check_persistence: float = 2.0
    #: Closer than this (m, rad), land navigation's pose confirms the filter's well enough that convergence
    #: need not wait for the next corner (``converge_window`` counts from that agreement too). 0: never.
    confirm_distance: float = 0.0
    confirm_heading: float = 0.0
    #: A filter seeded wide (global localization, several land-navigation hypotheses) gives its first
    #: estimate once its cloud is narrower than this (m).
    first_estimate_position_std: float = 1.0


@dataclass(frozen=True)
class WorkConfig:
    """Working away from the boundary once localized (random waypoints inside the field)."""

    #: Leave the boundary to work once localized (the bench's ``--work``).
    enabled: bool = False
    #: Forward speed (m/s) and turn rate limit (rad/s) while working.
    speed: float = 0.25
    max_turn_rate: float = 0.6
    #: Waypoints and the straight lines to them keep at least this far from the boundary (m).
    margin: float = 0.6
    #: A waypoint is reached within this distance (m).
    waypoint_tolerance: float = 0.3
    #: Return to the boundary when the position std (m) or heading std (rad) passes these bounds ...
    return_position_std: float = 0.4
    return_heading_std: float = 0.15
    #: ... and work again once the boundary has shrunk them below the convergence thresholds and the robot
    #: has followed the boundary for at least this long (s).
    min_boundary_time: float = 20.0


@dataclass(frozen=True)
class LocalizerConfig:
    """Everything the :class:`~antnav.localization.localizer.Localizer` needs besides the map and the rng."""

    method: Method = Method.PAPER
    #: Control period (s): the paper's 20 Hz.
    period: float = 0.05
    #: How the boundary is marked (localization.marking): 0 a change of floor (``--boundary region``), else
    #: the width (m) of the tape centred on the map's rings (``--boundary line:WIDTH``). The field's, not a
    #: tuning knob; it lives here so that a log's parameters replay a taped run as it ran.
    tape_width: float = 0.0
    wall_follower: WallFollowerConfig = field(default_factory=WallFollowerConfig)
    dominant_points: DominantPointConfig = field(default_factory=DominantPointConfig)
    #: The paper's vertex matcher (method ``paper``).
    land_navigation: LandNavigationConfig = field(default_factory=LandNavigationConfig)
    #: antnav's land navigation: a posterior over places on the map's rings (methods ``antnav``).
    places: PlaceMatchConfig = field(default_factory=PlaceMatchConfig)
    particle_filter: ParticleFilterConfig = field(default_factory=ParticleFilterConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    work: WorkConfig = field(default_factory=WorkConfig)
    #: The robot's nominal geometry and the odometry self-calibration (``[odometry]`` of a config file).
    odometry: OdometryConfig = field(default_factory=OdometryConfig)


#: What each method changes relative to the defaults (the paper's values), and why.
METHOD_PRESETS: dict[Method, dict[str, Any]] = {
    Method.PAPER: {
        "method": "paper",
        # Where the paper's text is silent, the authors' paper-era code: 500 particles, weights overwritten
        # each step, resampling below 0.9 N. Where text and code differ, the text: seeding spread mu + 3 sigma
        # (map table below) and stop at heading std 0.2 (the code: 0.2 m / 0.5 rad and 0.1 rad, reachable with
        # --set search.seed_sigma=0.2,0.2,0.5 --set search.converge_heading_std=0.1).
        "particle_filter.n_particles": 500,
        "particle_filter.accumulate_weights": False,
        "particle_filter.resample_ess_fraction": 0.9,
    },
    Method.ANTNAV: {
        "method": "antnav",
        # Wall follower: one mean update per reading, no brake at the first contact, recover a lost boundary.
        "wall_follower.single_mean_update": True,
        "wall_follower.initial_relative_velocity": 1.0,
        "wall_follower.lost_timeout": 10.0,
        "wall_follower.contact_steps": 3,
        # Lost outside the field: turn back towards it and drive back before spiralling.
        "wall_follower.recover_turn": 2.5,
        "wall_follower.recover_straight": 2.0,
        "dominant_points.start_delay": 5.0,
        "dominant_points.refine_corners": True,
        # Learn the wheel-base scale and the wheel-radius ratio from the boundary (real robots have both).
        "odometry.learn": True,
        # Land navigation: antnav's place matcher (localization.place_matcher) replaces the paper's vertex
        # matcher whenever the method is not "paper"; its rigid fit replaces the lagging vertex estimate.
        # The rigid fit is good to about 0.08 m / 0.03 rad (p90 0.15 m): seed much tighter than the paper;
        # a wide cloud only gives resampling more room to drift along the straight edges.
        "search.seed_sigma": (0.15, 0.15, 0.08),
        # Roughening keeps the cloud from collapsing along straight edges, where the binary sensor says
        # nothing about the position along the edge but resampling keeps shrinking the cloud.
        "particle_filter.min_position_sigma": 0.01,
        # Particles carry guesses of the odometry's remaining drift and turn scale error, centred on what land
        # navigation's fit measured, until the learned calibration takes those errors out.
        "particle_filter.drift_sigma": 0.01,
        "particle_filter.likelihood_exponent": 0.3,
        "particle_filter.scale_sigma": 0.01,
        "particle_filter.length_sigma": 0.01,
        "search.converge_heading_std": 0.05,
        "search.converge_position_std": 0.15,
        "search.converge_agreement": 0.6,
        "search.converge_hold": 5.0,
        "search.min_search_time": 10.0,
        "search.converge_window": 15.0,
        "search.detect_divergence": True,
        # A correct filter's agreement spends a tenth of the time below 0.6 on a create2 floor (a cloud that
        # straddles the boundary predicts every reading with about 0.5): each dip threw a correct pose away.
        # The evidence against the reading rate separates lost from noisy (create2 paper-map-1: a correct,
        # tight filter below -0.2 0.6 % of its time, against 11 % below agreement 0.6).
        "search.divergence_agreement": 0.0,
        "search.divergence_evidence": 0.2,
        "search.search_timeout": 300.0,
        "search.cross_check": True,
        # The rigid fit is good to ~0.1 m (p90 0.15 m, 0.03 rad): a filter farther off than this is drifting.
        "search.cross_check_distance": 0.3,
        "search.cross_check_heading": 0.15,
        "search.confirm_distance": 0.15,
        "search.confirm_heading": 0.05,
        "particle_filter.agreement_smoothing": 0.995,
    },
    Method.GLOBAL_MCL: {
        "method": "global-mcl",
        "wall_follower.single_mean_update": True,
        "wall_follower.initial_relative_velocity": 1.0,
        "wall_follower.lost_timeout": 10.0,
        "wall_follower.contact_steps": 3,
        "particle_filter.n_particles": 2000,
        "search.converge_heading_std": 0.05,
        "search.converge_position_std": 0.15,
        "search.converge_agreement": 0.6,
        "search.converge_hold": 5.0,
        "search.converge_window": 15.0,
        "search.detect_divergence": True,
        "search.divergence_position_std": math.inf,  # a global cloud starts wide on purpose
        "search.search_timeout": math.inf,
    },
}

#: The paper's table of trained parameters (L_min, e_max, c_min, U_min) and its seeding spread
#: (mu + 3 sigma of the first-estimate errors it measured on each map). Only the paper method uses them:
#: antnav derives its gates from the map.
MAP_PRESETS: dict[tuple[Method, str], dict[str, Any]] = {
    (Method.PAPER, "paper-map-1"): {
        "dominant_points.l_min": 0.5,
        "dominant_points.e_max": 0.01,
        "land_navigation.c_min": 0.2,
        "land_navigation.u_min": 0.5,
        "search.seed_sigma": (0.13 + 3 * 0.06, 0.13 + 3 * 0.06, 0.55 + 3 * 0.09),
    },
    (Method.PAPER, "paper-map-2"): {
        "dominant_points.l_min": 0.5,
        "dominant_points.e_max": 0.01,
        "land_navigation.c_min": 0.3,
        "land_navigation.u_min": 0.4,
        "search.seed_sigma": (0.23 + 3 * 0.20, 0.23 + 3 * 0.20, 0.25 + 3 * 0.15),
    },
}


def make_config(
    method: Method | str = Method.ANTNAV,
    overrides: Iterable[str] | Mapping[str, Any] = (),
    map_name: str | None = None,
) -> LocalizerConfig:
    """The configuration of ``method`` (with the per-map table of the map called ``map_name``, if it has
    one), user ``overrides`` applied last."""
    try:
        chosen = Method(method)
    except ValueError:
        choices = ", ".join(m.value for m in Method)
        raise ConfigError(f"unknown method {method!r}; choose one of {choices}") from None
    config = apply_overrides(LocalizerConfig(), METHOD_PRESETS[chosen])
    if map_name is not None:
        config = apply_overrides(config, MAP_PRESETS.get((chosen, map_name), {}))
    return apply_overrides(config, overrides)


def apply_overrides(config: Any, overrides: Iterable[str] | Mapping[str, Any]) -> Any:
    """A copy of the (nested dataclass) ``config`` with overrides applied.

    ``overrides`` is a mapping of dotted keys (``"search.seed_sigma"``) or nested mappings to values, or
    an iterable of ``"dotted.key=value"`` strings whose values are parsed by the field's type (numbers,
    ``true``/``false``, enum names, comma-separated or JSON lists for tuples).
    """
    rules = FIELD_RULES if isinstance(config, LocalizerConfig) else {}
    for key, value in _flatten(overrides):
        config = _set(config, key.split("."), value, key, rules)
    return config


def _flatten(overrides: Iterable[str] | Mapping[str, Any]) -> list[tuple[str, Any]]:
    if isinstance(overrides, Mapping):
        out: list[tuple[str, Any]] = []
        for key, value in overrides.items():
            if isinstance(value, Mapping):
                out.extend((f"{key}.{sub}", v) for sub, v in _flatten(value))
            else:
                out.append((str(key), value))
        return out
    pairs = []
    for item in overrides:
        key, sep, value = str(item).partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {item!r} is not key=value (e.g. land_navigation.c_min=0.25)")
        pairs.append((key.strip(), value.strip()))
    return pairs


def _set(node: Any, path: list[str], value: Any, full_key: str, rules: Mapping[str, Bound]) -> Any:
    names = {f.name for f in dataclasses.fields(node)}
    head = path[0]
    if head not in names:
        prefix = full_key[: len(full_key) - len(".".join(path))].rstrip(".")
        where = f"under {prefix!r}" if prefix else "at the top level"
        raise ConfigError(f"unknown config key {full_key!r}; valid keys {where}: {', '.join(sorted(names))}")
    hints = typing.get_type_hints(type(node))
    current = getattr(node, head)
    if len(path) > 1:
        if not dataclasses.is_dataclass(current):
            raise ConfigError(f"config key {full_key!r}: {head!r} is a value, not a section")
        new = _set(current, path[1:], value, full_key, rules)
    elif dataclasses.is_dataclass(current):
        keys = ", ".join(f.name for f in dataclasses.fields(current))
        raise ConfigError(f"config key {full_key!r} is a section; set one of its keys: {keys}")
    else:
        new = _coerce(value, hints[head], full_key)
        _check_bound(new, hints[head], rules.get(full_key), full_key)
    try:
        return dataclasses.replace(node, **{head: new})
    except ValueError as exc:  # a section that validates itself (e.g. the particle filter's)
        raise ConfigError(f"config key {full_key!r}: {exc}") from None


def _check_bound(value: Any, kind: Any, bound: Bound | None, key: str) -> None:
    if bound is None:
        return
    numbers = value if isinstance(value, tuple) else (value,)
    if not all(bound.allows(v) for v in numbers):
        shown = ", ".join(
            f"a {len(str(v))}-digit integer" if isinstance(v, int) and abs(v) > 10**15 else f"{v:g}" for v in numbers
        )
        integer = kind is int
        what = "each value" if isinstance(value, tuple) else "it"
        raise ConfigError(f"config key {key!r}: {shown} is out of range ({what} must be {bound.describe(integer)})")


def _coerce(value: Any, kind: Any, key: str) -> Any:
    """Turn ``value`` (a string from the command line, or a JSON/TOML value) into the field's type."""
    text = value.strip() if isinstance(value, str) else None
    try:
        if kind is bool:
            if isinstance(value, bool):
                return value
            if text is not None and text.lower() in ("true", "yes", "on", "1"):
                return True
            if text is not None and text.lower() in ("false", "no", "off", "0"):
                return False
            raise ValueError("expected true or false")
        if kind is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise ValueError("expected an integer")
            return int(text if text is not None else value)
        if kind is float:
            if isinstance(value, bool):
                raise ValueError("expected a number")
            number = float(text if text is not None else value)
            if math.isnan(number):
                raise ValueError("expected a number, not nan")
            return number
        if isinstance(kind, type) and issubclass(kind, Enum):
            try:
                return kind(text if text is not None else value)
            except ValueError:
                raise ValueError(f"expected one of {', '.join(str(m.value) for m in kind)}") from None
        if typing.get_origin(kind) is tuple:
            return _coerce_tuple(value, typing.get_args(kind), key)
    except (TypeError, ValueError, OverflowError, RecursionError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        shown = value if not isinstance(value, str) or len(value) <= 40 else value[:40] + "..."
        raise ConfigError(f"config key {key!r}: {shown!r} is not valid ({reason})") from None
    raise ConfigError(f"config key {key!r} has an unsupported type {kind}")  # pragma: no cover - a code bug


def _coerce_tuple(value: Any, args: tuple[Any, ...], key: str) -> tuple[Any, ...]:
    if isinstance(value, str):
        text = value.strip()
        items = json.loads(text) if text.startswith("[") else [v for v in text.split(",") if v.strip()]
    else:
        items = list(value)
    if len(args) == 2 and args[1] is Ellipsis:
        kinds = [args[0]] * len(items)
    else:
        kinds = list(args)
        if len(items) != len(kinds):
            raise ValueError(f"expected {len(kinds)} comma-separated values, got {len(items)}")
    return tuple(_coerce(item, k, key) for item, k in zip(items, kinds, strict=True))


def config_to_dict(config: LocalizerConfig) -> dict[str, Any]:
    """The configuration as nested plain JSON values (for logs, MCAP metadata and config files).

    ``inf`` stays a float; JSON writers that refuse it can use ``allow_nan`` or write the string "inf",
    which :func:`apply_overrides` reads back.
    """

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, Enum):
            return value.value
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        return value

    return plain(config)


def config_from_dict(data: Mapping[str, Any]) -> LocalizerConfig:
    """Rebuild a configuration written by :func:`config_to_dict` (unknown keys are errors)."""
    method = data.get("method", Method.ANTNAV)
    return apply_overrides(make_config(method), data)


def unknown_keys(data: Mapping[str, Any]) -> list[str]:
    """The dotted keys of a parameter mapping that this version's configuration does not have (a log
    recorded by another version of antnav: its parameters that were renamed or removed since)."""
    known = {key for key, _ in _flatten(config_to_dict(LocalizerConfig()))}
    return sorted(key for key, _ in _flatten(data) if key not in known)


def drop_keys(data: Mapping[str, Any], keys: Iterable[str]) -> dict[str, Any]:
    """A copy of a nested parameter mapping without the dotted ``keys``."""
    drop = set(keys)
    return nest({key: value for key, value in _flatten(data) if key not in drop})


def nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{"places.temperature": 0.05}`` -> ``{"places": {"temperature": 0.05}}`` (a config file's tables)."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        *sections, name = key.split(".")
        for section in sections:
            node = node.setdefault(section, {})
        node[name] = value
    return out
