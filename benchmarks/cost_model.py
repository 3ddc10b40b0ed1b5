"""The cost model of a run, its inputs measured here, checked against real runs.

A run of E evaluations in batches of B takes G = E / B generations. Each
generation evaluates its batch on N worker processes (E_g = S_g / (r * eta)
core-seconds, with S_g its env steps, r the env steps per second of one core
running a policy and eta the parallel efficiency of N workers) and, for the
algorithms with a critic, trains the critic (t_c seconds on one core) and
makes the PG offspring (t_v seconds, split over N threads). Per generation:

    sync:       t_c + t_v + E_g / N
    pipelined:  max(t_c, (t_c + N * t_v + E_g) / N)

'sync' does the three one after another; 'pipelined' trains the critic on
its own thread while the generation is varied and evaluated, so a
generation costs its core-seconds spread over N cores, unless the critic
alone takes longer. (0 learning for MAP-Elites.) This script measures r, eta,
t_c and t_v on ant-omni, prints the expected hours for 1e4, 1e5 and 1e6
evaluations, then runs short real pga-me runs with each schedule and
compares their wall times with what the model predicts from those inputs and
the runs' own env steps.

    .venv/bin/python benchmarks/cost_model.py            # about 6 minutes
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import time

import numpy as np

from bdlab.algorithms import Algorithm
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


def learning_seconds(algo: str, workers: int) -> tuple[float, float]:
    """Median critic and variation seconds (t_c, t_v) of 2 sync generations
    of batch 100 on ``workers`` cores."""
    config = make_config(
        "demo", task=TASK, algo=algo, evaluations=400, initial_population=100,
        workers=workers, progress=False,
    )  # fmt: skip
    algorithm = Algorithm(config)
    try:
        rows = [algorithm.step() for _ in range(4)][1:]
    finally:
        algorithm.close()
    return tuple(
        statistics.median(r[key] for r in rows)
        for key in ("time_critic_s", "time_variation_s")
    )


def generation_seconds(schedule, t_c, t_v, steps, rate, workers, eta) -> float:
    """The model's wall seconds of one generation of ``steps`` env steps."""
    evaluation = steps / (rate * eta)  # core-seconds
    if schedule == "sync":
        return t_c + t_v + evaluation / workers
    return max(t_c, (t_c + workers * t_v + evaluation) / workers)


def hours(schedule, evaluations, learn, steps, rate, workers, eta, batch=100):
    """Expected hours of a run; ``learn`` = (t_c, t_v) measured on ``workers``
    cores, ``steps`` its env steps in all."""
    t_c, t_v = learn
    g = evaluations / batch
    return (
        g * generation_seconds(schedule, t_c, t_v, steps / g, rate, workers, eta) / 3600
    )


def cpu_model() -> str:
    """The CPU's model name, as ``lscpu`` gives it."""
    out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    return next((line.split(":", 1)[1].strip() for line in out.splitlines()
                 if line.startswith("Model name")), "unknown CPU")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--check-evaluations", type=int, default=600)
    args = parser.parse_args()
    n = args.workers
    print(f"{cpu_model()}, load average {os.getloadavg()[0]:.1f}")

    r = steps_per_second(1, 8)
    eta = steps_per_second(n, 8 * n) / (r * n) if n > 1 else 1.0
    learn = {"me": (0.0, 0.0)}
    for algo in ("pga-me", "bd-pga"):
        learn[algo] = learning_seconds(algo, n)
    print(
        f"{TASK}, {os.cpu_count()} cores: r = {r:,.0f} env steps/s per core, "
        f"eta = {eta:.2f} with {n} workers; per generation on {n} cores: "
        + ", ".join(
            f"{a} t_c {c:.1f} s, t_v {v:.1f} s" for a, (c, v) in learn.items() if c
        )
        + "\n"
    )
    # t_v scales as 1 / cores; t_c does not (one thread)
    print("expected hours, every episode 1 000 steps (S = 1000 E), eta as measured")
    cores = (2, 16, 32)
    print(
        f"{'algo':<8} {'schedule':<10} {'evaluations':>11} "
        + " ".join(f"{c:>7} cores" for c in cores)
    )
    for algo, (t_c, t_v) in learn.items():
        for schedule in ("sync", "pipelined") if t_c else ("sync",):
            for e in (10**4, 10**5, 10**6):
                row = [
                    hours(schedule, e, (t_c, t_v * n / c), 1000 * e, r, c, eta)
                    for c in cores
                ]
                print(
                    f"{algo:<8} {schedule:<10} {e:>11,} "
                    + " ".join(f"{h:>13,.1f}" for h in row)
                )
    print(
        f"\na 1e5 ant-omni run on {n} cores (every episode 1 000 steps): "
        + ", ".join(
            f"{algo} {schedule} {hours(schedule, 10**5, learn[algo], 10**8, r, n, eta):.1f} h"
            for algo in ("pga-me", "bd-pga")
            for schedule in ("sync", "pipelined")
        )
    )

    for schedule in ("sync", "pipelined"):
        config = make_config(
            "demo", task=TASK, algo="pga-me", seed=1, schedule=schedule,
            evaluations=args.check_evaluations, initial_population=200,
            workers=n, progress=False,
        )  # fmt: skip
        algorithm = Algorithm(config)
        t = time.perf_counter()
        algorithm.step()  # generation 0: random genomes, no learning
        zero = time.perf_counter() - t
        zero_steps = algorithm.env_steps
        while not algorithm.finished:
            algorithm.step()
        algorithm.close()
        measured = time.perf_counter() - t - zero
        g = algorithm.generation
        steps = algorithm.env_steps - zero_steps
        predicted = g * generation_seconds(
            schedule, *learn["pga-me"], steps / g, r, n, eta
        )
        print(
            f"\ncheck, {schedule}: a real pga-me run, {g} learning generations of "
            f"batch 100 ({steps:,} env steps) after generation 0: measured "
            f"{measured:.0f} s, model {predicted:.0f} s (ratio {measured / predicted:.2f})"
        )


if __name__ == "__main__":
    main()
