"""The driver: one generation loop for every algorithm of bdlab.

A generation reads like Algorithm 1 of the thesis (MAP-Elites):

    parents  <- uniform selection from the archive
    offspring <- variation(parents)                  # ask()
    fitness, descriptors, transitions <- evaluate(offspring)
    archive  <- add(offspring)                       # tell()

Algorithms are named configurations of this one driver (``config.algo``); for
now ``me`` (MAP-Elites with Iso+LineDD). The driver owns all mutable state of a
run, so a notebook can step through it generation by generation:

    >>> driver = Driver(make_config("smoke", task="point-omni"))
    >>> driver.initialise(); driver.step(); driver.archive.coverage
"""

from __future__ import annotations

import math
import time
from concurrent.futures import Executor
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from bdlab import seeding
from bdlab.archive import Archive, CVTArchive, GridArchive, cvt_centroids
from bdlab.config import RunConfig
from bdlab.evaluation import Evaluations, Evaluator
from bdlab.io import MetricsWriter, prepare_run_folder, write_json
from bdlab.manifest import manifest, now
from bdlab.metrics import archive_metrics, operator_counts
from bdlab.policy import policy_shape_for
from bdlab.variation import gaussian, iso_line_dd


def make_archive(config: RunConfig, genome_dim: int) -> Archive:
    """The empty archive a config asks for."""
    d = config.task_spec().descriptor_dim
    if config.archive == "grid":
        return GridArchive(round(config.n_cells ** (1 / d)), d, genome_dim)
    centroids = cvt_centroids(
        config.n_cells, d, config.cvt_samples, config.centroid_seed
    )
    return CVTArchive(centroids, genome_dim)


class Driver:
    """State and steps of one run (see the module docstring).

    ``out``: run folder to write (None writes nothing, for notebooks and tests).
    ``executor``: a ``concurrent.futures.Executor`` for evaluations instead of
    a local pool of ``config.workers`` processes.
    """

    def __init__(
        self,
        config: RunConfig,
        out: str | Path | None = None,
        executor: Executor | None = None,
    ):
        self.config = config
        self.task = config.task_spec()
        self.shape = policy_shape_for(self.task, config.policy_hidden)
        self.folder = prepare_run_folder(out) if out is not None else None
        self.archive = make_archive(config, self.shape.n_params)
        self.evaluator = Evaluator(self.task, self.shape, config.n_workers(), executor)
        self.generation = -1
        self.evaluations = 0
        self.env_steps = 0
        self.rows: list[dict] = []
        self.last: Evaluations | None = None
        self._snapshot_due = sorted(
            {math.ceil(f * config.evaluations) for f in config.snapshots}
        )
        self._start = time.perf_counter()
        self._metrics = None
        if self.folder is not None:
            self._manifest = manifest(config.to_dict(), config.n_workers())
            write_json(self.folder / "config.json", config.to_dict())
            write_json(self.folder / "manifest.json", self._manifest)
            self._metrics = MetricsWriter(self.folder / "metrics.csv")

    # ------------------------------------------------------------ ask / tell
    def ask(self) -> tuple[np.ndarray, np.ndarray]:
        """Genomes to evaluate next and the operator that made each one."""
        config, g = self.config, self.generation + 1
        left = config.evaluations - self.evaluations
        if g == 0:
            n = min(config.initial_population, left)
            rng = seeding.generator(config.seed, "init")
            return self.shape.init(n, rng), np.array(["random"] * n)
        n = min(config.batch_size, left)
        select = seeding.generator(config.seed, "selection", g)
        parents = self.archive.genomes[self.archive.sample(n, select)]
        mutate = seeding.generator(config.seed, "variation", g)
        v = config.variation
        if v.operator == "iso_line_dd":
            others = self.archive.genomes[self.archive.sample(n, select)]
            sizes = self.shape.tensor_sizes if v.line_per_tensor else None
            offspring = iso_line_dd(
                parents, others, mutate, v.sigma_iso, v.sigma_line, sizes
            )
        else:
            offspring = gaussian(parents, mutate, v.sigma_gauss)
        return offspring, np.array(["ga"] * n)

    def tell(
        self,
        genomes: np.ndarray,
        operators: np.ndarray,
        results: Evaluations,
        timings: dict[str, float] | None = None,
    ) -> dict:
        """Add evaluated genomes to the archive; returns the generation's metrics row."""
        timings = timings or {"time_evaluation_s": 0.0, "time_variation_s": 0.0}
        status = self.archive.add(genomes, results.descriptors, results.fitness)
        self.generation += 1
        self.evaluations += len(genomes)
        self.env_steps += results.env_steps
        self.last = results
        row = {
            "generation": self.generation,
            "evaluations": self.evaluations,
            "env_steps": self.env_steps,
            "wall_time_s": time.perf_counter() - self._start,
            **timings,
            **archive_metrics(self.archive, self.task.qd_offset),
            **operator_counts(status, operators),
        }
        self.rows.append(row)
        if self._metrics is not None:
            self._metrics.append(row)
        self._save_due_snapshots()
        return row

    # ------------------------------------------------------------ steps
    def step(self) -> dict:
        """One generation (generation 0 is the random initial population)."""
        if self.finished:
            raise RuntimeError("the budget is spent; the run is finished")
        t0 = time.perf_counter()
        genomes, operators = self.ask()
        t1 = time.perf_counter()
        seeds = seeding.episode_seeds(
            self.config.seed, self.generation + 1, len(genomes)
        )
        results = self.evaluator(genomes, seeds)
        t2 = time.perf_counter()
        return self.tell(
            genomes,
            operators,
            results,
            {"time_evaluation_s": t2 - t1, "time_variation_s": t1 - t0},
        )

    @property
    def finished(self) -> bool:
        return self.evaluations >= self.config.evaluations

    def run(self) -> Driver:
        """Generations until the budget is spent; then the final files."""
        bar = tqdm(
            total=self.config.evaluations,
            disable=not self.config.progress,
            unit="eval",
            desc=f"{self.config.algo} {self.config.task}",
        )
        try:
            while not self.finished:
                row = self.step()
                bar.update(
                    row["random_candidates"]
                    + row["ga_candidates"]
                    + row["pg_candidates"]
                    + row["greedy_candidates"]
                )
                bar.set_postfix(
                    cov=f"{row['coverage_frac']:.2f}", qd=f"{row['qd_score']:.4g}"
                )
        finally:
            bar.close()
            self.evaluator.close()
        self._finish()
        return self

    # ------------------------------------------------------------ files
    def _save_due_snapshots(self) -> None:
        while self._snapshot_due and self.evaluations >= self._snapshot_due[0]:
            self._snapshot_due.pop(0)
            if self.folder is not None:
                self.archive.save(self.folder / f"archive_{self.evaluations}.npz")

    def _finish(self) -> None:
        if self.folder is None:
            return
        from bdlab.plotting import save_archive_figure

        self.archive.save(self.folder / "archive_final.npz")
        save_archive_figure(
            self.archive,
            self.folder / "archive.png",
            title=f"{self.config.algo} on {self.task.name}: "
            f"{self.evaluations} evaluations",
            labels=tuple(f"{n} (normalised)" for n in self.task.descriptor_names[:2]),
        )
        self._manifest.update(
            status="finished",
            finished=now(),
            duration_s=round(time.perf_counter() - self._start, 3),
        )
        write_json(self.folder / "manifest.json", self._manifest)


def run(
    config: RunConfig, out: str | Path | None = None, executor: Executor | None = None
) -> Driver:
    """Run ``config`` to the end, writing the run folder ``out``."""
    return Driver(config, out, executor).run()
