"""Learning costs: critic steps per second, PG offspring per second (vectorised
vs a per-offspring loop) and greedy-actor updates for M = 1 vs 16.

Everything on ant-omni's sizes (obs 30, action 8, descriptor 2), PGA-ME's
networks (policies 128-128, critics 256-256) and batch sizes (256), with
``--threads`` torch threads (bdlab's default is 1) on ``--device`` (cpu, or
cuda for a GPU). Next to the PG and greedy-actor figures it prints the
arithmetic they need and the machine's float32 matrix-product rate: the
fraction shows how far any implementation could still go. Each figure is the median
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


def learner(mode: str, m: int, device: str = "cpu") -> ActorCritic:
    shape = PolicyShape(OBS, ACT)
    aware = mode != "td3"
    g = torch.Generator().manual_seed(0)
    critic = Critic(OBS, ACT, DESC if aware else 0, (256, 256), g, device)
    targets = target_descriptors(m, DESC) if aware else None
    greedy = GreedyActors(
        shape.init(m, np.random.default_rng(0)), shape, 3e-4, 0.005, targets, device
    )
    return ActorCritic(critic, greedy, mode, RLConfig(), torch.Generator())


def matmul_gflops(device: str, repeats: int) -> float:
    """This machine's float32 matrix-product rate (the ceiling of the figures below)."""
    a = torch.randn(1024, 1024, device=device)

    def product():
        (a @ a).sum().item()

    return 2 * 1024**3 / median_time(product, repeats) / 1e9


def pass_gflop(rows: int, aware: bool = True) -> float:
    """GFLOP of one policy + critic forward and backward over ``rows`` states:
    policy 30-128-128-8, critic (30 + 8 [+ 2])-256-256-1; backward ~2x forward."""
    policy = OBS * 128 + 128 * 128 + 128 * ACT
    critic = (OBS + ACT + (DESC if aware else 0)) * 256 + 256 * 256 + 256
    return 3 * 2 * rows * (policy + critic) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu", help="cpu, or cuda for a GPU")
    args = parser.parse_args()
    device = args.device
    repeats = 2 if args.quick else args.repeats
    torch.set_num_threads(args.threads)
    steps = 20 if args.quick else 60
    buffer, rng = filled_buffer(), np.random.default_rng(0)
    print(
        f"torch {torch.__version__}, {device}, {args.threads} thread(s), median of "
        f"{repeats}"
    )
    peak = matmul_gflops(device, repeats)
    print(f"float32 matrix products (1024^3): {peak:.0f} GFLOP/s")

    print("\ncritic steps per second (batch 256, greedy update every 2nd step)")
    rates = {}
    for mode, m in (("td3", 1), ("contrastive", 1), ("contrastive", 16)):
        ac = learner(mode, m, device)
        t = median_time(lambda ac=ac: ac.train(buffer, steps, rng), repeats)
        rates[(mode, m)] = steps / t
        print(f"  {mode:12s} M={m:<3d} {steps / t:8.1f} steps/s")
    print(
        f"  contrastive / td3 cost: {rates[('td3', 1)] / rates[('contrastive', 1)]:.2f}x"
    )

    print("\nPG variation, 50 offspring (states 256 per step, 10 steps)")
    shape = PolicyShape(OBS, ACT)
    parents = shape.init(50, np.random.default_rng(1))
    critic = learner("contrastive", 1, device).critic
    states = buffer.sample_states(10 * 256, rng).reshape(10, 256, OBS).to(device)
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
    work = 50 * 10 * pass_gflop(256)
    print(
        f"  arithmetic: {work:.1f} GFLOP; vectorised {work / t_vec:.0f} GFLOP/s "
        f"({work / t_vec / peak:.0%} of the matrix-product rate), loop "
        f"{work / t_loop:.0f} GFLOP/s ({work / t_loop / peak:.0%}): no implementation "
        f"can beat the loop by more than {t_loop * peak / work:.1f}x here"
    )

    print("\ngreedy-actor update (one Adam step of all M actors, 256 states)")
    obs = buffer.sample_states(256, rng).to(device)
    times = {}
    for m in (1, 16):
        ac = learner("contrastive", m, device)
        times[m] = (
            median_time(
                lambda ac=ac: [ac.greedy.update(ac.critic, obs) for _ in range(10)],
                repeats,
            )
            / 10
        )
        print(f"  M={m:<3d} {times[m] * 1e3:7.2f} ms per update")
    print(f"  M=16 / M=1 cost: {times[16] / times[1]:.2f}x")
    for m in (1, 16):
        work = m * pass_gflop(256)
        print(
            f"  M={m:<3d} {work:.2f} GFLOP per update, {work / times[m]:.0f} GFLOP/s "
            f"({work / times[m] / peak:.0%} of the matrix-product rate)"
        )
    floor = 16 * pass_gflop(256) / peak / times[1]
    print(
        f"  at the matrix-product rate, M=16 would still cost {floor:.1f}x M=1 "
        "(16x the arithmetic): the floor of that ratio on this device"
    )


if __name__ == "__main__":
    main()
