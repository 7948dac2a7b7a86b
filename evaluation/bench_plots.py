"""PNG figures of the benches, in the spirit of the paper's: error histograms, an example run, the work
cycle's error over time, and the wall follower's MSE and mean velocity over a_mu and a_v.

matplotlib with the Agg backend (no display needed); imported only when ``--plot`` is given.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # before pyplot is imported: no display needed
import matplotlib.pyplot as plt
import numpy as np

from antnav.evaluation.bench import LocalizationResult
from antnav.evaluation.plotting import RunArtists
from antnav.localization.boundary_map import BoundaryMap
from antnav.localization.geometry import compose


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def error_histograms(results: Sequence[LocalizationResult], title: str, path: Path) -> Path:
    """Position and heading errors of the first estimate and at "localized" (the paper's figures 11-13)."""
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), constrained_layout=True)
    columns = [
        ("first estimate", [r.first_pos_err for r in results], [r.first_heading_err for r in results]),
        ("localized", [r.pos_err for r in results if r.localized], [r.heading_err for r in results if r.localized]),
    ]
    for row, (label, pos, heading) in enumerate(columns):
        for col, (values, unit, name) in enumerate([(pos, "m", "position"), (heading, "rad", "heading")]):
            ax = axes[row, col]
            v = np.array([x for x in values if not math.isnan(x)])
            if len(v):
                ax.hist(v, bins=20, color="tab:blue" if col == 0 else "tab:orange", alpha=0.8)
                ax.set_title(f"{label}: {name} error, mean {v.mean():.3f} {unit}, std {v.std():.3f}", fontsize=9)
            else:
                ax.set_title(f"{label}: no {name} errors", fontsize=9)
            ax.set_xlabel(f"{name} error [{unit}]")
            ax.set_ylabel("runs")
    fig.suptitle(title)
    return _save(fig, path)


def example_run(boundary: BoundaryMap, result: LocalizationResult, title: str, path: Path) -> Path:
    """One run: true path, odometry path (started at the true start pose), DPs, particles and estimate."""
    traj = result.trajectory
    if traj is None:
        raise ValueError("the example run was not recorded with keep_trajectory=True")
    fig, ax = plt.subplots(figsize=(8, 7))
    artists = RunArtists(ax, boundary)
    start = traj["start"]
    odom = np.array([compose(start, p) for p in traj["odom"][::10]])  # odom frame placed at the true start
    ax.plot(odom[:, 0], odom[:, 1], color="tab:red", lw=0.8, alpha=0.7, label="odometry")
    dps = traj["dominant_points"]
    if len(dps):
        placed = np.array([compose(start, (x, y, 0.0))[:2] for x, y in dps])
        ax.plot(placed[:, 0], placed[:, 1], "o-", color="tab:purple", ms=4, lw=1, label="dominant points")
    estimates = [e for e in traj["estimate"] if e is not None]
    artists.update(
        estimates=estimates[::10] + estimates[-1:],
        truths=[*traj["truth"][::10], traj["truth"][-1]],
        particles=traj["particles"],
        title=title,
    )
    ax.legend(loc="upper right", fontsize="small")
    return _save(fig, path)


def work_errors(results: Sequence[LocalizationResult], title: str, path: Path) -> Path:
    """Position error over time after localization while working away from the boundary and back."""
    fig, ax = plt.subplots(figsize=(10, 4.5))
    colours = {"work": "tab:orange", "return_to_boundary": "tab:red", "localized": "tab:green"}
    for r in results:
        if not r.work_samples:
            continue
        t = np.array([s[0] for s in r.work_samples]) - r.work_samples[0][0]
        e = np.array([s[1] for s in r.work_samples])
        ax.plot(t, e, color="tab:gray", lw=0.6, alpha=0.6)
        phases = [s[3] for s in r.work_samples]
        for phase, colour in colours.items():
            mask = np.array([p == phase for p in phases])
            ax.plot(t[mask], e[mask], ".", color=colour, ms=1.5)
    for phase, colour in colours.items():
        ax.plot([], [], ".", color=colour, label=phase.replace("_", " "))
    ax.set_xlabel("time since localized [s]")
    ax.set_ylabel("position error [m]")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize="small")
    return _save(fig, path)


def wall_follower_figures(rows: Sequence[Mapping[str, Any]], title: str, directory: Path) -> list[Path]:
    """Per noise factor: MSE and mean velocity over a_mu, one line per a_v (the paper's figures 5-7)."""
    out = []
    for noise in sorted({r["noise"] for r in rows}):
        fig, (mse_ax, v_ax) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
        cells = [r for r in rows if r["noise"] == noise]
        for a_v in sorted({r["a_v"] for r in cells}):
            line = sorted((r for r in cells if r["a_v"] == a_v), key=lambda r: r["a_mu"])
            a_mu = [r["a_mu"] for r in line]
            mse_ax.plot(a_mu, [r["mse"] for r in line], "o-", label=f"a_v = {a_v:g}")
            v_ax.plot(a_mu, [r["v_mean"] for r in line], "o-", label=f"a_v = {a_v:g}")
        mse_ax.set_xlabel("a_mu")
        mse_ax.set_ylabel("MSE [m^2]")
        v_ax.set_xlabel("a_mu")
        v_ax.set_ylabel("mean velocity [m/s]")
        mse_ax.legend(fontsize="small")
        fig.suptitle(f"{title}, noise {100 * noise:g} %")
        out.append(_save(fig, directory / f"wall-follower-noise-{round(100 * noise):02d}.png"))
    return out
