"""Time per generation, split into evaluation, critic training and PG variation.

For ``pga-me`` and ``bd-pga`` on ``walker`` and ``ant-omni``: the initial
population, then ``--generations`` generations of the given batch size
(PGA-ME's split: 1 greedy + 49 GA + 50 PG of 100), with the budget's critic and
PG steps and ``--workers`` evaluation workers. Prints the median of each
column of ``metrics.csv`` over those generations, the env steps per
generation, and the cost model's inputs (see the README's cost model).

    .venv/bin/python benchmarks/bench_generation.py                 # ~4 minutes
    .venv/bin/python benchmarks/bench_generation.py --generations 2 # a rough look

Early generations are cheaper to evaluate than late ones for ant-omni (random
ants fall within 20 steps; trained ones walk the whole 1 000), so the env
steps per generation are printed with the times; the cost model scales
evaluation time by env steps, not by episodes.
"""

from __future__ import annotations

import argparse
import os
import statistics

from bdlab.algorithms import Algorithm
from bdlab.config import make_config

COLUMNS = ("time_evaluation_s", "time_critic_s", "time_variation_s")


def generation_times(task: str, algo: str, args) -> dict:
    config = make_config(
        "demo",
        task=task,
        algo=algo,
        seed=0,
        batch_size=args.batch,
        initial_population=args.batch,
        evaluations=args.batch * (args.generations + 1),
        workers=args.workers,
        progress=False,
    )
    algorithm = Algorithm(config)
    try:
        algorithm.step()  # generation 0: random genomes, no learning
        rows, steps = [], []
        for _ in range(args.generations):
            before = algorithm.env_steps
            rows.append(algorithm.step())
            steps.append(algorithm.env_steps - before)
    finally:
        algorithm.close()
    out = {c: statistics.median(r[c] for r in rows) for c in COLUMNS}
    out["env_steps"] = statistics.median(steps)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--generations", type=int, default=3)
    parser.add_argument("--batch", type=int, default=100)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    print(
        f"cores: {os.cpu_count()}, workers: {args.workers}, batch {args.batch}, "
        f"median of {args.generations} generations\n"
    )
    print(
        f"{'task':<9} {'algo':<7} {'evaluation s':>12} {'critic s':>9} "
        f"{'PG+GA s':>8} {'total s':>8} {'env steps':>10} {'steps/s (eval)':>15}"
    )
    for task in ("walker", "ant-omni"):
        for algo in ("pga-me", "bd-pga"):
            t = generation_times(task, algo, args)
            total = sum(t[c] for c in COLUMNS)
            print(
                f"{task:<9} {algo:<7} {t['time_evaluation_s']:>12.2f} "
                f"{t['time_critic_s']:>9.2f} {t['time_variation_s']:>8.2f} "
                f"{total:>8.2f} {t['env_steps']:>10,.0f} "
                f"{t['env_steps'] / t['time_evaluation_s']:>15,.0f}"
            )


if __name__ == "__main__":
    main()
