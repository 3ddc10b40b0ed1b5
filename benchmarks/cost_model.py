"""The cost model of a run, its inputs measured here, checked against a real run.

A run of E evaluations in batches of B takes G = E / B generations. Each
generation evaluates its batch on N worker processes and, for the algorithms
with a critic, trains the critic and makes the PG offspring in the main
process (one torch thread). So

    hours = ( G * t_learn  +  S / (r * N * eta) ) / 3600

with S the env steps of the whole run (at most E * 1000: an episode is at
most 1000 steps), r the env steps per second of one core running a policy,
eta the parallel efficiency of N workers, and t_learn the critic + PG
seconds per generation (0 for MAP-Elites). This script measures r, eta and
t_learn on ant-omni, prints the expected hours for 1e4, 1e5 and 1e6
evaluations, then runs a short real pga-me run and compares its wall time
with what the model predicts from those inputs and the run's own S.

    .venv/bin/python benchmarks/cost_model.py            # about 4 minutes
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from bdlab.algorithms import Driver
from bdlab.config import make_config
from bdlab.evaluation import Evaluator
from bdlab.policy import policy_shape_for
from bdlab.seeding import episode_seeds
from bdlab.tasks import get_task

TASK = "ant-omni"


def steps_per_second(workers: int, episodes: int) -> float:
    """Evaluation throughput on walking-length episodes (genomes that survive)."""
    task = get_task(TASK)
    shape = policy_shape_for(task)
    genomes = shape.init(episodes, np.random.default_rng(1)) * 5.0
    seeds = episode_seeds(0, 0, episodes)
    with Evaluator(task, shape, workers=workers) as evaluator:
        evaluator(genomes[:workers], seeds[:workers])  # start the workers
        t = time.perf_counter()
        results = evaluator(genomes, seeds)
        return results.env_steps / (time.perf_counter() - t)


def learning_seconds(algo: str, workers: int) -> float:
    """Median critic + variation seconds of 2 generations of batch 100."""
    config = make_config(
        "demo", task=TASK, algo=algo, evaluations=300, initial_population=100,
        workers=workers, progress=False,
    )  # fmt: skip
    driver = Driver(config)
    try:
        rows = [driver.step() for _ in range(3)][1:]
    finally:
        driver.evaluator.close()
    return statistics.median(r["time_critic_s"] + r["time_variation_s"] for r in rows)


def hours(evaluations, t_learn, steps, rate, workers, eta, batch=100) -> float:
    return ((evaluations / batch) * t_learn + steps / (rate * workers * eta)) / 3600


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--check-evaluations", type=int, default=600)
    args = parser.parse_args()
    n = args.workers

    r = steps_per_second(1, 8)
    eta = steps_per_second(n, 8 * n) / (r * n) if n > 1 else 1.0
    t_learn = {"me": 0.0}
    for algo in ("pga-me", "bd-pga"):
        t_learn[algo] = learning_seconds(algo, n)
    print(
        f"{TASK}, {os.cpu_count()} cores: r = {r:,.0f} env steps/s per core, "
        f"eta = {eta:.2f} with {n} workers, t_learn = "
        + ", ".join(f"{a} {t:.1f} s" for a, t in t_learn.items())
        + " per generation\n"
    )
    print("expected hours, every episode 1 000 steps (S = 1000 E), eta as measured")
    cores = (2, 16, 32)
    print(
        f"{'algo':<8} {'evaluations':>11} " + " ".join(f"{c:>7} cores" for c in cores)
    )
    for algo, t in t_learn.items():
        for e in (10**4, 10**5, 10**6):
            row = [hours(e, t, 1000 * e, r, c, eta) for c in cores]
            print(f"{algo:<8} {e:>11,} " + " ".join(f"{h:>13,.1f}" for h in row))

    config = make_config(
        "demo", task=TASK, algo="pga-me", seed=1, evaluations=args.check_evaluations,
        initial_population=200, workers=n, progress=False,
    )  # fmt: skip
    t = time.perf_counter()
    driver = Driver(config).run()
    measured = time.perf_counter() - t
    generations = driver.generation  # generation 0 has no learning
    predicted = (
        hours(generations * 100, t_learn["pga-me"], driver.env_steps, r, n, eta) * 3600
    )
    print(
        f"\ncheck: a real pga-me run of {driver.evaluations} evaluations "
        f"({driver.env_steps:,} env steps, {generations} learning generations): "
        f"measured {measured:.0f} s, model {predicted:.0f} s "
        f"(ratio {measured / predicted:.2f}; set-up such as the CVT is not modelled)"
    )


if __name__ == "__main__":
    main()
