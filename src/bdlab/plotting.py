"""Pictures of archives and runs (matplotlib; used by the CLI and the notebooks)."""

from __future__ import annotations

import os
from collections.abc import Sequence

import matplotlib
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import PolyCollection
from scipy.spatial import Voronoi

from bdlab.archive import Archive


def voronoi_cells(centroids: np.ndarray) -> list[np.ndarray]:
    """Polygons of the Voronoi cells of 2-D ``centroids``, clipped to [0, 1]^2.

    Mirroring the centroids across the four sides of the square makes every
    original cell bounded and cut exactly at the square's edges.
    """
    c = np.asarray(centroids)
    mirrored = [
        c,
        np.c_[-c[:, 0], c[:, 1]],
        np.c_[2 - c[:, 0], c[:, 1]],
        np.c_[c[:, 0], -c[:, 1]],
        np.c_[c[:, 0], 2 - c[:, 1]],
    ]
    vor = Voronoi(np.concatenate(mirrored))
    cells = []
    for i in range(len(c)):
        region = vor.regions[vor.point_region[i]]
        cells.append(vor.vertices[region])
    return cells


def plot_archive(
    archive: Archive,
    ax: Axes | None = None,
    title: str | None = None,
    vmin: float | None = None,
    vmax: float | None = None,
    labels: tuple[str, str] = ("descriptor 1", "descriptor 2"),
    bounds: tuple[tuple[float, float], ...] | None = None,
):
    """Elite fitness over descriptor space: Voronoi cells for a 2-D CVT archive,
    a heatmap for a 2-D grid, fitness against the descriptor for a 1-D archive
    (hopper), a scatter of the first two dimensions otherwise.
    With ``bounds`` (the task's raw (low, high) per axis) the ticks read in the
    task's units instead of the normalised [0, 1].

    Args:
        archive: the archive to draw.
        ax: the axes to draw on (None: a new figure's).
        title: the axes' title.
        vmin: the colour scale's low end (None: the lowest elite's fitness).
        vmax: its high end (None: the highest elite's).
        labels: the axes' labels.
        bounds: the task's raw ``(low, high)`` per axis, or None.

    Returns:
        The axes.
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(5, 4.3))
    fit = archive.fitness
    filled = archive.filled
    if filled.any():
        vmin = np.min(fit[filled]) if vmin is None else vmin
        vmax = np.max(fit[filled]) if vmax is None else vmax
    else:
        vmin, vmax = 0.0, 1.0
    if archive.descriptor_dim == 1:
        return _plot_archive_1d(archive, ax, title, labels[0], bounds, (vmin, vmax))
    norm = matplotlib.colors.Normalize(vmin=vmin, vmax=vmax)
    mappable = _draw_cells(archive, ax, norm, plt.get_cmap("viridis"))
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    if bounds is not None:
        for axis, (low, high) in zip((ax.xaxis, ax.yaxis), bounds, strict=False):
            _raw_ticks(axis, low, high)
    if title:
        ax.set_title(title)
    plt.colorbar(mappable, ax=ax, label="fitness")
    return ax


def _draw_cells(archive: Archive, ax: Axes, norm, cmap):
    """The elites of a 2-D (or more) archive on ``ax``, coloured by fitness:
    a heatmap for a 2-D grid, Voronoi cells for a 2-D CVT, a scatter of the
    first two dimensions otherwise; the colour bar's mappable."""
    fit, filled = archive.fitness, archive.filled
    if archive.descriptor_dim == 2 and archive.kind == "grid":
        r = archive.resolution
        grid = np.where(filled, fit, np.nan).reshape(r, r).T
        return ax.imshow(
            grid,
            origin="lower",
            extent=(0, 1, 0, 1),
            cmap=cmap,
            norm=norm,
            aspect="auto",
        )
    if archive.descriptor_dim == 2:
        polys = voronoi_cells(archive.centroids)
        colours = [
            cmap(norm(f)) if ok else (1, 1, 1, 1)
            for f, ok in zip(fit, filled, strict=True)
        ]
        ax.add_collection(
            PolyCollection(
                polys, facecolors=colours, edgecolors=(0.6, 0.6, 0.6), linewidths=0.3
            )
        )
        return matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    d = archive.descriptors[filled]
    return ax.scatter(d[:, 0], d[:, 1], c=fit[filled], cmap=cmap, norm=norm, s=8)


def _raw_ticks(axis, low: float, high: float) -> None:
    """Ticks of a [0, 1] axis labelled in the task's raw units [low, high]."""
    raw = matplotlib.ticker.MaxNLocator(5).tick_values(low, high)
    raw = raw[(raw >= low) & (raw <= high)]
    axis.set_ticks((raw - low) / (high - low), [f"{t:g}" for t in raw])


def _plot_archive_1d(
    archive: Archive,
    ax: Axes,
    title: str | None,
    label: str,
    bounds: tuple[tuple[float, float], ...] | None,
    limits: tuple[float, float],
) -> Axes:
    """A 1-D archive: each elite's fitness over its cell's descriptor."""
    filled = archive.filled
    order = np.argsort(archive.centroids[:, 0])
    x = archive.centroids[order, 0]
    y = np.where(filled, archive.fitness, np.nan)[order]
    ax.plot(x, y, ".", markersize=3, color="C0")
    ax.set_xlim(0, 1)
    if filled.any() and limits[0] < limits[1]:
        pad = 0.05 * (limits[1] - limits[0])
        ax.set_ylim(limits[0] - pad, limits[1] + pad)
    ax.set_xlabel(label)
    ax.set_ylabel("fitness")
    if bounds is not None:
        _raw_ticks(ax.xaxis, *bounds[0])
    if title:
        ax.set_title(title)
    return ax


def save_archive_figure(
    archive: Archive,
    path: str | os.PathLike,
    title: str | None = None,
    labels: tuple[str, str] = ("d1", "d2"),
) -> None:
    """Write :func:`plot_archive` to a PNG file (atomically)."""
    from bdlab.io import atomic_path

    fig, ax = plt.subplots(figsize=(5, 4.3))
    plot_archive(archive, ax=ax, title=title, labels=labels)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


CURVE_LABELS = {
    "qd_score": "QD-score (sum of elite fitness)",
    "coverage_frac": "coverage (filled fraction)",
}


def plot_curves(
    runs: dict[str, list[dict]],
    axes: Sequence[Axes],
    keys: Sequence[str] = ("qd_score", "coverage_frac"),
) -> None:
    """Each run's metrics rows against evaluations, one metric per axes,
    labelled, with a legend on the first.

    Args:
        runs: ``{label: rows}``, rows as :attr:`bdlab.algorithms.Algorithm.rows`.
        axes: where metric ``keys[i]`` goes: ``axes[i]``.
        keys: metrics columns.
    """
    for label, rows in runs.items():
        evals = [r["evaluations"] for r in rows]
        for ax, key in zip(axes, keys, strict=False):
            ax.plot(evals, [r[key] for r in rows], label=label)
    for ax, key in zip(axes, keys, strict=False):
        ax.set(xlabel="evaluations", ylabel=CURVE_LABELS.get(key, key))
    axes[0].legend()
