"""The report's figures: curves, archives, operators, descriptor errors.

Each function takes the tidy table (:func:`bdlab.ablation.tidy.collect`) or
the runs' folders and returns a matplotlib figure; :func:`write_figures`
writes every figure of a report once, as ``figures/<task>_<name>.png``.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from bdlab.ablation.tidy import (
    NAMES,
    arms_of,
    collect,
    descriptor_errors,
    errors_recorded,
    median_seed,
    operators_used,
    series,
)
from bdlab.archive import Archive
from bdlab.io import atomic_path, read_json_object
from bdlab.metrics import GROWING, TARGETED, TARGETS

CURVES = ("qd_score", "coverage_frac", "max_fitness", "median_fitness")


UNITS = {"x": "m", "y": "m"}
"""Units of the tasks' descriptors (the others are fractions of the episode)."""


FIGURES = (
    "curves",
    "compute",
    "compute_time",
    "archives",
    "operators",
    "descriptor_error",
    "final_archives",
)
"""The report's figures per task: ``figures/<task>_<name>.png``."""


def colours(arms) -> dict[str, tuple]:
    """One tab10 colour per arm, in order."""
    cmap = plt.get_cmap("tab10")
    return {arm: cmap(i % 10) for i, arm in enumerate(arms)}


FLAT = 1e-4
"""A metric whose values all lie within this fraction of their size is drawn
as flat: point-omni's max fitness sits within 0.004 of its optimum 100 for
every arm, and a plot scaled to that spread shows arms 'differing'."""


def _flat(values: np.ndarray) -> bool:
    """True when every value is the same to within :data:`FLAT` (a flat metric)."""
    values = values[np.isfinite(values)]
    if not len(values):
        return False
    spread = values.max() - values.min()
    return bool(spread <= FLAT * max(1.0, abs(values).max()))


def plot_arm_curves(rows, task: str, x: str = "evaluations", metrics=CURVES):
    """``metrics`` against ``x``, per arm: median line and interquartile band
    over seeds, one colour per arm.

    For time-like ``x`` each generation sits at its median over seeds. A metric
    that every arm holds at one value (within :data:`FLAT` of its size) says so
    instead of drawing a spread nobody could read off.

    Args:
        rows: the tidy table.
        task: the task.
        x: a metrics.csv column: evaluations, env_steps, wall_time_s.
        metrics: the metrics.csv columns to draw, one panel each.

    Returns:
        The figure.
    """
    arms = arms_of(rows, task)
    colour = colours(arms)
    fig, axes = plt.subplots(
        1, len(metrics), figsize=(4.2 * len(metrics), 3.5), squeeze=False
    )
    for ax, metric in zip(axes[0], metrics, strict=True):
        everything = []
        for arm in arms:
            _, values = series(rows, task, arm, metric)
            xs = np.median(series(rows, task, arm, x)[1], axis=0)
            q1, med, q3 = np.nanpercentile(values, [25, 50, 75], axis=0)
            ax.plot(xs, med, color=colour[arm], label=f"{arm} (n={len(values)})")
            ax.fill_between(xs, q1, q3, color=colour[arm], alpha=0.25, linewidth=0)
            everything.append(values[:, len(values[0]) // 10 :].ravel())
        ax.ticklabel_format(axis="y", useOffset=False, style="plain")
        tail = np.concatenate(everything)
        if _flat(tail):
            value = float(np.nanmedian(tail))
            within = FLAT * max(1.0, abs(value))  # as _flat measures it
            ax.set_ylim(value - max(1.0, within), value + max(1.0, within))
            ax.text(
                0.5,
                0.5,
                f"all arms at {value:,.4g} (within {within:.2g})\n(after the first tenth)",
                transform=ax.transAxes,
                ha="center",
                va="center",
            )
        ax.set_xlabel(NAMES.get(x, x))
        ax.set_ylabel(NAMES.get(metric, metric))
        ax.set_title(f"{NAMES.get(metric, metric)} vs {NAMES.get(x, x)}")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{task}: median and interquartile range over seeds")
    fig.tight_layout()
    return fig


def snapshot_at(folder: Path, fraction: float) -> Archive:
    """The archive snapshot of a run taken when ``fraction`` of its budget was
    spent (the first one at or after it: snapshots fall on generation ends);
    at 1.0 the final archive."""
    if fraction >= 1.0 and (folder / "archive_final.npz").exists():
        return Archive.load(folder / "archive_final.npz")
    total = read_json_object(folder / "config.json", "the run's config")["evaluations"]
    target = math.ceil(fraction * total)
    taken = sorted(int(p.stem.split("_")[1]) for p in folder.glob("archive_[0-9]*.npz"))
    after = [e for e in taken if e >= target]
    if not after:
        raise FileNotFoundError(
            f"{folder} has no snapshot at {fraction:g} of its budget"
        )
    return Archive.load(folder / f"archive_{after[0]}.npz")


def descriptor_axes(task_name: str):
    """Axis labels (name and unit) and raw bounds of a task's first two
    descriptors, for plotting normalised archives in the task's units."""
    from bdlab.tasks import get_task

    task = get_task(task_name)
    labels, bounds = [], []
    for i in range(min(2, task.descriptor_dim)):
        name = task.descriptor_names[i]
        unit = UNITS.get(name, "fraction of steps")
        labels.append(f"{name.replace('_', ' ')} ({unit})")
        bounds.append((task.descriptor_low[i], task.descriptor_high[i]))
    return tuple(labels), tuple(bounds)


def _archive_grid(cells, task: str, titles=None):
    """Archives ``cells[i][j]`` on one colour scale, in the task's units."""
    from bdlab.plotting import plot_archive

    fits = [a.fitness[a.filled] for row in cells for a in row if a.filled.any()]
    vmin = min(f.min() for f in fits) if fits else 0
    vmax = max(f.max() for f in fits) if fits else 1
    labels, bounds = descriptor_axes(task)
    n_rows, n_cols = len(cells), len(cells[0])
    fig, axes = plt.subplots(
        n_rows, n_cols, figsize=(4.6 * n_cols, 4 * n_rows), squeeze=False
    )
    for i, row in enumerate(cells):
        for j, archive in enumerate(row):
            plot_archive(
                archive,
                ax=axes[i, j],
                vmin=vmin,
                vmax=vmax,
                title=titles[i][j],
                labels=labels,
                bounds=bounds,
            )
    fig.tight_layout()
    return fig


def _title(archive: Archive, head: str) -> str:
    fit = archive.fitness[archive.filled]
    return f"{head}\nQD-score {fit.sum():,.0f}, {archive.filled_cells} cells"


def plot_archives(
    ablation, runs_dir: Path, task: str, rows=None, fractions=(0.1, 0.5, 1.0)
):
    """The archives of each arm's median-QD seed at ``fractions`` of the
    budget (thesis Fig. 5.2 and 5.4), one shared colour scale."""
    rows = collect(ablation, runs_dir) if rows is None else rows
    cells, titles = [], []
    for arm in ablation.arms:
        seed = median_seed(rows, task, arm.name)
        folder = ablation.job(arm.name, task, seed).folder(runs_dir)
        row = [snapshot_at(folder, f) for f in fractions]
        cells.append(row)
        head = f"{arm.title} (median seed {seed}), "
        titles.append(
            [
                _title(a, head + ("end" if f >= 1 else f"{f:g} of budget"))
                for a, f in zip(row, fractions, strict=True)
            ]
        )
    return _archive_grid(cells, task, titles)


def plot_final_archives(ablation, runs_dir: Path, task: str):
    """Appendix: every seed's final archive, one row per arm."""
    cells, titles = [], []
    for arm in ablation.arms:
        row = [
            snapshot_at(ablation.job(arm.name, task, s).folder(runs_dir), 1.0)
            for s in ablation.seeds
        ]
        cells.append(row)
        titles.append(
            [
                _title(a, f"{arm.title}, seed {s}")
                for a, s in zip(row, ablation.seeds, strict=True)
            ]
        )
    return _archive_grid(cells, task, titles)


def plot_operators(rows, task: str):
    """New cells and improvements per operator, summed over generations
    (median over seeds): which operator grows the archive (thesis Fig. 4.3)."""
    arms = arms_of(rows, task)
    operators = operators_used(rows, task) or list(GROWING[:1])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    width = 0.8 / len(operators)
    for ax, kind in zip(axes, ("new_cells", "improvements"), strict=True):
        for k, op in enumerate(operators):
            medians = [
                np.median(series(rows, task, arm, f"{op}_{kind}")[1].sum(axis=1))
                for arm in arms
            ]
            ax.bar(np.arange(len(arms)) + k * width, medians, width, label=op)
        ax.set_xticks(
            np.arange(len(arms)) + width * (len(operators) - 1) / 2, arms, rotation=20
        )
        ax.set_ylabel(f"{kind.replace('_', ' ')} (sum over the run)")
        ax.set_title(kind.replace("_", " ") + " per operator (median over seeds)")
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend()
    fig.tight_layout()
    return fig


def plot_descriptor_errors(rows, task: str):
    """Descriptor error against evaluations, one panel per targeted operator
    that had a target in some arm: median and interquartile band over seeds of
    each generation's mean ||target - achieved|| (thesis section 5.2's greedy
    actors, DCG-ME's and DCRL-ME's "distance to target")."""
    arms = arms_of(rows, task)
    colour = colours(arms)
    found = {
        op: {
            arm: v
            for arm in arms
            if (v := descriptor_errors(rows, task, arm, op)) is not None
        }
        for op in TARGETED
    }
    found = {op: by_arm for op, by_arm in found.items() if by_arm}
    fig, axes = plt.subplots(
        1, max(1, len(found)), figsize=(max(8.4, 4.2 * len(found)), 3.5), squeeze=False
    )
    if not found:
        why = "no arm's offspring had a target descriptor"
        if not errors_recorded(rows, task):
            why = "these runs predate the descriptor-error columns of metrics.csv"
        ax = axes[0, 0]
        ax.text(0.5, 0.5, why, transform=ax.transAxes, ha="center", va="center")
        axes[0, 0].set_axis_off()
    for ax, (op, by_arm) in zip(axes[0], found.items(), strict=False):
        for arm, values in by_arm.items():
            evals = series(rows, task, arm, "evaluations")[0]
            with warnings.catch_warnings():  # generations without a target
                warnings.simplefilter("ignore", RuntimeWarning)
                q1, med, q3 = np.nanpercentile(values, [25, 50, 75], axis=0)
            label = f"{arm} (n={len(values)})"
            ax.plot(evals, med, ".-", ms=3, color=colour[arm], label=label)
            ax.fill_between(evals, q1, q3, color=colour[arm], alpha=0.25, linewidth=0)
        ax.set_xlabel("evaluations")
        ax.set_ylabel("||target - achieved|| (descriptors in [0, 1])")
        ax.set_title(TARGETS[op].replace(" (", "\n("), fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{task}: descriptor error, median and interquartile range over seeds")
    fig.tight_layout()
    return fig


def save_figure(fig, path: Path) -> None:
    """Write ``fig`` to ``path`` as a PNG (atomically)."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)


def write_figures(folder: Path, ablation, rows, runs_dir: Path) -> dict[str, Path]:
    """Write every figure of the report once, as
    ``figures/<task>_<name>.png`` (:data:`FIGURES`).

    Args:
        folder: the report folder.
        ablation: the ablation.
        rows: the tidy table.
        runs_dir: the runs' folder (for the archives).

    Returns:
        The figures' paths by ``<task>_<name>``.
    """
    figures = folder / "figures"
    figures.mkdir(exist_ok=True)
    paths = {}
    for task in ablation.tasks:
        makers = {
            "curves": lambda t=task: plot_arm_curves(rows, t),
            "compute": lambda t=task: plot_arm_curves(
                rows, t, "env_steps", ("qd_score", "coverage_frac")
            ),
            "compute_time": lambda t=task: plot_arm_curves(
                rows, t, "wall_time_s", ("qd_score", "coverage_frac")
            ),
            "archives": lambda t=task: plot_archives(ablation, runs_dir, t, rows),
            "operators": lambda t=task: plot_operators(rows, t),
            "descriptor_error": lambda t=task: plot_descriptor_errors(rows, t),
            "final_archives": lambda t=task: plot_final_archives(ablation, runs_dir, t),
        }
        for name in FIGURES:
            fig = makers[name]()
            path = figures / f"{task}_{name}.png"
            save_figure(fig, path)
            plt.close(fig)
            paths[f"{task}_{name}"] = path
    return paths
