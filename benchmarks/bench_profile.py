"""Where an ant-omni run's core-seconds go: physics, policy, env, learning, IPC, idle.

Runs ``--generations`` generations of a ``small``-sized ant-omni run (1 024
cells, batch 100, 300 critic steps, 50 PG steps, an initial population of
500) on ``--workers`` cores and splits the core-seconds of those generations
(``workers`` x their wall time; generation 0, the random initial population,
is left out) into what each core did:

- **physics**: pybullet ``stepSimulation`` in the evaluation workers;
- **policy**: the MLP's forward pass (``PolicyShape.act``) in the workers;
- **env**: the rest of the env's ``step`` and ``reset`` (the other pybullet
  calls, observation, reward) and **episode loop** (storing transitions);
- **learning**: critic + greedy actors, PG variation, GA and selection, on
  the driver's threads;
- **IPC**: sending genomes to the workers and results back: the workers' CPU
  outside their episodes (unpickling, pickling, the pipes) and the driver's
  (submitting, the pool's manager and feeder threads, gathering the arrays);
- **bookkeeping**: the driver's ``tell`` (archive, replay buffer, metrics)
  and the rest of its CPU;
- **idle**: the core-seconds no process of the run used.

Nothing in ``src/`` changes: the benchmark wraps functions in its own
process and, through the pool's initializer, in its workers. CPU seconds
come from ``/proc`` (each worker and each driver thread) and
``time.thread_time`` around the driver's phases; inside a worker's episodes
the CPU of each chunk is split in proportion to ``perf_counter`` wall time
around ``stepSimulation``, ``act`` and the env's ``step`` (a CPU clock read
costs several microseconds on a virtual machine, a wall clock read well under
one: about 1 % of an ant step). The other processes' CPU during the
generations (``/proc/stat``) is printed beside "idle": on a loaded machine
they take cores the run left idle and make its own processes wait, so the
target is met only on a quiet one.

    .venv/bin/python benchmarks/bench_profile.py                  # ~3 minutes
    .venv/bin/python benchmarks/bench_profile.py --generations 10 --schedule pipelined
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

# Spawned workers import this module (as __mp_main__): nothing heavy up here.

TARGET = 0.10
"""Issue 50's target: idle + IPC below 10 % of the run's core-seconds."""
TICK = os.sysconf("SC_CLK_TCK")
WORKER_KEYS = ("physics", "policy", "env", "episodes")
"""Wall seconds a worker spent in ``stepSimulation``, ``act``, the env's
``step``/``reset`` (physics included) and ``run_episodes`` (all of these)."""


# ------------------------------------------------------------ /proc


def parse_stat_ticks(text: str) -> int:
    """utime + stime in clock ticks from a ``/proc/<pid>[/task/<tid>]/stat`` line.

    Args:
        text: the file's content; the command name (field 2) may hold spaces
            and parentheses, so fields are counted after its last ``)``.

    Returns:
        The process's (or thread's) user + system CPU in ticks.
    """
    fields = text[text.rindex(")") + 2 :].split()
    return int(fields[11]) + int(fields[12])  # fields 14 and 15 of the line


def cpu_seconds(path: str) -> float:
    """CPU seconds of a ``/proc/.../stat`` file (0 if the process is gone)."""
    try:
        return parse_stat_ticks(Path(path).read_text()) / TICK
    except (OSError, ValueError):
        return 0.0


def machine_busy_seconds(text: str | None = None) -> float:
    """Busy CPU seconds of the whole machine since boot (``/proc/stat``'s
    ``cpu`` line: every field but idle and iowait; guest time is already in
    user and nice).

    Args:
        text: the content of ``/proc/stat`` (None: read it).

    Returns:
        Seconds, summed over cores.
    """
    text = Path("/proc/stat").read_text() if text is None else text
    fields = [int(x) for x in text.splitlines()[0].split()[1:9]]
    user, nice, system, _idle, _iowait, irq, softirq, steal = fields
    return (user + nice + system + irq + softirq + steal) / TICK


def thread_seconds() -> dict[str, float]:
    """CPU seconds of each live thread of this process, keyed by role:
    'main', 'pg' (``bdlab-pg`` threads), 'critic' (``bdlab-critic``), 'pool'
    (the process pool's manager and queue feeder threads) or 'other'."""
    names = {t.native_id: t.name for t in threading.enumerate()}
    main = threading.main_thread().native_id
    out: dict[str, float] = defaultdict(float)
    for tid in os.listdir("/proc/self/task"):
        name = names.get(int(tid), "")
        role = (
            "main" if int(tid) == main
            else "pg" if name.startswith("bdlab-pg")
            else "critic" if name.startswith("bdlab-critic")
            else "pool" if name.startswith(("Thread-", "QueueFeederThread"))
            else "other"
        )  # fmt: skip
        out[role] += cpu_seconds(f"/proc/self/task/{tid}/stat")
    return out


# ------------------------------------------------------------ the driver


class Ledger:
    """CPU seconds (``time.thread_time``) of wrapped calls, by category.

    Each call is charged to its own category minus the calls it makes to other
    wrapped functions on the same thread (each of those is charged to its
    own), so nested categories never count twice.
    """

    def __init__(self):
        self.cpu: dict[str, float] = defaultdict(float)
        self._local = threading.local()
        self._lock = threading.Lock()

    def wrap(self, fn, category: str):
        """``fn``, with its thread's CPU charged to ``category``."""

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            stack = self._local.__dict__.setdefault("stack", [])
            stack.append(0.0)  # CPU of the wrapped calls inside this one
            start = time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                spent = time.thread_time() - start
                inner = stack.pop()
                with self._lock:
                    self.cpu[category] += spent - inner
                if stack:
                    stack[-1] += spent

        return wrapper


# ------------------------------------------------------------ the workers

_WALL: dict[str, float] = dict.fromkeys(WORKER_KEYS, 0.0)
_CPU = {"episodes": 0.0, "chunks": 0}


def _timed(fn, key: str):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            _WALL[key] += time.perf_counter() - start

    return wrapper


def _profiled_worker_init(parent: int, folder: str) -> None:
    """The pool's initializer in the benchmark: bdlab's own, then timers
    around ``stepSimulation``, ``act``, the env's step and reset and
    ``run_episodes``; after each chunk the worker writes its totals to
    ``folder/<pid>.json``."""
    import pybullet

    from bdlab import evaluation, policy

    evaluation._worker_init(parent)
    pybullet.stepSimulation = _timed(pybullet.stepSimulation, "physics")
    policy.PolicyShape.act = _timed(policy.PolicyShape.act, "policy")
    make_env, run_episodes = evaluation.make_env, evaluation.run_episodes
    path = Path(folder) / f"{os.getpid()}.json"

    def profiled_env(task, *args, **kwargs):
        env = make_env(task, *args, **kwargs)
        env.step, env.reset = _timed(env.step, "env"), _timed(env.reset, "env")
        return env

    def profiled_run_episodes(task, shape, calls):
        start = time.perf_counter()
        results, cpu = run_episodes(task, shape, calls)
        _WALL["episodes"] += time.perf_counter() - start
        _CPU["episodes"] += cpu
        _CPU["chunks"] += 1
        path.write_text(json.dumps({**_WALL, "cpu": _CPU["episodes"],
                                    "chunks": _CPU["chunks"]}))  # fmt: skip
        return results, cpu

    evaluation.make_env = profiled_env
    evaluation.run_episodes = profiled_run_episodes  # what the pickled call finds


def worker_split(stats: dict) -> dict[str, float]:
    """A worker's episode CPU split as its wall time inside them was.

    Args:
        stats: the worker's totals (``physics``, ``policy``, ``env``,
            ``episodes`` wall seconds, ``cpu`` seconds inside episodes).

    Returns:
        CPU seconds of 'physics', 'policy', 'env' (env's step and reset but
        the physics) and 'episode loop' (the rest of the episodes).
    """
    wall = stats["episodes"]
    if wall <= 0:
        return dict.fromkeys(("physics", "policy", "env", "episode loop"), 0.0)
    scale = stats["cpu"] / wall
    return {
        "physics": stats["physics"] * scale,
        "policy": stats["policy"] * scale,
        "env": (stats["env"] - stats["physics"]) * scale,
        "episode loop": (wall - stats["env"] - stats["policy"]) * scale,
    }


def read_workers(folder: Path, pids) -> dict[int, dict]:
    """Each worker's totals so far: its JSON file and its process CPU."""
    out = {}
    for pid in pids:
        path = folder / f"{pid}.json"
        stats = json.loads(path.read_text()) if path.exists() else {}
        stats = {k: stats.get(k, 0.0) for k in (*WORKER_KEYS, "cpu", "chunks")}
        stats["process"] = cpu_seconds(f"/proc/{pid}/stat")
        out[pid] = stats
    return out


# ------------------------------------------------------------ the account

GROUPS = (
    ("simulation", ("physics", "policy", "env", "episode loop")),
    ("learning", ("critic + greedy actors", "PG variation", "GA, selection, other")),
    ("IPC", ("IPC, workers", "IPC, driver")),
    ("bookkeeping", ("tell (archive, buffer, metrics)", "driver, other")),
)


def account(parts: dict[str, float], cores: int, wall: float) -> dict[str, float]:
    """The run's core-seconds: ``parts`` and the idle rest.

    Args:
        parts: CPU seconds of each category of :data:`GROUPS`.
        cores: the cores the run uses.
        wall: wall seconds of the profiled generations.

    Returns:
        ``parts`` plus 'idle' (``cores * wall`` minus their sum; negative
        only where the CPU clocks and the wall clock disagree).
    """
    return {**parts, "idle": cores * wall - sum(parts.values())}


def target_share(shares: dict[str, float]) -> float:
    """Idle + IPC as a share of the core-seconds (``shares`` from
    :func:`account`, any unit)."""
    total = sum(shares.values())
    return (shares["idle"] + shares["IPC, workers"] + shares["IPC, driver"]) / total


def profile(args) -> dict:
    """Run the generations with every timer in place; the CPU seconds of each
    category, the wall time, the other processes' CPU and the rows."""
    from bdlab import algorithms, evaluation, variation
    from bdlab.config import make_config

    folder = Path(tempfile.mkdtemp(prefix="bench-profile-"))
    make_pool = evaluation.make_pool

    def profiled_pool(workers):
        pool = make_pool(workers)
        pool._initializer = _profiled_worker_init
        pool._initargs = (os.getpid(), str(folder))
        return pool

    evaluation.make_pool = profiled_pool
    base = make_config("small", task="ant-omni", algo=args.algo)
    config = make_config(
        "small", task="ant-omni", algo=args.algo, seed=args.seed,
        workers=args.workers, schedule=args.schedule, progress=False,
        evaluations=base.initial_population + args.generations * base.batch_size,
    )  # fmt: skip
    ledger = Ledger()
    for module in (algorithms, variation):
        module.pg_variation = ledger.wrap(module.pg_variation, "PG variation")
    algorithm = algorithms.Algorithm(config)
    for name, category in (
        ("_train", "critic + greedy actors"), ("ask", "GA, selection, other"),
        ("evaluate", "IPC, driver"), ("tell", "tell (archive, buffer, metrics)"),
    ):  # fmt: skip
        setattr(algorithm, name, ledger.wrap(getattr(algorithm, name), category))
    try:
        t = time.perf_counter()
        algorithm.step()  # generation 0 (also starts the workers)
        zero, zero_steps = time.perf_counter() - t, algorithm.env_steps
        pids = list(algorithm.evaluator.executor._processes)
        before = (read_workers(folder, pids), thread_seconds(), dict(ledger.cpu),
                  cpu_seconds("/proc/self/stat"), machine_busy_seconds())  # fmt: skip
        t = time.perf_counter()
        while not algorithm.finished:
            algorithm.step()
        wall = time.perf_counter() - t
        after = (read_workers(folder, pids), thread_seconds(), dict(ledger.cpu),
                 cpu_seconds("/proc/self/stat"), machine_busy_seconds())  # fmt: skip
    finally:
        algorithm.close()
        evaluation.make_pool = make_pool
        for path in folder.iterdir():
            path.unlink()
        folder.rmdir()
    parts = categories(before, after)
    ours = sum(parts.values())
    others = max(0.0, after[4] - before[4] - ours)
    workers = [after[0][p]["process"] - before[0][p]["process"] for p in pids]
    return {"parts": parts, "wall": wall, "zero": zero, "others": others,
            "workers": workers, "rows": algorithm.rows[1:], "cores": config.n_workers(),
            "env_steps": algorithm.env_steps - zero_steps}  # fmt: skip


def categories(before: tuple, after: tuple) -> dict[str, float]:
    """CPU seconds of each category of :data:`GROUPS` between two snapshots
    ``(workers, threads, ledger, process CPU, machine CPU)`` of
    :func:`profile`."""
    workers = {
        pid: {k: after[0][pid][k] - before[0][pid][k] for k in after[0][pid]}
        for pid in after[0]
    }
    threads = {k: after[1].get(k, 0.0) - before[1].get(k, 0.0) for k in after[1]}
    ledger = {k: after[2].get(k, 0.0) - before[2].get(k, 0.0) for k in after[2]}
    parts: dict[str, float] = defaultdict(float)
    for stats in workers.values():
        for key, cpu in worker_split(stats).items():
            parts[key] += cpu
        parts["IPC, workers"] += stats["process"] - stats["cpu"]
    for key in ("critic + greedy actors", "PG variation", "GA, selection, other",
                "tell (archive, buffer, metrics)"):  # fmt: skip
        parts[key] = ledger.get(key, 0.0)
    parts["IPC, driver"] = ledger.get("IPC, driver", 0.0) + threads.get("pool", 0.0)
    driver = after[3] - before[3]
    parts["driver, other"] = driver - sum(ledger.values()) - threads.get("pool", 0.0)
    return dict(parts)


def quiet_wall(parts: dict[str, float], workers: list[float], cores: int) -> float:
    """The wall seconds of a 'sync' run's profiled generations on a quiet
    machine, from their CPU seconds: the phases one after another, each as
    long as its busiest core needs (the critic on one thread, the PG
    variation split evenly over the cores, the evaluation as long as the
    busiest worker or all the evaluation's CPU spread over the cores).

    Args:
        parts: CPU seconds of each category of :data:`GROUPS`.
        workers: each evaluation worker's CPU seconds.
        cores: the cores the run uses.

    Returns:
        Seconds.
    """
    serial = sum(parts[k] for k in ("critic + greedy actors", "GA, selection, other",
                                    "tell (archive, buffer, metrics)", "driver, other"))  # fmt: skip
    evaluation = max(max(workers, default=0.0),
                     (sum(workers) + parts["IPC, driver"]) / cores)  # fmt: skip
    return serial + parts["PG variation"] / cores + evaluation


def report(result: dict, args) -> None:
    """Print the table of core-seconds, the phases of a 'sync' run and the target."""
    cores, wall = result["cores"], result["wall"]
    shares = account(result["parts"], cores, wall)
    total = cores * wall
    rows = result["rows"]
    print(
        f"ant-omni {args.algo} {args.schedule}, small sizes, seed {args.seed}: "
        f"{len(rows)} generations after generation 0 ({result['zero']:.1f} s, not "
        f"counted), {wall:.1f} s on {cores} cores = {total:.1f} core-s, "
        f"{result['env_steps']:,} env steps\n"
    )
    print(f"  {'':<34}{'core-s':>9}{'share':>8}")
    for group, keys in GROUPS:
        subtotal = sum(shares[k] for k in keys)
        print(f"  {group:<34}{subtotal:>9.1f}{subtotal / total:>8.1%}")
        for key in keys:
            print(f"    {key:<32}{shares[key]:>9.1f}{shares[key] / total:>8.1%}")
    print(f"  {'idle':<34}{shares['idle']:>9.1f}{shares['idle'] / total:>8.1%}")
    print(
        f"    (other processes and the hypervisor's steal took {result['others']:.1f} core-s "
        f"meanwhile, {result['others'] / total:.1%} of the run's core-seconds)"
    )
    if args.schedule == "sync":
        phases(shares, rows, cores, wall)
    share = target_share(shares)
    print(
        f"\ntarget: idle + IPC below {TARGET:.0%}: {share:.1%} as measured, "
        + ("met" if share < TARGET else "NOT met")
    )
    if args.schedule == "sync":
        quiet = quiet_wall(result["parts"], result["workers"], cores)
        model = target_share(account(result["parts"], cores, quiet))
        print(
            f"  on a quiet machine (model: the same CPU seconds, each phase as long "
            f"as its busiest core needs): {quiet:.1f} s instead of {wall:.1f} s, "
            f"idle + IPC {model:.1%}, " + ("met" if model < TARGET else "NOT met")
        )


def phases(shares: dict, rows: list, cores: int, wall: float) -> None:
    """Where the idle core-seconds of a 'sync' run lie: its phases follow
    one another, so each phase's cores x wall minus the CPU charged to it."""
    learn = sum(r["time_critic_s"] + r["time_variation_s"] for r in rows)
    evaluate = sum(r["time_evaluation_s"] for r in rows)
    busy_learn = sum(shares[k] for k in GROUPS[1][1])
    busy_eval = sum(shares[k] for k in (*GROUPS[0][1], *GROUPS[2][1]))
    print(
        f"  phases (sync: one after another): learning {learn:.1f} s wall, "
        f"{cores * learn - busy_learn:.1f} core-s idle; evaluation {evaluate:.1f} s, "
        f"{cores * evaluate - busy_eval:.1f} core-s idle; the rest "
        f"{wall - learn - evaluate:.1f} s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--generations", type=int, default=3,
                        help="generations after generation 0 (default 3)")  # fmt: skip
    parser.add_argument("--algo", default="pga-me")
    parser.add_argument("--schedule", default="sync", choices=("sync", "pipelined"))
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    cpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    model = next((line.split(":", 1)[1].strip() for line in cpu.splitlines()
                  if line.startswith("Model name")), "unknown CPU")  # fmt: skip
    print(f"{model}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
    report(profile(args), args)
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    sys.exit(main())
