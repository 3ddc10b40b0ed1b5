"""The report's figures: curves, compute, archives, operators, descriptor errors.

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
from bdlab.calibration import PREDATES, TOLERANCE, compare_runs
from bdlab.io import atomic_path, read_json_object, write_bytes
from bdlab.metrics import GROWING, TARGETED, TARGETS

CURVES = ("qd_score", "coverage_frac", "max_fitness", "median_fitness")

CALIBRATED = "calibrated_cpu_s"
"""The x of the equal-compute figure: CPU seconds on the calibrated scale."""

LABELS = {**NAMES, CALIBRATED: "calibrated CPU time (reference-host s)"}
"""Axis names: the tidy table's, and the equal-compute figure's x."""

SPLIT_BY_HOST = ("wall_time_s",)
"""Curves' x that a host's speed moves: their runs are drawn per host (the
calibrated CPU time puts agreeing hosts on one scale instead)."""

BOOTSTRAP_RESAMPLES = 2000
"""Resamples of the seeds for a curve's bootstrap band of the median."""

BOOTSTRAP_LEVEL = 0.95
"""The bootstrap band's level: from the 2.5th to the 97.5th percentile."""

HOST_STYLES = ("-", "--", ":", "-.")
"""One line style per host in a time-like curve (cycled beyond four)."""


UNITS = {"x": "m", "y": "m"}
"""Units of the tasks' descriptors (the others are fractions of the episode)."""


FIGURES = (
    "curves",
    "compute",
    "compute_time",
    "compute_cpu",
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


def bootstrap_median_band(
    values: np.ndarray,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = 0,
    level: float = BOOTSTRAP_LEVEL,
) -> tuple[np.ndarray, np.ndarray]:
    """The percentile bootstrap interval of the median over seeds, per
    generation.

    Each resample draws the seeds with replacement (one draw of seeds for
    every generation: a resample is whole runs) from ``numpy``'s
    ``default_rng(seed)``, which touches no global generator.

    Args:
        values: ``(seeds, G)`` one metric per seed and generation.
        resamples: the number of resamples.
        seed: the resampling's seed.
        level: the interval's level.

    Returns:
        ``(low (G,), high (G,))``: the ``(1 - level) / 2`` and
        ``(1 + level) / 2`` quantiles of the resamples' medians.
    """
    rng = np.random.default_rng(seed)
    n = len(values)
    picks = rng.integers(0, n, size=(resamples, n))
    medians = np.nanmedian(values[picks], axis=1)  # (resamples, G)
    tail = (1 - level) / 2 * 100
    low, high = np.nanpercentile(medians, [tail, 100 - tail], axis=0)
    return low, high


def _groups(rows, task: str, x: str, hosts) -> tuple[list, dict, dict]:
    """``(rows, arm of each group, host of each group)``: the curves to draw.
    One group per arm, or, for an ``x`` of :data:`SPLIT_BY_HOST` whose runs
    ``hosts`` puts on more than one host, one per arm and host (its rows
    renamed ``"<arm>, host A"``; hosts lettered in order of appearance)."""
    arms = arms_of(rows, task)
    if x not in SPLIT_BY_HOST or hosts is None:
        return rows, {a: a for a in arms}, {a: None for a in arms}
    mine = [r for r in rows if r["task"] == task]
    found = list(dict.fromkeys(hosts[(r["arm"], int(r["seed"]))] for r in mine))
    if len(found) < 2:
        return (
            rows,
            {a: a for a in arms},
            {a: found[0] if found else None for a in arms},
        )
    letter = {h: chr(ord("A") + i) for i, h in enumerate(found)}
    renamed, arm_of, host_of = [], {}, {}
    for r in mine:
        host = hosts[(r["arm"], int(r["seed"]))]
        group = f"{r['arm']}, host {letter[host]}"
        arm_of[group], host_of[group] = r["arm"], host
        renamed.append({**r, "arm": group})
    order = sorted(arm_of, key=lambda g: (arms.index(arm_of[g]), letter[host_of[g]]))
    return renamed, {g: arm_of[g] for g in order}, {g: host_of[g] for g in order}


def plot_arm_curves(
    rows,
    task: str,
    x: str = "evaluations",
    metrics=CURVES,
    hosts: dict | None = None,
    bootstrap: int | None = None,
    bootstrap_seed: int = 0,
):
    """``metrics`` against ``x``, per arm: median line and interquartile band
    over seeds, one colour per arm; optionally also the bootstrap band of the
    median.

    For time-like ``x`` each generation sits at its median over seeds. Against
    wall time (:data:`SPLIT_BY_HOST`) runs of different ``hosts`` are drawn
    apart (a host's speed moves the curve): one line style per host, lettered
    in the legend and named in the title. A
    metric that every arm holds at one value (within :data:`FLAT` of its size)
    says so instead of drawing a spread nobody could read off.

    Args:
        rows: the tidy table.
        task: the task.
        x: a metrics.csv column (evaluations, env_steps, wall_time_s) or
            :data:`CALIBRATED`.
        metrics: the metrics.csv columns to draw, one panel each.
        hosts: ``(arm, seed)`` -> the run's host
            (:func:`bdlab.calibration.run_host`), for wall time; None: not
            known (a wall-time figure's title says the hosts were not
            checked).
        bootstrap: also draw the :data:`BOOTSTRAP_LEVEL` percentile bootstrap
            band of the median with this many resamples
            (:func:`bootstrap_median_band`); None: the IQR band only.
        bootstrap_seed: the bootstrap's seed.

    Returns:
        The figure.
    """
    rows, arm_of, host_of = _groups(rows, task, x, hosts)
    colour = colours(list(dict.fromkeys(arm_of.values())))
    letters = list(dict.fromkeys(h for h in host_of.values() if h is not None))
    fig, axes = plt.subplots(
        1, len(metrics), figsize=(4.2 * len(metrics), 3.5), squeeze=False
    )
    band = (bootstrap, bootstrap_seed)
    for ax, metric in zip(axes[0], metrics, strict=True):
        tails = []
        for group in arm_of:
            style = _host_style(letters, host_of[group])
            values = _draw_group(
                ax, rows, task, (group, metric, x), colour[arm_of[group]], style, band
            )
            tails.append(values[:, len(values[0]) // 10 :].ravel())
        ax.ticklabel_format(axis="y", useOffset=False, style="plain")
        _mark_flat(ax, np.concatenate(tails))
        _label_panel(ax, metric, x)
    axes[0, 0].legend(fontsize=8)
    title = _curves_title(task, x, bootstrap, bootstrap_seed)
    if x in SPLIT_BY_HOST:
        title += "\n" + _hosts_line(letters, hosts is None)
    fig.suptitle(title, fontsize=10 if x in SPLIT_BY_HOST or bootstrap else None)
    fig.tight_layout()
    return fig


def _host_style(letters: list[str], host: str | None) -> str:
    """A curve's line style: one per host when its figure has several hosts
    (:data:`HOST_STYLES`, cycled), else solid."""
    if len(letters) < 2:
        return "-"
    return HOST_STYLES[letters.index(host) % len(HOST_STYLES)]


def _draw_group(ax, rows, task: str, what, colour, style: str, band) -> np.ndarray:
    """Draw one group's median line, interquartile band and, when asked, the
    bootstrap band of its median.

    Args:
        ax: the panel.
        rows: the tidy table.
        task: the task.
        what: ``(group, metric, x)``: the curve's group (an arm, or an arm on
            one host), the metrics.csv column drawn and the one it is drawn
            against (each generation at its median over seeds).
        colour: the arm's colour.
        style: the line style.
        band: ``(resamples, seed)`` of the bootstrap band; no band when
            ``resamples`` is None or 0.

    Returns:
        ``(seeds, G)``: the group's values of the metric.
    """
    group, metric, x = what
    _, values = series(rows, task, group, metric)
    xs = np.median(series(rows, task, group, x)[1], axis=0)
    q1, med, q3 = np.nanpercentile(values, [25, 50, 75], axis=0)
    ax.plot(xs, med, style, color=colour, label=f"{group} (n={len(values)})")
    ax.fill_between(xs, q1, q3, color=colour, alpha=0.25, linewidth=0)
    resamples, seed = band
    if resamples:
        low, high = bootstrap_median_band(values, resamples, seed)
        ax.fill_between(xs, low, high, color=colour, alpha=0.45, linewidth=0)
    return values


def _mark_flat(ax, tail: np.ndarray) -> None:
    """When every arm holds the metric at one value (:func:`_flat` of
    ``tail``, the values after each run's first tenth), scale the panel to
    that value and say so on it."""
    if not _flat(tail):
        return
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


def _label_panel(ax, metric: str, x: str) -> None:
    """A curves panel's axis names, title and grid."""
    ax.set_xlabel(LABELS.get(x, x))
    ax.set_ylabel(LABELS.get(metric, metric))
    ax.set_title(f"{LABELS.get(metric, metric)} vs {LABELS.get(x, x)}")
    ax.grid(alpha=0.3)


def _curves_title(task: str, x: str, bootstrap: int | None, bootstrap_seed: int) -> str:
    """A curves figure's title, without its hosts line."""
    title = f"{task}: median and interquartile range over seeds"
    if bootstrap:
        title += (
            f"; darker: {BOOTSTRAP_LEVEL:.0%} bootstrap band of the median "
            f"({bootstrap} resamples, seed {bootstrap_seed})"
        )
    return title


def _hosts_line(hosts: list[str], unknown: bool) -> str:
    """The title's line(s) on the hosts of a wall-time figure."""
    if unknown:
        return "hosts not checked: times of different hosts may be mixed"
    if len(hosts) == 1:
        return f"one host: {hosts[0]}"
    named = "\n".join(f"host {chr(ord('A') + i)}: {h}" for i, h in enumerate(hosts))
    return (
        f"{len(hosts)} hosts, drawn apart (line style): times not comparable\n{named}"
    )


def run_compute(ablation, runs_dir: Path, task: str) -> dict:
    """:func:`bdlab.calibration.compare_runs` of ``task``'s runs, read from
    their manifests: ``(arm, seed)`` -> ``{"host", "cpu_s", "speed",
    "calibrated_cpu_s", "why_not"}``."""
    return compare_runs(
        {
            (job.arm.name, job.seed): read_json_object(
                job.folder(runs_dir) / "manifest.json", "the run's manifest"
            )
            for job in ablation.jobs()
            if job.task == task
        }
    )


def plot_calibrated_curves(rows, task: str, compute: dict):
    """The equal-compute view: QD-score and coverage against calibrated CPU
    time, for the runs whose host speeds agree only (the hosts named in the
    title).

    A run's calibrated CPU time at a generation is its CPU seconds on the
    calibrated scale spread over its generations in proportion to its wall
    time (metrics.csv records no CPU per generation).

    Args:
        rows: the tidy table.
        task: the task.
        compute: ``(arm, seed)`` -> :func:`bdlab.calibration.compare_runs`'s
            entry (:func:`run_compute`).

    Returns:
        The figure; without a comparable run, one that says why.
    """
    mine = [r for r in rows if r["task"] == task]
    kept = {k for k, c in compute.items() if c["calibrated_cpu_s"] is not None}
    if not kept:
        fig, ax = plt.subplots(figsize=(8.4, 3.5))
        why = "no run of this task is on the calibrated scale (stats.md says why)"
        if all(c["why_not"] == PREDATES for c in compute.values()):
            why = "no run of this task recorded a host calibration (they predate it)"
        ax.text(
            0.5, 0.5, f"{task}: {why}:\nno calibrated (equal-compute) view",
            transform=ax.transAxes, ha="center", va="center",
        )  # fmt: skip
        ax.set_axis_off()
        return fig
    last = {}  # rows are in generation order: each run's last wall time
    for r in mine:
        last[(r["arm"], int(r["seed"]))] = r["wall_time_s"]
    scaled = []
    for r in mine:
        key = (r["arm"], int(r["seed"]))
        if key in kept:
            share = r["wall_time_s"] / last[key]
            scaled.append({**r, CALIBRATED: compute[key]["calibrated_cpu_s"] * share})
    fig = plot_arm_curves(scaled, task, CALIBRATED, ("qd_score", "coverage_frac"))
    hosts = sorted({compute[k]["host"] for k in kept})
    fig.suptitle(
        f"{task}: equal compute, median and interquartile range over the "
        f"{len(kept)} of {len(compute)} runs whose host speeds agree within "
        f"{TOLERANCE:.0%} (CPU seconds x host speed, spread over generations "
        f"in proportion to wall time), from {len(hosts)} host(s):\n" + "\n".join(hosts),
        fontsize=8,
    )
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
        compute = run_compute(ablation, runs_dir, task)
        hosts = {key: c["host"] for key, c in compute.items()}
        makers = {
            "curves": lambda t=task: plot_arm_curves(
                rows, t, bootstrap=ablation.curve_bootstrap or None
            ),
            "compute": lambda t=task: plot_arm_curves(
                rows, t, "env_steps", ("qd_score", "coverage_frac")
            ),
            "compute_time": lambda t=task, h=hosts: plot_arm_curves(
                rows, t, "wall_time_s", ("qd_score", "coverage_frac"), hosts=h
            ),
            "compute_cpu": lambda t=task, c=compute: plot_calibrated_curves(rows, t, c),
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


# ------------------------------------------------------------------ elites

ELITES = 3
"""Elites shown per arm: the best and two from far-apart regions."""

STRIP_BUDGET = 64 * 1024
"""Bytes one arm's strip (one task) may take: ``elites/<task>_<arm>.png``."""

STRIP_SIZES = ((5, 128), (4, 112), (4, 96), (3, 80), (3, 64))
"""``(frames, pixels)`` of a strip, tried in turn until it fits in
:data:`STRIP_BUDGET`: the first is drawn, the others only when it is too big."""

STRIP_RENDERED = 40
"""Frames rendered over a whole episode (one every 1/40 of it), of which a
strip shows a few, spread evenly from the reset to the last step: an episode
that ends early (a robot that fell) still shows several."""

STRIP_COLOURS = 64
"""Colours of a strip's palette (PNG, no dithering)."""


def elite_cells(archive: Archive) -> list[int]:
    """The elites a report shows of an archive: of the cells whose policies a
    results-only copy keeps (:func:`bdlab.render.select_cells` with
    :data:`bdlab.slim.SHOWN_CELLS`, which needs no genome), the best and the
    :data:`ELITES` - 1 farthest apart from it and from each other; so a run
    and its slimmed copy show the same elites.

    Args:
        archive: a final archive with at least one elite (genomes or not).

    Returns:
        Up to :data:`ELITES` cell ids, the fittest first.
    """
    from bdlab.render import select_cells
    from bdlab.slim import SHOWN_CELLS

    return select_cells(archive, ELITES, among=select_cells(archive, SHOWN_CELLS))


def _png(picture: np.ndarray) -> bytes:
    """``(h, w, 3)`` uint8 as a :data:`STRIP_COLOURS`-colour PNG (the same
    bytes for the same picture: no dates, a deterministic palette)."""
    import io

    from PIL import Image

    image = Image.fromarray(picture).quantize(
        STRIP_COLOURS, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
    )
    out = io.BytesIO()
    image.save(out, format="PNG", optimize=True)
    return out.getvalue()


def encode_strip(
    plays, titles: list[str], budget: int = STRIP_BUDGET
) -> tuple[bytes, tuple[int, int]]:
    """The PNG of one arm's elites, one :func:`bdlab.render.strip` under
    another, at the first of :data:`STRIP_SIZES` that fits in ``budget``.

    Args:
        plays: the elites' :class:`bdlab.render.Rollout`, rendered at
            :data:`STRIP_SIZES`' first size or larger.
        titles: one caption line per elite.
        budget: the most bytes the PNG may take.

    Returns:
        ``(png, (frames, pixels))``: the file's bytes and the size used.

    Raises:
        ValueError: even the smallest size is over ``budget``.
    """
    from bdlab.render import stack, strip

    for frames, pixels in STRIP_SIZES:
        rows = [strip(p, frames, pixels, t) for p, t in zip(plays, titles, strict=True)]
        png = _png(stack(rows))
        if len(png) <= budget:
            return png, (frames, pixels)
    raise ValueError(
        f"the strip of {len(plays)} elites takes {len(png):,} bytes at "
        f"{frames} frames of {pixels} px, over its budget of {budget:,}"
    )


def elite_strip(folder: Path, head: str, budget: int = STRIP_BUDGET) -> bytes | None:
    """One run's :func:`elite_cells`, replayed and drawn as a PNG strip.

    Each elite's episode is replayed once (:func:`bdlab.render.rollouts`),
    :data:`STRIP_RENDERED` frames over a whole episode at
    :data:`STRIP_SIZES`' first size: on ant-omni 1 000 simulated steps and 41
    pictures an elite, about 2 s.

    Args:
        folder: a finished run's folder, or its results-only copy.
        head: the start of each elite's caption line (arm and seed).
        budget: the most bytes the PNG may take (:func:`encode_strip`).

    Returns:
        The PNG's bytes; None when the run is a results-only copy that kept
        no policy (slimmed before ``elites_shown.npz`` existed).
    """
    from bdlab import render
    from bdlab.slim import read_shown

    archive = Archive.load(folder / "archive_final.npz")
    if archive.results_only and read_shown(folder) is None:
        return None
    cells = elite_cells(archive)
    pixels = STRIP_SIZES[0][1]
    length = read_json_object(folder / "config.json", "the run's config")
    every = max(1, math.ceil(_episode_length(length) / STRIP_RENDERED))
    plays = render.rollouts(folder, cells, every=every, width=pixels, height=pixels)
    titles = [f"{head}: the best elite"] + [
        f"{head}: a distant elite ({k} of {len(cells) - 1})"
        for k in range(1, len(cells))
    ]
    return encode_strip(plays, titles, budget)[0]


def _episode_length(config: dict) -> int:
    """The episode length of a run's task (its config as read from JSON)."""
    from bdlab.config import RunConfig

    return RunConfig.from_dict(config).task_spec().episode_length


def write_elite_strips(
    folder: Path, ablation, rows, runs_dir: Path, budget: int = STRIP_BUDGET
) -> dict[str, Path | str]:
    """Write each arm's elites of its median-QD seed's final archive, per
    task, as ``elites/<task>_<arm>.png`` (:func:`elite_strip`).

    Args:
        folder: the report folder.
        ablation: the ablation.
        rows: the tidy table (for the median seeds).
        runs_dir: the runs' folder (full runs or results-only copies).
        budget: the most bytes one strip may take.

    Returns:
        By ``<task>_<arm>``: the strip's path; or, where the run is a
        results-only copy slimmed before ``bdlab slim`` kept the shown elites'
        policies, the command that makes the run again, policies and all
        (``RUNS``: the runs' folder).
    """
    strips = {}
    for task in ablation.tasks:
        for arm in ablation.arms:
            seed = median_seed(rows, task, arm.name)
            run = ablation.job(arm.name, task, seed).folder(runs_dir)
            made = elite_strip(run, f"{arm.name}, seed {seed}", budget)
            key = f"{task}_{arm.name}"
            if made is None:
                where = run.relative_to(runs_dir).as_posix()
                strips[key] = (
                    f"{arm.name}, median-QD seed {seed}: `bdlab rerun "
                    f"RUNS/{where} --out NEW`"
                )
                continue
            path = folder / "elites" / f"{key}.png"
            write_bytes(path, made)
            strips[key] = path
    return strips
