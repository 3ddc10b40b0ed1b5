"""What bdlab writes by hand that a library also does (docs/design.md says why):
each is checked against the library where it is installed, and against an
independent computation everywhere, so a difference cannot go unnoticed."""

from __future__ import annotations

import os
import warnings
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from bdlab.ablation.stats import holm
from bdlab.archive import kmeans
from bdlab.evaluation import make_pool
from bdlab.plotting import voronoi_cells


def _p_values(rng, n):
    p = rng.uniform(0, 0.2, n)
    p[rng.integers(0, n)] = p[0]  # a tie
    return p


# ------------------------------------------------------------------ Holm


def test_holm_is_the_step_down_definition():
    """adjusted p_(i) = max over j <= i of min(1, (m - j + 1) p_(j)), sorted."""
    rng = np.random.default_rng(0)
    for n in (1, 2, 5, 15):
        p = _p_values(rng, n)
        order = np.argsort(p, kind="stable")
        m = len(p)
        expected = np.empty(m)
        for i, index in enumerate(order):
            expected[index] = min(1.0, max((m - j) * p[order[j]] for j in range(i + 1)))
        np.testing.assert_allclose(holm(p), expected, rtol=0, atol=1e-15)


def test_holm_equals_statsmodels():
    multitest = pytest.importorskip("statsmodels.stats.multitest")
    rng = np.random.default_rng(1)
    for n in (1, 2, 5, 15):
        p = _p_values(rng, n)
        theirs = multitest.multipletests(p, method="holm")[1]
        np.testing.assert_allclose(holm(p), theirs, rtol=1e-12, atol=0)


# ------------------------------------------------------------------ k-means


class _Init:
    """The initial centroids bdlab's kmeans would draw, chosen here."""

    def __init__(self, index):
        self.index = index

    def choice(self, *args, **kwargs):
        return self.index


def _kmeans_problem(k=32, d=2, n=3000, seed=0):
    rng = np.random.default_rng(seed)
    samples = rng.random((n, d))
    index = rng.choice(n, size=k, replace=False)
    return samples, index


@pytest.mark.parametrize("d", [2, 4])
def test_kmeans_equals_scipys_kmeans2_from_the_same_start(d):
    vq = pytest.importorskip("scipy.cluster.vq")
    samples, index = _kmeans_problem(d=d)
    ours = kmeans(samples, len(index), _Init(index), iterations=100)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # kmeans2 warns about empty clusters
        theirs, _ = vq.kmeans2(samples, samples[index].copy(), iter=100, minit="matrix")
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9)


def test_kmeans_equals_sklearns_lloyd_from_the_same_start():
    cluster = pytest.importorskip("sklearn.cluster")
    samples, index = _kmeans_problem()
    ours = kmeans(samples, len(index), _Init(index), iterations=100)
    theirs = cluster.KMeans(
        len(index), init=samples[index], n_init=1, max_iter=100, tol=0,
        algorithm="lloyd",
    ).fit(samples).cluster_centers_  # fmt: skip
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-6)


def test_kmeans_centroids_are_the_means_of_their_cells():
    """A fixed point of Lloyd's iteration, computed without bdlab's k-d tree."""
    samples, index = _kmeans_problem()
    centroids = kmeans(samples, len(index), _Init(index), iterations=100)
    distances = ((samples[:, None, :] - centroids[None]) ** 2).sum(-1)
    label = distances.argmin(1)
    for c in range(len(centroids)):
        np.testing.assert_allclose(
            centroids[c], samples[label == c].mean(0), rtol=0, atol=1e-7
        )


# ------------------------------------------------------------------ Voronoi


def _area(polygon):
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_voronoi_cells_tile_the_square_as_nearest_centroids_do():
    """Each cell's area is the share of the square nearest to its centroid
    (estimated on a fine grid, without scipy), and the cells sum to 1."""
    centroids = np.random.default_rng(2).random((40, 2))
    cells = voronoi_cells(centroids)
    areas = np.array([_area(c) for c in cells])
    assert areas.sum() == pytest.approx(1.0, abs=1e-12)
    g = (np.arange(400) + 0.5) / 400
    grid = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    nearest = ((grid[:, None] - centroids[None]) ** 2).sum(-1).argmin(1)
    share = np.bincount(nearest, minlength=len(centroids)) / len(grid)
    np.testing.assert_allclose(areas, share, atol=2e-3)
    for cell in cells:
        assert cell.min() >= -1e-12 and cell.max() <= 1 + 1e-12


def test_voronoi_cells_equal_shapelys():
    shapely = pytest.importorskip("shapely")
    from shapely.geometry import MultiPoint, Point, box

    centroids = np.random.default_rng(3).random((40, 2))
    square = box(0, 0, 1, 1)
    theirs = shapely.voronoi_polygons(MultiPoint(centroids), extend_to=square)
    ours = voronoi_cells(centroids)
    for centroid, cell in zip(centroids, ours, strict=True):
        polygon = next(g for g in theirs.geoms if g.contains(Point(centroid)))
        assert _area(cell) == pytest.approx(polygon.intersection(square).area, abs=1e-9)


# ------------------------------------------------------------------ the pool


def _pid():
    return os.getpid()


def test_the_pool_still_exposes_its_worker_processes():
    """bdlab.evaluation kills hung workers, and reads their peak memory,
    through ProcessPoolExecutor's private ``_processes`` (pid -> Process),
    read with a getattr fallback that would silently do nothing if CPython
    renamed it. This fails instead."""
    pool = make_pool(2)
    try:
        assert isinstance(pool, ProcessPoolExecutor)
        pids = {pool.submit(_pid).result() for _ in range(4)}
        processes = pool._processes
        assert isinstance(processes, dict) and pids <= set(processes)
        for pid, process in processes.items():
            assert process.pid == pid and process.is_alive()
            assert callable(process.kill) and callable(process.join)
    finally:
        pool.shutdown(wait=True)
