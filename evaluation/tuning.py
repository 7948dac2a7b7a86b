"""Per-map tuning of the localizer: an optuna study whose trials are simulated localization benches.

The paper trained its c_min and U_min per map; antnav derives its gates from the map, yet a garden may
still localize faster with other settings. A *trial* is a set of values of :data:`SEARCH_SPACE` on top of
the ``antnav`` method's defaults, scored on ``runs`` bench runs (indices 0..runs-1 of the study's seed, the
same runs for every trial, so that trials differ by their parameters and not by their luck).

Objective (minimized): the median robot time to the first "localized" of those runs, in seconds. A trial
whose success rate is below :data:`SUCCESS_TARGET` or whose false-confident rate is above
:data:`FALSE_CONFIDENT_LIMIT` fails the bar; it scores ``timeout * (2 + shortfall)``, where shortfall is
how far it misses both bars together (0.95 - success, false-confident - 0.01, those that are positive):
always worse than any trial that passes (whose median is below the timeout), and worse the farther it
misses, so that the sampler learns where the bar lies. A penalised value rather than optuna's
constraints: the best trial is then simply the study's best, in every optuna version and every tool.

The study lives in an optuna RDB storage (a SQLAlchemy URL: ``sqlite:///antnav-tune.db``, PostgreSQL
for several machines): the same command again loads it and adds its trials to those it has. The study
remembers what it was made with (:meth:`TuneSetup.identity`: map, world, sensor, noise, seed, runs,
timeout, search space) and refuses to continue with other settings, whose trials would not compare. Its
first trial is the defaults (enqueued when the study is made). Trials record heartbeats
(:data:`HEARTBEAT_INTERVAL`): a study whose process was killed loses only the trials in flight, which the
next ``antnav tune`` of it marks failed once their heartbeat is :data:`HEARTBEAT_GRACE` seconds old; an
interrupt (Ctrl-C, SIGTERM) marks them failed at once.

Held-out seeds: the best parameters and the defaults are also run on ``held_out`` runs the search never
saw (indices runs..runs+held_out-1 of the seed), so the summary says whether the tuning generalises or
only fits the search's runs. The bar is only as strong as the trial's runs: with 20 runs a setting that is
false-confident 3 % of the time shows no false-confident run more often than not, and the search, which
favours whatever localizes fastest, found such settings on paper-map-2 (README); 60 runs caught them.

With several trials in flight (a cluster with more worker threads than runs per trial) the sampler's
proposals depend on which trial finishes first; with one at a time (``slots <= runs``) a study is
reproducible: the same seed proposes the same trials, and each trial's score is a pure function of its
parameters.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from antnav.evaluation.bench import LocalizationRun, localization_run, summarize_localization
from antnav.evaluation.cluster import Runner
from antnav.firmware_mock.profiles import WorldProfile
from antnav.localization.config import make_config, nest

if TYPE_CHECKING:
    import optuna


@dataclass(frozen=True)
class Range:
    """The values a searched parameter takes: [low, high], sampled on a log scale when ``log``."""

    low: float
    high: float
    log: bool = False


#: The searched parameters (dotted localizer keys) and their ranges, all inside FIELD_RULES and holding
#: the ``antnav`` defaults (tests/test_tune.py checks both). Chosen for how much they move the time to
#: localized and the false-confident rate:
#:
#: * ``places.temperature``: land navigation's noise model; colder trusts a shape sooner (faster, riskier).
#: * ``places.decide_probability``: the posterior mass that declares a place.
#: * ``particle_filter.likelihood_exponent``: how much one reading counts (tempering against bursty floors).
#: * ``search.converge_heading_std`` / ``converge_position_std`` / ``converge_hold`` / ``min_search_time`` /
#:   ``converge_window``: when the filter calls itself converged ("localized").
#: * ``wall_follower.v0`` / ``omega0``: how fast the boundary is followed; v0 + omega0 * wheel base / 2 stays
#:   below the Create 2's 0.5 m/s per wheel.
SEARCH_SPACE: dict[str, Range] = {
    "places.temperature": Range(0.02, 0.12, log=True),
    "places.decide_probability": Range(0.99, 0.9999),
    "particle_filter.likelihood_exponent": Range(0.1, 1.0, log=True),
    "search.converge_heading_std": Range(0.02, 0.1, log=True),
    "search.converge_position_std": Range(0.05, 0.3, log=True),
    "search.converge_hold": Range(0.0, 10.0),
    "search.min_search_time": Range(0.0, 20.0),
    "search.converge_window": Range(5.0, 30.0),
    "wall_follower.v0": Range(0.2, 0.4),
    "wall_follower.omega0": Range(0.4, 0.8),
}
#: The method tuned (the search space is antnav's place matcher, filter gates and wall follower).
METHOD = "antnav"
#: A trial passes the bar with at least this success rate and at most this false-confident rate.
SUCCESS_TARGET = 0.95
FALSE_CONFIDENT_LIMIT = 0.01
#: Seconds between a running trial's heartbeats, and the age after which a trial without one is failed.
HEARTBEAT_INTERVAL = 10
HEARTBEAT_GRACE = 30
#: Where a study keeps what it was made with (a study user attribute).
SETUP_ATTRIBUTE = "antnav_setup"

OBJECTIVE = (
    f"median robot time (s) to localized over the trial's runs; success < {SUCCESS_TARGET:g} or false-confident > "
    f"{FALSE_CONFIDENT_LIMIT:g} scores timeout x (2 + shortfall)"
)


class TuningError(ValueError):
    """A storage or study that cannot be used; ``option`` is the command-line option to blame."""

    def __init__(self, message: str, option: str) -> None:
        super().__init__(message)
        self.option = option


@dataclass(frozen=True)
class TuneSetup:
    """What every trial of a study is run on."""

    #: The map's GeoJSON text (what the bench's workers rebuild it from) and its name.
    map_source: str
    map_name: str
    world: WorldProfile
    #: The ``--sensor`` name and its base_link position (m).
    sensor: str
    sensor_offset: tuple[float, float]
    noise: float
    seed: int
    runs: int
    timeout: float

    def identity(self) -> dict[str, Any]:
        """What a study remembers: trials made with another setup would not compare (JSON values)."""
        return {
            "map": self.map_name,
            "map_sha256": hashlib.sha256(self.map_source.encode()).hexdigest(),
            "world": {"name": self.world.name, "settings": self.world.as_dict},
            "sensor": self.sensor,
            "noise": self.noise,
            "seed": self.seed,
            "runs": self.runs,
            "timeout": self.timeout,
            "method": METHOD,
            "space": {key: [r.low, r.high, r.log] for key, r in SEARCH_SPACE.items()},
        }

    def specs(self, params: dict[str, float], indices: Iterable[int]) -> list[LocalizationRun]:
        overrides = tuple(f"{key}={value!r}" for key, value in params.items())
        return [
            LocalizationRun(
                self.map_source,
                METHOD,
                self.noise,
                self.seed,
                index,
                self.timeout,
                overrides=overrides,
                sensor_offset=self.sensor_offset,
                world=self.world,
            )
            for index in indices
        ]

    @property
    def held_out_start(self) -> int:
        """The first run index the search never uses."""
        return self.runs


def default_params(map_name: str) -> dict[str, float]:
    """The method's values of the searched parameters on this map (the study's first trial)."""
    config = make_config(METHOD, map_name=map_name)
    return {key: float(functools.reduce(getattr, key.split("."), config)) for key in SEARCH_SPACE}


def suggest(trial: optuna.Trial) -> dict[str, float]:
    return {key: trial.suggest_float(key, r.low, r.high, log=r.log) for key, r in SEARCH_SPACE.items()}


def metrics(results: Sequence[Any], setup: TuneSetup) -> dict[str, float | None]:
    """The bench's rates and median time to localized (None when no run localized)."""
    summary = summarize_localization(
        results, map_name=setup.map_name, method=METHOD, noise=setup.noise, seed=setup.seed
    )
    median = summary["localized"]["time_median"]
    return {
        "success_rate": summary["success_rate"],
        "false_confident_rate": summary["false_confident_rate"],
        "timeout_rate": summary["timeout_rate"],
        "time_median": None if math.isnan(median) else median,
    }


def objective_value(scores: dict[str, float | None], timeout: float) -> float:
    """See the module docstring: the median when the trial passes the bar, else a penalty past the timeout."""
    if passes(scores) and scores["time_median"] is not None:
        return float(scores["time_median"])
    success = float(scores["success_rate"] or 0.0)
    false_confident = float(scores["false_confident_rate"] or 0.0)
    shortfall = max(0.0, SUCCESS_TARGET - success) + max(0.0, false_confident - FALSE_CONFIDENT_LIMIT)
    return timeout * (2.0 + shortfall)


def evaluate(
    setup: TuneSetup,
    params_list: Sequence[dict[str, float]],
    indices: Sequence[int],
    runner: Runner,
    progress: Callable[[], None] | None = None,
) -> list[dict[str, float | None]]:
    """The metrics of each parameter set on the runs ``indices`` (all sets' runs sent together)."""
    specs = [spec for params in params_list for spec in setup.specs(params, indices)]
    results = runner.map(localization_run, specs, progress)
    n = len(indices)
    return [metrics(results[k * n : (k + 1) * n], setup) for k in range(len(params_list))]


# -- the study -----------------------------------------------------------------------------------------------


def open_storage(url: str) -> optuna.storages.RDBStorage:
    """The RDB storage at ``url`` (created if new), with trial heartbeats; a TuningError when it cannot be."""
    import optuna
    import sqlalchemy.exc

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)  # heartbeats: since 2.9
            return optuna.storages.RDBStorage(url, heartbeat_interval=HEARTBEAT_INTERVAL, grace_period=HEARTBEAT_GRACE)
    except (sqlalchemy.exc.SQLAlchemyError, ImportError, ValueError) as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise TuningError(
            f"cannot open the study storage {url!r} ({reason}): give a database URL such as "
            "sqlite:///antnav-tune.db (its folder must exist) or postgresql://USER@HOST/DB with its driver installed",
            "--storage",
        ) from None


def open_study(url: str, name: str, setup: TuneSetup) -> optuna.Study:
    """The study ``name`` in the storage at ``url``: loaded when it exists (and was made with ``setup``),
    else made, with the defaults as its first trial."""
    import optuna

    storage = open_storage(url)
    identity = json.loads(json.dumps(setup.identity()))  # as the storage gives it back
    try:
        study = optuna.load_study(study_name=name, storage=storage)
    except KeyError:
        study = optuna.create_study(storage=storage, study_name=name, direction="minimize")
        study.set_user_attr(SETUP_ATTRIBUTE, identity)
        study.enqueue_trial(default_params(setup.map_name))
    else:
        _check_same_setup(study, name, identity)
    study.sampler = sampler(setup.seed, len(study.trials))
    return study


def _check_same_setup(study: optuna.Study, name: str, identity: dict[str, Any]) -> None:
    made_with = study.user_attrs.get(SETUP_ATTRIBUTE)
    if not isinstance(made_with, dict):
        raise TuningError(f"study {name!r} was not made by `antnav tune`: give another --study", "--study")
    for key, value in identity.items():
        if made_with.get(key) != value:
            shown = "another map" if key == "map_sha256" else f"{key} {json.dumps(made_with.get(key))}"
            raise TuningError(
                f"study {name!r} was made with {shown}, not {json.dumps(value) if key != 'map_sha256' else 'this'}: "
                "its trials would not compare; give the options it was made with, or another --study",
                "--study",
            )


def sampler(seed: int, trials_so_far: int) -> optuna.samplers.BaseSampler:
    """TPE, seeded by the study's seed and how many trials it has (a continued study does not repeat the
    first one's random start); the constant liar keeps parallel trials apart."""
    import optuna

    state = int(np.random.SeedSequence([seed, trials_so_far]).generate_state(1)[0])
    return optuna.samplers.TPESampler(seed=state, constant_liar=True)


def complete_trials(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    import optuna

    return study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))


def run_study(
    study: optuna.Study,
    setup: TuneSetup,
    trials: int,
    runner: Runner,
    progress: Callable[[], None] | None = None,
    on_trial: Callable[[optuna.Study, optuna.trial.FrozenTrial], None] | None = None,
) -> None:
    """Add ``trials`` trials to the study, each scored on the setup's runs; as many in flight as keep the
    runner's slots busy."""

    def objective(trial: optuna.Trial) -> float:
        # optuna's heartbeat thread records the first beat concurrently with this objective; a process killed
        # before it did would leave a trial that is never failed. Beat first: a trial with parameters has one.
        trial.storage.record_heartbeat(trial._trial_id)
        params = suggest(trial)
        (scores,) = evaluate(setup, [params], range(setup.runs), runner, progress)
        for key, value in scores.items():
            trial.set_user_attr(key, value)
        return objective_value(scores, setup.timeout)

    in_flight = max(1, math.ceil(runner.slots / setup.runs))
    study.optimize(objective, n_trials=trials, n_jobs=in_flight, callbacks=[on_trial] if on_trial else None)


def passes(scores: dict[str, Any]) -> bool:
    """Whether a trial's (or a held-out evaluation's) rates pass the bar of the objective."""
    return (scores.get("success_rate") or 0.0) >= SUCCESS_TARGET and (
        scores.get("false_confident_rate") or 0.0
    ) <= FALSE_CONFIDENT_LIMIT


def trial_summary(trial: optuna.trial.FrozenTrial) -> dict[str, Any]:
    """The ``best`` object of `antnav tune --json`: the trial's value, parameters and rates."""
    scores = {key: trial.user_attrs.get(key) for key in ("success_rate", "false_confident_rate", "timeout_rate")}
    return {
        "trial": trial.number,
        "value": trial.value,
        "passes": passes(scores),
        "params": dict(trial.params),
        **scores,
        "time_median": trial.user_attrs.get("time_median"),
    }


def localizer_table(params: dict[str, float]) -> dict[str, Any]:
    """The ``[localizer]`` section of a settings file (`antnav run --config`, `bench --config`)."""
    return {"method": METHOD, **nest(params)}
