"""Running an ablation: every job, then its report (the top room).

:func:`run_ablation` executes ``notebooks/run_experiment`` once per
(arm, task, seed) with papermill, each in its own kernel process, at most
``jobs`` at a time; a run folder that already holds a finished run of the
same config is skipped, an interrupted one resumes from its checkpoint, and
a finished run of another ablation with the same config is copied. Then
``notebooks/ablation_report`` turns the runs into a versioned report
(:mod:`bdlab.ablation.publish`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import statistics
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future, ThreadPoolExecutor, as_completed
from pathlib import Path

from bdlab.ablation.file import NOTEBOOKS, Ablation, Job
from bdlab.ablation.jobs import (
    copy_run,
    find_donor,
    job_state,
    reevaluate_runs,
    refuse_copies_that_cannot_be_reevaluated,
)
from bdlab.ablation.kernels import execute_notebook, notebook_path
from bdlab.ablation.publish import (
    finalise_report,
    new_report_folder,
    report_identity,
    report_step,
    up_to_date_report,
)
from bdlab.stopping import StopRequests


class AblationInterrupted(RuntimeError):
    """An ablation stopped by SIGINT or SIGTERM: no report was written."""


class _KernelStopRequests:
    """SIGINT / SIGTERM handling of a local ablation (a :class:`StopRequests`
    while entered): the first signal stops queued runs from starting and sends
    SIGTERM to the running runs' kernels, which checkpoint after their current
    generation and stop (a second SIGINT interrupts at once). A kernel that
    starts just after the signal gets SIGTERM too."""

    def __init__(self) -> None:
        self.requests = StopRequests(
            "stopping the ablation (running runs checkpoint first)",
            on_request=self._terminate_kernels,
        )
        self.kernels: set[int] = set()
        self.lock = threading.Lock()

    @property
    def signal(self) -> str | None:
        """The name of the signal that asked to stop, or None."""
        return self.requests.signal

    def __enter__(self) -> _KernelStopRequests:
        self.requests.__enter__()
        return self

    def __exit__(self, *exc_info) -> None:
        self.requests.__exit__(*exc_info)

    def started(self, pid: int) -> None:
        """Track the kernel process ``pid`` (SIGTERM at once after a stop)."""
        with self.lock:
            self.kernels.add(pid)
            if self.signal:  # started just as the signal came
                _terminate(pid)

    def _terminate_kernels(self) -> None:
        with self.lock:
            for pid in self.kernels:
                _terminate(pid)


def _terminate(pid: int) -> None:
    """SIGTERM to ``pid``, unless it has ended."""
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGTERM)


def _run_job(
    job: Job,
    runs_dir: Path,
    workers: int,
    state: str,
    stop: _KernelStopRequests | None = None,
) -> None:
    """Run one job (its state from :func:`job_state`) with
    ``notebooks/run_experiment`` (the working folder's or bdlab's:
    :func:`bdlab.ablation.kernels.notebook_path`), its executed notebook
    beside its folder. The notebook gets the job's config whole, as one JSON
    parameter."""
    if stop is not None and stop.signal:
        raise AblationInterrupted("not started")
    folder = job.folder(runs_dir)
    if state == "restart":  # started, stopped before its first checkpoint
        import shutil

        from bdlab.io import RunLock

        # never delete a folder that a live run holds (raises, naming it)
        RunLock(folder).acquire("it is still running; wait for it").release()
        print(
            f"bdlab: {folder} stopped before its first checkpoint; starting it again",
            file=sys.stderr,
        )
        shutil.rmtree(folder)
    parameters = {
        "config": json.dumps(job.config.to_dict()),
        "out": str(folder.resolve()),
        "workers": workers,
        "progress": False,
    }
    executed = folder.with_suffix(".run_experiment.ipynb")  # beside the run folder
    source = notebook_path("run_experiment", job.ablation.path)
    execute_notebook(
        "run_experiment", executed, parameters, stop=stop, folder=source.parent
    )


def run_ablation(
    ablation: Ablation,
    runs_dir: str | os.PathLike = "runs/ablations",
    reports_dir: str | os.PathLike = "runs/reports",
    jobs: int = 1,
    workers: int | None = None,
    report: bool = True,
    log: Callable[[str], object] = print,
    executor: Executor | None = None,
) -> Path | None:
    """Run every job of ``ablation`` (skipping finished ones), then its report.

    The notebooks are the working folder's when it has them (``lab/notebooks/``
    for ``lab/ablations/x.toml``), else bdlab's
    (:func:`bdlab.ablation.kernels.notebook_path`). When every run was
    finished already and a report of exactly these runs exists (the same
    fingerprint, :func:`bdlab.ablation.publish.up_to_date_report`), it logs
    one line, "up to date: <report>", and writes nothing.

    Jobs run in a local pool of ``jobs`` threads, each starting its own kernel
    process, or, given a ``concurrent.futures`` ``executor`` (a Dask cluster's),
    as tasks on it; the runs' folders must then be on a file system that the
    executor's workers share.

    Args:
        ablation: the ablation (:func:`bdlab.ablation.file.load_ablation`).
        runs_dir: where the runs go.
        reports_dir: where the report and its ``index.md`` go.
        jobs: runs at a time (local pool).
        workers: evaluation workers per run (default: cores / jobs).
        report: whether to write the report after the runs.
        log: called with each progress line.
        executor: a ``concurrent.futures`` executor to run the jobs on.

    Returns:
        The report folder (the existing one when up to date); None with
        ``report=False``.

    Raises:
        AblationError: a folder holds a run of another config, or a run that
            must be re-evaluated is a results-only copy (before any compute).
        RuntimeError: some runs failed (no report written).
        AblationInterrupted: SIGINT or SIGTERM stopped it (no report written).
    """
    runs_dir = Path(runs_dir).resolve()
    ablation = dataclasses.replace(ablation, path=str(Path(ablation.path).resolve()))
    states, copied = _states(ablation, runs_dir)
    todo = [job for job in ablation.jobs() if states[job] != "finished"]
    if report and not todo and not copied:
        current = up_to_date_report(
            Path(reports_dir), ablation, _identity(ablation, runs_dir)
        )
        if current is not None:
            log(f"up to date: {current}")
            return current
    workers = workers or max(1, (os.cpu_count() or 1) // max(1, jobs))
    log(_plan(ablation, len(states), len(todo), copied, jobs, workers))
    start = time.time()
    stop = _KernelStopRequests() if executor is None else None
    with stop or contextlib.nullcontext():
        failures = _run_jobs(todo, states, runs_dir, workers, jobs, stop, executor, log)
    _raise_unless_finished(ablation, runs_dir, failures, stop)
    reevaluate_runs(ablation, runs_dir, workers=max(1, jobs) * workers, log=log)
    if not report:
        return None
    folder = _write_report(ablation, runs_dir, Path(reports_dir), start)
    log(f"report: {folder}")
    return folder


def _plan(
    ablation: Ablation, runs: int, todo: int, copied: int, jobs: int, workers: int
) -> str:
    """The line that opens an ablation's log: its runs, how many are
    finished (``copied`` of them from other ablations), how they run, and
    which notebooks are the working folder's own (when any is)."""
    reused = f", {copied} of them copied from other ablations' identical runs"
    own = [
        path
        for name in ("run_experiment", "ablation_report")
        if (path := notebook_path(name, ablation.path)).parent != NOTEBOOKS.resolve()
    ]
    mine = ""
    if own:
        folder = own[0].parent
        here = Path.cwd().resolve()
        shown = folder.relative_to(here) if folder.is_relative_to(here) else folder
        mine = f"; the working folder's {' and '.join(p.name for p in own)} ({shown})"
    return (
        f"ablation {ablation.name}: {runs} runs "
        f"({runs - todo} finished already{reused if copied else ''}), "
        f"{jobs} at a time, {workers} evaluation worker(s) each{mine}"
    )


def _states(ablation: Ablation, runs_dir: Path) -> tuple[dict[Job, str], int]:
    """Each job's state (a folder of another config is refused first), after
    copying the runs that other ablations finished with the same config;
    and how many were copied."""
    states = {job: job_state(job, runs_dir) for job in ablation.jobs()}
    copied = 0
    for job in ablation.jobs():  # a run another ablation finished is copied, not rerun
        if states[job] == "new" and (donor := find_donor(job, runs_dir)):
            copy_run(donor, job.folder(runs_dir), runs_dir)
            states[job] = "finished"
            copied += 1
    refuse_copies_that_cannot_be_reevaluated(
        ablation, ablation.jobs(), states, runs_dir
    )
    return states, copied


def _run_jobs(
    todo: list[Job],
    states: dict[Job, str],
    runs_dir: Path,
    workers: int,
    jobs: int,
    stop: _KernelStopRequests | None,
    executor: Executor | None,
    log: Callable[[str], object],
) -> list[tuple[str, Exception]]:
    """Run ``todo`` on ``executor`` or a local pool of ``jobs`` threads,
    logging each outcome with the ablation's progress (:class:`Progress`);
    returns the failures as ``(label, error)``. After a stop request no
    queued job starts."""
    start = time.time()
    failures = []
    progress = Progress(states, runs_dir)
    pool = executor or ThreadPoolExecutor(max_workers=jobs)
    try:
        futures = {
            pool.submit(_run_job, job, runs_dir, workers, states[job], stop): job
            for job in todo
        }
        for done, future in enumerate(as_completed(futures), 1):
            if future.cancelled():
                continue
            job = futures[future]
            counter = f"  [{done}/{len(todo)}] "
            outcome = _outcome(future, job, stop, failures, start)
            progress.ended(job, finished=outcome.startswith("done"))
            running = sum(f.running() for f in futures if not f.done())
            log(f"{counter}{_label(job)}: {outcome}; {progress.line(running)}")
            if stop is not None and stop.signal:
                for other in futures:
                    other.cancel()  # queued runs never start
    finally:
        if executor is None:
            pool.shutdown()
    return failures


def _label(job: Job) -> str:
    return f"{job.arm.name} {job.task} seed {job.seed}"


def _outcome(
    future: Future,
    job: Job,
    stop: _KernelStopRequests | None,
    failures: list[tuple[str, Exception]],
    start: float,
) -> str:
    """How ``job``'s ``future`` ended, in words; a failure (not a stop) joins
    ``failures``."""
    try:
        future.result()
        return f"done ({time.time() - start:.0f} s so far)"
    except Exception as err:  # noqa: BLE001 - report every failed run, then stop
        if stop is not None and stop.signal:
            return f"stopped ({stop.signal})"
        failures.append((_label(job), err))
        return f"FAILED: {str(err).splitlines()[-1]}"


class Progress:
    """An ablation's progress as its runs end: how many are done, running
    and left to start, and the CPU time the unfinished ones need, estimated
    from the finished runs of the same arm and task (the ablation has one
    budget).

    The estimate of an unfinished run is the median CPU seconds (its
    manifest's ``cpu_s``) of the finished runs of its arm and task, those
    finished before this ablate and those finished since; a running run
    counts whole. A run whose arm and task have no finished run yet has no
    estimate, and the line says so.

    Args:
        states: every job's state when the ablation started
            (:func:`bdlab.ablation.jobs.job_state`).
        runs_dir: the runs' folder.
    """

    def __init__(self, states: dict[Job, str], runs_dir: Path) -> None:
        self.runs_dir = runs_dir
        self.unfinished = [job for job, state in states.items() if state != "finished"]
        self.done = 0
        self.cpu_s: dict[tuple[str, str], list[float]] = {}
        for job, state in states.items():
            if state == "finished":
                self._record(job)

    def _record(self, job: Job) -> None:
        """Add ``job``'s CPU seconds (from its manifest) to its arm's and
        task's, when its manifest records them."""
        from bdlab.io import RunFolderError, read_json_object
        from bdlab.manifest import recorded_cpu_s

        try:
            manifest = read_json_object(
                job.folder(self.runs_dir) / "manifest.json", "the run's manifest"
            )
        except (RunFolderError, OSError):
            return  # no estimate from it
        cpu = recorded_cpu_s(manifest)
        if cpu is not None:
            self.cpu_s.setdefault((job.arm.name, job.task), []).append(cpu)

    def ended(self, job: Job, finished: bool) -> None:
        """``job`` ended: finished (its CPU seconds join the estimate), or
        failed or stopped (it is no longer counted as unfinished work)."""
        self.unfinished.remove(job)
        if finished:
            self.done += 1
            self._record(job)

    def estimate(self) -> tuple[float, int]:
        """``(CPU seconds, runs)``: the estimated CPU seconds of the
        unfinished runs that have an estimate, and how many have one."""
        known = [
            statistics.median(self.cpu_s[key])
            for job in self.unfinished
            if (key := (job.arm.name, job.task)) in self.cpu_s
        ]
        return sum(known), len(known)

    def line(self, running: int) -> str:
        """The progress after a run ended, ``running`` runs still running:
        e.g. "3 done, 2 running, 3 left; about 1.2 CPU-h in the 5 unfinished
        runs" or "1 done, 2 running, 5 left; no estimate yet"."""
        left = len(self.unfinished) - running
        counts = f"{self.done} done, {running} running, {left} left"
        if not self.unfinished:
            return counts
        cpu, known = self.estimate()
        if not known:
            return f"{counts}; no estimate yet"
        total = len(self.unfinished)
        runs = f"the {total} unfinished runs" if total > 1 else "the unfinished run"
        if known < total:
            runs = f"{known} of the {total} unfinished runs (no estimate yet for the others)"
        return f"{counts}; about {_cpu_time(cpu)} in {runs}"


def _cpu_time(seconds: float) -> str:
    """CPU seconds in words: CPU-s below 2 minutes (one decimal below 10),
    CPU-min below 2 hours, else CPU-h."""
    if seconds < 10:
        return f"{seconds:.1f} CPU-s"
    if seconds < 120:
        return f"{seconds:.0f} CPU-s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} CPU-min"
    return f"{seconds / 3600:.1f} CPU-h"


def _raise_unless_finished(
    ablation: Ablation,
    runs_dir: Path,
    failures: list[tuple[str, Exception]],
    stop: _KernelStopRequests | None,
) -> None:
    """Raise when a run failed or a signal stopped the ablation."""
    if failures:
        raise RuntimeError(
            f"{len(failures)} run(s) of {ablation.name} failed, no report written; "
            f"first: {failures[0][0]}: {failures[0][1]}"
        )
    if stop is not None and stop.signal:
        jobs = ablation.jobs()
        finished = [j for j in jobs if job_state(j, runs_dir) == "finished"]
        raise AblationInterrupted(
            f"{stop.signal} received: {len(finished)} of "
            f"{len(jobs)} runs finished, the running ones stopped after "
            "writing a checkpoint, no report written; run the same command "
            "again to continue"
        )


def _identity(ablation: Ablation, runs_dir: Path) -> dict:
    """:func:`bdlab.ablation.publish.report_identity` of the report that
    ``ablation``'s runs in ``runs_dir`` make."""
    notebooks = {
        name: notebook_path(name, ablation.path)
        for name in ("run_experiment", "ablation_report")
    }
    return report_identity(ablation, runs_dir, notebooks)


def _write_report(
    ablation: Ablation, runs_dir: Path, reports_dir: Path, start: float
) -> Path:
    """Execute ``notebooks/ablation_report`` (the working folder's or
    bdlab's) into a new report folder and finalise it, its manifest naming
    the notebooks and the runs' fingerprint (:func:`_identity`); returns the
    folder."""
    with report_step(reports_dir, ablation):
        return _report(ablation, runs_dir, reports_dir, start)


def _report(
    ablation: Ablation, runs_dir: Path, reports_dir: Path, start: float
) -> Path:
    """:func:`_write_report`'s work, holding the reports folder's lock."""
    identity = _identity(ablation, runs_dir)
    final, folder = new_report_folder(reports_dir, ablation)
    source = notebook_path("ablation_report", ablation.path)
    execute_notebook(
        "ablation_report",
        folder / "ablation_report.ipynb",
        {
            "ablation_file": str(Path(ablation.path).resolve()),
            "budget": ablation.budget,
            "tasks": ",".join(ablation.tasks),
            "seeds": ",".join(str(s) for s in ablation.seeds),
            "runs_dir": str(runs_dir.resolve()),
            "report_dir": str(folder.resolve()),
            "started": start,
        },
        folder=source.parent,
    )
    run_notebooks = [
        job.folder(runs_dir).with_suffix(".run_experiment.ipynb")
        for job in ablation.jobs()
    ]
    run_notebooks = [nb for nb in run_notebooks if nb.exists()]
    paths = [runs_dir, Path.cwd().resolve(), Path(ablation.path).parent]
    return finalise_report(folder, paths, run_notebooks, final=final, identity=identity)
