"""Reports of ablations: curves, archives, operator contributions, statistics.

The ``ablation_report`` notebook calls these functions; each takes the tidy
table of all runs (:func:`collect`) or the runs' folders, and returns a figure
or a table, so the notebook only orchestrates and a test can check each one.

Statistics follow QD practice: final values as median and interquartile range
over seeds; pairwise two-sided Mann-Whitney U tests on the final QD-score with
Holm's step-down correction, and the Vargha-Delaney A12 effect size
(A12 = P(X > Y) + P(X = Y) / 2; 0.5 is no effect, > 0.71 a large one).
"""

from __future__ import annotations

import itertools
import json
import math
import re
from datetime import UTC, datetime
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from bdlab.archive import Archive
from bdlab.io import atomic_path, read_metrics, write_bytes, write_json
from bdlab.manifest import git_state, lock_hash, package_versions, project_root

CURVES = ("qd_score", "coverage_frac", "max_fitness", "median_fitness")
FINAL = ("qd_score", "coverage_frac", "filled_cells", "max_fitness", "median_fitness")
OPERATORS = ("ga", "pg", "greedy")


# ------------------------------------------------------------------ folders


def new_report_folder(reports_dir: Path, ablation) -> Path:
    """A new, empty ``reports/<ablation>/<date>_<sha>[-dirty]_<tasks>_<budget>``
    folder; an existing report is never reused (a ``-2``, ``-3`` ... suffix)."""
    state = git_state(project_root())
    sha = (state["git_sha"] or "nogit")[:7] + ("-dirty" if state["git_dirty"] else "")
    date = datetime.now().strftime("%Y-%m-%d")
    tasks = "+".join(ablation.tasks)
    base = Path(reports_dir) / ablation.name / f"{date}_{sha}_{tasks}_{ablation.budget}"
    folder, k = base, 1
    while True:
        try:
            folder.mkdir(parents=True, exist_ok=False)
            return folder
        except FileExistsError:
            k += 1
            folder = base.with_name(f"{base.name}-{k}")


# ------------------------------------------------------------------ data


def collect(ablation, runs_dir: Path) -> list[dict]:
    """The tidy table: one row per (arm, task, seed, generation), every
    metrics.csv column plus ``arm``, ``task``, ``seed``."""
    rows = []
    for job in ablation.jobs():
        path = job.folder(runs_dir) / "metrics.csv"
        if not path.exists():
            raise FileNotFoundError(
                f"run {job.arm.name} {job.task} s{job.seed}: {path} missing"
            )
        m = read_metrics(path)
        for i in range(len(m["generation"])):
            rows.append(
                {"arm": job.arm.name, "task": job.task, "seed": job.seed}
                | {k: float(v[i]) for k, v in m.items()}
            )
    return rows


def write_table(path: Path, rows: list[dict]) -> None:
    import csv
    import io

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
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


def finals(rows, task, arm, metric) -> np.ndarray:
    """The final value of ``metric`` of each seed."""
    return series(rows, task, arm, metric)[1][:, -1]


def arms_of(rows, task) -> list[str]:
    return list(dict.fromkeys(r["arm"] for r in rows if r["task"] == task))


# ------------------------------------------------------------------ figures


def colours(arms) -> dict[str, tuple]:
    cmap = plt.get_cmap("tab10")
    return {arm: cmap(i % 10) for i, arm in enumerate(arms)}


def plot_curves(rows, task: str):
    """QD-score, coverage, max and median fitness vs evaluations: median line and
    interquartile band over seeds, one colour per arm."""
    arms = arms_of(rows, task)
    colour = colours(arms)
    fig, axes = plt.subplots(1, len(CURVES), figsize=(4.2 * len(CURVES), 3.4))
    for ax, metric in zip(axes, CURVES, strict=True):
        for arm in arms:
            evals, values = series(rows, task, arm, metric)
            q1, med, q3 = np.nanpercentile(values, [25, 50, 75], axis=0)
            ax.plot(evals, med, color=colour[arm], label=f"{arm} (n={len(values)})")
            ax.fill_between(evals, q1, q3, color=colour[arm], alpha=0.25, linewidth=0)
        ax.set_xlabel("evaluations")
        ax.set_title(metric.replace("_", " "))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{task}: median and interquartile range over seeds")
    fig.tight_layout()
    return fig


def snapshot_at(folder: Path, fraction: float) -> Archive:
    """The archive snapshot of a run taken when ``fraction`` of its budget was
    spent (the first one at or after it: snapshots fall on generation ends)."""
    total = json.loads((folder / "config.json").read_text())["evaluations"]
    target = math.ceil(fraction * total)
    taken = sorted(int(p.stem.split("_")[1]) for p in folder.glob("archive_[0-9]*.npz"))
    after = [e for e in taken if e >= target]
    if not after:
        raise FileNotFoundError(
            f"{folder} has no snapshot at {fraction:g} of its budget"
        )
    return Archive.load(folder / f"archive_{after[0]}.npz")


def plot_archives(ablation, runs_dir: Path, task: str, fractions=(0.1, 0.5)):
    """The archives of each arm's first seed at ``fractions`` of the budget
    (thesis Fig. 5.2 and 5.4), one shared colour scale."""
    from bdlab.plotting import plot_archive

    seed = ablation.seeds[0]
    grid = []
    for arm in ablation.arms:
        job = next(
            j
            for j in ablation.jobs()
            if j.arm == arm and j.task == task and j.seed == seed
        )
        folder = job.folder(runs_dir)
        grid.append([snapshot_at(folder, f) for f in fractions])
    fits = [a.fitness[a.filled] for row in grid for a in row if a.filled.any()]
    vmin = min(f.min() for f in fits) if fits else 0
    vmax = max(f.max() for f in fits) if fits else 1
    fig, axes = plt.subplots(
        len(grid),
        len(fractions),
        figsize=(4.6 * len(fractions), 4 * len(grid)),
        squeeze=False,
    )
    for i, (arm, row) in enumerate(zip(ablation.arms, grid, strict=True)):
        for j, (f, archive) in enumerate(zip(fractions, row, strict=True)):
            fit = archive.fitness[archive.filled]
            plot_archive(
                archive,
                ax=axes[i, j],
                vmin=vmin,
                vmax=vmax,
                title=f"{arm.name}, {f:g} of budget\nQD {fit.sum():.4g}, cells {archive.filled_cells}",
            )
    fig.tight_layout()
    return fig


def plot_operators(rows, task: str):
    """New cells and improvements per operator, summed over generations
    (median over seeds): which operator grows the archive (thesis Fig. 4.3)."""
    arms = arms_of(rows, task)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    width = 0.8 / len(OPERATORS)
    for ax, kind in zip(axes, ("new_cells", "improvements"), strict=True):
        for k, op in enumerate(OPERATORS):
            medians = [
                np.median(series(rows, task, arm, f"{op}_{kind}")[1].sum(axis=1))
                for arm in arms
            ]
            ax.bar(np.arange(len(arms)) + k * width, medians, width, label=op)
        ax.set_xticks(np.arange(len(arms)) + width, arms, rotation=20)
        ax.set_title(kind.replace("_", " ") + " per operator (median over seeds)")
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend()
    fig.tight_layout()
    return fig


def save_figure(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)


# ------------------------------------------------------------------ statistics


def a12(x, y) -> float:
    """Vargha-Delaney A12: P(X > Y) + P(X = Y) / 2."""
    x, y = np.asarray(x)[:, None], np.asarray(y)[None, :]
    return float((x > y).mean() + 0.5 * (x == y).mean())


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjusted p-values (family-wise error), in input order."""
    p = np.asarray(p_values, dtype=float)
    order = np.argsort(p)
    adjusted = np.empty_like(p)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, (len(p) - rank) * p[i])
        adjusted[i] = min(1.0, running)
    return adjusted


def final_table(rows, task: str) -> list[dict]:
    """Median and interquartile range of the final metrics of each arm."""
    table = []
    for arm in arms_of(rows, task):
        entry = {"arm": arm, "seeds": len(finals(rows, task, arm, "qd_score"))}
        for metric in FINAL:
            q1, med, q3 = np.percentile(finals(rows, task, arm, metric), [25, 50, 75])
            entry[metric] = (float(med), float(q1), float(q3))
        table.append(entry)
    return table


def pairwise_tests(rows, task: str, metric: str = "qd_score") -> list[dict]:
    """Mann-Whitney U (two-sided) on the final ``metric`` of every pair of arms,
    Holm-corrected, with A12 (of the first arm over the second)."""
    from scipy.stats import mannwhitneyu

    arms = arms_of(rows, task)
    tests = []
    for a, b in itertools.combinations(arms, 2):
        x, y = finals(rows, task, a, metric), finals(rows, task, b, metric)
        u, p = mannwhitneyu(x, y, alternative="two-sided")
        tests.append({"a": a, "b": b, "n_a": len(x), "n_b": len(y), "U": float(u),
                      "p": float(p), "a12": a12(x, y)})  # fmt: skip
    for test, adjusted in zip(tests, holm([t["p"] for t in tests]), strict=True):
        test["p_holm"] = float(adjusted)
    return tests


def stats_markdown(rows, tasks) -> str:
    """``stats.md``: the final-metrics table and the pairwise tests per task."""
    lines = []
    for task in tasks:
        lines += [f"## {task}", "", "Final metrics, median [Q1, Q3] over seeds:", ""]
        lines.append("| arm | seeds | " + " | ".join(FINAL) + " |")
        lines.append("| --- | ---: | " + " | ".join("---:" for _ in FINAL) + " |")
        for e in final_table(rows, task):
            cells = [f"{e[m][0]:.4g} [{e[m][1]:.4g}, {e[m][2]:.4g}]" for m in FINAL]
            lines.append(f"| {e['arm']} | {e['seeds']} | " + " | ".join(cells) + " |")
        lines += ["", "Final QD-score, two-sided Mann-Whitney U, Holm-corrected; "
                  "A12 = P(first > second):", ""]  # fmt: skip
        lines.append("| first | second | n | U | p | p (Holm) | A12 |")
        lines.append("| --- | --- | --- | ---: | ---: | ---: | ---: |")
        for t in pairwise_tests(rows, task):
            lines.append(
                f"| {t['a']} | {t['b']} | {t['n_a']} vs {t['n_b']} | {t['U']:.1f} | "
                f"{t['p']:.3g} | {t['p_holm']:.3g} | {t['a12']:.2f} |"
            )
        lines.append("")
    return "\n".join(lines)


def headline(rows, tasks) -> dict:
    """Median final QD-score and coverage per task and arm (for reports/index.md)."""
    return {
        task: {
            e["arm"]: {
                "qd_score": e["qd_score"][0],
                "coverage_frac": e["coverage_frac"][0],
            }
            for e in final_table(rows, task)
        }
        for task in tasks
    }


def report_manifest(ablation, started: float, parameters: dict) -> dict:
    import os

    root = project_root()
    return {
        "ablation": ablation.name,
        "ablation_file": Path(ablation.path).name,
        "description": ablation.description,
        "arms": [a.__dict__ for a in ablation.arms],
        "tasks": list(ablation.tasks),
        "seeds": list(ablation.seeds),
        "budget": ablation.budget,
        "parameters": parameters,
        **git_state(root),
        "lock_sha256": lock_hash(root),
        "packages": package_versions(),
        "machine_cores": os.cpu_count(),
        "started": datetime.fromtimestamp(started, UTC).isoformat(timespec="seconds"),
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "duration_s": round(datetime.now().timestamp() - started, 1),
    }


# ------------------------------------------------------------------ finishing


def strip_paths(text: str, paths) -> str:
    """Replace machine paths (and the home folder) with neutral placeholders."""
    for path in sorted({str(p) for p in paths}, key=len, reverse=True):
        text = text.replace(path, "<here>")
    return re.sub(r"/(?:home|Users|root)/[^\s\"'/]+", "<home>", text)


def finalise_report(folder: Path, paths, run_notebooks=()) -> None:
    """Copy the runs' executed notebooks in, remove machine paths from every
    notebook, export the report to HTML without code, and list the report in
    ``reports/index.md``."""
    import nbformat
    from nbconvert import HTMLExporter

    for source in (
        run_notebooks
    ):  # runs/<ablation>/<task>/<budget>/<arm>/s<k>.run_experiment.ipynb
        arm, task = source.parent.name, source.parents[2].name
        target = folder / "notebooks" / f"{task}_{arm}_{source.name}"
        target.parent.mkdir(exist_ok=True)
        text = strip_paths(source.read_text(), [*paths, folder.resolve()])
        write_bytes(target, text.encode())
    nb_path = folder / "ablation_report.ipynb"
    text = strip_paths(nb_path.read_text(), [*paths, folder.resolve()])
    write_bytes(nb_path, text.encode())
    exporter = HTMLExporter(exclude_input=True, exclude_input_prompt=True,
                            exclude_output_prompt=True)  # fmt: skip
    html, _ = exporter.from_notebook_node(nbformat.reads(text, as_version=4))
    write_bytes(folder / "index.html", html.encode())
    update_index(folder.parents[1])


def update_index(reports_dir: Path) -> None:
    """Rewrite ``reports/index.md``: every report, newest first, with its
    headline numbers (median final QD-score and coverage per arm)."""
    entries = []
    for manifest_path in sorted(Path(reports_dir).glob("*/*/manifest.json")):
        m = json.loads(manifest_path.read_text())
        folder = manifest_path.parent
        head = (
            json.loads((folder / "headline.json").read_text())
            if (folder / "headline.json").exists()
            else {}
        )
        numbers = "; ".join(
            f"{task}: "
            + ", ".join(
                f"{arm} {v['qd_score']:.4g} ({v['coverage_frac']:.2f})"
                for arm, v in arms.items()
            )
            for task, arms in head.items()
        )
        entries.append((m.get("finished", ""), f"- [{m['ablation']} / {folder.name}]"
                        f"({folder.relative_to(reports_dir)}/stats.md): budget {m['budget']}, "
                        f"seeds {len(m['seeds'])}. QD-score (coverage): {numbers}"))  # fmt: skip
    lines = [
        "# Reports",
        "",
        "Median final QD-score (coverage fraction) per arm; newest first.",
        "",
    ]
    lines += [e for _, e in sorted(entries, reverse=True)]
    write_bytes(Path(reports_dir) / "index.md", ("\n".join(lines) + "\n").encode())


def write_report_files(
    folder: Path, ablation, rows, runs_dir: Path, started, parameters
) -> None:
    """Everything but the notebook's own outputs: tidy table, figures, stats,
    headline numbers and the manifest."""
    figures = folder / "figures"
    figures.mkdir(exist_ok=True)
    write_table(folder / "metrics.csv", rows)
    for task in ablation.tasks:
        for name, fig in (
            ("curves", plot_curves(rows, task)),
            ("archives", plot_archives(ablation, runs_dir, task)),
            ("operators", plot_operators(rows, task)),
        ):
            save_figure(fig, figures / f"{task}_{name}.png")
            plt.close(fig)
    write_bytes(folder / "stats.md", (f"# {ablation.name}\n\n{ablation.description}\n\n"
                                      + stats_markdown(rows, ablation.tasks)).encode())  # fmt: skip
    write_json(folder / "headline.json", headline(rows, ablation.tasks))
    write_json(folder / "manifest.json", report_manifest(ablation, started, parameters))
