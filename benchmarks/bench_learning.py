"""Learning costs: critic steps against their roofline, ways to speed them
up, critic steps on more threads, PG offspring per second (vectorised vs a
per-offspring loop) and greedy-actor updates for M = 1 vs 16.

Everything on ant-omni's sizes (obs 30, action 8, descriptor 2), PGA-ME's
networks (policies 128-128, critics 256-256) and batch sizes (256), with
``--threads`` torch threads (bdlab's default is 1) on ``--device`` (cpu, or
cuda for a GPU). Next to each figure it prints the arithmetic it needs and
the machine's float32 matrix-product rate (1024^3 on ``--threads``): the
*roofline* is the time that arithmetic takes at that rate, and "x of
roofline" how far the step is from it. The candidates (other ways to compute
the same step) and the thread counts are each timed beside bdlab's own step
and checked for bit-identity: the same parameters, bit for bit, after
``--steps`` steps from the same start. Each figure is the median of
``--repeats`` timings measured side by side in this one run; the ratios are
what to compare across machines. On a loaded machine ``--clock cpu`` times
with the process's CPU time instead of the wall clock (one thread only: more
threads add up their CPU time; the thread section always uses the wall clock).

    .venv/bin/python benchmarks/bench_learning.py            # about 2 minutes
    .venv/bin/python benchmarks/bench_learning.py --quick
    .venv/bin/python benchmarks/bench_learning.py --compile  # + torch.compile
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import os
import statistics
import time

import numpy as np
import torch

from bdlab import nets
from bdlab.calibration import cpu_model
from bdlab.config import RLConfig
from bdlab.critic import ActorCritic, Critic
from bdlab.evaluation import Transitions
from bdlab.greedy import GreedyActors, target_descriptors
from bdlab.policy import PolicyShape
from bdlab.replay import ReplayBuffer
from bdlab.variation import pg_variation, pg_variation_loop

OBS, ACT, DESC = 30, 8, 2


CLOCK = time.perf_counter  # --clock cpu: time.process_time


def median_time(fn, repeats: int) -> float:
    return side_by_side({"fn": fn}, repeats)["fn"]


def side_by_side(fns: dict, repeats: int, clock=None) -> dict:
    """Median seconds of each of ``fns`` (name -> (setup context, fn), or a
    bare fn), timed in turn within every repeat so that a change in the
    machine's load falls on all of them alike."""
    clock = clock or CLOCK
    times = {name: [] for name in fns}
    for r in range(repeats + 1):  # the first round warms up
        for name, fn in fns.items():
            context, fn = fn if isinstance(fn, tuple) else (contextlib.nullcontext, fn)
            with context():
                t = clock()
                fn()
                elapsed = clock() - t
            if r:
                times[name].append(elapsed)
    return {name: statistics.median(t) for name, t in times.items()}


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


def step_gflop(aware: bool, m: int, rows: int = 256, delay: int = 2) -> float:
    """GFLOP of one critic step (matrix products only; a multiply-add is 2):
    the TD target (the target actors' forward, M of them when M > 1, and
    the twin target critics'), the twin critics' forward and backward (no
    gradient for their input) and, every ``delay``-th step, the greedy
    actors' update (M actors' forward, M passes of Q1 forward and backward
    to the actions, the actors' backward)."""
    c_in = OBS + ACT + (DESC if aware else 0)
    critic = c_in * 256 + 256 * 256 + 256  # multiply-adds per row, one critic
    policy = OBS * 128 + 128 * 128 + 128 * ACT
    target = (m if m > 1 else 1) * policy + 2 * critic
    train = 2 * critic + 2 * critic + 2 * (critic - c_in * 256)
    actor = m * (policy + critic + critic + policy + (policy - OBS * 128))
    return 2 * rows * (target + train + actor / delay) / 1e9


def pass_gflop(rows: int, aware: bool = True) -> float:
    """GFLOP of one policy + critic forward and backward over ``rows`` states:
    policy 30-128-128-8, critic (30 + 8 [+ 2])-256-256-1; backward ~2x forward."""
    policy = OBS * 128 + 128 * 128 + 128 * ACT
    critic = (OBS + ACT + (DESC if aware else 0)) * 256 + 256 * 256 + 256
    return 3 * 2 * rows * (policy + critic) / 1e9


def digest(ac: ActorCritic) -> str:
    """A hash of every parameter of the critics, actors and their targets."""
    h = hashlib.sha256()
    for p in ac.critic.params + ac.critic.target + ac.greedy.params + ac.greedy.target:
        h.update(p.detach().cpu().numpy().tobytes())
    return h.hexdigest()


def trained_digest(mode: str, m: int, steps: int, device: str, tweak=None) -> str:
    """:func:`digest` after ``steps`` critic steps from the same start."""
    ac = learner(mode, m, device)
    if tweak is not None:
        tweak(ac)
    ac.train(filled_buffer(), steps, np.random.default_rng(0))
    return digest(ac)


@contextlib.contextmanager
def patched(owner, name: str, value):
    """``owner.name = value`` for the duration."""
    old = getattr(owner, name)
    setattr(owner, name, value)
    try:
        yield
    finally:
        setattr(owner, name, old)


def forward_fused_bias(params, x, tanh_output):
    """nets.forward with each bias added inside the matrix product (baddbmm)."""
    n = len(params) // 2
    for i in range(n):
        w, b = params[2 * i], params[2 * i + 1]
        if x.dim() == 2:
            x = x.expand(w.shape[0], *x.shape)
        x = torch.baddbmm(b.unsqueeze(-2).expand(-1, x.shape[1], -1), x, w.mT)
        if i < n - 1:
            x = torch.relu(x)
    return torch.tanh(x) if tanh_output else x


def forward_inplace_relu(params, x, tanh_output):
    """nets.forward with the ReLUs in place."""
    n = len(params) // 2
    for i in range(n):
        w, b = params[2 * i], params[2 * i + 1]
        x = nets._product(x, w.transpose(-1, -2)) + b.unsqueeze(-2)
        if i < n - 1:
            x = x.relu_()
    return torch.tanh(x) if tanh_output else x


def foreach_adam(ac: ActorCritic) -> None:
    ac.optimiser = torch.optim.Adam(
        ac.critic.params, lr=ac.settings.critic_lr, foreach=True
    )


def candidates(compile_too: bool) -> dict:
    """name -> (context, learner tweak): other ways to compute a critic step."""
    out = {
        "torch.matmul per layer (bdlab before)": (
            lambda: patched(nets, "_product", torch.matmul), None),
        "bias inside the product (baddbmm)": (
            lambda: patched(nets, "forward", forward_fused_bias), None),
        "in-place ReLU": (lambda: patched(nets, "forward", forward_inplace_relu), None),
        "Adam foreach (critic's)": (contextlib.nullcontext, foreach_adam),
    }  # fmt: skip
    if compile_too:
        compiled = torch.compile(nets.forward, dynamic=False)
        out["torch.compile(nets.forward)"] = (
            lambda: patched(nets, "forward", compiled), None)  # fmt: skip
    return out


def roofline(buffer, rng, peak, steps, repeats, device) -> None:
    print(
        "\ncritic steps against the roofline (batch 256, greedy update every 2nd step)"
    )
    rates = {}
    for mode, m in (("td3", 1), ("contrastive", 1), ("contrastive", 16)):
        ac = learner(mode, m, device)
        t = median_time(lambda ac=ac: ac.train(buffer, steps, rng), repeats) / steps
        rates[(mode, m)] = 1 / t
        work = step_gflop(mode != "td3", m)
        print(
            f"  {mode:12s} M={m:<3d} {1 / t:7.1f} steps/s, {t * 1e3:6.2f} ms; "
            f"{work:.3f} GFLOP: roofline {work / peak * 1e3:5.2f} ms, "
            f"{t * peak / work:.2f}x of roofline"
        )
    print(
        f"  contrastive / td3 cost: {rates[('td3', 1)] / rates[('contrastive', 1)]:.2f}x"
    )


def candidate_table(buffer, steps, repeats, device, compile_too) -> None:
    print(
        "\ncandidates, each against bdlab's step (time ratio; bit-identical: the "
        f"same parameters after {steps} steps). The twin critics are already one "
        "stacked network: one bmm per layer for Q1 and Q2."
    )
    for mode in ("td3", "contrastive"):
        reference = trained_digest(mode, 1, steps, device)
        fns = {"bdlab": (contextlib.nullcontext, learner(mode, 1, device))}
        same = {}
        for name, (context, tweak) in candidates(compile_too).items():
            ac = learner(mode, 1, device)
            if tweak is not None:
                tweak(ac)
            fns[name] = (context, ac)
            with context():
                same[name] = trained_digest(mode, 1, steps, device, tweak) == reference
        rng = np.random.default_rng(1)
        times = side_by_side(
            {
                name: (context, lambda ac=ac, rng=rng: ac.train(buffer, steps, rng))
                for name, (context, ac) in fns.items()
            },
            repeats,
        )
        base = times["bdlab"]
        print(f"  {mode}: bdlab {base / steps * 1e3:.2f} ms per step")
        for name in same:
            print(
                f"    {name:38s} {times[name] / base:5.2f}x   bit-identical: "
                f"{'yes' if same[name] else 'NO'}"
            )


def thread_table(buffer, steps, repeats, device, threads, peak) -> None:
    counts = sorted({1, 2, os.cpu_count() or 1})
    print(
        "\ncritic steps on more torch threads (wall clock; bit-identical: the same "
        f"parameters after {steps} steps as on 1 thread); {os.cpu_count()} cores"
    )
    for mode, m in (("td3", 1), ("contrastive", 1)):
        same, fns = {}, {}
        for n in counts:
            torch.set_num_threads(n)
            same[n] = trained_digest(mode, m, steps, device)
            ac = learner(mode, m, device)
            fns[n] = (
                lambda n=n: patched_threads(n),
                lambda ac=ac: ac.train(buffer, steps, np.random.default_rng(1)),
            )
        torch.set_num_threads(threads)
        times = side_by_side(fns, repeats, clock=time.perf_counter)
        roof = step_gflop(mode != "td3", m) / peak
        for n in counts:
            t = times[n] / steps
            print(
                f"  {mode:12s} M={m} {n:3d} thread(s) {t * 1e3:7.2f} ms per step, "
                f"{times[1] / times[n]:5.2f}x the speed of 1, {t / roof:.2f}x of the "
                f"1-thread roofline; bit-identical to 1 thread: "
                f"{'yes' if same[n] == same[1] else 'NO'}"
            )


@contextlib.contextmanager
def patched_threads(n: int):
    """torch on ``n`` threads for the duration."""
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu", help="cpu, or cuda for a GPU")
    parser.add_argument(
        "--clock", choices=("wall", "cpu"), default="wall",
        help="wall clock, or the process's CPU time (a loaded machine, 1 thread)",
    )  # fmt: skip
    parser.add_argument("--compile", action="store_true", help="try torch.compile")
    args = parser.parse_args()
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter
    device = args.device
    repeats = 2 if args.quick else args.repeats
    torch.set_num_threads(args.threads)
    steps = 20 if args.quick else 60
    buffer, rng = filled_buffer(), np.random.default_rng(0)
    print(
        f"torch {torch.__version__}, {device}, {args.threads} thread(s), median of "
        f"{repeats}, {args.clock} clock; CPU: {cpu_model()}"
    )
    peak = matmul_gflops(device, repeats)
    print(f"float32 matrix products (1024^3): {peak:.0f} GFLOP/s")

    roofline(buffer, rng, peak, steps, repeats, device)
    candidate_table(buffer, steps, repeats, device, args.compile)
    if device == "cpu":
        thread_table(buffer, steps, repeats, device, args.threads, peak)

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
