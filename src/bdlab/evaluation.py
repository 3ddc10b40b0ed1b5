"""Evaluate a batch of genomes: fitness, descriptors and every transition.

Locomotion episodes run in worker processes (envs are created inside the
workers, one BLAS/torch thread each); one message goes out per episode (task,
genome, seed) and one comes back (compact arrays). ``point-omni`` simulates the
whole batch at once in-process. Each episode's randomness is its reset seed from
the run's seed tree (:mod:`bdlab.seeding`), so results do not depend on how many
workers there are or which one ran an episode.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, Executor, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

import numpy as np

from bdlab.manifest import peak_rss_mb
from bdlab.policy import PolicyShape
from bdlab.tasks import Task, make_env
from bdlab.tasks import point as point_task

THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
)


@dataclass
class Transitions:
    """Transitions of a batch of episodes, concatenated episode by episode.

    ``episode[i]`` is the index (in the evaluated batch) of the episode that
    transition ``i`` came from; ``terminated`` marks a real end (the robot fell),
    ``truncated`` the time limit, which is *not* terminal for bootstrapping.
    """

    obs: np.ndarray  # (N, obs_dim) float32
    action: np.ndarray  # (N, action_dim) float32
    reward: np.ndarray  # (N,) float32
    next_obs: np.ndarray  # (N, obs_dim) float32
    terminated: np.ndarray  # (N,) bool
    truncated: np.ndarray  # (N,) bool
    episode: np.ndarray  # (N,) int64

    def __len__(self) -> int:
        return len(self.reward)


@dataclass
class Evaluations:
    """Results of evaluating ``n`` genomes."""

    fitness: np.ndarray  # (n,) float64
    descriptors: np.ndarray  # (n, descriptor_dim), normalised to [0, 1]
    steps: np.ndarray  # (n,) env steps each episode ran
    transitions: Transitions | None
    wall_s: float = 0.0  # seconds the batch took (set by Evaluator)

    @property
    def env_steps(self) -> int:
        return int(self.steps.sum())


# ---------------------------------------------------------------- one episode

_WORKER_ENVS: dict = {}


def _env_for(task: Task):
    env = _WORKER_ENVS.get(task)
    if env is None:
        env = _WORKER_ENVS[task] = make_env(task)
    return env


def run_episode(
    task: Task, shape: PolicyShape, genome: np.ndarray, seed: int, collect: bool = True
) -> tuple:
    """One episode of ``genome`` on ``task`` from reset seed ``seed``.

    Returns ``(fitness, descriptor, steps, arrays)`` where ``arrays`` holds
    obs, action, reward, next_obs, terminated, truncated (or is None).
    Runs wherever it is called: in the main process or in a worker.
    """
    env = _env_for(task)
    obs, _ = env.reset(seed=int(seed))
    T = task.episode_length
    store = {
        "obs": np.empty((T, task.obs_dim), np.float32),
        "action": np.empty((T, task.action_dim), np.float32),
        "reward": np.empty(T, np.float32),
        "next_obs": np.empty((T, task.obs_dim), np.float32),
    }
    terminated = truncated = False
    t = 0
    while not (terminated or truncated):
        action = shape.act(genome, obs).astype(np.float32)
        next_obs, reward, terminated, truncated, info = env.step(action)
        if collect:
            store["obs"][t] = obs
            store["action"][t] = action
            store["reward"][t] = reward
            store["next_obs"][t] = next_obs
        obs = next_obs
        t += 1
    arrays = None
    if collect:
        arrays = {k: v[:t] for k, v in store.items()}
        arrays["terminated"] = np.zeros(t, bool)
        arrays["truncated"] = np.zeros(t, bool)
        arrays["terminated"][-1] = terminated
        arrays["truncated"][-1] = truncated
    return float(info["fitness"]), np.asarray(info["descriptor"]), t, arrays


def run_episodes(task: Task, shape: PolicyShape, calls: list) -> tuple[list, float]:
    """Several episodes ``[(genome, seed, collect), ...]`` in one worker call
    (one message each way for the lot): their results, and the CPU seconds
    the worker spent on them."""
    start = time.process_time()
    results = [run_episode(task, shape, g, s, c) for g, s, c in calls]
    return results, time.process_time() - start


def guided_chunks(n: int, workers: int) -> list[slice]:
    """Split ``n`` episodes into chunks that shrink towards the end.

    Each chunk takes ``remaining / (2 * workers)`` episodes (at least one), so
    the first ones are large (few messages while every worker is busy) and the
    last ones single episodes (the workers finish together, whatever the
    episode lengths). Results never depend on it.
    """
    chunks, start = [], 0
    while start < n:
        size = max(1, (n - start) // (2 * workers))
        chunks.append(slice(start, start + size))
        start += size
    return chunks


class EvaluationError(RuntimeError):
    """Evaluation failed even after replacing its workers."""


class _Hung(Exception):
    pass


def _worker_init(parent: int) -> None:
    """The first instruction of an evaluation worker: end with the run.

    A worker whose run was SIGKILLed would wait for work for ever (80 MB
    each, and the pool's resource tracker with them): the pipe it waits on
    stays open, since every worker holds its ends too. So the kernel kills the
    worker when its parent dies (Linux), and a thread checks every second
    (elsewhere). ``parent`` comes from the parent itself: a worker that starts
    after its run died already has another parent, and ends at once.

    Args:
        parent: the pid of the process that made the pool.
    """
    _kill_me_with_my_parent()
    if os.getppid() != parent:  # it died before the line above
        os._exit(0)
    threading.Thread(target=_end_with_parent, args=(parent,), daemon=True).start()
    # Ctrl-C reaches the whole process group: the main process decides.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Workers run numpy policies only: they never import torch (about 190 MB
    # and a second of start-up each); one BLAS thread, as set before spawning.
    for name in THREAD_VARIABLES:
        os.environ[name] = "1"


def _kill_me_with_my_parent() -> bool:
    """Ask Linux for SIGKILL when this process's parent ends
    (``prctl(PR_SET_PDEATHSIG)``); False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    PR_SET_PDEATHSIG = 1
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _end_with_parent(parent: int, every_s: float = 1.0) -> None:
    while os.getppid() == parent:
        time.sleep(every_s)
    os._exit(0)


def make_pool(workers: int) -> Executor:
    """A local process pool of ``workers`` evaluation workers (spawned, 1 thread each).

    The workers end with this process, even one killed while they start
    (:func:`_worker_init`). On Linux they end with the *thread* that started
    them: submit to the pool from a thread that outlives it (the main thread,
    as bdlab does), or a worker dies with its thread and the evaluator
    replaces the pool (the same results, a retry's cost).

    Args:
        workers: the number of worker processes.

    Returns:
        A ``ProcessPoolExecutor``.
    """
    # Spawned children read these at interpreter start, before numpy loads BLAS.
    for name in THREAD_VARIABLES:
        os.environ[name] = "1"
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_worker_init,
        initargs=(os.getpid(),),
    )


# ---------------------------------------------------------------- a batch


class Evaluator:
    """Evaluates batches of genomes on one task.

    ``workers``: number of worker processes; 1 runs episodes in this process.
    ``executor``: any ``concurrent.futures.Executor`` to use instead of a local
    pool (it must be able to pickle module-level functions).
    Vectorised tasks ignore both and simulate the batch in-process.

    Faults of the local pool: a worker that dies (the pool breaks) or finishes
    no episode for ``episode_timeout_s`` (hung) is killed with its pool, a new
    pool replaces it and the batch is re-run, up to ``max_attempts`` times.
    Each episode's result depends only on its genome and seed, so a re-run
    gives what the first run would have given.
    """

    def __init__(
        self,
        task: Task,
        shape: PolicyShape,
        workers: int = 1,
        executor: Executor | None = None,
        episode_timeout_s: float = 600.0,
        max_attempts: int = 3,
    ):
        self.task = task
        self.shape = shape
        self.workers = workers
        self.episode_timeout_s = episode_timeout_s
        self.max_attempts = max_attempts
        self.replacements = 0  # pools replaced after a fault
        self.worker_cpu_s = 0.0  # CPU seconds of episodes run in other processes
        self.worker_peak_mb = None  # largest worker's peak memory, once closed
        self._own_pool = False
        self.executor = executor
        if executor is None and workers > 1 and not task.vectorised:
            self.executor = make_pool(workers)
            self._own_pool = True

    def __call__(
        self, genomes: np.ndarray, seeds: np.ndarray, collect: bool = True
    ) -> Evaluations:
        genomes = np.asarray(genomes, dtype=np.float32)
        if len(seeds) != len(genomes):
            raise ValueError(f"{len(genomes)} genomes but {len(seeds)} seeds")
        t0 = time.perf_counter()
        if self.task.vectorised:
            evaluations = self._simulate(genomes, collect)
        else:
            evaluations = self._run(genomes, seeds, collect)
        evaluations.wall_s = time.perf_counter() - t0
        return evaluations

    def _run(
        self, genomes: np.ndarray, seeds: np.ndarray, collect: bool
    ) -> Evaluations:
        n = len(genomes)
        if self._own_pool:
            calls = list(zip(genomes, seeds, [collect] * n, strict=True))
            results = self._run_on_pool(calls)
        elif self.executor is None:  # in this process: its own CPU counts it
            results = [
                run_episode(self.task, self.shape, g, s, collect)
                for g, s in zip(genomes, seeds, strict=True)
            ]
        else:  # finite argument lists: Dask's map wants lengths
            calls = [[(g, s, collect)] for g, s in zip(genomes, seeds, strict=True)]
            results = self._from_workers(self.executor.map(
                run_episodes, [self.task] * n, [self.shape] * n, calls
            ))  # fmt: skip
        return _gather(results, self.task.descriptor_dim, collect)

    def _from_workers(self, chunks) -> list:
        """The episodes of :func:`run_episodes` chunks, in order; their CPU
        seconds are added to :attr:`worker_cpu_s`."""
        chunks = list(chunks)
        self.worker_cpu_s += sum(cpu for _, cpu in chunks)
        return [r for chunk, _ in chunks for r in chunk]

    def _run_on_pool(self, calls: list) -> list:
        chunks = [calls[c] for c in guided_chunks(len(calls), self.workers)]
        for attempt in range(1, self.max_attempts + 1):
            try:
                futures = [
                    self.executor.submit(run_episodes, self.task, self.shape, chunk)
                    for chunk in chunks
                ]
                pending = set(futures)
                while pending:
                    done, pending = wait(
                        pending, self.episode_timeout_s, return_when=FIRST_COMPLETED
                    )
                    if not done:
                        raise _Hung
                return self._from_workers(f.result() for f in futures)
            except (BrokenProcessPool, _Hung) as err:
                what = (
                    f"finished no chunk of episodes for {self.episode_timeout_s:g} s (hung)"
                    if isinstance(err, _Hung)
                    else "died"
                )
                print(
                    f"bdlab: an evaluation worker {what}; replacing the pool and "
                    f"re-running the batch (attempt {attempt}/{self.max_attempts})",
                    file=sys.stderr,
                )
                self._replace_pool()
        raise EvaluationError(
            f"evaluation failed {self.max_attempts} times in a row (workers died or "
            f"hung); the last good checkpoint is kept"
        )

    def _note_worker_peaks(self) -> None:
        for pid in list(getattr(self.executor, "_processes", {})):
            peak = peak_rss_mb(pid)
            if peak is not None:
                self.worker_peak_mb = max(peak, self.worker_peak_mb or 0.0)

    def _replace_pool(self) -> None:
        self._note_worker_peaks()
        for process in list(getattr(self.executor, "_processes", {}).values()):
            if process.is_alive():
                process.kill()
        self.executor.shutdown(wait=False, cancel_futures=True)
        self.executor = make_pool(self.workers)
        self.replacements += 1

    def _simulate(self, genomes: np.ndarray, collect: bool) -> Evaluations:
        out = point_task.simulate(
            lambda obs: self.shape.act_batch(genomes, obs),
            len(genomes),
            self.task,
            collect,
        )
        n, T = len(genomes), self.task.episode_length
        transitions = None
        if collect:
            truncated = np.zeros((n, T), bool)
            truncated[:, -1] = True
            transitions = Transitions(
                obs=out["obs"],
                action=out["action"],
                reward=out["reward"],
                next_obs=out["next_obs"],
                terminated=np.zeros(n * T, bool),
                truncated=truncated.reshape(-1),
                episode=np.repeat(np.arange(n), T),
            )
        return Evaluations(
            out["fitness"], out["descriptors"], np.full(n, T), transitions
        )

    def close(self) -> None:
        """Shut the local pool down; a worker that does not exit in 10 s is killed."""
        if self._own_pool and self.executor is not None:
            self._note_worker_peaks()
            processes = list(getattr(self.executor, "_processes", {}).values())
            self.executor.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                process.join(timeout=10)
                if process.is_alive():
                    process.kill()
                    process.join()
            self.executor = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _gather(results: list, descriptor_dim: int, collect: bool) -> Evaluations:
    fitness = np.array([r[0] for r in results], dtype=np.float64)
    descriptors = np.array([r[1] for r in results], dtype=np.float64).reshape(
        -1, descriptor_dim
    )
    steps = np.array([r[2] for r in results], dtype=np.int64)
    transitions = None
    if collect:
        parts = [r[3] for r in results]
        transitions = Transitions(
            **{k: np.concatenate([p[k] for p in parts]) for k in parts[0]},
            episode=np.repeat(np.arange(len(results)), steps),
        )
    return Evaluations(fitness, descriptors, steps, transitions)
