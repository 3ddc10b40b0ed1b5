"""Soak: an ablation survives random SIGKILLs of its evaluation workers, its
runs (kernels) and the ablate process itself, restarted until it is done, and
its final report equals that of an undisturbed ablation of the same file."""

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bdlab.ablation import load_ablation, run_ablation
from bdlab.ablation.tidy import collect

FILE = """\
name = "soak"
tasks = ["walker", "point-omni"]
seeds = [0, 1]
budget = "smoke"
baseline = "me"
evaluations = 120

[arms.me]
algo = "me"

[arms.pga-me]
algo = "pga-me"
"""


def children(pid: int) -> list[int]:
    """Every live descendant of ``pid`` (read from /proc)."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    found, frontier = [], [pid]
    while frontier:
        p = frontier.pop()
        kids = [c for c, parent in parents.items() if parent == p]
        found += kids
        frontier += kids
    return found


def without_time(rows) -> str:
    """The rows without timings, as text (so NaN equals NaN)."""
    return json.dumps([{k: v for k, v in r.items() if "time" not in k} for r in rows])


@pytest.mark.slow
def test_an_ablation_survives_random_kills_and_reports_as_if_undisturbed(tmp_path):
    path = tmp_path / "soak.toml"
    path.write_text(FILE)
    runs, reports = tmp_path / "runs", tmp_path / "reports"
    args = [sys.executable, "-m", "bdlab.cli", "ablate", str(path), "--runs-dir",
            str(runs), "--reports-dir", str(reports), "--jobs", "2",
            "--workers", "2"]  # fmt: skip
    rng = random.Random(0)
    kills = {"ablate": 0, "run": 0, "worker": 0}
    deadline = time.time() + 900
    proc, done, failed_alone, logs = None, False, 0, []
    while not done and time.time() < deadline:
        if proc is None:
            logs.append(tmp_path / f"ablate_{len(logs)}.log")
            with open(logs[-1], "w") as log:  # the child keeps its own handle
                proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT)
        time.sleep(rng.uniform(1.0, 5.0))
        if proc.poll() is not None:
            done, proc = proc.returncode == 0, None
            failed_alone = 0 if done else failed_alone + 1
            assert failed_alone < 3, _tails(logs)
            continue
        if sum(kills.values()) >= 12:  # enough: let it finish undisturbed
            done = proc.wait(timeout=600) == 0
            proc = None  # a failure here is retried until the deadline
            continue
        kernels = [c for c in children(proc.pid) if b"ipykernel" in _cmdline(c)]
        workers = _workers(kernels)
        if kernels and not workers and kills["worker"] == min(kills.values()):
            for _ in range(100):  # the kind killed least: look closely for one
                time.sleep(0.05)
                if workers := _workers(kernels):
                    break
        if not kernels and kills["ablate"] > min(kills["run"], kills["worker"]):
            continue  # let it start its runs first (on a loaded machine that
            # takes longer than one sleep): every kind of process gets killed
        pools = {"ablate": [proc.pid], "run": kernels, "worker": workers}
        fewest = min(kills.values())  # spread the kills evenly over the kinds:
        kinds = [k for k, pool in pools.items() if pool and kills[k] == fewest]
        if not kinds:
            continue  # wait for a process of the kind killed least (on a
            # loaded machine a run's workers can be missed many times)
        victim = rng.choice(kinds)
        pool = pools[victim]
        try:
            os.kill(rng.choice(pool), signal.SIGKILL)
            kills[victim] += 1
            failed_alone = 0
        except ProcessLookupError:
            continue
        if victim == "ablate":
            proc.wait()
            for k in kernels:  # orphaned kernels end by themselves; do not wait
                try:
                    os.kill(k, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            proc = None
    assert done, f"the ablation did not finish after {kills}\n{_tails(logs)}"
    assert sum(kills.values()) >= 5 and min(kills.values()) >= 1, kills
    print(f"kills survived: {kills}")
    undisturbed = tmp_path / "undisturbed"
    ablation = load_ablation(path)
    run_ablation(
        ablation, undisturbed, tmp_path / "r2", report=False, log=lambda *a: None
    )
    (report,) = (reports / "soak").iterdir()
    headline = json.loads((report / "headline.json").read_text())
    assert without_time(collect(ablation, runs)) == without_time(
        collect(ablation, undisturbed)
    )
    rows = collect(ablation, undisturbed)
    from bdlab.ablation.stats import headline as make_headline

    assert headline == json.loads(json.dumps(make_headline(rows, ablation.tasks)))


def _tails(logs, lines: int = 15) -> str:
    """The last lines of each ablate process's output: why it failed."""
    text = ["bdlab ablate fails by itself, without kills; its last outputs:"]
    for path in logs[-3:]:
        tail = path.read_text(errors="replace").splitlines()[-lines:]
        text += [f"--- {path.name}", *tail]
    return "\n".join(text)


def _workers(kernels) -> list[int]:
    """The evaluation workers of the runs ``kernels``: their spawned pool
    processes (not the pool's resource tracker, which is a child too)."""
    return [w for k in kernels for w in children(k) if b"spawn_main" in _cmdline(w)]


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


KILLED_AT = """\
import os, signal, sys
from concurrent.futures import ProcessPoolExecutor
from bdlab.config import make_config
from bdlab.runner import Runner

where, folder, how = sys.argv[1:]


def die():
    os.kill(os.getpid(), signal.SIGKILL)


if where in ("archive_final.npz", "manifest.json"):  # the last writes
    replace = os.replace

    def replace_or_die(src, dst, *args, **kwargs):
        if os.path.basename(dst) == where and (
            where != "manifest.json" or '"status": "finished"' in open(src).read()
        ):
            die()  # the temporary file written, not yet in place
        return replace(src, dst, *args, **kwargs)

    os.replace = replace_or_die
elif where == "pool":  # the workers spawned, none of them started yet
    submit = ProcessPoolExecutor.submit

    def submit_or_die(self, *args, **kwargs):
        future = submit(self, *args, **kwargs)
        if len(self._processes) == self._max_workers:
            print(*self._processes, flush=True)
            die()
        return future

    ProcessPoolExecutor.submit = submit_or_die
if how == "new":
    config = make_config(
        "smoke", task="walker", algo="pga-me", workers=2, progress=False
    )
    Runner(config, folder).run()
else:
    Runner.resume(folder, workers=2, progress=False).run()
"""


def _run_killed_at(where: str, folder: Path, how: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", KILLED_AT, where, str(folder), how],
        capture_output=True,
        text=True,
        timeout=300,
    )


def _results(folder: Path) -> dict:
    """metrics.csv without its timing columns, and every archive snapshot's
    arrays: what a resume must reproduce bit for bit."""
    import numpy as np

    from bdlab.io import read_metrics

    metrics = read_metrics(folder / "metrics.csv")
    out = {k: v.tobytes() for k, v in metrics.items() if "time" not in k}
    for path in sorted(folder.glob("archive_*.npz")):
        with np.load(path) as data:
            out[path.name] = {k: data[k].tobytes() for k in data.files}
    return out


@pytest.mark.slow
def test_kills_in_the_last_writes_and_in_pool_start_up_resume_to_the_same_run(
    tmp_path,
):
    """A walker pga-me run with 2 workers, kill -9ed before its final archive
    and its finished manifest are moved into place and while a resumed run's
    workers are starting (they end with it), resumes to the undisturbed run's
    metrics and archives, bit for bit."""
    from bdlab.io import read_json_object

    undisturbed = tmp_path / "undisturbed"
    done = _run_killed_at("nowhere", undisturbed, "new")
    assert done.returncode == 0, done.stderr
    folder = tmp_path / "killed"
    for where, how in [
        ("archive_final.npz", "new"),
        ("pool", "resume"),
        ("manifest.json", "resume"),
    ]:
        killed = _run_killed_at(where, folder, how)
        assert killed.returncode == -signal.SIGKILL, (where, killed.stderr)
        status = read_json_object(folder / "manifest.json", "manifest")["status"]
        assert status != "finished" and (folder / "checkpoint").is_dir(), where
        if where == "pool":
            workers = [int(p) for p in killed.stdout.split()]
            assert len(workers) == 2
            deadline = time.time() + 5
            while any(map(_alive, workers)) and time.time() < deadline:
                time.sleep(0.1)
            assert not any(map(_alive, workers)), "workers outlived their run"
    done = _run_killed_at("nowhere", folder, "resume")
    assert done.returncode == 0, done.stderr
    assert read_json_object(folder / "manifest.json", "manifest")["status"] == (
        "finished"
    )
    assert len(read_json_object(folder / "manifest.json", "manifest")["resumed"]) == 3
    assert _results(folder) == _results(undisturbed)
    names = {p.name for p in folder.iterdir()} - {".lock"}
    assert names == {p.name for p in undisturbed.iterdir()} - {".lock"}


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie that no one reaps does not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"
