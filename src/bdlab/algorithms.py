"""The driver: one generation loop for every algorithm of bdlab.

A generation reads like Algorithm 1 of the thesis (MAP-Elites):

    parents  <- uniform selection from the archive
    offspring <- variation(parents)                  # ask()
    fitness, descriptors, transitions <- evaluate(offspring)
    archive  <- add(offspring)                       # tell()

Algorithms are named configurations of this one driver (``config.algo``, see
:data:`bdlab.config.ALGORITHM_SPECS`). With a critic (PGA-MAP-Elites and the
BD-aware variants) a generation is, in order:

    train the critic and greedy actors   (Algorithm 4, or 6 when contrastive)
    offspring = M greedy actors + GA share + PG share (Algorithm 3, or 5)
    evaluate, add to the archive, store the transitions in the replay buffer

The driver owns all mutable state of a run, so a notebook can step through it
generation by generation:

    >>> driver = Driver(make_config("smoke", task="point-omni"))
    >>> driver.initialise(); driver.step(); driver.archive.coverage
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import signal
import sys
import threading
import time
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from bdlab import checkpoint, seeding
from bdlab.archive import Archive, CVTArchive, GridArchive, cvt_centroids
from bdlab.config import ConfigError, RunConfig
from bdlab.critic import NonFiniteError
from bdlab.evaluation import EvaluationError, Evaluations, Evaluator
from bdlab.io import (
    MetricsWriter,
    RunFolderError,
    RunLock,
    claim_new_run_folder,
    read_json_object,
    remove_debris,
    write_json,
    write_metrics,
)
from bdlab.manifest import (
    differences,
    machine,
    manifest,
    now,
    peak_memory_mb,
    process_cpu_s,
)
from bdlab.metrics import archive_metrics, learning_columns, operator_counts
from bdlab.policy import PolicyShape, policy_shape_for
from bdlab.variation import gaussian, iso_line_dd, pg_variation


def make_archive(config: RunConfig, genome_dim: int) -> Archive:
    """The empty archive a config asks for."""
    d = config.task_spec().descriptor_dim
    if config.archive == "grid":
        return GridArchive(round(config.n_cells ** (1 / d)), d, genome_dim)
    centroids = cvt_centroids(
        config.n_cells, d, config.cvt_samples, config.centroid_seed
    )
    return CVTArchive(centroids, genome_dim)


def make_actor_critic(config: RunConfig, shape: PolicyShape):
    """The critic, greedy actors and replay buffer a config asks for (or None).

    Every initial value comes from the run's seed tree (stream 'torch').
    """
    import torch

    from bdlab.critic import ActorCritic, Critic
    from bdlab.greedy import GreedyActors, target_descriptors
    from bdlab.replay import ReplayBuffer

    spec, rl, task = config.spec, config.rl, config.task_spec()
    if spec.critic is None:
        return None, None
    torch.set_num_threads(rl.torch_threads)
    d = task.descriptor_dim
    init = torch.Generator().manual_seed(seeding.torch_seed(config.seed, 0))
    critic = Critic(
        task.obs_dim,
        task.action_dim,
        d if spec.descriptor_aware else 0,
        rl.critic_hidden,
        init,
        rl.device,
    )
    targets = None
    if spec.descriptor_aware:
        targets = target_descriptors(config.greedy_actors, d, config.centroid_seed)
    genomes = shape.init(
        config.greedy_actors, seeding.generator(config.seed, "torch", 1)
    )
    greedy = GreedyActors(genomes, shape, rl.greedy_lr, rl.tau, targets, rl.device)
    noise = torch.Generator().manual_seed(seeding.torch_seed(config.seed, 2))
    learner = ActorCritic(critic, greedy, spec.critic, rl, noise)
    offset = config.critic_reward_offset()
    buffer = ReplayBuffer(
        rl.buffer_capacity, task.obs_dim, task.action_dim, d, offset, rl.reward_clip
    )
    return learner, buffer


def offspring_split(config: RunConfig, n: int) -> tuple[int, int, int]:
    """How ``n`` offspring divide into (greedy, GA, PG): the greedy actors
    first, then the GA share int(rest * (1 - pg_share)) and PG the rest
    (PGA-ME: 100 = 1 + 49 + 50). A full generation has
    ``config.generation_size()`` offspring, so with ``greedy_slots = 'extra'``
    the GA and PG counts are those of M = 1 (116 = 16 + 49 + 50)."""
    if config.spec.critic is None:
        return 0, n, 0
    greedy = min(config.greedy_actors, n)
    rest = n - greedy
    ga = int(rest * (1 - config.rl.pg_share))
    return greedy, ga, rest - ga


def nearest_empty_cells(archive: Archive, descriptors: np.ndarray) -> np.ndarray:
    """For each descriptor, the centroid of the nearest empty cell (itself if
    none is empty): the goal of bd-pga-explore's exploring PG offspring."""
    empty = archive.centroids[~archive.filled]
    if len(empty) == 0:
        return np.asarray(descriptors, dtype=np.float64)
    distance = np.linalg.norm(descriptors[:, None, :] - empty[None, :, :], axis=-1)
    return empty[distance.argmin(axis=1)]


class RunInterrupted(RuntimeError):
    """A run stopped by SIGINT or SIGTERM, after writing its checkpoint."""


def _warn(message: str | None) -> None:
    if message:
        print(f"bdlab: warning: {message}", file=sys.stderr)


def check_finite(generation: int, results: Evaluations) -> None:
    """Refuse evaluation results holding NaN or infinity, naming what and where."""
    parts = {"fitness": results.fitness, "descriptors": results.descriptors}
    t = results.transitions
    if t is not None:
        parts |= {
            "observations": t.obs,
            "rewards": t.reward,
            "next observations": t.next_obs,
        }
    for component, values in parts.items():
        bad = ~np.isfinite(values)
        if bad.any():
            where = np.argwhere(bad)[0]
            raise NonFiniteError(
                f"generation {generation}: the evaluation's {component} hold a "
                f"non-finite value ({values[tuple(where)]}) at index {tuple(where.tolist())}"
            )


class Driver:
    """State and steps of one run (see the module docstring).

    ``out``: run folder to write (None writes nothing, for notebooks and tests).
    ``executor``: a ``concurrent.futures.Executor`` for evaluations instead of
    a local pool of ``config.workers`` processes. :meth:`resume` continues a
    run folder from its checkpoint.

    Life cycle of a run folder: it is claimed (:class:`bdlab.io.RunLock`)
    before any work and held until the run ends: finished, failed or
    interrupted (:meth:`run` releases it; a driver stepped by hand releases it
    with :meth:`close`). A checkpoint is written after generation 0 and then
    every ``checkpoint_every`` generations, so a run that has done any work can
    be resumed. A run that fails (a file it cannot write, non-finite numbers,
    evaluation workers that keep dying) records ``"status": "failed"`` and the
    reason in manifest.json, as far as the disk allows, and, where its state is
    consistent (the failure is not in the middle of a generation), a checkpoint
    to resume from once the cause is gone; :attr:`failure_note` says which.
    """

    def __init__(
        self,
        config: RunConfig,
        out: str | Path | None = None,
        executor: Executor | None = None,
    ):
        self._lock: RunLock | None = None
        self.folder: Path | None = None
        self.failure_note = ""
        self._failure: str | None = None
        if out is not None:  # claimed first: before seconds of set-up
            self._lock = claim_new_run_folder(out)
            self.folder = self._lock.folder
            _warn(self._lock.stale_message())
        try:
            self._setup(config, executor)
        except BaseException:
            self.close()
            raise

    def _setup(self, config: RunConfig, executor: Executor | None) -> None:
        self.config = config
        self.task = config.task_spec()
        self.shape = policy_shape_for(self.task, config.policy_hidden)
        self.archive = make_archive(config, self.shape.n_params)
        self.learner, self.buffer = make_actor_critic(config, self.shape)
        self._learning = learning_columns()
        # learning threads: the PG offspring's shares and (pipelined) the
        # critic's training for the next generation, started when first needed
        self._pg_threads: ThreadPoolExecutor | None = None
        self._critic_thread: ThreadPoolExecutor | None = None
        self._ahead: Future | None = None  # pipelined: that training, in flight
        self._trained_for = 0  # pipelined: the generation the critic is trained for
        self._learning_ahead = learning_columns()  # and its training's diagnostics
        self._ask_timings = {}
        self.evaluator = Evaluator(
            self.task,
            self.shape,
            config.n_workers(),
            executor,
            config.episode_timeout_s,
        )
        self.generation = -1
        self.evaluations = 0
        self.env_steps = 0
        self.rows: list[dict] = []
        self.last: Evaluations | None = None
        self._snapshot_due = sorted(
            {math.ceil(f * config.evaluations) for f in config.snapshots}
        )
        self._start = time.perf_counter()
        self._cpu_start = process_cpu_s()
        self._metrics = None
        if self.folder is not None:
            self._manifest = manifest(config.to_dict(), config.n_workers())
            write_json(self.folder / "config.json", config.to_dict())
            write_json(self.folder / "manifest.json", self._manifest)
            self._metrics = MetricsWriter(self.folder / "metrics.csv")

    # ------------------------------------------------------------ ask / tell
    def ask(self) -> tuple[np.ndarray, np.ndarray]:
        """Genomes to evaluate next and the operator that made each one.

        With a critic, first trains it (and the greedy actors) on the replay
        buffer: the generation's offspring use the freshest critic.
        """
        config, g = self.config, self.generation + 1
        left = config.evaluations - self.evaluations
        t0 = time.perf_counter()
        if g == 0:
            n = min(config.initial_population, left)
            rng = seeding.generator(config.seed, "init")
            self._ask_timings = {"time_critic_s": 0.0, "time_variation_s": 0.0}
            return self.shape.init(n, rng), np.array(["random"] * n)
        n = min(config.generation_size(), left)
        n_greedy, n_ga, n_pg = offspring_split(config, n)
        self._learning = learning_columns()
        critic = greedy = None
        if self.learner is not None:
            critic, greedy = self._learn(g, last=n == left)
        t1 = time.perf_counter()
        parts, operators = [], []
        if n_greedy:
            parts.append(greedy[:n_greedy])
            operators += ["greedy"] * n_greedy
        select = seeding.generator(config.seed, "selection", g)
        mutate = seeding.generator(config.seed, "variation", g)
        if n_ga:
            parts.append(self._ga(n_ga, select, mutate))
            operators += ["ga"] * n_ga
        if n_pg:
            parts.append(self._pg(n_pg, select, g, critic))
            operators += ["pg"] * n_pg
        self._ask_timings = {
            "time_critic_s": t1 - t0,
            "time_variation_s": time.perf_counter() - t1,
        }
        return np.concatenate(parts), np.array(operators)

    def _train(self, g: int) -> dict:
        """Train the critic and greedy actors for generation ``g`` (Algorithm 4
        or 6) on the replay buffer as it is; its diagnostics."""
        rng = seeding.generator(self.config.seed, "torch", 3, g)
        return self.learner.train(self.buffer, self.config.rl.critic_steps, rng)

    def _learn(self, g: int, last: bool):
        """The critic and greedy genomes that generation ``g``'s offspring
        come from (``schedule``, see :class:`bdlab.config.RunConfig`).

        'sync': trained now, on every transition so far. 'pipelined': trained
        while generation g - 1 was varied and evaluated, on the buffer before
        its transitions (generation 1 trains now: nothing could overlap), and
        the training for g + 1 starts now on a thread, on the buffer as it
        stands, while g is varied (with a frozen copy of this critic) and
        evaluated; :meth:`tell` waits for it before adding g's transitions.
        """
        learner = self.learner
        if self.config.schedule == "sync":
            self._learning = self._train(g)
            return learner.critic, learner.greedy.genomes()
        if self._ahead is not None:
            raise RuntimeError(
                "ask() again before tell(): with schedule = 'pipelined' the next "
                "critic is training on; tell() the offspring of the last ask() first"
            )
        if self._trained_for != g:
            self._learning_ahead = self._train(g)
            self._trained_for = g
        self._learning = self._learning_ahead
        critic, greedy = learner.critic.frozen(), learner.greedy.genomes()
        if not last:  # the last generation's successor is never used
            if self._critic_thread is None:
                self._critic_thread = ThreadPoolExecutor(1, "bdlab-critic")
            self._ahead = self._critic_thread.submit(self._train, g + 1)
        return critic, greedy

    def _catch_up(self) -> float:
        """Wait for the pipelined training in flight (if any); seconds waited.
        Its errors (a non-finite loss) are raised here."""
        if self._ahead is None:
            return 0.0
        t0 = time.perf_counter()
        try:
            self._learning_ahead = self._ahead.result()
            self._trained_for = self.generation + 2  # tell's generation + 1
        finally:
            self._ahead = None
        return time.perf_counter() - t0

    def _settle(self) -> None:
        """After a failure: let a pipelined training in flight end (its error,
        if any, is not the one to report) before anything reads the state."""
        if self._ahead is not None:
            try:
                self._ahead.exception()
            finally:
                self._ahead = None

    def _ga(self, n: int, select, mutate) -> np.ndarray:
        """``n`` GA offspring of uniformly selected parents."""
        parents = self.archive.genomes[self.archive.sample(n, select)]
        v = self.config.variation
        if v.operator == "iso_line_dd":
            others = self.archive.genomes[self.archive.sample(n, select)]
            sizes = self.shape.tensor_sizes if v.line_per_tensor else None
            return iso_line_dd(
                parents, others, mutate, v.sigma_iso, v.sigma_line, sizes
            )
        return gaussian(parents, mutate, v.sigma_gauss)

    def pg_goals(self, parents: np.ndarray) -> np.ndarray | None:
        """The descriptor each PG offspring's critic is conditioned on: its
        parent's (Algorithm 5), or for bd-pga-explore's first ``explore_share``
        the nearest empty cell's; None for a plain critic."""
        spec = self.config.spec
        if not spec.descriptor_aware:
            return None
        goals = self.archive.descriptors[parents].copy()
        if spec.explore:
            k = round(self.config.rl.explore_share * len(parents))
            goals[:k] = nearest_empty_cells(self.archive, goals[:k])
        return goals

    def _pg(self, n: int, select, g: int, critic) -> np.ndarray:
        """``n`` PG offspring (Algorithm 3, or 5 with a BD-aware critic) of
        ``critic``, in ``workers`` shares on as many threads."""
        rl, threads = self.config.rl, self.config.n_workers()
        if threads > 1 and self._pg_threads is None:
            self._pg_threads = ThreadPoolExecutor(threads, "bdlab-pg")
        parents = self.archive.sample(n, select)
        rng = seeding.generator(self.config.seed, "torch", 4, g)
        states = self.buffer.sample_states(rl.pg_steps * rl.pg_batch, rng)
        states = states.reshape(rl.pg_steps, rl.pg_batch, self.task.obs_dim)
        states = states.to(rl.device)
        return pg_variation(
            self.archive.genomes[parents],
            self.shape,
            critic,
            states,
            rl.pg_lr,
            self.pg_goals(parents),
            self._pg_threads,
            threads,
        )

    def tell(
        self,
        genomes: np.ndarray,
        operators: np.ndarray,
        results: Evaluations,
        timings: dict[str, float] | None = None,
    ) -> dict:
        """Add evaluated genomes to the archive; returns the generation's metrics row."""
        timings = {
            "time_evaluation_s": 0.0,
            "time_critic_s": 0.0,
            "time_variation_s": 0.0,
            **(timings or {}),
        }
        # pipelined: the next critic trained on the buffer before these transitions
        timings["time_critic_s"] += self._catch_up()
        check_finite(self.generation + 1, results)
        status = self.archive.add(genomes, results.descriptors, results.fitness)
        if self.buffer is not None and results.transitions is not None:
            self.buffer.add(results.transitions, results.descriptors)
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
            **self._learning,
        }
        self.rows.append(row)
        if self._metrics is not None:
            self._metrics.append(row)
        self._save_due_snapshots()
        every = self.config.checkpoint_every  # after generation 0, then every G
        due = every and (self.generation == 0 or (self.generation + 1) % every == 0)
        due = due and not self.finished
        if due and self.folder is not None:
            self.checkpoint()
        return row

    # ------------------------------------------------------------ steps
    def step(self) -> dict:
        """One generation (generation 0 is the random initial population)."""
        if self.finished:
            raise RuntimeError("the budget is spent; the run is finished")
        if self._failure is not None:
            raise RuntimeError(
                f"this run failed ({self._failure}); continue it with Driver.resume"
            )
        before = self.generation
        try:
            genomes, operators = self.ask()
            t1 = time.perf_counter()
            seeds = seeding.episode_seeds(
                self.config.seed, self.generation + 1, len(genomes)
            )
            results = self.evaluator(genomes, seeds, collect=self.buffer is not None)
            t2 = time.perf_counter()
            return self.tell(
                genomes,
                operators,
                results,
                {"time_evaluation_s": t2 - t1, **self._ask_timings},
            )
        except (NonFiniteError, EvaluationError, OSError) as err:
            self._settle()
            # consistent: the generation is complete (a file of its end could
            # not be written), or nothing has changed yet (no critic trained)
            consistent = self.generation > before or self.learner is None
            if isinstance(err, OSError):
                self._fail(f"cannot write to {self.folder}: {err}", consistent)
                raise
            message = str(err)
            if not message.startswith("generation"):
                message = f"generation {self.generation + 1}: {message}"
            inspect = isinstance(err, NonFiniteError)
            message += self._fail(message, consistent, inspect)
            raise type(err)(message) from None

    def _fail(self, message: str, consistent: bool, inspect: bool = False) -> str:
        """Record a failure in the run folder, as far as the disk allows, and
        release it; returns (and keeps in :attr:`failure_note`) what to add to
        the message: the state kept, and what to do next."""
        if self.folder is None:
            return ""
        self._failure = message
        notes = []
        if inspect:
            try:
                path = checkpoint.save_failure(self.folder, self.state_dict())
                notes.append(f"the state at the failure is in {path} (for inspection)")
            except OSError:
                pass
        resumable = None
        if consistent:
            try:
                self.checkpoint()
                resumable = self.generation
            except OSError:
                pass
        if resumable is None:
            resumable = checkpoint.latest_generation(self.folder)
        if resumable is None:
            notes.append(
                "no checkpoint could be written, so it cannot be resumed: start "
                f"it again with a new --out (or delete {self.folder})"
            )
        else:
            notes.append(
                f"it can be resumed from generation {resumable} once the cause is "
                f"fixed: bdlab run --resume {self.folder}"
            )
        self._manifest.update(
            status="failed", error=message, failed=now(), resumable_from=resumable
        )
        try:
            write_json(self.folder / "manifest.json", self._manifest)
        except OSError:
            notes.append("manifest.json could not be updated")
        self._release()
        self.failure_note = "; " + "; ".join(notes)
        return self.failure_note

    @property
    def finished(self) -> bool:
        return self.evaluations >= self.config.evaluations

    def run(self) -> Driver:
        """Generations until the budget is spent; then the final files.

        SIGINT or SIGTERM stops the run at the end of the current generation,
        after writing a checkpoint (a second SIGINT stops it at once), and
        raises :class:`RunInterrupted`.
        """
        bar = tqdm(
            total=self.config.evaluations,
            initial=self.evaluations,
            disable=not self.config.progress,
            unit="eval",
            desc=f"{self.config.algo} {self.config.task}",
        )
        stop: list[str] = []
        previous = {}

        def request_stop(signum, frame):
            if stop and signum == signal.SIGINT:
                raise KeyboardInterrupt
            stop.append(signal.Signals(signum).name)
            print(
                f"\nbdlab: {stop[-1]}: stopping after this generation "
                "(checkpoint first)",
                file=sys.stderr,
            )

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, request_stop)
        try:
            try:
                while not self.finished:
                    if stop:
                        self._interrupt(stop[0])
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
                self._close_workers()
                for sig, handler in previous.items():
                    signal.signal(sig, handler)
            try:
                self._finish()
            except OSError as err:
                self._fail(f"cannot write to {self.folder}: {err}", consistent=True)
                raise
        except KeyboardInterrupt:  # a second SIGINT: at once, the last checkpoint
            if self.folder is not None and self._failure is None:
                self._manifest.update(
                    status="interrupted", interrupted=now(), cpu_s=self._cpu_spent()
                )
                try:
                    write_json(self.folder / "manifest.json", self._manifest)
                except OSError:
                    pass
            raise
        finally:
            self._release()
        return self

    def _interrupt(self, name: str) -> None:
        where = ""
        if self.folder is not None:
            try:
                self.checkpoint()
            except OSError as err:
                self._fail(f"{name} received; the checkpoint cannot be written: {err}",
                           consistent=False)  # fmt: skip
                raise
            self._manifest.update(
                status="interrupted", interrupted=now(), cpu_s=self._cpu_spent()
            )
            write_json(self.folder / "manifest.json", self._manifest)
            where = f"; resume with: bdlab run --resume {self.folder}"
        raise RunInterrupted(
            f"{name} received: stopped after generation {self.generation} "
            f"({self.evaluations} evaluations), checkpoint written{where}"
        )

    def _release(self) -> None:
        """Give up the claim on the run folder (the run ended)."""
        if self._lock is not None:
            self._lock.release()

    def _close_workers(self) -> None:
        """Stop the evaluation workers and the learning threads."""
        evaluator = getattr(self, "evaluator", None)
        if evaluator is not None:
            evaluator.close()
        self._settle()
        for name in ("_pg_threads", "_critic_thread"):
            pool = getattr(self, name, None)
            if pool is not None:
                pool.shutdown()
                setattr(self, name, None)

    def close(self) -> None:
        """Stop the evaluation workers and learning threads and release the
        run folder (a driver stepped by hand; :meth:`run` does this itself)."""
        self._close_workers()
        self._release()

    # ------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """Everything needed to continue this run exactly (see :mod:`bdlab.checkpoint`)."""
        a = self.archive
        return {
            "schema": checkpoint.SCHEMA,
            "config": json.dumps(self.config.to_dict(), sort_keys=True),
            "generation": self.generation,
            "evaluations": self.evaluations,
            "env_steps": self.env_steps,
            "elapsed_s": time.perf_counter() - self._start,
            "rows": list(self.rows),
            "snapshot_due": list(self._snapshot_due),
            "archive": {
                "fitness": a.fitness,
                "descriptors": a.descriptors,
                "genomes": a.genomes,
                "filled": a.filled,
            },
            "buffer": {} if self.buffer is None else self.buffer.state_dict(),
            "learner": {} if self.learner is None else self.learner.state_dict(),
            "pipeline": {
                "trained_for": self._trained_for,
                "learning": dict(self._learning_ahead),
            },
        }

    def load_state_dict(self, state: dict) -> None:
        a, saved = self.archive, state["archive"]
        if saved["genomes"].shape != a.genomes.shape:
            raise checkpoint.CheckpointError(
                "the checkpoint's archive has another shape"
            )
        a.fitness[:] = saved["fitness"]
        a.descriptors[:] = saved["descriptors"]
        a.genomes[:] = saved["genomes"]
        a.filled[:] = saved["filled"]
        self.generation = int(state["generation"])
        self.evaluations = int(state["evaluations"])
        self.env_steps = int(state["env_steps"])
        self.rows = list(state["rows"])
        self._snapshot_due = list(state["snapshot_due"])
        self._start = time.perf_counter() - float(state["elapsed_s"])
        if self.buffer is not None:
            self.buffer.load_state_dict(state["buffer"])
        if self.learner is not None:
            self.learner.load_state_dict(state["learner"])
        pipeline = state.get("pipeline", {})  # absent before the pipelined schedule
        self._trained_for = int(pipeline.get("trained_for", 0))
        self._learning_ahead = dict(pipeline.get("learning", learning_columns()))

    def checkpoint(self) -> Path:
        """Write the run's checkpoint now (atomically; the previous one is kept
        until this one is complete)."""
        if self.folder is None:
            raise RuntimeError("this driver has no run folder to checkpoint into")
        return checkpoint.save(self.folder, self.state_dict())

    @classmethod
    def resume(
        cls,
        folder: str | Path,
        executor: Executor | None = None,
        workers: int | None = None,
        progress: bool | None = None,
        strict_version: bool = False,
    ) -> Driver:
        """Continue the run in ``folder`` from its newest checkpoint.

        ``workers`` and ``progress`` may differ from the original run (they never
        change results); everything else comes from the folder's config.json.
        The folder is claimed first (a run still going is refused). A commit,
        dirty tree or lock file other than the run's is a warning, or with
        ``strict_version`` a refusal; another CPU model or torch CPU capability
        is a warning (results may differ in the last digits). Each resume is
        recorded in manifest.json's ``resumed`` with the code and machine.
        """
        folder = Path(folder)
        if not (folder / "config.json").is_file():
            raise RunFolderError(
                f"{str(folder)!r} holds no run to resume (no config.json there)"
            )
        lock = RunLock(folder).acquire(
            "that run is still going: stop it (SIGINT or SIGTERM) or let it end "
            "before resuming"
        )
        try:
            for place in (folder, folder / "checkpoint"):
                remove_debris(place)  # of writes a kill cut short
            return cls._resume(folder, lock, executor, workers, progress,
                               strict_version)  # fmt: skip
        except BaseException:
            lock.release()
            raise

    @classmethod
    def _resume(cls, folder, lock, executor, workers, progress, strict_version):
        hint = "; it cannot be resumed: start the run again with a new --out"
        run_manifest = read_json_object(
            folder / "manifest.json", "the run's manifest", hint
        )
        status = run_manifest.get("status")
        if status == "finished":
            raise RunFolderError(f"the run in {str(folder)!r} is already finished")
        raw = read_json_object(folder / "config.json", "the run's config", hint)
        try:
            config = RunConfig.from_dict(raw)
        except (ConfigError, TypeError, ValueError) as err:
            raise RunFolderError(
                f"{folder / 'config.json'} is not a bdlab config: {err}{hint}"
            ) from None
        changes = {"workers": workers, "progress": progress}
        config = dataclasses.replace(
            config, **{k: v for k, v in changes.items() if v is not None}
        )
        here = manifest(config.to_dict(), config.n_workers())
        code, machine_ = differences(run_manifest, here, str(folder))
        if code and strict_version:
            raise RunFolderError(
                f"--strict-version: {'; '.join(code)}; resume it with the run's "
                "code, or without --strict-version"
            )
        state = checkpoint.load(folder, config.to_dict())
        for line in [lock.stale_message(), *code, *machine_]:  # no refusal now
            _warn(line)
        driver = cls(config, None, executor)
        try:
            driver.load_state_dict(state)
            driver.folder, driver._lock = folder, lock
            write_metrics(folder / "metrics.csv", driver.rows)
            driver._metrics = MetricsWriter(folder / "metrics.csv")
            record = {
                "at": now(),
                "generation": driver.generation,
                "workers": config.n_workers(),
                "previous_status": status,
                **{
                    key: here.get(key)
                    for key in ("git_sha", "git_dirty", "lock_sha256")
                },
                **machine(config.to_dict()),
            }
            for key in ("error", "failed", "resumable_from"):  # of the last failure
                if key in run_manifest:
                    record[f"previous_{key}"] = run_manifest.pop(key)
            if not isinstance(run_manifest.get("resumed"), list):
                run_manifest["resumed"] = []
            run_manifest["resumed"].append(record)
            run_manifest["status"] = "running"
            # CPU seconds of the sessions before (those that stopped cleanly)
            run_manifest["cpu_s_before_resume"] = run_manifest.get("cpu_s", 0.0)
            driver._manifest = run_manifest
            write_json(folder / "manifest.json", run_manifest)
        except BaseException:
            driver._close_workers()
            raise
        return driver

    # ------------------------------------------------------------ files
    def _save_due_snapshots(self) -> None:
        while self._snapshot_due and self.evaluations >= self._snapshot_due[0]:
            if self.folder is not None:  # saved, then done: a failed save is due still
                self.archive.save(self.folder / f"archive_{self.evaluations}.npz")
            self._snapshot_due.pop(0)

    def _cpu_spent(self) -> float:
        """CPU seconds of this run (main process and ended workers): those of
        earlier sessions that stopped cleanly, plus this one's so far."""
        before = float(self._manifest.get("cpu_s_before_resume", 0.0) or 0.0)
        return round(before + process_cpu_s() - self._cpu_start, 1)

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
        if self.config.keep_checkpoint:
            self.checkpoint()
        else:
            shutil.rmtree(self.folder / "checkpoint", ignore_errors=True)
        self._manifest.update(
            status="finished",
            finished=now(),
            duration_s=round(time.perf_counter() - self._start, 3),
            peak_memory_mb=peak_memory_mb(self.evaluator.worker_peak_mb),
            cpu_s=self._cpu_spent(),
        )
        write_json(self.folder / "manifest.json", self._manifest)


def run(
    config: RunConfig, out: str | Path | None = None, executor: Executor | None = None
) -> Driver:
    """Run ``config`` to the end, writing the run folder ``out``."""
    return Driver(config, out, executor).run()
