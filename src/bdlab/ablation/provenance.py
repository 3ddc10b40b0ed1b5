"""Where a report's runs came from: each run's commit, lock, config hash and
machines, its host and host speed, the report's manifest, and the command
that makes it again."""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import statistics
from datetime import UTC, datetime
from pathlib import Path

from bdlab.ablation.file import shipped
from bdlab.ablation.tables import markdown_table
from bdlab.calibration import TOLERANCE, compare_runs, machine_names
from bdlab.io import read_json_object
from bdlab.manifest import (
    git_state,
    lock_hash,
    package_versions,
    project_root,
    recorded_cpu_s,
)


def run_provenance(ablation, runs_dir: Path) -> list[dict]:
    """Each run's own commit, dirty flag, config hash, status and duration,
    read from its run folder."""
    runs = []
    for job in ablation.jobs():
        folder = job.folder(runs_dir)
        m = read_json_object(folder / "manifest.json", "the run's manifest")
        config = json.dumps(
            read_json_object(folder / "config.json", "the run's config")
        )
        runs.append(
            {
                "arm": job.arm.name,
                "task": job.task,
                "seed": job.seed,
                "git_sha": m.get("git_sha"),
                "git_dirty": m.get("git_dirty"),
                "lock_sha256": m.get("lock_sha256"),
                "config_sha256": hashlib.sha256(
                    json.dumps(json.loads(config), sort_keys=True).encode()
                ).hexdigest(),
                "status": m.get("status"),
                "duration_s": m.get("duration_s"),
                "cpu_s": recorded_cpu_s(m),
                "started": m.get("started"),
                "finished": m.get("finished"),
                "resumed": len(m.get("resumed", [])),
                "machines": run_machines(m),
            }
        )
    return runs


def run_machines(run_manifest: dict) -> list[str]:
    """The machine types (CPU model, torch's CPU capability) a run computed
    on: where it started and where each resume went on; "unknown" where its
    manifest predates the record (:func:`bdlab.calibration.machine_names`)."""
    return machine_names(run_manifest)


def report_manifest(ablation, started: float, parameters: dict, runs=()) -> dict:
    """The report's manifest: the report step's own provenance, and each run's."""
    root = project_root()
    commits = sorted({r["git_sha"] or "unknown" for r in runs})
    machines = sorted({m for r in runs for m in r.get("machines", [])} - {"unknown"})
    return {
        "ablation": ablation.name,
        "ablation_file": Path(ablation.path).name,
        "description": ablation.description,
        "baseline": ablation.baseline,
        "arms": [
            {"name": a.name, "label": a.label, "settings": dict(a.settings)}
            for a in ablation.arms
        ],
        "tasks": list(ablation.tasks),
        "seeds": list(ablation.seeds),
        "budget": ablation.budget,
        "parameters": parameters,
        "command": reproduce_command(ablation),
        **git_state(root),
        "lock_sha256": lock_hash(root),
        "packages": package_versions(),
        "machine_cores": os.cpu_count(),
        "started": datetime.fromtimestamp(started, UTC).isoformat(timespec="seconds"),
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "duration_s": round(datetime.now().timestamp() - started, 1),
        "runs": list(runs),
        "run_commits": commits,
        "runs_from_several_commits": len(commits) > 1,
        "run_machines": machines,
        "runs_from_several_machines": len(machines) > 1,
        "runs_dirty": any(r["git_dirty"] for r in runs),
        "runs_duration_s": round(sum(r["duration_s"] or 0 for r in runs), 1),
    }


def reproduce_command(ablation, cwd: str | os.PathLike | None = None) -> str:
    """The ``bdlab ablate`` command that makes this ablation's runs and report
    again, from ``cwd``, the folder ``bdlab ablate`` ran in (default: the
    current one), so that it works where it is printed: a file under ``cwd``
    by its path from there (``ablations/x.toml`` in a checkout or a ``bdlab
    init`` folder), a shipped one elsewhere by its name, any other by its
    path relative to ``cwd``.

    Args:
        ablation: the ablation (its ``path``, tasks, budget and seeds).
        cwd: the folder the command runs from.

    Returns:
        The command, one line.
    """
    path = Path(ablation.path).resolve()
    here = (Path.cwd() if cwd is None else Path(cwd)).resolve()
    if path.is_relative_to(here):
        name = path.relative_to(here).as_posix()
    elif path.parent == shipped("ablations").resolve():
        name = path.stem
    else:
        name = Path(os.path.relpath(path, here)).as_posix()
    words = ["bdlab", "ablate", shlex.quote(name)]
    for task in ablation.tasks:
        words += ["--task", task]
    words += ["--budget", ablation.budget]
    seeds = list(ablation.seeds)
    if seeds == list(range(len(seeds))):
        words += ["--seeds", str(len(seeds))]
    return " ".join(words)


RUN_FILES = (
    "config.json",
    "manifest.json",
    "metrics.csv",
    "reevaluation.json",
    "reevaluation.npz",
)
"""The files of a finished run that :func:`runs_fingerprint` hashes: a run
computed again has a new manifest, a re-evaluation new re-evaluation files."""


def notebook_record(
    paths: dict[str, Path], cwd: str | os.PathLike | None = None
) -> dict[str, dict]:
    """Which notebooks made the runs and the report, for the report's
    manifest.

    Args:
        paths: each notebook's name and path
            (:func:`bdlab.ablation.kernels.notebook_path`).
        cwd: the folder ``bdlab ablate`` ran in (default: the current one).

    Returns:
        name -> ``{"path", "shipped", "sha256"}``: its path from ``cwd``
        (bdlab's own outside ``cwd`` as ``<bdlab>/notebooks/<name>.py``),
        whether it is bdlab's own, and the sha256 of its text.
    """
    here = (Path.cwd() if cwd is None else Path(cwd)).resolve()
    bdlabs = shipped("notebooks").resolve()
    record = {}
    for name, path in paths.items():
        path = Path(path).resolve()
        own = path.parent == bdlabs
        if path.is_relative_to(here):
            shown = path.relative_to(here).as_posix()
        elif own:
            shown = f"<bdlab>/notebooks/{path.name}"
        else:
            shown = Path(os.path.relpath(path, here)).as_posix()
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        record[name] = {"path": shown, "shipped": own, "sha256": digest}
    return record


def runs_fingerprint(ablation, runs_dir: Path, notebooks: dict[str, dict]) -> str:
    """The sha256 of what a report of ``ablation`` is made from: the
    ablation (name, description, baseline, arms, tasks, seeds, budget,
    re-evaluation, the curves' bootstrap band, the printed reference numbers,
    the reach targets),
    bdlab's version and commit, the notebooks
    (:func:`notebook_record`'s hashes) and each run's :data:`RUN_FILES` (a
    missing one as missing). Two reports with one fingerprint show the same
    runs the same way; ``bdlab ablate`` writes no second one.

    Args:
        ablation: the ablation.
        runs_dir: the runs' folder.
        notebooks: :func:`notebook_record` of the notebooks that run.

    Returns:
        64 hex digits.
    """
    from bdlab import __version__

    def digest(path: Path) -> str | None:
        return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None

    runs = [
        [job.arm.name, job.task, job.seed]
        + [digest(job.folder(runs_dir) / name) for name in RUN_FILES]
        for job in ablation.jobs()
    ]
    what = {
        "ablation": [ablation.name, ablation.description, ablation.baseline],
        "arms": [[a.name, a.label, repr(a.settings)] for a in ablation.arms],
        "jobs": [list(ablation.tasks), list(ablation.seeds), ablation.budget],
        "reevaluate": ablation.reevaluate,
        "curve_bootstrap": ablation.curve_bootstrap,
        "code": [__version__, git_state(project_root())["git_sha"]],
        "notebooks": {name: n["sha256"] for name, n in sorted(notebooks.items())},
        "runs": runs,
    }
    # (absent where unset: the fingerprints made before these keys existed)
    if ablation.reference is not None:
        what["reference"] = repr(ablation.reference)
    if ablation.reach:
        what["reach"] = list(ablation.reach)
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()


def provenance_markdown(runs) -> str:
    """Where the runs came from, in words (for stats.md)."""
    commits = sorted({(r["git_sha"] or "unknown")[:7] for r in runs})
    dirty = sum(bool(r["git_dirty"]) for r in runs)
    total = sum(r["duration_s"] or 0 for r in runs)
    cpu = [r.get("cpu_s") for r in runs if r.get("cpu_s") is not None]
    some = ""
    if len(cpu) < len(runs):
        some = f" in the {len(cpu)} of {len(runs)} runs that recorded it"
    cpu_text = ""
    if cpu:
        cpu_text = (
            f" ({sum(cpu) / 3600:.2f} CPU-hours{some}: run time also counts waits "
            "for a busy core and pauses)"
        )
    made = f"commit {commits[0]}"
    if len(commits) > 1:
        made = (
            f"{len(commits)} commits ({', '.join(commits)}): the runs came from "
            "several commits"
        )
    text = f"{len(runs)} runs, {total / 3600:.2f} h of run time in all{cpu_text}, made at {made}"
    if dirty:
        text += f"; {dirty} of them from a checkout with uncommitted changes"
    machines = sorted({m for r in runs for m in r.get("machines", [])} - {"unknown"})
    if len(machines) == 1:
        text += f"; computed on {machines[0]}"
    elif machines:
        text += (
            f"; computed on {len(machines)} machine types ({', '.join(machines)}): "
            "torch's arithmetic differs between CPU instruction sets, so runs of "
            "one config on two of them are two samples, not one result"
        )
    unknown = sum("unknown" in r.get("machines", ["unknown"]) for r in runs)
    if unknown:
        text += f"; {unknown} of them did not record their machine"
    return text + "."


def run_compute(ablation, runs_dir: Path, task: str) -> dict[tuple[str, int], dict]:
    """:func:`bdlab.calibration.compare_runs` of ``task``'s runs, read from
    their manifests.

    Args:
        ablation: the ablation.
        runs_dir: the runs' folder.
        task: the task.

    Returns:
        ``(arm, seed)`` -> ``{"host", "cpu_s", "speed", "calibrated_cpu_s",
        "why_not"}``.
    """
    return compare_runs(
        {
            (job.arm.name, job.seed): read_json_object(
                job.folder(runs_dir) / "manifest.json", "the run's manifest"
            )
            for job in ablation.jobs()
            if job.task == task
        }
    )


def host_letters(hosts) -> dict[str, str]:
    """One short name per host, in order of first appearance: host A, B, ..."""
    names = list(dict.fromkeys(hosts))
    return {h: f"host {chr(ord('A') + i)}" for i, h in enumerate(names)}


def compute_lines(ablation, runs_dir: Path, task: str) -> list[str]:
    """stats.md's lines on where ``task``'s times come from: the hosts (wall
    and CPU seconds of runs on different hosts measure the hosts as much as
    the arms) and the equal-compute view (CPU seconds on the calibrated
    scale, for the runs whose host speeds agree).

    Args:
        ablation: the ablation.
        runs_dir: the runs' folder.
        task: the task.

    Returns:
        Markdown lines, ending in an empty line.
    """
    runs = run_compute(ablation, runs_dir, task)
    lines = ["#### Hosts and equal compute", "", *_host_lines(ablation, runs)]
    if all(r["speed"] is None for r in runs.values()):
        return lines + [
            f"None of these {len(runs)} runs recorded a host calibration (they "
            "predate it): their CPU seconds cannot be put on one scale across "
            "hosts, so no calibrated (equal-compute) view is drawn.",
            "",
        ]
    return lines + _calibrated_lines(ablation, runs) + [""]


def _host_lines(ablation, runs: dict[tuple[str, int], dict]) -> list[str]:
    """The hosts of ``runs`` (:func:`run_compute`): one sentence when they
    name one machine, else a sentence and one line per host with its runs
    per arm; ending in an empty line."""
    letters = host_letters(r["host"] for r in runs.values())
    if len(letters) == 1:
        return [
            f"All {len(runs)} runs name one machine ({next(iter(letters))}), "
            "but hosts of one machine type can still differ in speed by up to "
            "about 2x, which only a host calibration tells apart.",
            "",
        ]
    lines = [
        f"The {len(runs)} runs came from {len(letters)} hosts: their wall and "
        "CPU times measure the hosts as much as the arms, so the wall-time "
        "figure draws each host apart (one line style each).",
        "",
    ]
    for host, letter in letters.items():
        per_arm = [
            f"{arm.name} "
            f"{sum(k[0] == arm.name and r['host'] == host for k, r in runs.items())}"
            for arm in ablation.arms
        ]
        lines.append(f"- {letter}: {host} (runs per arm: {', '.join(per_arm)})")
    return lines + [""]


def _calibrated_lines(ablation, runs: dict[tuple[str, int], dict]) -> list[str]:
    """The equal-compute view of ``runs`` (:func:`run_compute`): what the
    calibrated scale is, a table of each arm's medians over its runs on the
    scale, and why each other run is not on it."""
    lines = [
        "Calibrated CPU time: a run's CPU seconds times its host's speed "
        "(bdlab.calibration; 1.0 is the reference host), in reference-host "
        f"seconds; only for runs whose host speeds agree within {TOLERANCE:.0%} "
        "(largest over smallest), each steady from its start to its end. "
        "Median over those runs:",
        "",
    ]
    header = [
        "arm",
        "runs on the scale",
        "host speed",
        "CPU time (s)",
        "calibrated CPU time (s)",
    ]
    cells = [_calibrated_row(arm.name, runs) for arm in ablation.arms]
    lines += markdown_table(header, cells)
    left_out = [(k, r["why_not"]) for k, r in runs.items() if r["why_not"] is not None]
    if left_out:
        lines += ["", "Not on the calibrated scale:", ""]
        lines += [f"- `{arm}` seed {seed}: {why}" for (arm, seed), why in left_out]
    return lines


def _calibrated_row(arm: str, runs: dict[tuple[str, int], dict]) -> list[str]:
    """``arm``'s row of the calibrated table: its runs on the scale (of its
    runs), and their median host speed, CPU and calibrated CPU seconds ("-"
    when none is on the scale)."""
    mine = [r for k, r in runs.items() if k[0] == arm]
    kept = [r for r in mine if r["why_not"] is None]

    def median(key):
        return f"{statistics.median(r[key] for r in kept):,.2f}" if kept else "-"

    return [
        arm,
        f"{len(kept)} of {len(mine)}",
        median("speed"),
        median("cpu_s"),
        median("calibrated_cpu_s"),
    ]
