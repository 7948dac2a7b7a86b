"""The localization bench over the map family: every member, the same runs, one row per map.

The runs are the localization bench's own (:func:`antnav.evaluation.bench.localization_run` on a map named
``family:NAME``, which each worker regenerates from its name), spread over the cores by its
:func:`~antnav.evaluation.cluster.parallel_map` and summarised by its
:func:`~antnav.evaluation.bench.summarize_localization`, so a family row means exactly what a
``antnav bench localization`` result means. A map the localizer cannot even be built for (out of memory,
or refused with a :class:`MapError`) becomes a row with status ``error`` instead of ending the bench.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from antnav.evaluation.bench import (
    LocalizationResult,
    LocalizationRun,
    localization_run,
    per_run_rows,
    summarize_localization,
)
from antnav.evaluation.cluster import parallel_map
from antnav.localization.boundary_map import FAMILY_PREFIX, MapError
from antnav.localization.map_analysis import analyze_map
from antnav.localization.maps.family import FamilyMember

#: Row status: all runs done / not run (``max_vertices``) / the localizer could not start on this map.
OK, SKIPPED, ERROR = "ok", "skipped", "error"


def guarded_localization_run(run: LocalizationRun) -> LocalizationResult | str:
    """One bench run, or the one-line reason the localizer could not start on the map."""
    try:
        return localization_run(run)
    except MemoryError as exc:
        return f"MemoryError: {exc}"
    except MapError as exc:
        return f"MapError: {exc}"


def family_runs(member: FamilyMember, runs: int, **run_fields: Any) -> list[LocalizationRun]:
    """The bench's runs 0 .. runs - 1 on one member (same seeds on every map: run i of the bench seed)."""
    return [
        LocalizationRun(f"{FAMILY_PREFIX}{member.name}", index=i, **run_fields)  # type: ignore[arg-type]
        for i in range(runs)
    ]


def family_row(
    member: FamilyMember,
    outcomes: Sequence[LocalizationResult | str],
    *,
    method: str,
    noise: float,
    seed: int,
    skipped: str | None = None,
    per_run: bool = False,
) -> dict[str, Any]:
    """The bench's JSON object for one member plus its family facts, a status and the error if any; with
    ``per_run``, its runs' rows (as `antnav bench localization --per-run` gives them for the map alone)."""
    results = [o for o in outcomes if isinstance(o, LocalizationResult)]
    errors = [o for o in outcomes if isinstance(o, str)]
    row = summarize_localization(results, map_name=member.name, method=method, noise=noise, seed=seed)
    if per_run:
        row["per_run"] = per_run_rows(results)
    facts = member.metadata()
    row.update({k: facts[k] for k in ("kind", "circumference", "vertices", "outer_vertices", "holes")})
    row.update({"symmetric": member.symmetric, "symmetry_order": member.symmetry_order})
    row["status"] = SKIPPED if skipped else ERROR if errors else OK
    row.update(_analysis_facts(member, row) if row["status"] == OK else dict.fromkeys(_ANALYSIS_KEYS))
    row["error"] = skipped or (errors[0] if errors else None)
    return row


_ANALYSIS_KEYS = (
    "ambiguous",
    "ambiguous_outer",
    "information_floor",
    "expected_time_to_localize",
    "time_over_expected",
)


def _analysis_facts(member: FamilyMember, row: dict[str, Any]) -> dict[str, Any]:
    """What `antnav maps --analyze` says of the map, and the measured time against it.

    ``ambiguous``: places no lap of boundary tells apart, exact twins of a symmetric shape or near ones (a
    pond whose halves differ by less than a decision needs). ``ambiguous_outer``: some of those places lie on
    the outer boundary, so the map itself has twins; a bed that looks the same all round does not make the
    map ambiguous (a robot that meets it leaves it for the outer boundary and localizes there: garden_edge
    1.00 success). ``time_over_expected``: the median time to
    localized over the analysis' expected time (the information floor at the follower's speed, plus the
    contact and the filter's convergence), issue 11's "within 2x of the floor"; None where nothing localized
    or the place is never unique.
    """
    report = analyze_map(member.boundary).as_dict()
    expected = report["expected_time_to_localize"]["median"]
    measured = row["localized"]["time_median"]
    ratio = measured / expected if expected and math.isfinite(measured) else None
    return {
        "ambiguous": report["ambiguous"],
        "ambiguous_outer": any(0 in (p["place"]["ring"], p["looks_like"]["ring"]) for p in report["ambiguous_places"]),
        "information_floor": report["information_floor"],
        "expected_time_to_localize": report["expected_time_to_localize"],
        "time_over_expected": round(ratio, 3) if ratio is not None else None,
    }


def runnable(members: Sequence[FamilyMember], max_vertices: int | None) -> list[FamilyMember]:
    """The members the bench runs: those with at most ``max_vertices`` vertices in the outer ring (all for None)."""
    return [m for m in members if max_vertices is None or len(m.boundary.vertices) <= max_vertices]


def run_family(
    members: Sequence[FamilyMember],
    runs: int,
    *,
    method: str,
    noise: float,
    seed: int,
    max_vertices: int | None = None,
    processes: int | None = None,
    progress: Callable[[], None] | None = None,
    per_run: bool = False,
    **run_fields: Any,
) -> list[dict[str, Any]]:
    """All runs on all members (members with more than ``max_vertices`` outer vertices are skipped); the
    ``run_fields`` (timeout, world, ...) are each LocalizationRun's."""
    chosen = runnable(members, max_vertices)
    specs = [spec for m in chosen for spec in family_runs(m, runs, method=method, noise=noise, seed=seed, **run_fields)]
    outcomes = parallel_map(guarded_localization_run, specs, processes, progress)
    by_member = {m.name: outcomes[k * runs : (k + 1) * runs] for k, m in enumerate(chosen)}
    rows = []
    for m in members:
        skipped = (
            None if m.name in by_member else (f"{len(m.boundary.vertices)} vertices > --max-vertices {max_vertices}")
        )
        member_outcomes = by_member.get(m.name, ())
        rows.append(
            family_row(m, member_outcomes, method=method, noise=noise, seed=seed, skipped=skipped, per_run=per_run)
        )
    return rows


def family_totals(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Rates pooled over the maps that ran, separately for the unique maps and for those without a unique
    place everywhere (``symmetric``: rotationally symmetric, or found ambiguous by the map analysis)."""

    def pooled(group: list[dict[str, Any]]) -> dict[str, Any]:
        runs = sum(r["runs"] for r in group)
        rate = {k: sum(r[k] * r["runs"] for r in group) / runs if runs else math.nan for k in _RATES}
        within = sum(r["time_over_expected"] is not None and r["time_over_expected"] <= 2.0 for r in group)
        return {
            "maps": len(group),
            "runs": runs,
            **rate,
            "maps_meeting_target": sum(_meets(r) for r in group),
            "maps_within_2x_expected_time": within,
        }

    ran = [r for r in rows if r["status"] == OK]
    return {
        "unique": pooled([r for r in ran if not _twinned(r)]),
        "symmetric": pooled([r for r in ran if _twinned(r)]),
        "not_run": [r["map"] for r in rows if r["status"] != OK],
    }


_RATES = ("success_rate", "false_confident_rate", "timeout_rate", "ambiguous_rate")


def _twinned(row: dict[str, Any]) -> bool:
    """Has the map places that look the same (symmetric by construction, or on its outer boundary by the
    analysis)?"""
    return bool(row["symmetric"] or row["ambiguous_outer"])


def _meets(row: dict[str, Any]) -> bool:
    """Issue 11's target for a map: success >= 0.95 and false-confident <= 0.01; a map with twins is to be
    reported ambiguous instead (in >= 0.95 of the runs), false-confident <= 0.01."""
    confident_ok = bool(row["false_confident_rate"] <= 0.01)
    if _twinned(row):
        return confident_ok and bool(row["ambiguous_rate"] >= 0.95)
    return confident_ok and bool(row["success_rate"] >= 0.95)


def family_table(rows: Sequence[dict[str, Any]], totals: dict[str, Any], runs: int) -> str:
    """The rows as a fixed-width table (one line per map) with the pooled totals below."""
    first = rows[0]
    header = (
        f"{'map':<16} {'kind':<11} {'verts':>6} {'circ':>6} {'holes':>5} {'sym':>3} |"
        f" {'success':>7} {'false':>6} {'timeout':>7} {'ambig':>5} | {'t med':>6} {'1st avg':>7} {'t exp':>6}"
        f" {'ratio':>5}"
    )
    lines = [
        f"family bench: {first['method']}, {runs} runs per map, noise {first['noise']:g}, seed {first['seed']}",
        header,
        "-" * len(header),
    ]
    for r in rows:
        facts = (
            f"{r['map']:<16} {r['kind']:<11} {r['vertices']:>6} {r['circumference']:>5.0f}m {r['holes']:>5}"
            f" {r['symmetry_order'] if r['symmetric'] else '~' if r['ambiguous'] else '-':>3} |"
        )
        if r["status"] != OK:
            lines.append(f"{facts} {r['status']}: {r['error']}"[:220])
            continue
        lines.append(
            f"{facts} {r['success_rate']:>7.2f} {r['false_confident_rate']:>6.2f} {r['timeout_rate']:>7.2f}"
            f" {r['ambiguous_rate']:>5.2f} |"
            f" {_seconds(r['localized']['time_median'])}  {_seconds(r['first_estimate']['time_mean'])}"
            f" {_seconds(r['expected_time_to_localize']['median'])} {_ratio(r['time_over_expected'])}"
        )
    for label in ("unique", "symmetric"):
        t = totals[label]
        if t["maps"]:
            lines.append(
                f"{label} maps: {t['maps']}, {t['runs']} runs: success {t['success_rate']:.2f}, false-confident"
                f" {t['false_confident_rate']:.2f}, timeout {t['timeout_rate']:.2f},"
                f" ambiguous {t['ambiguous_rate']:.2f};"
                f" {t['maps_meeting_target']}/{t['maps']} maps meet the target"
                + (
                    f", {t['maps_within_2x_expected_time']} localize within 2x the expected time"
                    if label == "unique"
                    else ""
                )
            )
    if totals["not_run"]:
        lines.append(f"not run: {', '.join(totals['not_run'])}")
    return "\n".join(lines)


def _seconds(value: float | None) -> str:
    return f"{value:>5.0f}s" if value is not None and np.isfinite(value) else f"{'-':>6}"


def _ratio(value: float | None) -> str:
    return f"{value:>5.2f}" if value is not None else f"{'-':>5}"
