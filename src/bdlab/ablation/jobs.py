"""An ablation's runs on disk: their states, donors to copy, re-evaluation.

A job's folder is new, holds a finished run, a resumable one (a
checkpoint), one stopped before its first checkpoint ('restart'), or a run
of another config (refused, never overwritten). A finished run of another
ablation with the same result-affecting config is a donor: it is copied
instead of run again.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

from bdlab.ablation.file import Ablation, AblationError, Job, job_config


def job_state(job: Job, runs_dir: Path) -> str:
    """The state of ``job``'s run folder.

    Args:
        job: the job.
        runs_dir: the runs' folder.

    Returns:
        'finished', 'resumable' (a checkpoint), 'restart' (started, stopped
        before its first checkpoint) or 'new'.

    Raises:
        AblationError: the folder holds a run of another config (it is never
            overwritten), or its files cannot be read.
    """
    folder = job.folder(runs_dir)
    wanted = json.loads(json.dumps(job_config(job).to_dict()))
    if not (folder / "config.json").exists():
        return "new"
    from bdlab.checkpoint import comparable
    from bdlab.io import RunFolderError, read_json_object

    hint = "; move that folder away, or choose another --runs-dir"
    try:
        saved = read_json_object(folder / "config.json", "the run's config", hint)
        manifest = folder / "manifest.json"
        status = None
        if manifest.exists():
            status = read_json_object(manifest, "the run's manifest", hint).get(
                "status"
            )
    except RunFolderError as err:
        raise AblationError(str(err)) from None
    if comparable(saved) != comparable(wanted):
        raise AblationError(
            f"{folder} holds a run of another config; it is never overwritten "
            "(choose another --runs-dir, or move that folder)"
        )
    if status == "finished":
        return "finished"
    if (folder / "checkpoint" / "latest.json").exists():
        return "resumable"
    return "restart"


def find_donor(job: Job, runs_dir: Path) -> Path | None:
    """A finished run of another ablation under ``runs_dir`` with the same
    result-affecting config as ``job`` (same task, seed, budget and settings):
    its results are the ones ``job`` would compute, so
    :func:`bdlab.ablation.run.run_ablation` copies it instead of running ``job``
    again.

    Args:
        job: the job.
        runs_dir: the runs' folder.

    Returns:
        The donor's folder, or None when there is none.
    """
    from bdlab.checkpoint import comparable
    from bdlab.io import RunFolderError, read_json_object

    own = job.folder(runs_dir).resolve()
    wanted = comparable(json.loads(json.dumps(job_config(job).to_dict())))
    pattern = f"*/{job.task}/{job.ablation.budget}/*/s{job.seed}/manifest.json"
    for manifest in sorted(Path(runs_dir).glob(pattern)):
        folder = manifest.parent
        if folder.resolve() == own:
            continue
        try:
            if (
                read_json_object(manifest, "a run's manifest").get("status")
                != "finished"
            ):
                continue
            saved = read_json_object(folder / "config.json", "a run's config")
        except (RunFolderError, OSError):
            continue  # unreadable: not a donor (its own ablation reports it)
        if comparable(saved) == wanted and not _links_in(folder):
            return folder  # one holding a link is no donor: links are not copied
    return None


def _links_in(folder: Path) -> list[Path]:
    """The symbolic links in ``folder`` (at any depth) and its notebook."""
    links = [p for p in folder.rglob("*") if p.is_symlink()]
    executed = folder.with_suffix(".run_experiment.ipynb")
    return links + ([executed] if executed.is_symlink() else [])


def copy_run(donor: Path, folder: Path, runs_dir: Path) -> None:
    """Copy the finished run ``donor`` (and its executed notebook) to
    ``folder``, which must not exist, atomically: a copy stopped halfway
    leaves only ``<folder>.copying``, removed by the next attempt. The copy's
    manifest names its origin (``copied_from``: the donor's folder relative
    to ``runs_dir``, so that no machine path is recorded)."""
    import shutil

    from bdlab.io import read_json_object, write_json

    folder.parent.mkdir(parents=True, exist_ok=True)
    partial = folder.with_name(folder.name + ".copying")
    if partial.exists():
        shutil.rmtree(partial)
    shutil.copytree(  # a link is copied as a link, never what it points to
        donor, partial, symlinks=True, ignore=shutil.ignore_patterns(".lock")
    )
    manifest = read_json_object(partial / "manifest.json", "the copied manifest")
    manifest["copied_from"] = donor.resolve().relative_to(runs_dir.resolve()).as_posix()
    write_json(partial / "manifest.json", manifest)
    executed = donor.with_suffix(".run_experiment.ipynb")
    if executed.exists():
        shutil.copy2(
            executed, folder.with_suffix(".run_experiment.ipynb"), follow_symlinks=False
        )
    os.rename(partial, folder)


def reevaluate_runs(
    ablation: Ablation, runs_dir: Path, workers: int = 1, log: Callable = print
) -> None:
    """Re-evaluate the final archive of every run of ``ablation`` on a
    stochastic task (``ablation.reevaluate`` rollouts per elite), skipping runs
    that hold a current re-evaluation; nothing when ``reevaluate`` is 0.

    Args:
        ablation: the ablation whose runs to re-evaluate.
        runs_dir: the runs' folder.
        workers: evaluation worker processes.
        log: where progress lines go.

    Raises:
        ReevaluationError: a run whose archive cannot be re-evaluated
            (:func:`bdlab.reevaluation.reevaluate`).
    """
    from bdlab.reevaluation import needs_reevaluation, reevaluate
    from bdlab.tasks import get_task

    if not ablation.reevaluate:
        return
    jobs = [
        job
        for job in ablation.jobs()
        if get_task(job.task).stochastic
        and needs_reevaluation(job.folder(runs_dir), ablation.reevaluate)
    ]
    for i, job in enumerate(jobs, 1):
        summary = reevaluate(job.folder(runs_dir), ablation.reevaluate, workers)
        log(
            f"  re-evaluated [{i}/{len(jobs)}] {job.arm.name} {job.task} seed "
            f"{job.seed}: {summary['elites']} elites x {ablation.reevaluate}, "
            f"{summary['cost']['wall_s']:.0f} s"
        )


def refuse_copies_that_cannot_be_reevaluated(ablation, jobs, states, runs_dir):
    """An :class:`AblationError` (before any compute) when the ablation will
    re-evaluate a finished run that is a results-only copy (``bdlab slim``)
    without that re-evaluation: it has no policies to roll out."""
    from bdlab.slim import needs_policies
    from bdlab.tasks import get_task

    if not ablation.reevaluate:
        return
    blocked = [
        job.folder(runs_dir)
        for job in jobs
        if states[job] == "finished"
        and get_task(job.task).stochastic
        and needs_policies(job.folder(runs_dir), ablation.reevaluate)
    ]
    if blocked:
        more = f" (and {len(blocked) - 1} more)" if len(blocked) > 1 else ""
        raise AblationError(
            f"{blocked[0]}{more} is a results-only copy (bdlab slim) without the "
            f"re-evaluation this ablation needs (reevaluate = {ablation.reevaluate}"
            "): it has no policies to roll out; move it away to run it again"
        )
