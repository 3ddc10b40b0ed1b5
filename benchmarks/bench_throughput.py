"""This checkout's generation against an older commit's, side by side in one run.

For walker and ant-omni, pga-me and bd-pga, at the ``small`` budget's sizes
(1 024 cells, batch 100, 300 critic steps, 50 PG steps, an initial population
of 500): the initial population, then ``--generations`` generations on
``--workers`` cores. Each (task, algo) is measured ``--repeats`` times for
each code, interleaved (old, new sync, new pipelined, old, ...) so that the
machine's noise hits them alike; each code runs in its own process, the older
one from a git worktree of ``--against`` (made in a temporary folder, removed
at the end). Prints, per code, the median seconds per generation of each phase
as the driver records them (evaluation, critic, PG + GA variation, and the
whole generation's wall time) and per 1 000 evaluations, then the ratios
new / old.

'sync' gives the very offspring of the older code (results are bit-identical),
so its ratios compare equal work; 'pipelined' makes other offspring (its
critic is one generation stale), so its episode lengths differ a little: the
env steps per generation are printed beside it. In 'pipelined' the critic
trains while the generation is varied and evaluated, so "critic" is the time
the generation waited for it, not its training time.

    .venv/bin/python benchmarks/bench_throughput.py                 # ~25 minutes
    .venv/bin/python benchmarks/bench_throughput.py --generations 2 --repeats 1
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PHASES = ("time_evaluation_s", "time_critic_s", "time_variation_s", "generation_s")
LABELS = ("evaluation", "critic", "PG+GA", "generation")


def measure(task: str, algo: str, generations: int, workers: int, schedule: str):
    """Median phase seconds of ``generations`` generations after the initial
    population (run in the child process, with whichever bdlab it imports)."""
    try:
        from bdlab.algorithms import Algorithm as Driver
    except ImportError:  # commits before the runner split (c. 2026-12-13)
        from bdlab.algorithms import Driver
    from bdlab.config import make_config

    extra = {} if schedule == "old" else {"schedule": schedule}
    base = make_config("small", task=task, algo=algo, seed=0, progress=False)
    config = make_config(
        "small", task=task, algo=algo, seed=0, workers=workers, progress=False,
        evaluations=base.initial_population + generations * base.batch_size,
        **extra,
    )  # fmt: skip
    driver = Driver(config)
    try:
        driver.step()
        rows = [driver.step() for _ in range(generations)]
    finally:
        driver.close()
    walls = [rows[0]["wall_time_s"] - driver.rows[0]["wall_time_s"]]
    walls += [
        b["wall_time_s"] - a["wall_time_s"]
        for a, b in zip(rows, rows[1:], strict=False)
    ]
    out = {p: statistics.median(r[p] for r in rows) for p in PHASES[:3]}
    out["generation_s"] = statistics.median(walls)
    out["env_steps"] = statistics.median(
        b["env_steps"] - a["env_steps"]
        for a, b in zip(driver.rows, driver.rows[1:], strict=False)
    )
    out["batch"] = config.batch_size
    return out


def child(src: Path, task, algo, generations, workers, schedule) -> dict:
    env = {**os.environ, "PYTHONPATH": str(src)}
    args = [sys.executable, __file__, "--child", task, algo, schedule]
    args += ["--generations", str(generations), "--workers", str(workers)]
    done = subprocess.run(args, env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--against",
        default="a165bdb",
        help="older commit (default: a165bdb, before the throughput work)",
    )
    parser.add_argument("--generations", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--tasks", default="walker,ant-omni")
    parser.add_argument("--algos", default="pga-me,bd-pga")
    parser.add_argument("--child", nargs=3, metavar=("TASK", "ALGO", "SCHEDULE"))
    args = parser.parse_args()
    if args.child:
        task, algo, schedule = args.child
        print(json.dumps(measure(task, algo, args.generations, args.workers, schedule)))
        return

    sha = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    cpu = next(
        (line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo")
         if line.startswith("model name")), "unknown CPU",
    )  # fmt: skip
    print(
        f"{cpu}, {os.cpu_count()} cores, {args.workers} workers; this checkout "
        f"({sha}) against {args.against}; small sizes, median of {args.generations} "
        f"generations x {args.repeats} repeats\n"
    )
    codes = (("old", "old"), ("new sync", "sync"), ("new pipelined", "pipelined"))
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(old), args.against],
            check=True,
        )  # fmt: skip
        try:
            for task in args.tasks.split(","):
                for algo in args.algos.split(","):
                    runs = {name: [] for name, _ in codes}
                    for _ in range(args.repeats):
                        for name, schedule in codes:
                            src = old / "src" if schedule == "old" else ROOT / "src"
                            runs[name].append(child(src, task, algo, args.generations,
                                                    args.workers, schedule))  # fmt: skip
                    report(task, algo, runs)
        finally:
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)],
                check=False,
            )  # fmt: skip


def report(task: str, algo: str, runs: dict) -> None:
    med = {
        name: {
            k: statistics.median(r[k] for r in rs)
            for k in (*PHASES, "env_steps", "batch")
        }
        for name, rs in runs.items()
    }
    print(f"{task} {algo}: seconds per generation (per 1 000 evaluations)")
    print(
        f"  {'code':<14}"
        + "".join(f"{label:>20}" for label in LABELS)
        + f"{'env steps':>11}"
    )
    for name, m in med.items():
        per = 1000 / m["batch"]
        cells = "".join(f"{m[p]:>10.2f} ({m[p] * per:>6.1f})" for p in PHASES)
        print(f"  {name:<14}{cells}   {m['env_steps']:>8,.0f}")
    old = med["old"]
    learning_old = old["time_critic_s"] + old["time_variation_s"]
    for name in ("new sync", "new pipelined"):
        m = med[name]
        learning = m["time_critic_s"] + m["time_variation_s"]
        print(
            f"  {name} / old: learning {learning / learning_old:.2f}x, "
            f"evaluation {m['time_evaluation_s'] / old['time_evaluation_s']:.2f}x, "
            f"whole generation {m['generation_s'] / old['generation_s']:.2f}x"
        )
    print()


if __name__ == "__main__":
    main()
