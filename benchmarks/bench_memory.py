"""Memory: the replay buffer at capacity, and the peak of a `small` run at its heaviest.

1. A ``ReplayBuffer`` of 1e6 ant-omni transitions: its bytes, and the resident
   memory it adds once every slot has been written.
2. A ``small``-budget ant-omni run of ``bd-pga`` (1 024 cells, 1e6-transition
   buffer, PGA-ME's networks) put in the state it reaches late in a real run,
   full buffer and full archive, then two generations (critic training, PG
   variation, evaluation on ``--workers`` workers and a checkpoint). Prints
   the peak resident memory of the main process and of the largest worker.

A whole ``small`` run writes the same two figures into its manifest.json
(``peak_memory_mb``); this script gets there in a minute instead of an hour.

    .venv/bin/python benchmarks/bench_memory.py
"""

from __future__ import annotations

import argparse
import os
import tempfile

import numpy as np

from bdlab.config import make_config
from bdlab.evaluation import Transitions
from bdlab.manifest import peak_memory_mb
from bdlab.replay import ReplayBuffer
from bdlab.runner import Runner


def rss_mb(pid: int | str = "self") -> float:
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def fake_transitions(n: int, task, rng) -> Transitions:
    return Transitions(
        obs=rng.standard_normal((n, task.obs_dim), np.float32),
        action=rng.uniform(-1, 1, (n, task.action_dim)).astype(np.float32),
        reward=rng.standard_normal(n, np.float32),
        next_obs=rng.standard_normal((n, task.obs_dim), np.float32),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        episode=np.zeros(n, np.int64),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    rng = np.random.default_rng(0)

    config = make_config(
        "small", task="ant-omni", algo="bd-pga", workers=args.workers, progress=False
    )
    task = config.task_spec()
    before = rss_mb()
    buffer = ReplayBuffer(10**6, task.obs_dim, task.action_dim, task.descriptor_dim)
    empty = rss_mb() - before
    for _ in range(10):
        buffer.add(fake_transitions(10**5, task, rng), rng.uniform(0, 1, (1, 2)))
    print(
        f"replay buffer, 1e6 ant-omni transitions: {buffer.nbytes / 1e6:.0f} MB of "
        f"arrays; resident {empty:.0f} MB empty, {rss_mb() - before:.0f} MB full"
    )
    del buffer

    with tempfile.TemporaryDirectory() as tmp:
        runner = Runner(config, out=os.path.join(tmp, "run"))
        algorithm = runner.algorithm
        try:
            runner.step()  # generation 0 (500 random genomes)
            # late-run state: every buffer slot and every archive cell used
            while len(algorithm.buffer) < algorithm.buffer.capacity:
                n = min(10**5, algorithm.buffer.capacity - len(algorithm.buffer))
                algorithm.buffer.add(
                    fake_transitions(n, task, rng), rng.uniform(0, 1, (1, 2))
                )
            archive = algorithm.archive
            parents = archive.genomes[archive.sample(archive.n_cells, rng)]
            archive.add(
                genomes=parents,
                descriptors=archive.centroids,
                fitness=np.full(archive.n_cells, 1e6),
            )
            for _ in range(2):
                runner.step()
            runner.checkpoint()
            workers = [rss_mb(pid) for pid in algorithm.evaluator.executor._processes]
        finally:
            runner.close()
        peak = peak_memory_mb(algorithm.evaluator.worker_peak_mb)
    print(
        f"small ant-omni bd-pga run, full buffer and archive "
        f"({algorithm.archive.filled_cells} cells): peak resident memory "
        f"{peak['main']:.0f} MB main process, {peak['largest_worker']:.0f} MB "
        f"largest worker ({args.workers} workers)"
    )
    print(
        "  resident memory of each worker process at the end: "
        + ", ".join(f"{w:.0f} MB" for w in workers)
        + " (spawned workers import what the main script imports: this script"
        " imports torch, `bdlab run`'s workers do not)"
    )


if __name__ == "__main__":
    main()
