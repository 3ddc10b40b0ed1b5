"""Learning costs: critic steps per second, PG offspring per second (vectorised
vs a per-offspring loop) and greedy-actor updates for M = 1 vs 16.

Everything on ant-omni's sizes (obs 30, action 8, descriptor 2), PGA-ME's
networks (policies 128-128, critics 256-256) and batch sizes (256), with
``--threads`` torch threads (bdlab's default is 1). Each figure is the median
of ``--repeats`` timings measured side by side in this one run; the ratios are
what to compare across machines.

    .venv/bin/python benchmarks/bench_learning.py            # about a minute
    .venv/bin/python benchmarks/bench_learning.py --quick
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from bdlab.config import RLConfig
from bdlab.critic import ActorCritic, Critic
from bdlab.evaluation import Transitions
from bdlab.greedy import GreedyActors, target_descriptors
from bdlab.policy import PolicyShape
from bdlab.replay import ReplayBuffer
from bdlab.variation import pg_variation, pg_variation_loop

OBS, ACT, DESC = 30, 8, 2


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def filled_buffer(n: int = 20_000) -> ReplayBuffer:
    rng = np.random.default_rng(0)
    t = Transitions(
        obs=rng.normal(size=(n, OBS)).astype(np.float32),
        action=rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
        reward=rng.uniform(0, 1, n).astype(np.float32),
        next_obs=rng.normal(size=(n, OBS)).astype(np.float32),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        episode=np.repeat(np.arange(n // 100), 100),
    )
    buffer = ReplayBuffer(100_000, OBS, ACT, DESC)
    buffer.add(t, rng.uniform(size=(n // 100, DESC)))
    return buffer


def learner(mode: str, m: int) -> ActorCritic:
    shape = PolicyShape(OBS, ACT)
    aware = mode != "td3"
    g = torch.Generator().manual_seed(0)
    critic = Critic(OBS, ACT, DESC if aware else 0, (256, 256), g)
    targets = target_descriptors(m, DESC) if aware else None
    greedy = GreedyActors(
        shape.init(m, np.random.default_rng(0)), shape, 3e-4, 0.005, targets
    )
    return ActorCritic(critic, greedy, mode, RLConfig(), torch.Generator())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    repeats = 2 if args.quick else args.repeats
    torch.set_num_threads(args.threads)
    steps = 20 if args.quick else 60
    buffer, rng = filled_buffer(), np.random.default_rng(0)
    print(f"torch {torch.__version__}, {args.threads} thread(s), median of {repeats}")

    print("\ncritic steps per second (batch 256, greedy update every 2nd step)")
    rates = {}
    for mode, m in (("td3", 1), ("contrastive", 1), ("contrastive", 16)):
        ac = learner(mode, m)
        t = median_time(lambda ac=ac: ac.train(buffer, steps, rng), repeats)
        rates[(mode, m)] = steps / t
        print(f"  {mode:12s} M={m:<3d} {steps / t:8.1f} steps/s")
    print(
        f"  contrastive / td3 cost: {rates[('td3', 1)] / rates[('contrastive', 1)]:.2f}x"
    )

    print("\nPG variation, 50 offspring (states 256 per step, 10 steps)")
    shape = PolicyShape(OBS, ACT)
    parents = shape.init(50, np.random.default_rng(1))
    critic = learner("contrastive", 1).critic
    states = buffer.sample_states(10 * 256, rng).reshape(10, 256, OBS)
    goals = np.random.default_rng(2).uniform(size=(50, DESC))
    t_vec = median_time(
        lambda: pg_variation(parents, shape, critic, states, 0.005, goals), repeats
    )
    t_loop = median_time(
        lambda: pg_variation_loop(parents, shape, critic, states, 0.005, goals),
        repeats,
    )
    print(f"  vectorised {50 / t_vec:8.1f} offspring/s   ({t_vec:.3f} s)")
    print(f"  loop       {50 / t_loop:8.1f} offspring/s   ({t_loop:.3f} s)")
    print(f"  vectorised / loop speed-up: {t_loop / t_vec:.2f}x")

    print("\ngreedy-actor update (one Adam step of all M actors, 256 states)")
    obs = buffer.sample_states(256, rng)
    times = {}
    for m in (1, 16):
        ac = learner("contrastive", m)
        times[m] = (
            median_time(
                lambda ac=ac: [ac.greedy.update(ac.critic, obs) for _ in range(10)],
                repeats,
            )
            / 10
        )
        print(f"  M={m:<3d} {times[m] * 1e3:7.2f} ms per update")
    print(f"  M=16 / M=1 cost: {times[16] / times[1]:.2f}x")


if __name__ == "__main__":
    main()
