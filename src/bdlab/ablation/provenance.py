"""Where a report's runs came from: each run's commit, lock, config hash and
machines, the report's manifest, and the command that makes it again."""

from __future__ import annotations

import hashlib
import json
import os
from datetime import UTC, datetime
from pathlib import Path

from bdlab.ablation.file import shipped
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
    manifest predates the record."""
    records = [run_manifest, *(run_manifest.get("resumed") or [])]
    names = []
    for r in records:
        if r.get("cpu_model") is None and r.get("torch_cpu_capability") is None:
            name = "unknown"
        else:
            name = (
                f"{r.get('cpu_model') or '?'} ({r.get('torch_cpu_capability') or '?'})"
            )
        if name not in names:
            names.append(name)
    return names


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


def reproduce_command(ablation) -> str:
    """The ``bdlab ablate`` command that makes this ablation's runs and report
    again: a shipped file by its path in the checkout (or, from an installed
    package, by its name), any other by its file name."""
    path = Path(ablation.path)
    root = project_root()
    folder = path.resolve().parent
    if root is not None and folder == (root / "ablations").resolve():
        name = f"ablations/{path.name}"
    elif folder == shipped("ablations").resolve():
        name = path.stem
    else:
        name = path.name
    words = ["bdlab", "ablate", name]
    for task in ablation.tasks:
        words += ["--task", task]
    words += ["--budget", ablation.budget]
    seeds = list(ablation.seeds)
    if seeds == list(range(len(seeds))):
        words += ["--seeds", str(len(seeds))]
    return " ".join(words)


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
