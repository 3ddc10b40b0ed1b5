"""Env steps per second per core, next to the simulator's limit, and parallel throughput.

For each locomotion task: (a) raw ``stepSimulation`` calls per second on the
same robot in the same world, timed on the very states the envs step through
(the limit of any pybullet implementation),
(b) env steps per second of bdlab's ``fast`` simulator and of the ``reference``
one (pybullet_envs_gymnasium), on a fixed action sequence in one process
(reward, descriptor bookkeeping and resets included), and their ratios to (a);
(c) the fast env with a policy computing each action (what an evaluation runs).
For ``point-omni``: policy-steps per second of the vectorised simulation and
the time of one generation of 100 policies. Then evaluation throughput of a
batch with 1 vs N worker processes (N = the cores) and the parallel efficiency.

    .venv/bin/python benchmarks/bench_tasks.py            # full (a few minutes)
    .venv/bin/python benchmarks/bench_tasks.py --quick    # a rough look

Figures are medians of ``--repeats`` runs, measured side by side in one run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from bdlab.evaluation import Evaluator
from bdlab.policy import policy_shape_for
from bdlab.seeding import episode_seeds
from bdlab.tasks import get_task, make_env

LOCOMOTION = ("walker", "ant-omni", "ant")


def fixed_genome(task):
    shape = policy_shape_for(task)
    return shape, shape.init(1, np.random.default_rng(0))[0] * 0.5


def env_step_rates(name: str, steps: int, simulator: str, policy: bool):
    """(env steps/s, stepSimulation calls/s within those same steps).

    Both simulators make exactly one ``stepSimulation`` call per env step, on
    the same states (their episodes are bit-identical), so the second figure is
    the raw limit for exactly this work: the physics alone, without any Python
    around it.
    """
    task = get_task(name, simulator=simulator)
    shape, genome = fixed_genome(task)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, task.action_dim))
    actions = actions.astype(np.float32)
    env = make_env(task)
    env.reset(seed=0)
    physics = [0.0]
    if simulator == "fast":  # time the physics inside the env's own step
        step_simulation = env._step_simulation

        def timed():
            t = time.perf_counter()
            step_simulation()
            physics[0] += time.perf_counter() - t

        env._step_simulation = timed
    done, seed = True, 0
    t = time.perf_counter()
    for n in range(steps):
        if done:
            obs, _ = env.reset(seed=seed)
            seed += 1
        action = shape.act(genome, obs) if policy else actions[n]
        obs, _, term, trunc, _ = env.step(action)
        done = term or trunc
    elapsed = time.perf_counter() - t
    return steps / elapsed, (steps / physics[0] if physics[0] else float("nan"))


def resting_raw_rate(name: str, steps: int) -> float:
    """stepSimulation calls/s from a reset with no torques: the robot falls and
    rests on the floor (a costlier state than most, hence a looser baseline)."""
    env = make_env(name)
    env.reset(seed=0)
    step_simulation = env._step_simulation
    t = time.perf_counter()
    for _ in range(steps):
        step_simulation()
    return steps / (time.perf_counter() - t)


def point_rates(repeats: int) -> tuple[float, float]:
    task = get_task("point-omni")
    shape = policy_shape_for(task)
    genomes = shape.init(100, np.random.default_rng(0))
    evaluator = Evaluator(task, shape)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        evaluator(genomes, np.zeros(100))
        times.append(time.perf_counter() - t)
    gen = statistics.median(times)
    return 100 * task.episode_length / gen, gen


def parallel_throughput(name: str, n: int, workers: int, scale: float) -> float:
    task = get_task(name)
    shape = policy_shape_for(task)
    genomes = shape.init(n, np.random.default_rng(1)) * scale
    seeds = episode_seeds(0, 0, n)
    with Evaluator(task, shape, workers=workers) as evaluator:
        evaluator(genomes[:workers], seeds[:workers])  # start the workers first
        t = time.perf_counter()
        results = evaluator(genomes, seeds)
        elapsed = time.perf_counter() - t
    return results.env_steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1, help="N of 1 vs N"
    )
    args = parser.parse_args()
    repeats = args.repeats or (1 if args.quick else 3)
    steps = 2_000 if args.quick else 10_000
    batch = 4 * args.workers if args.quick else 50 * args.workers  # PGA-ME: 100

    print(f"cores: {os.cpu_count()}, repeats: {repeats} (medians)\n")
    print(
        "env steps per second (uniform random actions; 'policy': the fast env + an MLP)"
    )
    print(
        f"{'task':<10} {'raw stepSim':>12} {'fast':>8} {'reference':>10} "
        f"{'fast/raw':>9} {'ref/raw':>8} {'fast/ref':>9} {'policy':>8} "
        f"{'raw resting':>12} {'fast/rest':>9}"
    )
    for name in LOCOMOTION:
        rates = [
            (
                *env_step_rates(name, steps, "fast", False),
                env_step_rates(name, steps, "reference", False)[0],
                env_step_rates(name, steps, "fast", True)[0],
                resting_raw_rate(name, steps),
            )
            for _ in range(repeats)
        ]  # interleaved, so that machine noise hits all of them alike
        fast, raw, ref, policy, resting = (
            statistics.median(r[i] for r in rates) for i in range(5)
        )
        print(
            f"{name:<10} {raw:>12,.0f} {fast:>8,.0f} {ref:>10,.0f} {fast / raw:>9.2f} "
            f"{ref / raw:>8.2f} {fast / ref:>9.2f} {policy:>8,.0f} "
            f"{resting:>12,.0f} {fast / resting:>9.2f}"
        )
    rate, gen = point_rates(max(repeats, 5))
    print(
        f"{'point-omni':<10} {'(numpy, vectorised)':>21} {rate:>18,.0f}   "
        f"100 policies x 100 steps: {gen * 1000:.1f} ms"
    )

    workers = args.workers
    print(
        f"\nevaluation of {batch} episodes, 1 vs {workers} worker processes, env "
        "steps/s; 'walking': policies of 5 x the initial weights (most walk the "
        "full 1000 steps, like a trained population), 'falling': 0.5 x (random "
        "policies that fall within about 20-50 steps, like generation 0)"
    )
    print(
        f"{'task':<10} {'episodes':<9} {'1 worker':>10} {f'{workers} workers':>10} "
        f"{'speed-up':>9} {'efficiency':>11} (range over repeats)"
    )
    for name in ("walker", "ant-omni"):
        for label, scale in (("walking", 5.0), ("falling", 0.5)):
            pairs = [
                (
                    parallel_throughput(name, batch, 1, scale),
                    parallel_throughput(name, batch, workers, scale),
                )
                for _ in range(repeats)
            ]
            one, many = (statistics.median(p[i] for p in pairs) for i in range(2))
            each = sorted(b / a / workers for a, b in pairs)  # efficiency per repeat
            print(
                f"{name:<10} {label:<9} {one:>10,.0f} {many:>10,.0f} "
                f"{many / one:>9.2f} {many / one / workers:>11.2f} "
                f"({each[0]:.2f}-{each[-1]:.2f})"
            )


if __name__ == "__main__":
    main()
