"""Reports of ablations: curves, archives, operator contributions, statistics.

The ``ablation_report`` notebook calls these functions; each takes the tidy
table of all runs (:func:`collect`) or the runs' folders, and returns a figure
or a table, so the notebook only orchestrates and a test can check each one.

Statistics follow QD practice: final values as median and interquartile range
over seeds; each arm against the ablation's named baseline with a two-sided
Mann-Whitney U test on the final QD-score, coverage and median fitness,
Holm's step-down correction over the k - 1 tests of each metric, and the
Vargha-Delaney A12 effect size (A12 = P(X > Y) + P(X = Y) / 2; 0.5 is no
effect, > 0.71 a large one). With few seeds even a total separation cannot
reach p < 0.05, so every test also shows the smallest p its seed counts allow.
All pairs follow as a secondary table, on the final QD-score and on the
QD-score at half the budget (where archives fill before the end, the final
values tie and only the pace differs). Arms are compared at equal evaluations
(the budget); the compute table and the curves against env steps and wall
time show what each arm cost.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import warnings
from datetime import UTC, datetime
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from bdlab.archive import Archive
from bdlab.io import (
    atomic_path,
    read_json_object,
    read_metrics,
    strip_paths,
    without_images,
    write_bytes,
    write_json,
)
from bdlab.manifest import (
    git_state,
    lock_hash,
    package_versions,
    project_root,
    recorded_cpu_s,
)
from bdlab.metrics import TARGETED, complete_row

CURVES = ("qd_score", "coverage_frac", "max_fitness", "median_fitness")
FINAL = ("qd_score", "coverage_frac", "filled_cells", "max_fitness", "median_fitness")
TESTED = ("qd_score", "coverage_frac", "median_fitness")
"""Final metrics tested against the baseline."""
OPERATORS = ("ga", "pg", "greedy", "ai")
"""Operators whose offspring enter the archive after the initial population
(``ai``: DCRL-ME's injected actors); the operator figure shows those that made
any offspring."""
TARGET_NAMES = {
    "pg": (
        "PG offspring (target: their goal, the parent's descriptor or, in "
        "bd-pga-explore, an empty cell's)"
    ),
    "greedy": "greedy actors (target: their own)",
    "ai": "injected actors (target: the injected descriptor)",
    "dc": "conditioned-actor rollouts (target: a filled cell's descriptor)",
}
NAMES = {
    "qd_score": "QD-score",
    "coverage_frac": "coverage",
    "filled_cells": "cells",
    "max_fitness": "max fitness",
    "median_fitness": "median fitness",
    "evaluations": "evaluations",
    "env_steps": "env steps",
    "wall_time_s": "wall time (s)",
}
"""Readable names of metrics.csv columns."""
FORMATS = {
    "qd_score": "{:,.0f}",
    "coverage_frac": "{:.3f}",
    "filled_cells": "{:.0f}",
    "max_fitness": "{:,.2f}",
    "median_fitness": "{:,.2f}",
}
"""One number format per column of the final table."""
UNITS = {"x": "m", "y": "m"}
"""Units of the tasks' descriptors (the others are fractions of the episode)."""


# ------------------------------------------------------------------ folders


def new_report_folder(reports_dir: Path, ablation) -> tuple[Path, Path]:
    """``(final, partial)``: the name of a new report,
    ``reports/<ablation>/<date>_<sha>[-dirty]_<tasks>_<budget>`` (an existing
    report is never reused: a ``-2``, ``-3`` ... suffix), and the hidden, empty
    folder ``.<name>.partial`` beside it in which the report is built.
    :func:`finalise_report` renames it to ``final`` once the report is whole,
    so a stopped report step leaves no half-made report (its partial folder
    is removed by the next report step of that name)."""
    import shutil

    state = git_state(project_root())
    sha = (state["git_sha"] or "nogit")[:7] + ("-dirty" if state["git_dirty"] else "")
    date = datetime.now().strftime("%Y-%m-%d")
    tasks = "+".join(ablation.tasks)
    base = Path(reports_dir) / ablation.name / f"{date}_{sha}_{tasks}_{ablation.budget}"
    folder, k = base, 1
    while folder.exists():
        k += 1
        folder = base.with_name(f"{base.name}-{k}")
    partial = folder.with_name(f".{folder.name}.partial")
    if partial.exists():  # left by a report step that was stopped
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    return folder, partial


# ------------------------------------------------------------------ data


def collect(ablation, runs_dir: Path) -> list[dict]:
    """The tidy table: one row per (arm, task, seed, generation), every
    metrics.csv column plus ``arm``, ``task``, ``seed``. Runs made before the
    conditioned actor's operators existed get their counts (0); their
    descriptor errors stay absent (not recorded), per run."""
    rows = []
    for job in ablation.jobs():
        path = job.folder(runs_dir) / "metrics.csv"
        if not path.exists():
            raise FileNotFoundError(
                f"run {job.arm.name} {job.task} s{job.seed}: {path} missing"
            )
        status = read_json_object(
            path.parent / "manifest.json", "the run's manifest"
        ).get("status")
        if status != "finished":
            raise ValueError(
                f"run {job.arm.name} {job.task} s{job.seed} in {path.parent} is "
                f"{status!r}, not finished: a report compares finished runs only"
            )
        m = read_metrics(path)
        for i in range(len(m["generation"])):
            rows.append(complete_row(
                {"arm": job.arm.name, "task": job.task, "seed": job.seed}
                | {k: float(v[i]) for k, v in m.items()},
                errors=False,
            ))  # fmt: skip
    return rows


def write_table(path: Path, rows: list[dict]) -> None:
    import csv
    import io

    buf = io.StringIO()
    columns = list(dict.fromkeys(key for row in rows for key in row))  # runs of
    # several bdlab versions: every column, empty where a run did not record it
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_bytes(path, buf.getvalue().encode())


def series(rows, task, arm, metric):
    """``(evaluations (G,), values (seeds, G))`` of one arm on one task."""
    mine = [r for r in rows if r["task"] == task and r["arm"] == arm]
    seeds = sorted({r["seed"] for r in mine})
    per_seed = [[r for r in mine if r["seed"] == s] for s in seeds]
    length = min(len(p) for p in per_seed)
    evals = np.array([r["evaluations"] for r in per_seed[0][:length]])
    values = np.array([[r[metric] for r in p[:length]] for p in per_seed])
    return evals, values


def finals(rows, task, arm, metric, fraction: float = 1.0) -> np.ndarray:
    """The value of ``metric`` of each seed at the end of the first generation
    that spent ``fraction`` of the arm's evaluations (1: the final value)."""
    evals, values = series(rows, task, arm, metric)
    return values[:, at_fraction(evals, fraction)]


def at_fraction(evals: np.ndarray, fraction: float) -> int:
    """Index of the first generation whose evaluations reach ``fraction`` of
    the last one's (the budget, in a finished run)."""
    return int(np.searchsorted(evals, fraction * evals[-1] - 1e-9))


def arms_of(rows, task) -> list[str]:
    return list(dict.fromkeys(r["arm"] for r in rows if r["task"] == task))


# ------------------------------------------------------------------ figures


def colours(arms) -> dict[str, tuple]:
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


def plot_curves(rows, task: str, x: str = "evaluations", metrics=CURVES):
    """``metrics`` against ``x`` (a metrics.csv column: evaluations, env_steps,
    wall_time_s): median line and interquartile band over seeds, one colour
    per arm. For time-like ``x`` each generation sits at its median over seeds.
    A metric that every arm holds at one value (within :data:`FLAT` of its
    size) says so instead of drawing a spread nobody could read off."""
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
            ax.text(0.5, 0.5, f"all arms at {value:,.4g} (within {within:.2g})\n"
                    "(after the first tenth)",
                    transform=ax.transAxes, ha="center", va="center")  # fmt: skip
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


def median_seed(rows, task: str, arm: str) -> int:
    """The seed whose final QD-score is the median of the arm's (the lower of
    the two middle ones for an even number of seeds; ties by seed)."""
    mine = [r for r in rows if r["task"] == task and r["arm"] == arm]
    final = {}
    for r in mine:
        final[int(r["seed"])] = r["qd_score"]  # rows are in generation order
    ranked = sorted(final, key=lambda s: (final[s], s))
    return ranked[(len(ranked) - 1) // 2]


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
            plot_archive(archive, ax=axes[i, j], vmin=vmin, vmax=vmax,
                         title=titles[i][j], labels=labels, bounds=bounds)  # fmt: skip
    fig.tight_layout()
    return fig


def _title(archive: Archive, head: str) -> str:
    fit = archive.fitness[archive.filled]
    return f"{head}\nQD-score {fit.sum():,.0f}, {archive.filled_cells} cells"


def plot_archives(ablation, runs_dir: Path, task: str, rows=None,
                  fractions=(0.1, 0.5, 1.0)):  # fmt: skip
    """The archives of each arm's median-QD seed at ``fractions`` of the
    budget (thesis Fig. 5.2 and 5.4), one shared colour scale."""
    rows = collect(ablation, runs_dir) if rows is None else rows
    cells, titles = [], []
    for arm in ablation.arms:
        seed = median_seed(rows, task, arm.name)
        folder = _job(ablation, arm, task, seed).folder(runs_dir)
        row = [snapshot_at(folder, f) for f in fractions]
        cells.append(row)
        titles.append([
            _title(a, f"{arm.title} (median seed {seed}), "
                      + ("end" if f >= 1 else f"{f:g} of budget"))
            for a, f in zip(row, fractions, strict=True)
        ])  # fmt: skip
    return _archive_grid(cells, task, titles)


def plot_final_archives(ablation, runs_dir: Path, task: str):
    """Appendix: every seed's final archive, one row per arm."""
    cells, titles = [], []
    for arm in ablation.arms:
        row = [
            snapshot_at(_job(ablation, arm, task, s).folder(runs_dir), 1.0)
            for s in ablation.seeds
        ]
        cells.append(row)
        titles.append([_title(a, f"{arm.title}, seed {s}")
                       for a, s in zip(row, ablation.seeds, strict=True)])  # fmt: skip
    return _archive_grid(cells, task, titles)


def _job(ablation, arm, task, seed):
    return next(
        j
        for j in ablation.jobs()
        if j.arm.name == arm.name and j.task == task and j.seed == seed
    )


def _operators(rows, task: str, operators=OPERATORS) -> list[str]:
    """Those of ``operators`` that made offspring in some run of ``task``."""
    return [
        op for op in operators
        if any(r.get(f"{op}_candidates", 0) for r in rows if r["task"] == task)
    ]  # fmt: skip


def operator_table(rows, task: str) -> list[dict]:
    """Per arm and operator with offspring: the evaluations it spent (summed
    over the run) and the share of them that filled an empty cell or replaced
    a worse elite, each the median over the seeds where it made any. It says
    what an evaluation of each operator was worth, which the final metrics
    alone do not."""
    table = []
    for arm in arms_of(rows, task):
        for op in _operators(rows, task, OPERATORS + ("dc",)):
            candidates, new, improved = (
                series(rows, task, arm, f"{op}_{kind}")[1].sum(axis=1)
                for kind in ("candidates", "new_cells", "improvements")
            )
            if not candidates.any():
                continue
            made = candidates > 0
            table.append({
                "arm": arm, "operator": op, "seeds": int(made.sum()),
                "candidates": float(np.median(candidates[made])),
                "new_rate": float(np.median(new[made] / candidates[made])),
                "improved_rate": float(np.median(improved[made] / candidates[made])),
            })  # fmt: skip
    return table


def operator_markdown(rows, task: str) -> list[str]:
    """stats.md's table of :func:`operator_table`."""
    lines = ["### Operators (median over seeds)", "",
             "What each operator's evaluations bought: offspring evaluated over "
             "the run, and the share of them that filled an empty cell or "
             "replaced a worse elite, over the seeds where the operator made "
             "any. `dc` rollouts never enter the archive.", "",
             "| arm | operator | seeds | evaluations | new cells / evaluation "
             "| improvements / evaluation |",
             "| --- | --- | ---: | ---: | ---: | ---: |"]  # fmt: skip
    for e in operator_table(rows, task):
        lines.append(
            f"| {e['arm']} | {e['operator']} | {e['seeds']} | {e['candidates']:,.0f} | "
            f"{e['new_rate']:.3f} | {e['improved_rate']:.3f} |"
        )
    return lines + [""]


def plot_operators(rows, task: str):
    """New cells and improvements per operator, summed over generations
    (median over seeds): which operator grows the archive (thesis Fig. 4.3)."""
    arms = arms_of(rows, task)
    operators = _operators(rows, task) or list(OPERATORS[:1])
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


def _arms_without_errors(rows, task) -> list[str]:
    """The arms of ``task`` with a run that lacks metrics.csv's
    descriptor-error columns (made before they existed)."""
    return [
        arm for arm in arms_of(rows, task)
        if any("pg_descriptor_error" not in r for r in rows
               if r["task"] == task and r["arm"] == arm)
    ]  # fmt: skip


def _errors_recorded(rows, task) -> bool:
    """Whether every run of the task has the descriptor-error columns."""
    return not _arms_without_errors(rows, task)


def _errors(rows, task, arm, op) -> np.ndarray | None:
    """``(seeds, G)`` descriptor errors of ``op`` in one arm (NaN where a
    generation had no such offspring); None when no generation of any seed has
    one (or the runs predate the column)."""
    metric = f"{op}_descriptor_error"
    mine = [r for r in rows if r["task"] == task and r["arm"] == arm]
    if not mine or any(metric not in r for r in mine):
        return None
    values = series(rows, task, arm, metric)[1]
    return values if np.isfinite(values).any() else None


def descriptor_error_table(rows, task: str) -> list[dict]:
    """Per arm and targeted operator that had a target: each seed's mean
    descriptor error ||target - achieved|| over the whole run and over its last
    tenth of generations, as median [Q1, Q3] over the seeds that had one."""
    table = []
    for arm in arms_of(rows, task):
        for op in TARGETED:
            values = _errors(rows, task, arm, op)
            if values is None:
                continue
            tail = values[:, int(0.9 * values.shape[1]) :]
            entry = {"arm": arm, "operator": op}
            for key, part in (("run", values), ("last_tenth", tail)):
                per_seed = [
                    np.mean(v[np.isfinite(v)]) for v in part if np.isfinite(v).any()
                ]
                entry[key] = (
                    tuple(float(q) for q in np.percentile(per_seed, [50, 25, 75]))
                    if per_seed else None
                )  # fmt: skip
                entry[f"{key}_seeds"] = len(per_seed)
            table.append(entry)
    return table


def plot_descriptor_errors(rows, task: str):
    """Descriptor error against evaluations, one panel per targeted operator
    that had a target in some arm: median and interquartile band over seeds of
    each generation's mean ||target - achieved|| (thesis section 5.2's greedy
    actors, DCG-ME's and DCRL-ME's "distance to target")."""
    arms = arms_of(rows, task)
    colour = colours(arms)
    found = {
        op: {arm: v for arm in arms if (v := _errors(rows, task, arm, op)) is not None}
        for op in TARGETED
    }
    found = {op: by_arm for op, by_arm in found.items() if by_arm}
    fig, axes = plt.subplots(
        1, max(1, len(found)), figsize=(max(8.4, 4.2 * len(found)), 3.5), squeeze=False
    )
    if not found:
        why = (
            "no arm's offspring had a target descriptor" if _errors_recorded(rows, task)
            else "these runs predate the descriptor-error columns of metrics.csv"
        )  # fmt: skip
        axes[0, 0].text(0.5, 0.5, why, transform=axes[0, 0].transAxes,
                        ha="center", va="center")  # fmt: skip
        axes[0, 0].set_axis_off()
    for ax, (op, by_arm) in zip(axes[0], found.items(), strict=False):
        for arm, values in by_arm.items():
            evals = series(rows, task, arm, "evaluations")[0]
            with warnings.catch_warnings():  # generations without a target
                warnings.simplefilter("ignore", RuntimeWarning)
                q1, med, q3 = np.nanpercentile(values, [25, 50, 75], axis=0)
            ax.plot(evals, med, ".-", ms=3, color=colour[arm],
                    label=f"{arm} (n={len(values)})")  # fmt: skip
            ax.fill_between(evals, q1, q3, color=colour[arm], alpha=0.25, linewidth=0)
        ax.set_xlabel("evaluations")
        ax.set_ylabel("||target - achieved|| (descriptors in [0, 1])")
        ax.set_title(TARGET_NAMES[op].replace(" (", "\n("), fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{task}: descriptor error, median and interquartile range over seeds")
    fig.tight_layout()
    return fig


def save_figure(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)


# ------------------------------------------------------------------ statistics


def a12(x, y) -> float:
    """Vargha-Delaney A12: P(X > Y) + P(X = Y) / 2."""
    x, y = np.asarray(x)[:, None], np.asarray(y)[None, :]
    return float((x > y).mean() + 0.5 * (x == y).mean())


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjusted p-values (family-wise error), in input order."""
    p = np.asarray(p_values, dtype=float)
    p = np.where(np.isnan(p), 1.0, p)  # no test (e.g. NaN finals): no evidence
    order = np.argsort(p)
    adjusted = np.empty_like(p)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, (len(p) - rank) * p[i])
        adjusted[i] = min(1.0, running)
    return adjusted


EXACT_LIMIT = 200_000
"""Permutations up to which a tied Mann-Whitney test is computed exactly."""


def mann_whitney(x, y):
    """Two-sided Mann-Whitney U and its p: exact without ties, an exact
    permutation test with ties (up to EXACT_LIMIT arrangements), else the
    normal approximation. Exact p-values can never go below
    :func:`smallest_p`."""
    from scipy.stats import PermutationMethod, mannwhitneyu

    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(np.unique(np.concatenate([x, y]))) == len(x) + len(y):
        method = "exact"
    elif math.comb(len(x) + len(y), len(x)) <= EXACT_LIMIT:
        method = PermutationMethod(n_resamples=np.inf)
    else:
        method = "asymptotic"
    result = mannwhitneyu(x, y, alternative="two-sided", method=method)
    return float(result.statistic), float(result.pvalue)


def smallest_p(n_a: int, n_b: int) -> float:
    """The smallest two-sided Mann-Whitney p that samples of these sizes can
    give at all: a complete separation, 2 / C(n_a + n_b, n_a)."""
    return min(1.0, 2 / math.comb(n_a + n_b, n_a))


def final_table(rows, task: str) -> list[dict]:
    """Median and interquartile range of the final metrics of each arm."""
    table = []
    for arm in arms_of(rows, task):
        entry = {"arm": arm, "seeds": len(finals(rows, task, arm, "qd_score"))}
        for metric in FINAL:
            q1, med, q3 = np.nanpercentile(
                finals(rows, task, arm, metric), [25, 50, 75]
            )
            entry[metric] = (float(med), float(q1), float(q3))
        table.append(entry)
    return table


def _mwu(rows, task, a, b, metric, fraction: float = 1.0) -> dict:
    x = finals(rows, task, a, metric, fraction)
    y = finals(rows, task, b, metric, fraction)
    if np.isnan(x).any() or np.isnan(y).any():
        u, p = float("nan"), float("nan")  # an empty archive has no median
    elif len(set(x) | set(y)) == 1:
        u, p = len(x) * len(y) / 2, 1.0  # identical constants: no evidence
    else:
        u, p = mann_whitney(x, y)
    return {"a": a, "b": b, "metric": metric, "n_a": len(x), "n_b": len(y),
            "U": float(u), "p": float(p), "a12": a12(x, y),
            "p_min": smallest_p(len(x), len(y))}  # fmt: skip


def baseline_tests(rows, task: str, baseline: str, metric: str = "qd_score"):
    """Each arm against ``baseline`` on the final ``metric``: Mann-Whitney U
    (two-sided), Holm over the k - 1 tests, A12 of the arm over the baseline,
    and the smallest p (raw and after Holm) those seed counts allow."""
    others = [arm for arm in arms_of(rows, task) if arm != baseline]
    tests = [_mwu(rows, task, arm, baseline, metric) for arm in others]
    for t, adjusted in zip(tests, holm([t["p"] for t in tests]), strict=True):
        t["p_holm"] = float(adjusted)
        t["p_holm_min"] = min(1.0, t["p_min"] * len(tests))
    return tests


def pairwise_tests(
    rows, task: str, metric: str = "qd_score", fraction: float = 1.0
) -> list[dict]:
    """Mann-Whitney U (two-sided) on the final ``metric`` of every pair of arms
    (or its value once ``fraction`` of the budget was spent), Holm-corrected
    over all pairs, with A12 (of the first arm over the second)."""
    arms = arms_of(rows, task)
    pairs = itertools.combinations(arms, 2)
    tests = [_mwu(rows, task, a, b, metric, fraction) for a, b in pairs]
    for test, adjusted in zip(tests, holm([t["p"] for t in tests]), strict=True):
        test["p_holm"] = float(adjusted)
    return tests


def compute_table(ablation, rows, task: str, runs_dir=None) -> list[dict]:
    """What each arm cost, median over seeds: evaluations, env steps, wall
    seconds, CPU seconds (from the run manifests, where recorded), generations,
    critic steps and PG gradient steps."""
    table = []
    for arm in ablation.arms:
        cpu = []
        for seed in ablation.seeds if runs_dir is not None else ():
            folder = _job(ablation, arm, task, seed).folder(runs_dir)
            manifest = read_json_object(folder / "manifest.json", "the run's manifest")
            cpu.append(recorded_cpu_s(manifest))
        config = _job(ablation, arm, task, ablation.seeds[0]).config()
        gens = series(rows, task, arm.name, "generation")[1]
        pg = series(rows, task, arm.name, "pg_candidates")[1].sum(axis=1)
        learns = config.spec.critic is not None
        entry = {"arm": arm.name}
        for key in ("evaluations", "env_steps", "wall_time_s"):
            entry[key] = float(np.median(finals(rows, task, arm.name, key)))
        entry["generations"] = float(np.median(gens[:, -1] + 1))
        entry["critic_steps"] = (
            float(np.median(gens[:, -1])) * config.rl.critic_steps if learns else 0.0
        )
        entry["pg_steps"] = float(np.median(pg)) * config.rl.pg_steps
        entry["reward_offset"] = config.critic_reward_offset() if learns else None
        known = [c for c in cpu if c is not None]
        entry["cpu_s"] = float(np.median(known)) if known else None
        entry["cpu_runs"] = (len(known), len(cpu))
        table.append(entry)
    return table


def config_differences(ablation, task: str) -> dict[str, dict]:
    """For each arm, the settings whose value differs from the baseline arm's
    (dotted paths, seed 0's config): what the comparison with the baseline
    varies. An empty dict is the baseline itself or an identical arm."""

    def flat(config):
        out = {}
        for key, value in config.to_dict().items():
            if isinstance(value, dict):
                out |= {f"{key}.{k}": v for k, v in value.items()}
            else:
                out[key] = value
        if config.spec.critic is not None:  # no critic: no reward transform
            out["critic reward offset"] = config.critic_reward_offset()
        return out

    seed = ablation.seeds[0]
    base = flat(_job(ablation, ablation.arm(ablation.baseline), task, seed).config())
    diffs = {}
    for arm in ablation.arms:
        mine = flat(_job(ablation, arm, task, seed).config())
        diffs[arm.name] = {
            k: (base.get(k), v) for k, v in mine.items() if base.get(k) != v
        }
    return diffs


def offset_mismatch(ablation, task: str) -> str | None:
    """A warning when the arms that train a critic do not all use the same
    reward offset (then a comparison also varies the reward transform)."""
    offsets = {}
    for arm in ablation.arms:
        config = _job(ablation, arm, task, ablation.seeds[0]).config()
        if config.spec.critic is not None:
            offsets[arm.name] = config.critic_reward_offset()
    if len(set(offsets.values())) <= 1:
        return None
    shown = ", ".join(f"{a} {o:g}" for a, o in offsets.items())
    return (
        f"the arms that train a critic use different reward offsets ({shown}): "
        "a difference between them is also a difference of reward transform"
    )


def _fmt_p(p: float) -> str:
    return f"{p:.4f}" if p >= 1e-4 else f"{p:.1e}"


def stats_markdown(rows, tasks, ablation=None, runs_dir=None) -> str:
    """``stats.md``: per task the final metrics, the tests of every arm against
    the baseline (QD-score, coverage, median fitness), what each arm varies
    against the baseline, the compute each arm took, and all pairs."""
    lines = []
    for task in tasks:
        lines += [f"## {task}", "", "Final metrics, median [Q1, Q3] over seeds:", ""]
        lines.append("| arm | seeds | " + " | ".join(NAMES[m] for m in FINAL) + " |")
        lines.append("| --- | ---: | " + " | ".join("---:" for _ in FINAL) + " |")
        for e in final_table(rows, task):
            cells = [
                " ".join([FORMATS[m].format(e[m][0]), "["
                          + ", ".join(FORMATS[m].format(v) for v in e[m][1:]) + "]"])
                for m in FINAL
            ]  # fmt: skip
            lines.append(f"| {e['arm']} | {e['seeds']} | " + " | ".join(cells) + " |")
        lines.append("")
        if ablation is not None and ablation.baseline:
            base = ablation.baseline
            k = len(ablation.arms) - 1
            lines += [
                f"### Against the baseline `{base}`",
                "",
                f"Two-sided Mann-Whitney U on the final value, Holm over the {k} "
                f"tests of each metric; A12 = P(arm > {base}). 'smallest p' is the "
                "p of a complete separation with these seed counts (after Holm): "
                "a test cannot be significant below it.",
                "",
                "| metric | arm | n | U | p | p (Holm) | A12 | smallest p (Holm) |",
                "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |",
            ]
            for metric in TESTED:
                for t in baseline_tests(rows, task, base, metric):
                    mark = " *" if t["p_holm"] < 0.05 else ""
                    lines.append(
                        f"| {NAMES[metric]} | {t['a']} | {t['n_a']} vs {t['n_b']} | "
                        f"{t['U']:.1f} | {_fmt_p(t['p'])} | {_fmt_p(t['p_holm'])}{mark} | "
                        f"{t['a12']:.2f} | {_fmt_p(t['p_holm_min'])} |"
                    )
            lines += ["", "\\* p (Holm) < 0.05. Holm corrects within each metric; the "
                      "three metrics are three families, not corrected against "
                      "each other. Exact p-values (a permutation test where "
                      "values tie).", ""]  # fmt: skip
            lines += [f"### What each arm varies against `{base}`", ""]
            for arm, diff in config_differences(ablation, task).items():
                if arm == base:
                    continue
                shown = "; ".join(f"`{k}` {a!r} -> {b!r}" for k, (a, b) in diff.items())
                lines.append(f"- **{arm}**: {shown or 'nothing (the same config)'}")
            warning = offset_mismatch(ablation, task)
            if warning:
                lines += ["", f"**Warning:** {warning}."]
            lines += ["", "### Compute (median over seeds)", "",
                      "| arm | evaluations | env steps | wall time (s) | CPU time (s) "
                      "| generations | critic steps | PG gradient steps "
                      "| critic reward offset |",
                      "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]  # fmt: skip
            for e in compute_table(ablation, rows, task, runs_dir):
                cpu = "-" if e["cpu_s"] is None else f"{e['cpu_s']:,.0f}"
                if e["cpu_s"] is not None and e["cpu_runs"][0] < e["cpu_runs"][1]:
                    cpu += " ({} of {} runs)".format(*e["cpu_runs"])
                offset = (
                    "-" if e["reward_offset"] is None else f"{e['reward_offset']:g}"
                )
                lines.append(
                    f"| {e['arm']} | {e['evaluations']:,.0f} | {e['env_steps']:,.0f} | "
                    f"{e['wall_time_s']:,.0f} | {cpu} | {e['generations']:.0f} | "
                    f"{e['critic_steps']:,.0f} | {e['pg_steps']:,.0f} | {offset} |"
                )
            lines += ["", "The tests compare arms at equal evaluations (the budget). "
                      "Wall time is per run, with the other runs of the ablation "
                      "beside it; CPU time is the run's main process and the "
                      "episodes its evaluation workers ran, summed over its "
                      "sessions, median over the runs that recorded it "
                      "('-' where none did: runs that predate the record, or were "
                      "resumed by an older bdlab after a kill, which lost the "
                      "CPU seconds before it).", ""]  # fmt: skip
        lines += operator_markdown(rows, task)
        lines += descriptor_error_markdown(rows, task)
        if ablation is not None and runs_dir is not None:
            lines += reevaluation_markdown(ablation, runs_dir, task)
        lines += ["### All pairs (secondary)", "",
                  "Final QD-score, two-sided Mann-Whitney U, Holm over all pairs; "
                  "A12 = P(first > second):", "",
                  "| first | second | n | U | p | p (Holm) | A12 |",
                  "| --- | --- | --- | ---: | ---: | ---: | ---: |"]  # fmt: skip
        for t in pairwise_tests(rows, task):
            lines.append(
                f"| {t['a']} | {t['b']} | {t['n_a']} vs {t['n_b']} | {t['U']:.1f} | "
                f"{_fmt_p(t['p'])} | {_fmt_p(t['p_holm'])} | {t['a12']:.2f} |"
            )
        lines += halfway_markdown(rows, task)
        lines.append("")
    return "\n".join(lines)


def halfway_markdown(rows, task: str) -> list[str]:
    """The all-pairs QD-score table at half the budget: where the final values
    saturate (an archive filled before the end), the arms still differ in how
    fast they got there."""
    arms = arms_of(rows, task)
    if len(arms) < 2:
        return []
    evals = series(rows, task, arms[0], "qd_score")[0]
    spent = evals[at_fraction(evals, 0.5)]
    lines = ["", f"QD-score at half the budget (after {spent:,.0f} evaluations, "
             "the first generation at or past half), the same tests:", "",
             "| first | second | median (first) | median (second) | U | p "
             "| p (Holm) | A12 |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]  # fmt: skip
    median = {
        arm: np.nanmedian(finals(rows, task, arm, "qd_score", 0.5)) for arm in arms
    }
    for t in pairwise_tests(rows, task, fraction=0.5):
        lines.append(
            f"| {t['a']} | {t['b']} | {median[t['a']]:,.0f} | {median[t['b']]:,.0f} | "
            f"{t['U']:.1f} | "
            f"{_fmt_p(t['p'])} | {_fmt_p(t['p_holm'])} | {t['a12']:.2f} |"
        )
    return lines


def descriptor_error_markdown(rows, task: str) -> list[str]:
    """stats.md's descriptor-error table (nothing when no offspring had a target)."""
    table = descriptor_error_table(rows, task)
    if not table:
        if not _errors_recorded(rows, task):
            return ["### Descriptor error", "",
                    "Not recorded: these runs predate the descriptor-error columns "
                    "of metrics.csv.", ""]  # fmt: skip
        return []
    unrecorded = _arms_without_errors(rows, task)
    lines = [
        "### Descriptor error (median over seeds)", "",
        "||target - achieved descriptor|| of the offspring that had a target, "
        "in the archive's descriptor range scaled to [0, 1] per dimension: each "
        "seed's mean over the run's generations, and over its last tenth. "
        "Not tested: arms differ in which offspring have targets.", "",
        "| arm | offspring | seeds | whole run | last tenth |",
        "| --- | --- | ---: | ---: | ---: |",
    ]  # fmt: skip

    def cell(q):
        return "-" if q is None else f"{q[0]:.3f} [{q[1]:.3f}, {q[2]:.3f}]"

    for e in table:
        lines.append(
            f"| {e['arm']} | {TARGET_NAMES[e['operator']]} | {e['run_seeds']} | "
            f"{cell(e['run'])} | {cell(e['last_tenth'])} |"
        )
    if unrecorded:
        lines += ["", "Not recorded for " + ", ".join(unrecorded) + ": runs made "
                  "before the descriptor-error columns of metrics.csv."]  # fmt: skip
    return lines + [""]


REEVALUATED = {
    "qd_score_recorded": ("recorded QD-score", "{:,.0f}"),
    "qd_score_expected": ("expected QD-score", "{:,.0f}"),
    "qd_score_corrected": ("corrected QD-score", "{:,.0f}"),
    "qd_score_offset_corrected": ("corrected QD-score, offset", "{:,.0f}"),
    "coverage_corrected": ("corrected coverage", "{:.3f}"),
    "median_fitness_std": ("fitness std per elite", "{:,.1f}"),
    "share_in_own_cell": ("rollouts in own cell", "{:.2f}"),
}
"""The columns of a re-evaluation table (:mod:`bdlab.reevaluation`)."""


def reevaluation_rows(ablation, runs_dir: Path, task: str) -> list[dict]:
    """One row per run of ``task`` with its re-evaluation summary, in the
    shape :func:`baseline_tests` reads; empty unless every run has one with
    the file's number of rollouts."""
    from bdlab.reevaluation import load_summary, needs_reevaluation

    rows = []
    for job in ablation.jobs():
        if job.task != task:
            continue
        if needs_reevaluation(job.folder(runs_dir), ablation.reevaluate):
            return []
        summary = load_summary(job.folder(runs_dir))
        cost = summary["cost"]
        rows.append(
            {"arm": job.arm.name, "task": task, "seed": job.seed, "evaluations": 0}
            | {key: float(summary[key]) for key in REEVALUATED}
            | {f"cost_{k}": float(cost[k]) for k in ("episodes", "env_steps", "wall_s")}
        )
    return rows


def reevaluation_markdown(ablation, runs_dir: Path, task: str) -> list[str]:
    """stats.md's re-evaluation section of a stochastic task (nothing when the
    file asks for none or a run lacks its re-evaluation)."""
    rows = reevaluation_rows(ablation, runs_dir, task) if ablation.reevaluate else []
    if not rows:
        return []
    r = ablation.reevaluate
    lines = [
        f"### Re-evaluation of the final archives ({r} rollouts per elite)",
        "",
        f"Every elite of every final archive rolled out {r} more times from "
        "fresh reset seeds, not counted in the budget. *Recorded*: the QD-score "
        "above (one rollout per evaluation, as in the thesis). *Expected*: the "
        "sum of each elite's mean fitness in its cell. *Corrected*: the archive "
        "rebuilt from each elite's mean fitness and mean descriptor; *offset*: "
        "each elite's fitness plus the task's QD offset, so that a lost cell "
        "never raises the score. Median [Q1, Q3] over seeds:",
        "",
        "| arm | " + " | ".join(name for name, _ in REEVALUATED.values())
        + " | episodes | env steps | wall time (s) |",
        "| --- | " + " | ".join("---:" for _ in REEVALUATED) + " | ---: | ---: | ---: |",
    ]  # fmt: skip
    for arm in ablation.arms:
        mine = [row for row in rows if row["arm"] == arm.name]
        cells = []
        for key, (_, fmt) in REEVALUATED.items():
            q1, med, q3 = np.percentile([row[key] for row in mine], [25, 50, 75])
            cells.append(f"{fmt.format(med)} [{fmt.format(q1)}, {fmt.format(q3)}]")
        total = {k: sum(row[f"cost_{k}"] for row in mine)
                 for k in ("episodes", "env_steps", "wall_s")}  # fmt: skip
        lines.append(
            f"| {arm.name} | " + " | ".join(cells)
            + f" | {total['episodes']:,.0f} | {total['env_steps']:,.0f} "
            f"| {total['wall_s']:,.0f} |"
        )  # fmt: skip
    lines += ["", "Cost: summed over the arm's seeds. The corrected offset QD-score "
              f"against the baseline `{ablation.baseline}` (Mann-Whitney U, Holm):", "",
              "| arm | n | U | p | p (Holm) | A12 | smallest p (Holm) |",
              "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]  # fmt: skip
    for t in baseline_tests(rows, task, ablation.baseline, "qd_score_offset_corrected"):
        mark = " *" if t["p_holm"] < 0.05 else ""
        lines.append(
            f"| {t['a']} | {t['n_a']} vs {t['n_b']} | {t['U']:.1f} | "
            f"{_fmt_p(t['p'])} | {_fmt_p(t['p_holm'])}{mark} | {t['a12']:.2f} | "
            f"{_fmt_p(t['p_holm_min'])} |"
        )
    return [*lines, ""]


def headline(rows, tasks) -> dict:
    """Median final QD-score and coverage per task and arm, arms in the file's
    order (for reports/index.md)."""
    return {
        task: [
            {
                "arm": e["arm"],
                "qd_score": e["qd_score"][0],
                "coverage_frac": e["coverage_frac"][0],
            }
            for e in final_table(rows, task)
        ]  # fmt: skip
        for task in tasks
    }


def run_provenance(ablation, runs_dir: Path) -> list[dict]:
    """Each run's own commit, dirty flag, config hash, status and duration,
    read from its run folder."""
    import hashlib

    runs = []
    for job in ablation.jobs():
        folder = job.folder(runs_dir)
        m = read_json_object(folder / "manifest.json", "the run's manifest")
        config = json.dumps(
            read_json_object(folder / "config.json", "the run's config")
        )
        runs.append({
            "arm": job.arm.name, "task": job.task, "seed": job.seed,
            "git_sha": m.get("git_sha"), "git_dirty": m.get("git_dirty"),
            "lock_sha256": m.get("lock_sha256"),
            "config_sha256": hashlib.sha256(
                json.dumps(json.loads(config), sort_keys=True).encode()
            ).hexdigest(),
            "status": m.get("status"), "duration_s": m.get("duration_s"),
            "cpu_s": recorded_cpu_s(m),
            "started": m.get("started"), "finished": m.get("finished"),
            "resumed": len(m.get("resumed", [])),
            "machines": run_machines(m),
        })  # fmt: skip
    return runs


def run_machines(run_manifest: dict) -> list[str]:
    """The machine types (CPU model, torch's CPU capability) a run computed
    on: where it started and where each resume went on; "unknown" where its
    manifest predates the record."""
    records = [run_manifest, *(run_manifest.get("resumed") or [])]
    names = []
    for r in records:
        if r.get("cpu_model") is None and r.get("torch_cpu_capability") is None:
            name = "unknown"
        else:
            name = (
                f"{r.get('cpu_model') or '?'} ({r.get('torch_cpu_capability') or '?'})"
            )
        if name not in names:
            names.append(name)
    return names


def report_manifest(ablation, started: float, parameters: dict, runs=()) -> dict:
    """The report's manifest: the report step's own provenance, and each run's."""
    import os

    root = project_root()
    commits = sorted({r["git_sha"] or "unknown" for r in runs})
    machines = sorted({m for r in runs for m in r.get("machines", [])} - {"unknown"})
    return {
        "ablation": ablation.name,
        "ablation_file": Path(ablation.path).name,
        "description": ablation.description,
        "baseline": ablation.baseline,
        "arms": [
            {"name": a.name, "label": a.label, "settings": dict(a.settings)}
            for a in ablation.arms
        ],  # fmt: skip
        "tasks": list(ablation.tasks),
        "seeds": list(ablation.seeds),
        "budget": ablation.budget,
        "parameters": parameters,
        "command": reproduce_command(ablation),
        **git_state(root),
        "lock_sha256": lock_hash(root),
        "packages": package_versions(),
        "machine_cores": os.cpu_count(),
        "started": datetime.fromtimestamp(started, UTC).isoformat(timespec="seconds"),
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "duration_s": round(datetime.now().timestamp() - started, 1),
        "runs": list(runs),
        "run_commits": commits,
        "runs_from_several_commits": len(commits) > 1,
        "run_machines": machines,
        "runs_from_several_machines": len(machines) > 1,
        "runs_dirty": any(r["git_dirty"] for r in runs),
        "runs_duration_s": round(sum(r["duration_s"] or 0 for r in runs), 1),
    }


def reproduce_command(ablation) -> str:
    """The ``bdlab ablate`` command that makes this ablation's runs and report
    again: a shipped file by its path in the checkout (or, from an installed
    package, by its name), any other by its file name."""
    from bdlab.ablation import shipped

    path = Path(ablation.path)
    root = project_root()
    folder = path.resolve().parent
    if root is not None and folder == (root / "ablations").resolve():
        name = f"ablations/{path.name}"
    elif folder == shipped("ablations").resolve():
        name = path.stem
    else:
        name = path.name
    words = ["bdlab", "ablate", name]
    for task in ablation.tasks:
        words += ["--task", task]
    words += ["--budget", ablation.budget]
    seeds = list(ablation.seeds)
    if seeds == list(range(len(seeds))):
        words += ["--seeds", str(len(seeds))]
    return " ".join(words)


def provenance_markdown(runs) -> str:
    """Where the runs came from, in words (for stats.md)."""
    commits = sorted({(r["git_sha"] or "unknown")[:7] for r in runs})
    dirty = sum(bool(r["git_dirty"]) for r in runs)
    total = sum(r["duration_s"] or 0 for r in runs)
    cpu = [r.get("cpu_s") for r in runs if r.get("cpu_s") is not None]
    some = (
        "" if len(cpu) == len(runs)
        else f" in the {len(cpu)} of {len(runs)} runs that recorded it"
    )  # fmt: skip
    cpu_text = (
        f" ({sum(cpu) / 3600:.2f} CPU-hours{some}: run time also counts waits "
        "for a busy core and pauses)"
        if cpu else ""
    )  # fmt: skip
    text = (
        f"{len(runs)} runs, {total / 3600:.2f} h of run time in all{cpu_text}, made at "
        + (f"commit {commits[0]}" if len(commits) == 1
           else f"{len(commits)} commits ({', '.join(commits)}): the runs came from several commits")
    )  # fmt: skip
    if dirty:
        text += f"; {dirty} of them from a checkout with uncommitted changes"
    machines = sorted({m for r in runs for m in r.get("machines", [])} - {"unknown"})
    if len(machines) == 1:
        text += f"; computed on {machines[0]}"
    elif machines:
        text += (
            f"; computed on {len(machines)} machine types ({', '.join(machines)}): "
            "torch's arithmetic differs between CPU instruction sets, so runs of "
            "one config on two of them are two samples, not one result"
        )
    unknown = sum("unknown" in r.get("machines", ["unknown"]) for r in runs)
    if unknown:
        text += f"; {unknown} of them did not record their machine"
    return text + "."


# ------------------------------------------------------------------ finishing


def finalise_report(folder: Path, paths, run_notebooks=(), final=None) -> Path:
    """Copy the runs' executed notebooks in (without their images), remove
    machine paths from every notebook, export the report to HTML without code
    (its figures are the report's PNG files, linked, so each is stored once),
    rename the folder to ``final`` (a report built aside, see
    :func:`new_report_folder`), and list the report in ``<reports>/index.md``.
    Returns the report's folder."""
    import nbformat
    from nbconvert import HTMLExporter

    for source in run_notebooks:
        # runs/<ablation>/<task>/<budget>/<arm>/s<k>.run_experiment.ipynb
        arm, task = source.parent.name, source.parents[2].name
        target = folder / "notebooks" / f"{task}_{arm}_{source.name}"
        target.parent.mkdir(exist_ok=True)
        nb = without_images(nbformat.reads(source.read_text(), as_version=4))
        text = strip_paths(nbformat.writes(nb), [*paths, folder.resolve()])
        write_bytes(target, text.encode())
    nb_path = folder / "ablation_report.ipynb"
    text = strip_paths(nb_path.read_text(), [*paths, folder.resolve()])
    write_bytes(nb_path, text.encode())
    exporter = HTMLExporter(exclude_input=True, exclude_input_prompt=True,
                            exclude_output_prompt=True)  # fmt: skip
    html, _ = exporter.from_notebook_node(nbformat.reads(text, as_version=4))
    write_bytes(folder / "index.html", html.encode())
    if final is not None:
        os.rename(folder, final)
        folder = Path(final)
    update_index(folder.parents[1])
    return folder


def _headline_text(head) -> str:
    parts = []
    for task, arms in head.items():
        if isinstance(arms, dict):  # reports written before arms kept their order
            arms = [{"arm": k, **v} for k, v in arms.items()]
        shown = ", ".join(
            f"{a['arm']} {a['qd_score']:,.0f} ({a['coverage_frac']:.2f})" for a in arms
        )
        parts.append(f"{task}: {shown}")
    return "; ".join(parts)


def update_index(reports_dir: Path) -> None:
    """Rewrite ``<reports>/index.md``: every report, newest first, with its
    headline numbers (median final QD-score and coverage per arm), linking its
    index.html. Of reports of the same ablation, tasks, budget, seeds and arms,
    only the newest is current; every older one stays listed, marked
    superseded by it."""
    reports_dir = Path(reports_dir)
    entries = []
    for manifest_path in sorted(reports_dir.glob("*/*/manifest.json")):
        folder = manifest_path.parent
        if folder.name.startswith("."):  # a report being built (or stopped)
            continue
        m = json.loads(manifest_path.read_text())
        head_path = folder / "headline.json"
        head = json.loads(head_path.read_text()) if head_path.exists() else {}
        arms = tuple(a.get("name", "") for a in m.get("arms", []))
        group = (m["ablation"], tuple(m["tasks"]), m["budget"], tuple(m["seeds"]), arms)
        entries.append((m.get("finished", ""), group, folder, m, head))
    entries.sort(key=lambda e: e[0], reverse=True)
    newest = {}
    for _, group, folder, _, _ in entries:
        newest.setdefault(group, folder)
    lines = [
        "# Reports",
        "",
        "Median final QD-score (coverage fraction) per arm, arms in the ablation "
        "file's order; newest first. A report is superseded by a newer one of the "
        "same ablation, tasks, budget, seeds and arms; it stays here and in its "
        "folder.",
        "",
    ]
    for _, group, folder, m, head in entries:
        link = folder.relative_to(reports_dir).as_posix()
        line = (
            f"- [{m['ablation']} / {folder.name}]({link}/index.html) "
            f"([stats]({link}/stats.md)): budget {m['budget']}, seeds "
            f"{len(m['seeds'])}. QD-score (coverage): {_headline_text(head)}"
        )
        current = newest[group]
        if current != folder:
            rel = current.relative_to(reports_dir).as_posix()
            line += f". **Superseded by [{current.name}]({rel}/index.html).**"
        lines.append(line)
    write_bytes(reports_dir / "index.md", ("\n".join(lines) + "\n").encode())


FIGURES = ("curves", "compute", "compute_time", "archives", "operators",
           "descriptor_error", "final_archives")  # fmt: skip
"""The report's figures per task: ``figures/<task>_<name>.png``."""


def write_figures(folder: Path, ablation, rows, runs_dir: Path) -> dict[str, Path]:
    """Write every figure of the report once, as ``figures/<task>_<name>.png``;
    returns their paths by ``<task>_<name>``."""
    figures = folder / "figures"
    figures.mkdir(exist_ok=True)
    paths = {}
    for task in ablation.tasks:
        makers = {
            "curves": lambda t=task: plot_curves(rows, t),
            "compute": lambda t=task: plot_curves(
                rows, t, "env_steps", ("qd_score", "coverage_frac")
            ),
            "compute_time": lambda t=task: plot_curves(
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


def write_report_files(
    folder: Path, ablation, rows, runs_dir: Path, started, parameters
) -> None:
    """Everything but the notebook's own outputs and the figures: tidy table,
    stats, headline numbers and the manifest."""
    runs = run_provenance(ablation, runs_dir)
    write_table(folder / "metrics.csv", rows)
    text = (
        f"# {ablation.name}\n\n{ablation.description}\n\n"
        f"Budget `{ablation.budget}`, seeds {list(ablation.seeds)}, baseline "
        f"`{ablation.baseline}`. {provenance_markdown(runs)} Made again (runs "
        f"that exist are skipped) with `{reproduce_command(ablation)}` at the "
        "runs' commit; on the same CPU type and lock the runs come out "
        "bit-identical.\n\n" + stats_markdown(rows, ablation.tasks, ablation, runs_dir)
    )
    write_bytes(folder / "stats.md", text.encode())
    write_json(folder / "headline.json", headline(rows, ablation.tasks))
    write_json(
        folder / "manifest.json", report_manifest(ablation, started, parameters, runs)
    )
