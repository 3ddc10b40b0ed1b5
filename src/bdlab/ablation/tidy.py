"""The tidy table of an ablation's runs, and the series and values read off it.

One row per (arm, task, seed, generation): every metrics.csv column plus
``arm``, ``task`` and ``seed`` (:func:`collect`). Every other room of the
report reads its numbers through the functions here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bdlab import migrate
from bdlab.io import read_json_object, read_metrics, write_bytes
from bdlab.metrics import GROWING

NAMES = {
    "qd_score": "QD-score",
    "qd_score_offset": "offset QD-score",
    "coverage_frac": "coverage",
    "filled_cells": "cells",
    "max_fitness": "max fitness",
    "median_fitness": "median fitness",
    "mean_fitness": "mean fitness",
    "evaluations": "evaluations",
    "env_steps": "env steps",
    "wall_time_s": "wall time (s)",
}
"""Readable names of metrics.csv columns."""


def collect(ablation, runs_dir: Path) -> list[dict]:
    """The tidy table of an ablation's finished runs.

    Runs made before the conditioned actor's operators existed get their counts
    (0); their descriptor errors stay absent (not recorded), per run.

    Args:
        ablation: the ablation whose jobs' runs are read.
        runs_dir: the runs' folder.

    Returns:
        One row per (arm, task, seed, generation): every metrics.csv column
        plus ``arm``, ``task`` and ``seed``.

    Raises:
        FileNotFoundError: a run has no metrics.csv.
        ValueError: a run is not finished.
    """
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
            row = {"arm": job.arm.name, "task": job.task, "seed": job.seed}
            row |= {k: float(v[i]) for k, v in m.items()}
            rows.append(migrate.metrics_row(row, errors=False))
    return rows


def write_table(path: Path, rows: list[dict]) -> None:
    """Write the tidy table ``rows`` as a CSV file (``metrics.csv``)."""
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
    """One metric of one arm on one task, per seed and generation.

    Args:
        rows: the tidy table.
        task: the task.
        arm: the arm's name.
        metric: a metrics.csv column.

    Returns:
        ``(evaluations (G,), values (seeds, G))``, seeds in increasing order,
        cut to the shortest seed's G generations.
    """
    mine = [r for r in rows if r["task"] == task and r["arm"] == arm]
    seeds = sorted({r["seed"] for r in mine})
    per_seed = [[r for r in mine if r["seed"] == s] for s in seeds]
    length = min(len(p) for p in per_seed)
    evals = np.array([r["evaluations"] for r in per_seed[0][:length]])
    values = np.array([[r[metric] for r in p[:length]] for p in per_seed])
    return evals, values


def finals(rows, task, arm, metric, fraction: float = 1.0) -> np.ndarray:
    """The value of ``metric`` of each seed at the end of the first generation
    that spent ``fraction`` of the arm's evaluations.

    Args:
        rows: the tidy table.
        task: the task.
        arm: the arm's name.
        metric: a metrics.csv column.
        fraction: of the budget; 1 is the final value.

    Returns:
        ``(seeds,)`` values.
    """
    evals, values = series(rows, task, arm, metric)
    return values[:, at_fraction(evals, fraction)]


def at_fraction(evals: np.ndarray, fraction: float) -> int:
    """Index of the first generation whose evaluations reach ``fraction`` of
    the last one's (the budget, in a finished run)."""
    return int(np.searchsorted(evals, fraction * evals[-1] - 1e-9))


def arms_of(rows, task) -> list[str]:
    """The arms of ``task`` in the table, in their order."""
    return list(dict.fromkeys(r["arm"] for r in rows if r["task"] == task))


def median_seed(rows, task: str, arm: str) -> int:
    """The seed whose final QD-score is the median of the arm's (the lower of
    the two middle ones for an even number of seeds; ties by seed)."""
    mine = [r for r in rows if r["task"] == task and r["arm"] == arm]
    final = {}
    for r in mine:
        final[int(r["seed"])] = r["qd_score"]  # rows are in generation order
    ranked = sorted(final, key=lambda s: (final[s], s))
    return ranked[(len(ranked) - 1) // 2]


def operators_used(rows, task: str, operators=GROWING) -> list[str]:
    """Those of ``operators`` that made offspring in some run of ``task``."""
    return [
        op
        for op in operators
        if any(r.get(f"{op}_candidates", 0) for r in rows if r["task"] == task)
    ]


def arms_without_errors(rows, task) -> list[str]:
    """The arms of ``task`` with a run that lacks metrics.csv's
    descriptor-error columns (made before they existed)."""
    return [
        arm
        for arm in arms_of(rows, task)
        if any(
            "pg_descriptor_error" not in r
            for r in rows
            if r["task"] == task and r["arm"] == arm
        )
    ]


def errors_recorded(rows, task) -> bool:
    """Whether every run of the task has the descriptor-error columns."""
    return not arms_without_errors(rows, task)


def descriptor_errors(rows, task, arm, op) -> np.ndarray | None:
    """``(seeds, G)`` descriptor errors of ``op`` in one arm (NaN where a
    generation had no such offspring); None when no generation of any seed has
    one (or the runs predate the column)."""
    metric = f"{op}_descriptor_error"
    mine = [r for r in rows if r["task"] == task and r["arm"] == arm]
    if not mine or any(metric not in r for r in mine):
        return None
    values = series(rows, task, arm, metric)[1]
    return values if np.isfinite(values).any() else None


def seeds_of(rows, task, arm) -> list[int]:
    """The seeds of one arm on one task, in increasing order."""
    return sorted({int(r["seed"]) for r in rows if r["task"] == task and r["arm"] == arm})


def same_seeds(rows, task) -> bool:
    """Whether every arm of ``task`` ran the same seeds (then each seed pairs
    the arms' runs: they share its CVT and initial population)."""
    return len({tuple(seeds_of(rows, task, arm)) for arm in arms_of(rows, task)}) == 1


def curves(rows, task, arm, metric) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each seed's whole curve of ``metric``, seeds in increasing order.

    Args:
        rows: the tidy table.
        task: the task.
        arm: the arm's name.
        metric: a metrics.csv column.

    Returns:
        One ``(evaluations (G_s,), values (G_s,))`` per seed, each on its own
        evaluations and generations (not cut as :func:`series` cuts).
    """
    mine = [r for r in rows if r["task"] == task and r["arm"] == arm]
    out = []
    for seed in seeds_of(rows, task, arm):
        own = [r for r in mine if int(r["seed"]) == seed]
        out.append(
            (np.array([r["evaluations"] for r in own]), np.array([r[metric] for r in own]))
        )
    return out


def has_offset(rows, task) -> bool:
    """Whether the offset QD-score of ``task``'s runs differs from the raw
    one (the task's QD offset is not 0)."""
    return any(
        r.get("qd_score_offset", r["qd_score"]) != r["qd_score"]
        for r in rows
        if r["task"] == task
    )


def snapshot_file(folder: Path, evaluations: float, final: bool) -> Path | None:
    """A run's archive snapshot at the end of the generation that had spent
    ``evaluations`` (``archive_<evaluations>.npz``; the final archive where
    ``final``).

    Args:
        folder: the run folder.
        evaluations: the generation's evaluations (metrics.csv's column).
        final: whether it is the run's last generation.

    Returns:
        The ``.npz`` file, or None where the folder holds no snapshot of that
        generation (a run made with other snapshot fractions, or none).
    """
    for name in ("archive_final.npz",) * final + (f"archive_{int(evaluations)}.npz",):
        if (folder / name).exists():
            return folder / name
    return None


def snapshot_fitness(path: Path) -> np.ndarray:
    """``(filled,)`` the elites' fitness of an archive snapshot, in cell order."""
    with np.load(path) as data:
        return data["fitness"][data["filled"]].astype(float)
