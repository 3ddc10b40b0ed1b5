"""How much of a stochastic task's QD-score is luck: re-evaluating an archive.

On a stochastic task (``walker``, ``ant``, ``halfcheetah``, ``hopper``: the
joints start at U(-0.1, 0.1)) each evaluation is one rollout, as in the thesis,
and an elite keeps its cell with the best draw any genome made there. So the
recorded QD-score is optimistic. :func:`reevaluate` rolls every elite of a
run's final archive out ``rollouts`` more times from fresh reset seeds (the
seed tree's ``reevaluation`` stream, addressed by cell and rollout, so the
result depends only on the run) and measures

* the **expected QD-score**: the sum of each elite's mean fitness, in the
  cell it holds;
* the **corrected QD-score** and coverage: the archive rebuilt from each
  elite's mean fitness and mean descriptor (elites whose mean lands in one
  cell compete again), the reproducibility-corrected archive of the QD
  literature (Flageat and Cully's "uncertain QD");
* the spread: the median over elites of the (sample) standard deviation of
  fitness over rollouts, and the share of rollouts that land in the elite's
  own cell.

Each QD-score comes raw (the sum of fitness) and offset (QDax's: each elite's
fitness plus the task's ``qd_offset``), which is the one to compare when
fitness can be negative: there, losing a cell raises a raw sum.

Re-evaluation never changes the run and never counts against its budget; its
cost (episodes, env steps, seconds) is written beside the result. On a
deterministic task every rollout repeats the recorded episode, so expected
and corrected equal the recorded QD-score (a test checks it).

    >>> reevaluation_seeds(0, cells=[3], rollouts=2).tolist()
    [[2818902817, 937655207]]
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from bdlab import seeding
from bdlab.archive import Archive
from bdlab.io import (
    RunFolderError,
    check_npz,
    check_writable,
    read_json_object,
    save_npz,
    write_json,
)

SUMMARY = "reevaluation.json"
"""The summary a re-evaluation writes into the run folder."""
ARRAYS = "reevaluation.npz"
"""Its per-elite results: cells, fitness and descriptors of every rollout."""


class ReevaluationError(ValueError):
    """A run folder or setting a re-evaluation cannot use."""


def reevaluation_seeds(run_seed: int, cells, rollouts: int) -> np.ndarray:
    """Reset seeds ``(len(cells), rollouts)`` of the re-evaluation rollouts."""
    return np.array(
        [
            [
                int(
                    seeding.seed_sequence(
                        run_seed, "reevaluation", int(c), r
                    ).generate_state(1)[0]
                )
                for r in range(rollouts)
            ]
            for c in cells
        ],
        dtype=np.int64,
    ).reshape(len(cells), rollouts)


MAX_ROLLOUTS = 1000
"""The most rollouts per elite a re-evaluation takes."""


def _check(folder: Path, rollouts) -> None:
    if (
        isinstance(rollouts, bool)
        or not isinstance(rollouts, int)
        or not 1 <= rollouts <= MAX_ROLLOUTS
    ):
        raise ReevaluationError(
            f"rollouts = {rollouts!r} must be an integer from 1 to {MAX_ROLLOUTS} "
            "(rollouts per elite)"
        )
    if not (folder / "archive_final.npz").is_file():
        raise ReevaluationError(
            f"{folder} has no archive_final.npz: re-evaluation needs a finished "
            "run's folder"
        )


def archive_digest(folder) -> str:
    """sha256 of a run's ``archive_final.npz`` (what a re-evaluation measured);
    for a results-only copy (:mod:`bdlab.slim`), that of the run it was made
    from, which its manifest records."""
    import hashlib

    folder = Path(folder)
    manifest = folder / "manifest.json"
    if manifest.is_file():
        try:
            slimmed = read_json_object(manifest, "the run's manifest").get("slimmed")
        except RunFolderError:
            slimmed = None
        if isinstance(slimmed, dict) and slimmed.get("archive_final_sha256"):
            return slimmed["archive_final_sha256"]
    return hashlib.sha256((folder / "archive_final.npz").read_bytes()).hexdigest()


def _load(folder: Path):
    """The run's config, task, policy shape and final archive, or a
    :class:`ReevaluationError` saying what is wrong with the folder."""
    import zipfile

    from bdlab.config import ConfigError, RunConfig
    from bdlab.policy import policy_shape_for
    from bdlab.tasks import TaskError

    try:
        config = RunConfig.from_dict(
            read_json_object(folder / "config.json", "the run's config")
        )
        task = config.task_spec()
    except (RunFolderError, ConfigError, TaskError, TypeError) as err:
        raise ReevaluationError(f"{folder}: {err}") from None
    path = folder / "archive_final.npz"
    try:
        archive = Archive.load(check_npz(path))
    except RunFolderError as err:  # not numpy's allow_pickle advice
        reason = str(err).removeprefix(f"{path} is ").removeprefix(f"{path} ")
        raise ReevaluationError(
            f"{path} cannot be read as an archive: {reason}"
        ) from None
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise ReevaluationError(
            f"{folder / 'archive_final.npz'} cannot be read as an archive: {err}"
        ) from None
    if archive.results_only:
        raise ReevaluationError(
            f"{folder} is a results-only copy (bdlab slim): its archive has no "
            "policies to roll out; re-evaluate the run it was made from"
        )
    if archive.descriptor_dim != task.descriptor_dim:
        raise ReevaluationError(
            f"{folder}: the archive has {archive.descriptor_dim}-D cells but task "
            f"{task.name!r} has {task.descriptor_dim}-D descriptors"
        )
    return config, task, policy_shape_for(task, config.policy_hidden), archive


def reevaluate(folder, rollouts: int = 10, workers: int = 1) -> dict:
    """Re-evaluate the final archive of the run in ``folder`` (see the module
    docstring) and write :data:`SUMMARY` and :data:`ARRAYS` there.

    Args:
        folder: a finished run's folder.
        rollouts: rollouts per elite, 1 to :data:`MAX_ROLLOUTS`.
        workers: evaluation processes (never changes the result).

    Returns:
        The summary written to :data:`SUMMARY`: :func:`summarise`'s numbers,
        the rollouts, the task, the archive's digest and the cost.

    Raises:
        ReevaluationError: the folder or ``rollouts`` cannot be used, the
            rollouts failed or were not finite, or the results cannot be
            written (nothing is written then).
    """
    folder = Path(folder)
    _check(folder, rollouts)
    digest = archive_digest(folder)
    config, task, shape, archive = _load(folder)
    try:  # before the rollouts: a read-only folder wastes no compute
        check_writable(folder, "the re-evaluation")
    except RunFolderError as err:
        raise ReevaluationError(str(err)) from None
    cells = np.flatnonzero(archive.filled)
    seeds = reevaluation_seeds(config.seed, cells, rollouts)
    genomes = np.repeat(archive.genomes[cells], rollouts, axis=0)
    start, cpu_start = time.perf_counter(), time.process_time()
    results = _roll_out(folder, task, shape, genomes, seeds.reshape(-1), workers)
    wall_s = time.perf_counter() - start
    fitness, descriptors = _per_elite(folder, cells, results, rollouts, task)
    summary = summarise(archive, cells, fitness, descriptors, task.qd_offset)
    summary |= {
        "rollouts": rollouts,
        "task": task.name,
        "archive_sha256": digest,
        "cost": {
            "episodes": int(len(cells) * rollouts),
            "env_steps": results.env_steps,
            "wall_s": round(wall_s, 2),
            "main_cpu_s": round(time.process_time() - cpu_start, 2),
            "workers": workers,
            "counted_in_budget": False,
        },
    }
    _write(folder, summary, cells, archive.fitness[cells], fitness, descriptors)
    return summary


def _roll_out(folder: Path, task, shape, genomes, seeds, workers: int):
    """The evaluation results of ``genomes (n * rollouts, genome_dim)`` from
    reset ``seeds (n * rollouts,)`` on ``workers`` processes, or a
    :class:`ReevaluationError` when the evaluation fails."""
    from bdlab.evaluation import EvaluationError, Evaluator

    try:
        with Evaluator(task, shape, workers=workers) as evaluate:
            return evaluate(genomes, seeds, collect=False)
    except EvaluationError as err:
        raise ReevaluationError(f"{folder}: re-evaluation failed: {err}") from None


def _per_elite(folder: Path, cells, results, rollouts: int, task):
    """``(fitness (n, rollouts), descriptors (n, rollouts, d))`` of the
    rollouts ``results`` of the elites in ``cells (n,)`` on ``task``; a
    :class:`ReevaluationError` names the cells of any non-finite one."""
    n, d = len(cells), task.descriptor_dim
    fitness = results.fitness.reshape(n, rollouts)
    descriptors = results.descriptors.reshape(n, rollouts, d)
    bad = ~(
        np.isfinite(fitness).all(axis=1) & np.isfinite(descriptors).all(axis=(1, 2))
    )
    if bad.any():
        raise ReevaluationError(
            f"{folder}: non-finite fitness or descriptors in the rollouts of "
            f"cells {cells[bad][:10].tolist()}; nothing written"
        )
    return fitness, descriptors


def _write(folder: Path, summary, cells, recorded, fitness, descriptors) -> None:
    """:data:`ARRAYS` first, then :data:`SUMMARY` (a summary is only ever
    beside its arrays); a :class:`ReevaluationError` when they cannot be."""
    try:
        save_npz(
            folder / ARRAYS,
            cells=cells,
            recorded_fitness=recorded,
            fitness=fitness,
            descriptors=descriptors,
        )
        write_json(folder / SUMMARY, summary)
    except OSError as err:
        raise ReevaluationError(
            f"{folder}: the re-evaluation cannot be written "
            f"({err.strerror or err}); no summary was written"
        ) from None


def summarise(archive: Archive, cells, fitness, descriptors, qd_offset=0.0) -> dict:
    """The summary of re-evaluation results ``fitness (n, rollouts)`` and
    ``descriptors (n, rollouts, d)`` of the elites in ``cells`` of ``archive``."""
    cells = np.asarray(cells, dtype=np.int64)
    mean_fitness = fitness.mean(axis=1)
    mean_descriptor = descriptors.mean(axis=1)
    corrected = archive.empty_like()
    if len(cells):
        corrected.add(
            genomes=archive.genomes[cells],
            descriptors=mean_descriptor,
            fitness=mean_fitness,
        )
    own = archive.index_of(descriptors.reshape(-1, archive.descriptor_dim))
    own = own.reshape(fitness.shape) == cells[:, None]
    n, rollouts = fitness.shape
    recorded = archive.fitness[cells]
    kept = corrected.fitness[corrected.filled]

    def median(x):
        return float(np.median(x)) if len(x) else math.nan

    spread = fitness.std(axis=1, ddof=1) if rollouts > 1 else np.zeros(n)
    return {
        "elites": n,
        "qd_score_recorded": float(recorded.sum()),
        "qd_score_expected": float(mean_fitness.sum()),
        "qd_score_corrected": float(kept.sum()),
        "qd_score_offset_recorded": float((recorded + qd_offset).sum()),
        "qd_score_offset_expected": float((mean_fitness + qd_offset).sum()),
        "qd_score_offset_corrected": float((kept + qd_offset).sum()),
        "qd_offset_per_cell": float(qd_offset),
        "coverage_recorded": archive.coverage,
        "coverage_corrected": corrected.coverage,
        "median_fitness_std": median(spread),
        "median_recorded_minus_mean": median(recorded - mean_fitness),
        "share_in_own_cell": float(own.mean()) if n else math.nan,
    }


def load_summary(folder) -> dict | None:
    """A run's re-evaluation summary, or None when it has none."""
    path = Path(folder) / SUMMARY
    if not path.exists():
        return None
    try:
        return read_json_object(path, "the run's re-evaluation")
    except RunFolderError:
        return None


def needs_reevaluation(folder, rollouts: int) -> bool:
    """True unless ``folder`` holds a re-evaluation with ``rollouts`` rollouts
    of its current final archive (the digest it recorded) and its arrays."""
    summary = load_summary(folder)
    if summary is None or summary.get("rollouts") != rollouts:
        return True
    if not (Path(folder) / ARRAYS).is_file():
        return True
    return summary.get("archive_sha256") != archive_digest(folder)
