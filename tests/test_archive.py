import numpy as np
import pytest

import bdlab.archive as archive_module
from bdlab.archive import (
    IMPROVED,
    NEW,
    REJECTED,
    CVTArchive,
    GridArchive,
    cvt_centroids,
)


def small_archive(genome_dim=3):
    centroids = np.array([[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]])
    return CVTArchive(centroids, genome_dim)


def test_add_statuses_follow_local_competition():
    archive = small_archive()
    g = np.arange(12, dtype=np.float32).reshape(4, 3)
    d = np.array([[0.1, 0.1], [0.2, 0.2], [0.3, 0.1], [0.9, 0.9]])
    f = np.array([1.0, 2.0, 2.0, -5.0])
    status = archive.add(genomes=g, descriptors=d, fitness=f)
    # same cell three times: new, then strictly better, then equal (rejected)
    assert status.tolist() == [NEW, IMPROVED, REJECTED, NEW]
    assert archive.filled_cells == 2
    assert archive.fitness[0] == 2.0
    np.testing.assert_array_equal(archive.genomes[0], g[1])
    np.testing.assert_array_equal(archive.descriptors[0], d[1])
    assert archive.coverage == 0.5


def test_an_elite_never_gets_worse(rng):
    archive = CVTArchive(cvt_centroids(20, 2, 2000, seed=1), genome_dim=2)
    best = np.full(archive.n_cells, -np.inf)
    for _ in range(30):
        d = rng.random((25, 2))
        f = rng.normal(size=25)
        archive.add(genomes=rng.normal(size=(25, 2)), descriptors=d, fitness=f)
        for cell, value in zip(archive.index_of(d), f, strict=True):
            best[cell] = max(best[cell], value)
        assert np.all(archive.fitness[archive.filled] >= best[archive.filled] - 1e-12)
        np.testing.assert_array_equal(
            archive.fitness[archive.filled], best[archive.filled]
        )


def test_non_finite_candidates_are_refused():
    archive = small_archive()
    with pytest.raises(ValueError, match="non-finite"):
        archive.add(
            genomes=np.zeros((1, 3)), descriptors=[[0.1, 0.1]], fitness=[np.nan]
        )
    assert archive.filled_cells == 0


def test_add_is_keyword_only():
    """pyribs' add(solution, objective, measures) order cannot slip in."""
    with pytest.raises(TypeError, match="positional"):
        small_archive().add(np.zeros((1, 3)), [[0.1, 0.1]], [1.0])


@pytest.mark.parametrize(
    ("genomes", "descriptors", "fitness", "message"),
    [
        # n mismatch: one row per genome
        (np.zeros((2, 3)), [[0.1, 0.1]], [1.0, 2.0], r"descriptors has shape \(1, 2\)"),
        (np.zeros((2, 3)), [[0.1, 0.1]] * 2, [1.0], r"fitness has shape \(1,\)"),
        # wrong genome width, wrong descriptor dimension
        (np.zeros((1, 4)), [[0.1, 0.1]], [1.0], r"genomes has shape \(1, 4\)"),
        (np.zeros((1, 3)), [[0.1, 0.1, 0.1]], [1.0], r"descriptors has shape \(1, 3\)"),
        # 1-D where 2-D is needed, 2-D where 1-D is needed
        (np.zeros(3), [[0.1, 0.1]], [1.0], r"genomes has shape \(3,\)"),
        (np.zeros((1, 3)), [0.1, 0.1], [1.0], r"descriptors has shape \(2,\)"),
        (np.zeros((1, 3)), [[0.1, 0.1]], [[1.0]], r"fitness has shape \(1, 1\)"),
        # outside [0, 1]; non-finite
        (
            np.zeros((2, 3)),
            [[0.1, 0.1], [0.5, 1.5]],
            [1.0, 2.0],
            r"descriptors\[1, 1\] = 1.5",
        ),
        (
            np.zeros((1, 3)),
            [[-1e-9, 0.1]],
            [1.0],
            r"outside the archive's range \[0, 1\]",
        ),
        (np.zeros((1, 3)), [[np.inf, 0.1]], [1.0], "non-finite descriptors"),
        (np.zeros((1, 3)), [[0.1, 0.1]], [np.nan], "non-finite fitness"),
    ],
)
def test_a_wrong_argument_is_named_and_nothing_is_added(
    genomes, descriptors, fitness, message
):
    archive = small_archive()
    with pytest.raises(ValueError, match=message):
        archive.add(genomes=genomes, descriptors=descriptors, fitness=fitness)
    assert archive.filled_cells == 0


def test_swapped_fitness_and_descriptors_on_a_one_dimensional_task_are_refused():
    """The hopper's 1-D archive: a fitness vector (n,) given as descriptors
    (and descriptors (n, 1) as fitness) used to be reshaped into place."""
    archive = CVTArchive(np.linspace(0.05, 0.95, 10)[:, None], 2)
    with pytest.raises(ValueError, match=r"descriptors has shape \(3,\).*\(3, 1\)"):
        archive.add(
            genomes=np.zeros((3, 2)),
            descriptors=np.array([10.0, 20.0, 30.0]),
            fitness=np.array([[0.1], [0.5], [0.9]]),
        )
    assert archive.filled_cells == 0


def test_descriptors_on_the_bounds_are_accepted_and_an_empty_batch_adds_nothing():
    archive = GridArchive(2, 2, genome_dim=1)
    status = archive.add(
        genomes=np.zeros((2, 1)), descriptors=[[0.0, 0.0], [1.0, 1.0]], fitness=[1, 2]
    )
    assert status.tolist() == [NEW, NEW]
    empty = archive.add(
        genomes=np.zeros((0, 1)), descriptors=np.zeros((0, 2)), fitness=np.zeros(0)
    )
    assert empty.shape == (0,) and archive.filled_cells == 2


def test_a_results_only_snapshot_cannot_be_added_to(tmp_path):
    archive = small_archive()
    archive.save(tmp_path / "slim.npz", genomes=False)
    slim = type(archive).load(tmp_path / "slim.npz")
    with pytest.raises(ValueError, match="results-only"):
        slim.add(genomes=np.zeros((1, 3)), descriptors=[[0.1, 0.1]], fitness=[1.0])


def test_sample_is_uniform_over_filled_cells_and_seeded():
    archive = small_archive()
    archive.add(
        genomes=np.zeros((3, 3)),
        descriptors=[[0.1, 0.1], [0.9, 0.1], [0.1, 0.9]],
        fitness=[1.0, 2.0, 3.0],
    )
    a = archive.sample(3000, np.random.default_rng(0))
    b = archive.sample(3000, np.random.default_rng(0))
    np.testing.assert_array_equal(a, b)
    assert set(a.tolist()) == {0, 1, 2}
    counts = np.bincount(a, minlength=4)
    assert counts[3] == 0 and np.all(np.abs(counts[:3] - 1000) < 120)


def test_empty_archive_cannot_be_sampled():
    with pytest.raises(ValueError, match="empty"):
        small_archive().sample(1, np.random.default_rng(0))


def test_cvt_is_deterministic_spread_and_cached(monkeypatch, tmp_path):
    monkeypatch.setenv("BDLAB_CACHE_DIR", str(tmp_path))
    a = cvt_centroids(50, 2, 5000, seed=3)
    files = list((tmp_path / "centroids").glob("*.npy"))
    assert len(files) == 1
    # a second call must come from the cache: k-means is not run again
    monkeypatch.setattr(
        archive_module, "kmeans", lambda *a, **k: pytest.fail("recomputed")
    )
    b = cvt_centroids(50, 2, 5000, seed=3)
    np.testing.assert_array_equal(a, b)
    monkeypatch.undo()
    monkeypatch.setenv("BDLAB_CACHE_DIR", str(tmp_path / "other"))
    np.testing.assert_array_equal(a, cvt_centroids(50, 2, 5000, seed=3))  # recomputed
    assert not np.array_equal(a, cvt_centroids(50, 2, 5000, seed=4))
    assert a.shape == (50, 2) and a.min() >= 0 and a.max() <= 1
    # centroids are spread: uniform points are close to some centroid
    pts = np.random.default_rng(0).random((2000, 2))
    _, near = archive_module.cKDTree(a).query(pts)
    assert np.max(np.linalg.norm(pts - a[near], axis=1)) < 0.15


@pytest.mark.parametrize(
    "damage",
    ["garbage", "empty", "pickle", "other shape", "float32", "nan", "outside"],
)
def test_a_damaged_cvt_cache_is_computed_again_and_replaced(
    damage, monkeypatch, tmp_path
):
    monkeypatch.setenv("BDLAB_CACHE_DIR", str(tmp_path))
    fresh = cvt_centroids(8, 2, 500, seed=0, use_cache=False)
    path = tmp_path / "centroids" / "cvt_k8_d2_n500_s0.npy"
    path.parent.mkdir()
    if damage in ("garbage", "empty", "pickle"):
        data = {"garbage": b"\x93NUMPY\x01garbage", "empty": b""}.get(damage)
        if data is None:
            np.save(path, np.array([{"a": 1}], dtype=object), allow_pickle=True)
        else:
            path.write_bytes(data)
    else:
        wrong = {
            "other shape": np.zeros((4, 2)),
            "float32": fresh.astype(np.float32),
            "nan": np.where(fresh > 0.5, np.nan, fresh),
            "outside": fresh + 1.0,
        }[damage]
        np.save(path, wrong)
    np.testing.assert_array_equal(cvt_centroids(8, 2, 500, seed=0), fresh)
    np.testing.assert_array_equal(np.load(path), fresh)  # the file was replaced


def test_an_unwritable_cvt_cache_only_costs_the_k_means(monkeypatch, tmp_path):
    (tmp_path / "a-file").write_text("not a folder")
    monkeypatch.setenv("BDLAB_CACHE_DIR", str(tmp_path / "a-file"))
    fresh = cvt_centroids(8, 2, 500, seed=0, use_cache=False)
    np.testing.assert_array_equal(cvt_centroids(8, 2, 500, seed=0), fresh)


def test_grid_archive_indexes_cells():
    archive = GridArchive(4, 2, genome_dim=1)
    assert archive.n_cells == 16
    cells = archive.index_of(
        [[0.0, 0.0], [0.99, 0.0], [0.0, 0.99], [1.0, 1.0], [0.3, 0.6]]
    )
    assert cells.tolist() == [0, 12, 3, 15, 1 * 4 + 2]
    # the grid's lookup agrees with nearest centre away from cell borders
    pts = (np.random.default_rng(0).integers(0, 4, (50, 2)) + 0.5) / 4
    np.testing.assert_array_equal(archive.index_of(pts), archive._tree.query(pts)[1])


def test_save_and_load_round_trip(tmp_path):
    archive = GridArchive(3, 2, genome_dim=2)
    archive.add(
        genomes=np.ones((2, 2)),
        descriptors=[[0.1, 0.1], [0.9, 0.5]],
        fitness=[1.5, -2.0],
    )
    archive.save(tmp_path / "a.npz")
    loaded = type(archive).load(tmp_path / "a.npz")
    assert isinstance(loaded, GridArchive) and loaded.resolution == 3
    np.testing.assert_array_equal(loaded.fitness, archive.fitness)
    np.testing.assert_array_equal(loaded.filled, archive.filled)
    np.testing.assert_array_equal(loaded.genomes, archive.genomes)


def test_a_one_dimensional_archive_is_drawn_as_fitness_over_the_descriptor(rng):
    """The hopper's 1-D archive: one point per filled cell, at its centroid and
    its elite's fitness, in the task's units; empty cells are not drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bdlab.plotting import plot_archive

    archive = CVTArchive(np.linspace(0.05, 0.95, 10)[:, None], 2)
    archive.add(
        genomes=rng.normal(size=(3, 2)),
        descriptors=[[0.06], [0.52], [0.94]],
        fitness=[1.0, 2.0, 3.0],
    )
    _, ax = plt.subplots()
    plot_archive(archive, ax=ax, labels=("foot",), bounds=((0.0, 1.0),))
    x, y = ax.lines[0].get_data()
    drawn = ~np.isnan(y)
    np.testing.assert_allclose(x[drawn], [0.05, 0.55, 0.95])
    np.testing.assert_array_equal(y[drawn], [1.0, 2.0, 3.0])
    assert ax.get_xlabel() == "foot" and ax.get_ylabel() == "fitness"
    plt.close("all")
