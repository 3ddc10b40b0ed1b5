"""This checkout against an older commit, side by side in one run: issue 50's two targets.

1. **Walker, whole run**: PGA-ME with the GECCO'21 paper's settings (the
   ``paper`` budget's sizes: 1 024 cells, 100 000 CVT samples, batch 100 = 1
   greedy + 49 GA + 50 PG, 300 critic steps, an initial population of 500;
   ``--pg-settings gecco21``: 10 PG steps at lr 1e-3) on raw rewards, as the
   original code trains on (``reward_offset`` 0, no clip), from the start of
   the run to its end (workers started, the CVT read from its cache, every
   generation; no files written), in ``sync`` and ``pipelined``. Target:
   the whole ``sync`` run <= 0.65x of the older commit's. The issue's run has
   5 000 evaluations (``--walker-evaluations 5000``, about 12 minutes on 2
   idle cores); the default is a shorter run of the same config, which puts a
   little more weight on generation 0 and the start-up.
2. **Ant-omni, a generation**: ``pga-me`` at the ``small`` budget's sizes
   (as above, 50 000 CVT samples, 50 PG steps at 0.005), the median of
   ``--generations`` generations after the initial population, in ``sync``
   (and ``pipelined`` with ``--pipelined-generations``). Target: ``sync``
   <= 0.85x of the older commit's.

Each code runs in its own process, interleaved (old, new sync, new pipelined,
old, ...) so that the machine's noise hits them alike; the older one from a
git worktree of ``--against`` (made in a temporary folder, removed at the
end). Medians over ``--repeats``.

Bit-identity: each child hashes its metrics rows without their timing
columns (``wall_time_s``, ``time_*``: what ``metrics.csv`` holds) and its
final archive (genomes, fitness, descriptors); the script says whether this
checkout's ``sync`` runs (the default settings) give the older commit's
hashes, on the runs above and on a point-omni ``bd-pga`` run at ``smoke``.
'pipelined' makes other offspring (its critic is one generation stale), so
it is timed, not compared; its env steps are printed beside it. In
'pipelined' the critic trains while the generation is varied and evaluated,
so "critic" is the time the generation waited for it.

    .venv/bin/python benchmarks/bench_throughput.py                 # ~5 minutes
    .venv/bin/python benchmarks/bench_throughput.py --walker-evaluations 5000 \
        --generations 4 --repeats 2 --pipelined-generations         # ~45 minutes

The figures of the first round (docs/benchmarks.md, "A generation"):
``--against a165bdb --skip-walker-run --tasks walker,ant-omni --algos
pga-me,bd-pga --generations 3 --repeats 2 --pipelined-generations``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PHASES = ("time_evaluation_s", "time_critic_s", "time_variation_s", "generation_s")
LABELS = ("evaluation", "critic", "PG+GA", "generation")
CODES = (("old", "old"), ("new sync", "sync"), ("new pipelined", "pipelined"))
"""Each code: its name and its schedule ('old': the older commit, sync)."""
CORES = os.cpu_count() or 1
THREADED = (f"new sync {CORES}t", "sync-threads")
"""``sync`` with ``rl.torch_threads`` = the machine's cores (issue 50, item 2:
the critic and PG phases on every core while the evaluation workers wait).
Bit-identical to 1 thread where the BLAS gives the same bits (checked and
printed); not the default, since on busy cores it runs several times slower."""
TARGETS = {"walker": 0.65, "ant-omni": 0.85}
"""Issue 50: new / old of the walker's whole sync run and of an ant-omni
generation."""
WALKER_RL = {"pg_steps": 10, "pg_lr": 0.001, "reward_offset": 0.0, "reward_clip": False}
"""``--pg-settings gecco21`` and raw rewards (the original code's)."""


def fingerprint(rows: list[dict], archive) -> str:
    """A hash of what a run computed: its metrics rows without the timing
    columns, and its archive's genomes, fitness and descriptors.

    Args:
        rows: the metrics rows (dicts of column -> value).
        archive: an object with ``genomes``, ``fitness`` and ``descriptors``
            arrays (None: the rows alone).

    Returns:
        16 hex digits.
    """
    digest = hashlib.sha256()
    for row in rows:
        kept = {k: v for k, v in row.items() if not timing(k)}
        digest.update(json.dumps(kept, sort_keys=True, default=repr).encode())
    if archive is not None:
        for name in ("genomes", "fitness", "descriptors"):
            digest.update(getattr(archive, name).tobytes())
    return digest.hexdigest()[:16]


def timing(column: str) -> bool:
    """Whether a metrics column holds a time (and so differs between runs)."""
    return column == "wall_time_s" or column.startswith("time_")


def _algorithm():
    try:
        from bdlab.algorithms import Algorithm
    except ImportError:  # commits before the runner split (c. 2026-12-13)
        from bdlab.algorithms import Driver as Algorithm
    return Algorithm


def _config(spec: dict, **more):
    from bdlab.config import make_config

    schedule, rl = spec["schedule"], dict(spec.get("rl", {}))
    extra = {} if schedule == "old" else {"schedule": schedule.removesuffix("-threads")}
    if schedule == "sync-threads":
        rl["torch_threads"] = CORES
    return make_config(
        spec["budget"], task=spec["task"], algo=spec["algo"], seed=0,
        workers=spec["workers"], progress=False, rl=rl, **extra, **more,
    )  # fmt: skip


def measure_generations(spec: dict) -> dict:
    """Median phase seconds of ``spec['generations']`` generations after the
    initial population (run in the child process, with whichever bdlab it
    imports), and the run's fingerprint."""
    base = _config(spec)
    config = _config(
        spec,
        evaluations=base.initial_population + spec["generations"] * base.batch_size,
    )
    driver = _algorithm()(config)
    try:
        driver.step()
        rows = [driver.step() for _ in range(spec["generations"])]
    finally:
        driver.close()
    pairs = list(zip(driver.rows, driver.rows[1:], strict=False))
    out = {p: statistics.median(r[p] for r in rows) for p in PHASES[:3]}
    out["generation_s"] = statistics.median(
        b["wall_time_s"] - a["wall_time_s"] for a, b in pairs
    )
    out["env_steps"] = statistics.median(
        b["env_steps"] - a["env_steps"] for a, b in pairs
    )
    out["batch"] = config.batch_size
    out["hash"] = fingerprint(driver.rows, driver.archive)
    return out


def measure_run(spec: dict) -> dict:
    """Wall seconds of a whole run of ``spec['evaluations']`` (from making
    the algorithm to closing it), the sums of its phases, its env steps and
    its fingerprint."""
    from bdlab.archive import cvt_centroids

    config = _config(spec, evaluations=spec["evaluations"])
    if config.archive == "cvt":  # the cache warm, as in any run but the first
        from bdlab.tasks import get_task

        cvt_centroids(config.n_cells, get_task(config.task).descriptor_dim,
                      config.cvt_samples, config.centroid_seed)  # fmt: skip
    start = time.perf_counter()
    algorithm = _algorithm()(config)
    try:
        while not algorithm.finished:
            algorithm.step()
    finally:
        algorithm.close()
    out = {"run_s": time.perf_counter() - start}
    out.update({p: sum(r[p] for r in algorithm.rows) for p in PHASES[:3]})
    out["env_steps"] = algorithm.env_steps
    out["hash"] = fingerprint(algorithm.rows, algorithm.archive)
    return out


def child(src: Path, spec: dict) -> dict:
    """``spec`` measured in a fresh process that imports bdlab from ``src``."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    args = [sys.executable, __file__, "--child", json.dumps(spec)]
    done = subprocess.run(args, env=env, capture_output=True, text=True)
    if done.returncode:
        raise RuntimeError(f"{spec} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def side_by_side(old: Path, spec: dict, repeats: int, codes=CODES) -> dict:
    """``spec`` for each code, ``repeats`` times, interleaved: name -> runs."""
    runs = {name: [] for name, _ in codes}
    for _ in range(repeats):
        for name, schedule in codes:
            src = old / "src" if schedule == "old" else ROOT / "src"
            runs[name].append(child(src, {**spec, "schedule": schedule}))
    return runs


def medians(runs: dict, keys) -> dict:
    """name -> key -> median over that code's runs."""
    return {
        name: {k: statistics.median(r[k] for r in rs) for k in keys}
        for name, rs in runs.items()
    }


def identical(runs: dict, name: str = "new sync") -> bool:
    """Whether every run of ``name`` has the fingerprint of every 'old' one."""
    hashes = {r["hash"] for code in ("old", name) for r in runs[code]}
    return len(hashes) == 1


def threaded_lines(
    med: dict, runs: dict, key: str, target: float | None, against: str
) -> list[str]:
    """The every-core sync code's ratio to old, its verdict (if the task has
    a target) and its bits; none if that code was not timed."""
    name = THREADED[0]
    if name not in med:
        return []
    ratio = med[name][key] / med["old"][key]
    same = identical(runs, name)
    aim = f" (target <= {target:.2f}: {verdict(ratio, target)})" if target else ""
    return [
        f"{name} / old: {ratio:.2f}x{aim}, "
        f"bit-identical to {against}: {'yes' if same else 'NO'}"
    ]


def verdict(ratio: float, target: float) -> str:
    """'met' or 'NOT met' for a new / old ratio against its target (<=)."""
    return "met" if ratio <= target else "NOT met"


def report_run(runs: dict, evaluations: int, against: str) -> tuple[float, bool, list]:
    """Print the walker's whole runs; return the sync ratio, its bit-identity
    and the every-core code's lines (none when it was not timed)."""
    keys = ("run_s", *PHASES[:3], "env_steps")
    med = medians(runs, keys)
    print(
        f"walker pga-me, gecco21 PG settings, raw rewards, paper sizes, "
        f"{evaluations:,} evaluations: whole run (seconds; sums over the run)"
    )
    print(f"  {'code':<14}{'whole run':>10}" + "".join(f"{x:>12}" for x in LABELS[:3])
          + f"{'env steps':>12}")  # fmt: skip
    for name, m in med.items():
        print(f"  {name:<14}{m['run_s']:>10.1f}"
              + "".join(f"{m[p]:>12.1f}" for p in PHASES[:3])
              + f"{m['env_steps']:>12,.0f}")  # fmt: skip
    old = med["old"]["run_s"]
    ratio = med["new sync"]["run_s"] / old
    same = identical(runs)
    print(
        f"  new pipelined / old: {med['new pipelined']['run_s'] / old:.2f}x\n"
        f"  new sync / old: {ratio:.2f}x, target <= {TARGETS['walker']:.2f}x: "
        f"{verdict(ratio, TARGETS['walker'])}\n"
        f"  sync bit-identical to {against}: {'yes' if same else 'NO'} "
        f"(old {runs['old'][0]['hash']}, new {runs['new sync'][0]['hash']})"
    )
    threaded = threaded_lines(med, runs, "run_s", TARGETS["walker"], against)
    for line in threaded:
        print(f"  {line}")
    if evaluations != 5000:
        print(
            "  (the issue's figure is at 5 000 evaluations: --walker-evaluations 5000)"
        )
    print()
    return ratio, same, threaded


def report_generations(
    task: str, algo: str, runs: dict, against: str
) -> tuple[float, bool, list]:
    """Print the per-generation table; return the sync ratio, its
    bit-identity and the every-core code's lines."""
    med = medians(runs, (*PHASES, "env_steps", "batch"))
    print(f"{task} {algo}, small sizes: seconds per generation (per 1 000 evaluations)")
    print(f"  {'code':<14}" + "".join(f"{label:>20}" for label in LABELS)
          + f"{'env steps':>11}")  # fmt: skip
    for name, m in med.items():
        per = 1000 / m["batch"]
        cells = "".join(f"{m[p]:>10.2f} ({m[p] * per:>6.1f})" for p in PHASES)
        print(f"  {name:<14}{cells}   {m['env_steps']:>8,.0f}")
    old = med["old"]
    learning_old = old["time_critic_s"] + old["time_variation_s"]
    for name in [n for n in med if n != "old"]:
        m = med[name]
        learning = m["time_critic_s"] + m["time_variation_s"]
        print(
            f"  {name} / old: learning {learning / learning_old:.2f}x, "
            f"evaluation {m['time_evaluation_s'] / old['time_evaluation_s']:.2f}x, "
            f"whole generation {m['generation_s'] / old['generation_s']:.2f}x"
        )
    ratio = med["new sync"]["generation_s"] / old["generation_s"]
    same = identical(runs)
    target = TARGETS.get(task)
    if target is not None:
        print(f"  target: new sync / old <= {target:.2f}x: {verdict(ratio, target)}")
    print(f"  sync bit-identical to {against}: {'yes' if same else 'NO'}")
    threaded = threaded_lines(med, runs, "generation_s", target, against)
    for line in threaded:
        print(f"  {line}")
    print()
    return ratio, same, threaded


def cpu_model() -> str:
    """The CPU's model name, as ``lscpu`` gives it."""
    out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    return next((line.split(":", 1)[1].strip() for line in out.splitlines()
                 if line.startswith("Model name")), "unknown CPU")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--against", default="7676d5f",
                        help="older commit (default: 7676d5f, before issue 50)")  # fmt: skip
    parser.add_argument("--walker-evaluations", type=int, default=1500,
                        help="the walker run's evaluations (issue 50: 5000; default 1500)")  # fmt: skip
    parser.add_argument("--generations", type=int, default=2,
                        help="ant-omni generations measured after the initial population")  # fmt: skip
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--tasks", default="ant-omni",
                        help="tasks of the per-generation comparison")  # fmt: skip
    parser.add_argument("--algos", default="pga-me")
    parser.add_argument("--pipelined-generations", action="store_true",
                        help="time 'pipelined' generations too (the walker run always is)")  # fmt: skip
    parser.add_argument("--skip-walker-run", action="store_true")
    parser.add_argument("--one-thread-only", action="store_true",
                        help="skip the sync code with torch on every core")  # fmt: skip
    parser.add_argument("--child", metavar="SPEC")
    args = parser.parse_args()
    if args.child:
        spec = json.loads(args.child)
        measure = measure_run if spec["kind"] == "run" else measure_generations
        print(json.dumps(measure(spec)))
        return

    # a SIGTERM (timeout, kill) still removes the older commit's worktree
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    sha = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    print(
        f"{cpu_model()}, {os.cpu_count()} cores, {args.workers} workers, load average "
        f"{os.getloadavg()[0]:.1f}; this checkout ({sha}) against {args.against}; "
        f"medians of {args.repeats} repeat(s), interleaved\n"
    )
    summary = []
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(old), args.against],
            check=True,
        )  # fmt: skip
        try:
            summary = compare(old, args)
        finally:
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)],
                check=False,
            )  # fmt: skip
    print("summary:")
    for line in summary:
        print(f"  {line}")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


def compare(old: Path, args) -> list[str]:
    """Every comparison, printed; the summary lines."""
    summary = []
    common = {"workers": args.workers}
    threaded = () if args.one_thread_only or CORES == 1 else (THREADED,)
    if not args.skip_walker_run:
        spec = {"kind": "run", "task": "walker", "algo": "pga-me", "budget": "paper",
                "evaluations": args.walker_evaluations, "rl": WALKER_RL, **common}  # fmt: skip
        ratio, same, more = report_run(side_by_side(old, spec, args.repeats, CODES + threaded),
                                       args.walker_evaluations, args.against)  # fmt: skip
        summary.append(
            f"walker whole run ({args.walker_evaluations:,} evaluations), sync: "
            f"{ratio:.2f}x of {args.against} (target <= 0.65: "
            f"{verdict(ratio, 0.65)}), bit-identical: {'yes' if same else 'NO'}"
        )
        summary += [f"walker whole run, {line}" for line in more]
    for task in args.tasks.split(","):
        for algo in args.algos.split(","):
            spec = {"kind": "generations", "task": task, "algo": algo, "budget": "small",
                    "generations": args.generations, **common}  # fmt: skip
            codes = CODES if args.pipelined_generations else CODES[:2]
            runs = side_by_side(old, spec, args.repeats, codes + threaded)
            ratio, same, more = report_generations(task, algo, runs, args.against)
            target = TARGETS.get(task)
            summary.append(
                f"{task} {algo} generation, sync: {ratio:.2f}x of {args.against}"
                + (
                    f" (target <= {target:.2f}: {verdict(ratio, target)})"
                    if target
                    else ""
                )
                + f", bit-identical: {'yes' if same else 'NO'}"
            )
            summary += [f"{task} {algo} generation, {line}" for line in more]
    spec = {"kind": "run", "task": "point-omni", "algo": "bd-pga", "budget": "smoke",
            "evaluations": 60, "workers": 1}  # fmt: skip
    runs = side_by_side(old, spec, 1, CODES[:2])
    same = identical(runs)
    summary.append(
        f"point-omni bd-pga smoke run, sync: bit-identical to {args.against}: "
        f"{'yes' if same else 'NO'} ({runs['new sync'][0]['hash']})"
    )
    return summary


if __name__ == "__main__":
    main()
