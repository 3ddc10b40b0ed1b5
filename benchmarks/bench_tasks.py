"""Env steps per second per core, next to the simulator's limit, and parallel throughput.

For each locomotion task: (a) raw ``stepSimulation`` calls per second on the
same robot in the same world, timed on the very states the envs step through
(the limit of any pybullet implementation),
(b) env steps per second of bdlab's ``fast`` simulator and of the ``reference``
one (pybullet_envs_gymnasium), on a fixed action sequence in one process
(reward, descriptor bookkeeping and resets included), and their ratios to (a);
(c) the fast env with a policy computing each action (what an evaluation runs),
(d) the ceiling of (b)'s fast / raw: a loop that makes only the fast env's
pybullet calls (torques, ``stepSimulation``, the state queries), on the states
of the same episodes, with no Python arithmetic at all.
For ``point-omni``: policy-steps per second of the vectorised simulation and
the time of one generation of 100 policies. Then evaluation throughput of a
batch with 1 vs N worker processes (N = the cores) and the parallel efficiency.

    .venv/bin/python benchmarks/bench_tasks.py            # full (a few minutes)
    .venv/bin/python benchmarks/bench_tasks.py --quick    # a rough look
    .venv/bin/python benchmarks/bench_tasks.py --task ant-omni --repeats 7
                                   # only (a)-(c) for the ant, about a minute

Figures are medians of ``--repeats`` runs, measured side by side in one run;
a batch's throughput is the median of up to 5 batches on the same warm pool.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from bdlab.evaluation import Evaluator, guided_chunks, run_episodes
from bdlab.policy import policy_shape_for
from bdlab.seeding import episode_seeds
from bdlab.tasks import get_task, make_env
from bdlab.tasks.bullet import ROBOTS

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


def episode_ends(env, actions) -> list[int]:
    """The steps (indices into ``actions``) at which the fast env's episodes
    end, from ``env.reset(seed=0)`` on, resetting with seeds 0, 1, ... as
    :func:`env_step_rates` does."""
    ends, done, seed = [], True, 0
    for n, action in enumerate(actions):
        if done:
            env.reset(seed=seed)
            seed += 1
        _, _, term, trunc, _ = env.step(action)
        done = term or trunc
        if done:
            ends.append(n)
    return ends


def calls_only_ratio(name: str, steps: int) -> float:
    """``stepSimulation``'s share of a loop that makes exactly the pybullet
    calls of the fast env's steps and nothing else: the torques (computed
    before the clock starts), ``stepSimulation``, the joint and link states,
    the base pose and velocity where the env reads them, the floor contacts;
    resets where the env's episodes ended (so on the same states as
    :func:`env_step_rates`). The ceiling of fast / raw for any code that
    needs these calls: each query asks pybullet for the body's whole state
    and builds Python tuples, whatever the env then does with them."""
    task = get_task(name)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, task.action_dim))
    actions = actions.astype(np.float32)
    env = make_env(task)
    ends = set(episode_ends(env, actions))
    forces = [env.torques(a.tolist()) for a in actions]
    queries = [env._joint_states, env._link_states]  # in the step's order
    queries += [env._base_pose] if env._base_part else []
    queries += [env._base_velocity] if not env._vel else []
    queries.append(env._floor_contacts)
    set_torques, step_simulation = env._set_torques, env._step_simulation
    clock, physics, seed = time.perf_counter, 0.0, 0
    env.reset(seed=seed)
    t = clock()
    for n in range(steps):
        set_torques(forces=forces[n])
        t0 = clock()
        step_simulation()
        physics += clock() - t0
        for query in queries:
            query()
        if n in ends:
            seed += 1
            env.reset(seed=seed)
    return physics / (clock() - t)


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


def population(name: str, n: int, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """``n`` genomes and their reset seeds. 'falling': random policies (0.5 x
    the initial weights), which fall within about 20-50 steps, as generation 0
    does. 'walking': a trained population's mix. For ant-omni, 5 x the
    initial weights (almost all walk the full 1 000 steps). For walker, random
    policies rarely walk (about 1 in 1 000 of 5 x the initial weights), so it
    is the offspring (Gaussian, sigma 0.01) of those that walked 1 000 steps
    among 6 000 screened: about 45 % walk the full 1 000 steps, the rest fall
    after 12-300, as in an archive of walkers."""
    task = get_task(name)
    shape = policy_shape_for(task)
    rng = np.random.default_rng(1)
    if kind == "falling" or name != "walker":
        scale = 0.5 if kind == "falling" else 5.0
        return shape.init(n, rng) * scale, episode_seeds(0, 0, n)
    candidates = shape.init(6_000, np.random.default_rng(7)) * 5.0
    with Evaluator(task, shape, workers=os.cpu_count() or 1) as evaluator:
        steps = evaluator(candidates, episode_seeds(0, 0, 6_000), collect=False).steps
    elites = candidates[steps == task.episode_length]
    parents = elites[rng.integers(0, len(elites), n)]
    noise = rng.normal(0.0, 0.01, parents.shape).astype(np.float32)
    return parents + noise, episode_seeds(1, 1, n)


def parallel_throughput(
    name, genomes, seeds, workers: int, batches: int = 5, enough_s: float = 2.0
) -> tuple[float, np.ndarray]:
    """Env steps per second of a batch on ``workers`` warm workers, and the
    episode lengths. The median of up to ``batches`` batches on the same pool,
    until ``enough_s`` seconds are timed: one falling batch lasts a quarter of
    a second, too short to time alone on a shared machine."""
    task = get_task(name)
    shape = policy_shape_for(task)
    with Evaluator(task, shape, workers=workers) as evaluator:
        for _ in range(2):  # every worker has made its env before the clock starts
            evaluator(genomes[: 4 * workers], seeds[: 4 * workers])
        times = []
        while len(times) < batches and sum(times) < enough_s:
            t = time.perf_counter()
            results = evaluator(genomes, seeds)
            times.append(time.perf_counter() - t)
    return results.env_steps / statistics.median(times), results.steps


def _timed_chunk(task, shape, calls):
    """run_episodes in a worker, with its wall and CPU seconds."""
    t, c = time.perf_counter(), time.process_time()
    out = run_episodes(task, shape, calls)
    return time.perf_counter() - t, time.process_time() - c, out


def batch_profile(name, genomes, seeds, workers: int, batches: int = 7) -> dict:
    """Where a batch's time goes on ``workers`` warm workers (medians over
    ``batches``): wall seconds, the seconds the workers spent inside episodes
    (their sum), the main process's CPU seconds, and the in-process time of
    the same batch (1 worker, no messages)."""
    task = get_task(name)
    shape = policy_shape_for(task)
    calls = list(zip(genomes, seeds, [True] * len(genomes), strict=True))
    alone = min(_timed_chunk(task, shape, calls)[0] for _ in range(2))
    rows = []
    with Evaluator(task, shape, workers=workers) as evaluator:
        for _ in range(2):
            evaluator(genomes[: 4 * workers], seeds[: 4 * workers])
        for _ in range(batches):
            chunks = [calls[c] for c in guided_chunks(len(calls), workers)]
            t, c = time.perf_counter(), time.process_time()
            futures = [
                evaluator.executor.submit(_timed_chunk, task, shape, chunk)
                for chunk in chunks
            ]
            busy = sum(f.result()[0] for f in futures)
            rows.append((time.perf_counter() - t, busy, time.process_time() - c))
    wall, busy, main_cpu = (statistics.median(r[i] for r in rows) for i in range(3))
    return {"alone": alone, "wall": wall, "busy": busy, "main_cpu": main_cpu,
            "chunks": len(chunks)}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    parser.add_argument(
        "--parallel-only", action="store_true", help="only the 1 vs N workers part"
    )
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument(
        "--task",
        action="append",
        choices=sorted(ROBOTS),
        help="only this locomotion task's env-steps row, no point-omni and no "
        "parallel part (repeatable)",
    )
    parser.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1, help="N of 1 vs N"
    )
    args = parser.parse_args()
    repeats = args.repeats or (1 if args.quick else 3)
    steps = 2_000 if args.quick else 10_000
    batch = 4 * args.workers if args.quick else 50 * args.workers  # PGA-ME: 100

    print(f"cores: {os.cpu_count()}, repeats: {repeats} (medians)\n")
    if not args.parallel_only:
        print(
            "env steps per second (uniform random actions; 'policy': the fast env + an MLP)"
        )
        print(
            f"{'task':<10} {'raw stepSim':>12} {'fast':>8} {'reference':>10} "
            f"{'fast/raw':>9} {'ref/raw':>8} {'fast/ref':>9} {'policy':>8} "
            f"{'raw resting':>12} {'fast/rest':>9} {'calls/raw':>9}"
        )
        for name in args.task or LOCOMOTION:
            rates = [
                (
                    *env_step_rates(name, steps, "fast", False),
                    env_step_rates(name, steps, "reference", False)[0],
                    env_step_rates(name, steps, "fast", True)[0],
                    resting_raw_rate(name, steps),
                    calls_only_ratio(name, steps),
                )
                for _ in range(repeats)
            ]  # interleaved, so that machine noise hits all of them alike
            fast, raw, ref, policy, resting, ceiling = (
                statistics.median(r[i] for r in rates) for i in range(6)
            )
            print(
                f"{name:<10} {raw:>12,.0f} {fast:>8,.0f} {ref:>10,.0f} {fast / raw:>9.2f} "
                f"{ref / raw:>8.2f} {fast / ref:>9.2f} {policy:>8,.0f} "
                f"{resting:>12,.0f} {fast / resting:>9.2f} {ceiling:>9.2f}"
            )
        if args.task:
            return
        rate, gen = point_rates(max(repeats, 5))
        print(
            f"{'point-omni':<10} {'(numpy, vectorised)':>21} {rate:>18,.0f}   "
            f"100 policies x 100 steps: {gen * 1000:.1f} ms"
        )

    workers = args.workers
    print(
        f"\nevaluation of {batch} episodes, 1 vs {workers} worker processes, env "
        "steps/s; 'walking': a trained population's mix of episode lengths, "
        "'falling': random policies that fall within about 20-50 steps, like "
        "generation 0 (see population())"
    )
    print(
        f"{'task':<10} {'episodes':<9} {'median len':>10} {'full len':>9} "
        f"{'1 worker':>10} {f'{workers} workers':>10} {'speed-up':>9} "
        f"{'efficiency':>11} (range over repeats)"
    )
    for name in ("walker", "ant-omni"):
        for kind in ("walking", "falling"):
            genomes, seeds = population(name, batch, kind)
            pairs = []
            for _ in range(repeats):
                one, steps = parallel_throughput(name, genomes, seeds, 1)
                many, _ = parallel_throughput(name, genomes, seeds, workers)
                pairs.append((one, many))
            one, many = (statistics.median(p[i] for p in pairs) for i in range(2))
            each = sorted(b / a / workers for a, b in pairs)  # efficiency per repeat
            full = (steps == get_task(name).episode_length).mean()
            print(
                f"{name:<10} {kind:<9} {np.median(steps):>10.0f} {full:>9.0%} "
                f"{one:>10,.0f} {many:>10,.0f} {many / one:>9.2f} "
                f"{many / one / workers:>11.2f} ({each[0]:.2f}-{each[-1]:.2f})"
            )

    print(
        f"\nwhere a falling batch's time goes ({workers} workers, medians of 7 "
        "batches): the workers' seconds inside episodes, their idle seconds "
        "(waiting for messages, or done before the other), the main process's CPU"
    )
    for name in ("walker", "ant-omni"):
        genomes, seeds = population(name, batch, "falling")
        p = batch_profile(name, genomes, seeds, workers)
        idle = workers * p["wall"] - p["busy"]
        print(
            f"{name:<10} in-process {p['alone'] * 1e3:.0f} ms; {workers} workers: "
            f"{p['wall'] * 1e3:.0f} ms wall ({p['alone'] / workers / p['wall']:.2f} "
            f"efficiency), inside episodes {p['busy'] * 1e3:.0f} worker-ms "
            f"({p['busy'] / p['alone']:.2f}x in-process), idle {idle * 1e3:.0f} "
            f"worker-ms, main process {p['main_cpu'] * 1e3:.0f} ms CPU, "
            f"{p['chunks']} chunks"
        )


if __name__ == "__main__":
    main()
