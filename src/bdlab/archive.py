"""Archives: a CVT archive and a grid archive with MAP-Elites' local competition.

Descriptors live in [0, 1]^d. Each cell keeps one elite: a candidate enters an
empty cell (``NEW``), replaces a worse elite (``IMPROVED``, strictly greater
fitness) or is dropped (``REJECTED``). Candidates of one batch are added in
order, so two landing in the same cell compete as if they came one by one.

    >>> import numpy as np
    >>> archive = CVTArchive(cvt_centroids(64, 2, 5_000, seed=0), genome_dim=3)
    >>> genomes = np.zeros((2, 3), np.float32)
    >>> descriptors = np.array([[0.2, 0.2], [0.21, 0.2]])  # the same cell
    >>> status = archive.add(
    ...     genomes=genomes, descriptors=descriptors, fitness=np.array([1.0, 2.0])
    ... )
    >>> [STATUS_NAMES[s] for s in status]
    ['new', 'improved']
    >>> archive.filled_cells
    1
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from bdlab import seeding
from bdlab.io import atomic_path, check_npz, save_npz

REJECTED, IMPROVED, NEW = 0, 1, 2
STATUS_NAMES = {REJECTED: "rejected", IMPROVED: "improved", NEW: "new"}


class Archive:
    """Cells given by their centroids; a descriptor belongs to the cell of
    its nearest centroid (Euclidean).

    Args:
        centroids: ``(n_cells, d)`` in [0, 1].
        genome_dim: parameters of one policy.

    Attributes:
        fitness: ``(n_cells,)`` float64, each elite's (-inf where empty).
        descriptors: ``(n_cells, d)`` float64, each elite's (NaN where empty).
        genomes: ``(n_cells, genome_dim)`` float32, the elites (None for a
            results-only snapshot).
        filled: ``(n_cells,)`` bool.
    """

    kind = "cvt"

    def __init__(self, centroids: np.ndarray, genome_dim: int):
        self.centroids = np.asarray(centroids, dtype=np.float64)
        self.n_cells, self.descriptor_dim = self.centroids.shape
        self.genome_dim = int(genome_dim)
        self._tree = cKDTree(self.centroids)
        self.fitness = np.full(self.n_cells, -np.inf)
        self.descriptors = np.full((self.n_cells, self.descriptor_dim), np.nan)
        self.genomes = np.zeros((self.n_cells, self.genome_dim), dtype=np.float32)
        self.filled = np.zeros(self.n_cells, dtype=bool)

    # -------------------------------------------------------------- lookup
    def index_of(self, descriptors: np.ndarray) -> np.ndarray:
        """The cell of each descriptor.

        Args:
            descriptors: ``(n, d)`` in [0, 1].

        Returns:
            ``(n,)`` int64 cell indices.
        """
        _, idx = self._tree.query(np.asarray(descriptors, dtype=np.float64))
        return np.asarray(idx, dtype=np.int64)

    # -------------------------------------------------------------- add
    def add(
        self, *, genomes: np.ndarray, descriptors: np.ndarray, fitness: np.ndarray
    ) -> np.ndarray:
        """Local competition for each candidate, in order.

        Keyword-only: pyribs' ``add(solution, objective, measures)`` takes
        another order, and on a 1-D task swapped fitness and descriptors
        would otherwise have the same size and go in unnoticed.

        Args:
            genomes: ``(n, genome_dim)`` the candidates.
            descriptors: ``(n, d)`` in [0, 1], their descriptors (the tasks
                clip raw ones to their bounds: :meth:`bdlab.tasks.base.Task.normalise`).
            fitness: ``(n,)`` their fitness.

        Returns:
            ``(n,)`` int8 status of each: ``NEW``, ``IMPROVED`` or ``REJECTED``.

        Raises:
            ValueError: an argument has the wrong shape, a fitness or
                descriptor is not finite, or a descriptor lies outside
                [0, 1]; the message names the argument, and nothing is added.
        """
        genomes, descriptors, fitness = self._checked(genomes, descriptors, fitness)
        cells = self.index_of(descriptors)
        status = np.empty(len(fitness), dtype=np.int8)
        for i, cell in enumerate(cells):
            if not self.filled[cell]:
                status[i] = NEW
            elif fitness[i] > self.fitness[cell]:
                status[i] = IMPROVED
            else:
                status[i] = REJECTED
                continue
            self.filled[cell] = True
            self.fitness[cell] = fitness[i]
            self.descriptors[cell] = descriptors[i]
            self.genomes[cell] = genomes[i]
        return status

    def _checked(self, genomes, descriptors, fitness) -> tuple:
        """:meth:`add`'s arguments as float32, float64 and float64 arrays, or
        a ValueError naming the first wrong one."""
        if self.results_only:
            raise ValueError(
                "add(): this archive is a results-only snapshot (no genomes); "
                "load a full archive_*.npz to add to it"
            )
        genomes = np.asarray(genomes, dtype=np.float32)
        descriptors = np.asarray(descriptors, dtype=np.float64)
        fitness = np.asarray(fitness, dtype=np.float64)
        n = len(genomes) if genomes.ndim else 0
        for name, array, shape, text in (
            ("genomes", genomes, (n, self.genome_dim), "(n, genome_dim)"),
            ("descriptors", descriptors, (n, self.descriptor_dim), "(n, d)"),
            ("fitness", fitness, (n,), "(n,)"),
        ):
            if array.shape != shape:
                raise ValueError(
                    f"add(): {name} has shape {array.shape}; this archive needs "
                    f"{text} = {shape} (n = {n} genomes, genome_dim = "
                    f"{self.genome_dim}, d = {self.descriptor_dim})"
                )
        for name, array in (("fitness", fitness), ("descriptors", descriptors)):
            finite = np.isfinite(array)
            bad = np.flatnonzero(~(finite if array.ndim == 1 else finite.all(axis=1)))
            if len(bad):
                raise ValueError(
                    f"add(): non-finite {name} for candidates {bad.tolist()}: "
                    f"{array[bad].tolist()}"
                )
        outside = (descriptors < 0.0) | (descriptors > 1.0)
        if outside.any():
            i, j = np.argwhere(outside)[0]
            raise ValueError(
                f"add(): descriptors[{i}, {j}] = {float(descriptors[i, j])!r} is outside "
                f"the archive's range [0, 1] ({int(outside.any(axis=1).sum())} of "
                f"{n} candidates are); descriptors are normalised: "
                "Task.normalise clips raw ones to the task's bounds"
            )
        return genomes, descriptors, fitness

    # -------------------------------------------------------------- select
    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Filled cells drawn uniformly with replacement (uniform selection).

        Args:
            n: how many.
            rng: the random stream (one ``integers`` draw).

        Returns:
            ``(n,)`` int64 cell indices.

        Raises:
            ValueError: the archive is empty.
        """
        cells = np.flatnonzero(self.filled)
        if len(cells) == 0:
            raise ValueError("cannot sample parents from an empty archive")
        return cells[rng.integers(0, len(cells), size=n)]

    # -------------------------------------------------------------- views
    @property
    def filled_cells(self) -> int:
        """The number of filled cells."""
        return int(self.filled.sum())

    @property
    def coverage(self) -> float:
        """Filled fraction of the cells."""
        return self.filled_cells / self.n_cells

    def elite_fitness(self) -> np.ndarray:
        """The elites' fitness.

        Returns:
            ``(filled_cells,)`` float64, in cell order.
        """
        return self.fitness[self.filled]

    def empty_like(self) -> Archive:
        """An empty archive with the same cells (and cell lookup).

        Returns:
            A new archive of this one's class, centroids and ``genome_dim``,
            every cell empty.
        """
        return Archive(self.centroids, self.genome_dim)

    def save(self, path: str | os.PathLike, genomes: bool = True) -> None:
        """Snapshot as ``.npz``: centroids, fitness, descriptors, genomes, filled.

        Args:
            path: the file to write (atomically).
            genomes: False leaves the policies out and records only their size
                (``genome_dim``): a results-only snapshot (:mod:`bdlab.slim`),
                a few tens of kB where the policies take tens of MB.
        """
        arrays = dict(
            kind=np.array(self.kind),
            centroids=self.centroids,
            fitness=self.fitness,
            descriptors=self.descriptors,
            filled=self.filled,
        )
        if genomes:
            arrays["genomes"] = self.genomes
        else:
            arrays["genome_dim"] = np.array(self.genome_dim)
        save_npz(path, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Archive:
        """A snapshot written by :meth:`save`.

        Args:
            path: the ``.npz`` file.

        Returns:
            A :class:`CVTArchive` or :class:`GridArchive` (its ``kind``); a
            results-only one with ``genomes = None`` (see :attr:`results_only`).
        """
        with np.load(check_npz(path)) as data:
            kind = str(data["kind"])
            archive_cls = GridArchive if kind == "grid" else CVTArchive
            archive = archive_cls.__new__(archive_cls)
            stored = "genomes" in data.files
            genome_dim = data["genomes"].shape[1] if stored else data["genome_dim"]
            Archive.__init__(archive, data["centroids"], 0)
            archive.genome_dim = int(genome_dim)
            if kind == "grid":
                archive.resolution = round(
                    archive.n_cells ** (1 / archive.descriptor_dim)
                )
            archive.fitness = data["fitness"].copy()
            archive.descriptors = data["descriptors"].copy()
            archive.genomes = data["genomes"].copy() if stored else None
            archive.filled = data["filled"].copy()
        return archive

    @property
    def results_only(self) -> bool:
        """True for a snapshot loaded without its genomes (its cells, fitness
        and descriptors only): it can be plotted and scored, not evaluated."""
        return self.genomes is None


class CVTArchive(Archive):
    """CVT-MAP-Elites' archive (Vassiliades et al. 2018): Voronoi cells."""

    kind = "cvt"

    def empty_like(self) -> CVTArchive:
        """An empty CVT archive with the same centroids (:meth:`Archive.empty_like`)."""
        return CVTArchive(self.centroids, self.genome_dim)


class GridArchive(Archive):
    """A regular grid of ``resolution`` cells per dimension over [0, 1]^d.

    Args:
        resolution: cells per dimension (``n_cells = resolution ** d``).
        descriptor_dim: d.
        genome_dim: parameters of one policy.
    """

    kind = "grid"

    def __init__(self, resolution: int, descriptor_dim: int, genome_dim: int):
        self.resolution = int(resolution)
        axes = [(np.arange(resolution) + 0.5) / resolution] * descriptor_dim
        centres = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(
            -1, descriptor_dim
        )
        super().__init__(centres, genome_dim)

    def empty_like(self) -> GridArchive:
        """An empty grid of the same resolution (:meth:`Archive.empty_like`)."""
        return GridArchive(self.resolution, self.descriptor_dim, self.genome_dim)

    def index_of(self, descriptors: np.ndarray) -> np.ndarray:
        """The grid cell of each descriptor, by arithmetic (a descriptor on a
        boundary belongs to the upper cell, 1.0 to the last).

        Args:
            descriptors: ``(n, d)`` in [0, 1].

        Returns:
            ``(n,)`` int64 cell indices (row-major over the d axes).
        """
        d = np.asarray(descriptors, dtype=np.float64).reshape(-1, self.descriptor_dim)
        ij = np.clip((d * self.resolution).astype(np.int64), 0, self.resolution - 1)
        return np.ravel_multi_index(ij.T, (self.resolution,) * self.descriptor_dim)


# ------------------------------------------------------------------ CVT


def cache_dir() -> Path:
    """Where centroids are cached: ``$BDLAB_CACHE_DIR`` or ``~/.cache/bdlab``."""
    return Path(os.environ.get("BDLAB_CACHE_DIR", Path.home() / ".cache" / "bdlab"))


def kmeans(
    samples: np.ndarray, k: int, rng: np.random.Generator, iterations: int = 100
) -> np.ndarray:
    """Lloyd's k-means from ``k`` samples drawn without replacement.

    Args:
        samples: ``(n, d)``.
        k: the number of centroids.
        rng: picks the starting centroids.
        iterations: at most this many Lloyd steps (fewer once no centroid
            moves by 1e-7).

    Returns:
        ``(k, d)`` centroids.
    """
    centroids = samples[rng.choice(len(samples), size=k, replace=False)].copy()
    for _ in range(iterations):
        _, label = cKDTree(centroids).query(samples)
        counts = np.bincount(label, minlength=k)
        sums = np.zeros_like(centroids)
        np.add.at(sums, label, samples)
        moved = np.where(
            counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], centroids
        )
        shift = np.abs(moved - centroids).max()
        centroids = moved
        if shift < 1e-7:
            break
    return centroids


def cvt_centroids(
    n_cells: int,
    descriptor_dim: int,
    n_samples: int = 50_000,
    seed: int = 0,
    use_cache: bool = True,
) -> np.ndarray:
    """The centroids of a CVT of [0, 1]^d: k-means on uniform samples.
    Deterministic in its arguments, and cached on disk (:func:`cache_dir`).

    Args:
        n_cells: the number of cells.
        descriptor_dim: d.
        n_samples: uniform samples for k-means (>= ``n_cells``).
        seed: the CVT's seed (stream 'centroids' of its own seed tree).
        use_cache: read and write the cache.

    Returns:
        ``(n_cells, d)`` float64 centroids.

    Raises:
        ValueError: fewer samples than cells.
    """
    if n_samples < n_cells:
        raise ValueError(
            f"need at least n_cells={n_cells} CVT samples, got {n_samples}"
        )
    key = f"cvt_k{n_cells}_d{descriptor_dim}_n{n_samples}_s{seed}"
    path = cache_dir() / "centroids" / f"{key}.npy"
    if use_cache:
        cached = _cached_centroids(path, (n_cells, descriptor_dim))
        if cached is not None:
            return cached
    rng = seeding.generator(seed, "centroids", n_cells, descriptor_dim, n_samples)
    samples = rng.random((n_samples, descriptor_dim))
    centroids = kmeans(samples, n_cells, rng)
    if use_cache:
        try:
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as f:
                    np.save(f, centroids)
        except OSError:  # a read-only or full cache only costs the next k-means
            pass
    return centroids


def _cached_centroids(path: Path, shape: tuple[int, int]) -> np.ndarray | None:
    """The centroids cached at ``path``, or None where there are none that
    fit: missing, unreadable, damaged, of another shape or dtype, or not
    finite in [0, 1] (then they are computed again and the file replaced)."""
    try:
        centroids = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError):
        return None
    if not (
        isinstance(centroids, np.ndarray)
        and centroids.shape == shape
        and centroids.dtype == np.float64
        and np.all((centroids >= 0.0) & (centroids <= 1.0))
    ):
        return None
    return centroids


def centroids_digest(centroids: np.ndarray) -> str:
    """A digest of ``centroids``: which cells a run used.

    Args:
        centroids: ``(n_cells, d)`` float64.

    Returns:
        The first 16 hex digits of the SHA-256 of their bytes.
    """
    return hashlib.sha256(np.ascontiguousarray(centroids).tobytes()).hexdigest()[:16]
