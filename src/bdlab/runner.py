"""A run's life: its folder, signals, progress bar, checkpoints, manifest, resume.

:class:`Runner` drives a :class:`bdlab.algorithms.Algorithm` generation by
generation and keeps its run folder (layout: :mod:`bdlab.io`), knowing nothing
of what a generation does; the algorithm knows nothing of files.

    >>> from bdlab.config import make_config
    >>> runner = Runner(make_config("smoke", task="point-omni", progress=False))
    >>> runner.run().algorithm.finished
    True
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import sys
from concurrent.futures import Executor
from pathlib import Path

from tqdm import tqdm  # plain bars: tqdm.auto warns in Jupyter without ipywidgets

from bdlab import checkpoint
from bdlab.algorithms import Algorithm
from bdlab.config import ConfigError, RunConfig
from bdlab.critic import NonFiniteError
from bdlab.evaluation import EvaluationError
from bdlab.io import (
    MetricsWriter,
    RunFolderError,
    RunLock,
    claim_new_run_folder,
    read_json_object,
    remove_debris,
    write_json,
    write_metrics,
)
from bdlab.manifest import (
    add_calibration,
    differences,
    machine,
    manifest,
    measure_host,
    now,
    peak_memory_mb,
    process_cpu_s,
)
from bdlab.stopping import StopRequests


def evaluations_bar(config, algorithm, desc: str | None = None) -> tqdm:
    """A progress bar over ``config``'s budget of evaluations, from those
    ``algorithm`` already spent (a resumed run starts part-way); off when
    ``config.progress`` is False. Label: ``desc``, else ``"<algo> <task>"``."""
    return tqdm(
        total=config.evaluations,
        initial=algorithm.evaluations,
        disable=not config.progress,
        unit="eval",
        desc=desc or f"{config.algo} {config.task}",
    )


def generations(algorithm, desc: str | None = None):
    """Loop until ``algorithm``'s budget is spent, with a progress bar over its
    evaluations (the notebooks' generation loops: ``for _ in
    generations(api): api.step()``). The body makes the generations; this
    only asks :attr:`~bdlab.algorithms.Algorithm.finished` before each one
    and moves the bar after it.

    Args:
        algorithm: a :class:`~bdlab.algorithms.Algorithm`.
        desc: the bar's label (None: ``"<algo> <task>"``); the bar is off
            when the config's ``progress`` is False.

    Yields:
        The number of the generation about to be made.
    """
    with evaluations_bar(algorithm.config, algorithm, desc) as bar:
        while not algorithm.finished:
            before = algorithm.evaluations
            yield algorithm.generation + 1
            bar.update(algorithm.evaluations - before)


class RunInterrupted(RuntimeError):
    """A run stopped by SIGINT or SIGTERM, after writing its checkpoint."""


def _warn(message: str | None) -> None:
    if message:
        print(f"bdlab: warning: {message}", file=sys.stderr)


_STOP_MESSAGE = "stopping after this generation (checkpoint first)"
"""What a run prints after the name of a signal that asks it to stop."""


def save_final_archive(archive, folder: Path, evaluations: int) -> None:
    """Write ``archive_final.npz``: a hard link to the snapshot of the same
    evaluation count where there is one (it holds the same archive, so the
    folder stores it once), else the archive saved anew (also where the file
    system has no hard links).

    Args:
        archive: the run's :class:`bdlab.archive.Archive`.
        folder: the run folder.
        evaluations: the evaluations the archive holds (names its snapshot).

    Raises:
        OSError: the archive cannot be written.
    """
    final = folder / "archive_final.npz"
    snapshot = folder / f"archive_{evaluations}.npz"
    if snapshot.is_file():
        tmp = folder / ".archive_final.npz.link.tmp"  # debris if a kill cuts in
        try:
            tmp.unlink(missing_ok=True)
            os.link(snapshot, tmp)
            os.replace(tmp, final)  # atomic, as every whole file of the folder
            return
        except OSError:
            tmp.unlink(missing_ok=True)
    archive.save(final)


class Runner:
    """One run of ``config``: its :attr:`algorithm` and its run folder.

    A run starts three ways: ``Runner(config, out)`` (a new run),
    :meth:`resume` (a run folder continued from its checkpoint) and
    :meth:`rerun` (a run folder's config run again from scratch).

    Args:
        config: the run's settings.
        out: run folder to create and write (None writes nothing).
        executor: a ``concurrent.futures.Executor`` for evaluations instead of
            a local pool of worker processes.

    Raises:
        RunFolderError: ``out`` holds a run or anything else, or is in use.
        OSError: ``out`` cannot be written.

    Life cycle of a run folder: it is claimed (:class:`bdlab.io.RunLock`)
    before any work and held until the run ends: finished, failed or
    interrupted (:meth:`run` releases it; a runner stepped by hand releases it
    with :meth:`close`). A checkpoint is written after generation 0 and then
    every ``checkpoint_every`` generations, so a run that has done any work can
    be resumed. A run that fails (a file it cannot write, non-finite numbers,
    evaluation workers that keep dying) records ``"status": "failed"`` and the
    reason in manifest.json, as far as the disk allows, and, where its state is
    consistent (the failure is not in the middle of a generation), a checkpoint
    to resume from once the cause is gone; :attr:`failure_note` says which.
    """

    def __init__(
        self,
        config: RunConfig,
        out: str | Path | None = None,
        executor: Executor | None = None,
    ):
        lock = None
        if out is not None:  # claimed first: before seconds of set-up
            lock = claim_new_run_folder(out)
            _warn(lock.stale_message())
        self._open(config, lock, executor)

    def _open(self, config, lock, executor, state=None, run_manifest=None) -> None:
        """Set up the algorithm (from ``state``, a checkpoint, if given) and the
        folder's files: new ones, or a resumed run's ``run_manifest``."""
        self._lock = lock
        self.folder: Path | None = None if lock is None else lock.folder
        self.failure_note = ""
        self._failure: str | None = None
        self._metrics: MetricsWriter | None = None
        self._manifest: dict = {}
        self.algorithm: Algorithm | None = None
        try:
            host = None  # measured before the run's clocks start
            if self.folder is not None:
                host = measure_host("start" if run_manifest is None else "resume")
            self.algorithm = Algorithm(config, executor)
            self._snapshot_due = sorted(
                {math.ceil(f * config.evaluations) for f in config.snapshots}
            )
            if state is not None:
                self.algorithm.load_state_dict(state)
                self._snapshot_due = list(state["snapshot_due"])
            self._cpu_start = process_cpu_s()
            if self.folder is None:
                return
            if run_manifest is None:
                self._manifest = manifest(
                    config.to_dict(), config.n_workers(), add_calibration(None, host)
                )
                write_json(self.folder / "config.json", config.to_dict())
                write_json(self.folder / "manifest.json", self._manifest)
            else:
                write_metrics(self.folder / "metrics.csv", self.algorithm.rows)
                run_manifest["calibration"] = add_calibration(
                    run_manifest.get("calibration"), host
                )
                self._manifest = run_manifest
                write_json(self.folder / "manifest.json", run_manifest)
            self._metrics = MetricsWriter(self.folder / "metrics.csv")
        except BaseException:
            self.close()
            raise

    @property
    def config(self) -> RunConfig:
        """The run's settings (a resume's with its ``workers`` and ``progress``)."""
        return self.algorithm.config

    # ------------------------------------------------------------ steps
    def step(self) -> dict:
        """One generation of the algorithm, then its files: the metrics row,
        snapshots and checkpoint when due.

        Returns:
            The generation's metrics row (column -> value, metrics.csv's).

        Raises:
            RuntimeError: the run failed before (resume it instead).
            NonFiniteError: the critic's numbers became non-finite; the
                message says what was kept and how to go on.
            EvaluationError: the evaluation workers keep failing (likewise).
            OSError: a file of the run folder cannot be written.
        """
        if self._failure is not None:
            raise RuntimeError(
                f"this run failed ({self._failure}); continue it with Runner.resume"
            )
        algorithm = self.algorithm
        before = algorithm.generation
        try:
            row = algorithm.step()
            if self._metrics is not None:
                self._metrics.append(row)
            self._save_due_snapshots()
            every = self.config.checkpoint_every  # after generation 0, then every G
            g = algorithm.generation
            due = every and (g == 0 or (g + 1) % every == 0) and not algorithm.finished
            if due and self.folder is not None:
                self.checkpoint()
            return row
        except (NonFiniteError, EvaluationError, OSError) as err:
            # consistent: the generation is complete (a file of its end could
            # not be written), or nothing has changed yet (no critic trained)
            consistent = algorithm.generation > before or algorithm.learner is None
            if isinstance(err, OSError):
                self._fail(f"cannot write to {self.folder}: {err}", consistent)
                raise
            inspect = isinstance(err, NonFiniteError)
            message = str(err) + self._fail(str(err), consistent, inspect)
            raise type(err)(message) from None

    def run(self) -> Runner:
        """Generations until the budget is spent; then the final files.

        SIGINT or SIGTERM stops the run at the end of the current generation,
        after writing a checkpoint (a second SIGINT stops it at once). The run
        folder is released however the run ends.

        Returns:
            This runner, finished.

        Raises:
            RunInterrupted: stopped by SIGINT or SIGTERM, checkpoint written.
            KeyboardInterrupt: a second SIGINT (the last checkpoint stays).
            NonFiniteError, EvaluationError, OSError: as :meth:`step`.
        """
        config, algorithm = self.config, self.algorithm
        bar = evaluations_bar(config, algorithm)
        try:
            with StopRequests(_STOP_MESSAGE) as stop:
                try:
                    while not algorithm.finished:
                        if stop.signal:
                            self._interrupt(stop.signal)
                        evaluations = algorithm.evaluations
                        row = self.step()
                        bar.update(algorithm.evaluations - evaluations)
                        bar.set_postfix(
                            cov=f"{row['coverage_frac']:.2f}",
                            qd=f"{row['qd_score']:.4g}",
                        )
                finally:
                    bar.close()
                    algorithm.close()
            try:
                self._finish()
            except OSError as err:
                self._fail(f"cannot write to {self.folder}: {err}", consistent=True)
                raise
        except KeyboardInterrupt:  # a second SIGINT: at once, the last checkpoint
            self._record_interrupted()
            raise
        finally:
            self._release()
        return self

    def _record_interrupted(self) -> None:
        """Mark the run 'interrupted' in its manifest, as far as the disk
        allows (a run stopped at once keeps its last checkpoint; a failed
        run keeps its 'failed')."""
        if self.folder is None or self._failure is not None:
            return
        self._manifest.update(
            status="interrupted", interrupted=now(), cpu_s=self._cpu_spent()
        )
        try:
            write_json(self.folder / "manifest.json", self._manifest)
        except OSError:
            pass

    def close(self) -> None:
        """Stop the evaluation workers and learning threads and release the
        run folder (a runner stepped by hand; :meth:`run` does this itself).
        Closing again does nothing."""
        if self.algorithm is not None:
            self.algorithm.close()
        self._release()

    # ------------------------------------------------------------ files
    def state_dict(self) -> dict:
        """The algorithm's state, which archive snapshots are still due, and
        the CPU seconds the run has spent to reach it (a resume starts its
        count there, however the run stopped).

        Returns:
            What :func:`bdlab.checkpoint.save` writes: the algorithm's
            :meth:`~bdlab.algorithms.Algorithm.state_dict` plus
            ``snapshot_due`` (evaluation counts) and ``cpu_s`` (None: unknown).
        """
        return {
            **self.algorithm.state_dict(),
            "snapshot_due": list(self._snapshot_due),
            "cpu_s": self._cpu_spent(),
        }

    def checkpoint(self) -> Path:
        """Write the run's checkpoint now (atomically; the previous one is kept
        until this one is complete).

        Returns:
            The checkpoint file's path.

        Raises:
            RuntimeError: the run has no folder.
            OSError: the checkpoint cannot be written.
        """
        if self.folder is None:
            raise RuntimeError("this run has no folder to checkpoint into")
        return checkpoint.save(self.folder, self.state_dict())

    def _save_due_snapshots(self) -> None:
        evaluations = self.algorithm.evaluations
        while self._snapshot_due and evaluations >= self._snapshot_due[0]:
            if self.folder is not None:  # saved, then done: a failed save is due still
                self.algorithm.archive.save(self.folder / f"archive_{evaluations}.npz")
            self._snapshot_due.pop(0)

    def _fail(self, message: str, consistent: bool, inspect: bool = False) -> str:
        """Record a failure in the run folder, as far as the disk allows, and
        release it; returns (and keeps in :attr:`failure_note`) what to add to
        the message: the state kept, and what to do next."""
        if self.folder is None:
            return ""
        self._failure = message
        notes = []
        if inspect:
            try:
                path = checkpoint.save_failure(self.folder, self.state_dict())
                notes.append(f"the state at the failure is in {path} (for inspection)")
            except OSError:
                pass
        resumable = None
        if consistent:
            try:
                self.checkpoint()
                resumable = self.algorithm.generation
            except OSError:
                pass
        if resumable is None:
            resumable = checkpoint.latest_generation(self.folder)
        if resumable is None:
            notes.append(
                "no checkpoint could be written, so it cannot be resumed: start "
                f"it again with a new --out (or delete {self.folder})"
            )
        else:
            notes.append(
                f"it can be resumed from generation {resumable} once the cause is "
                f"fixed: bdlab run --resume {self.folder}"
            )
        self._manifest.update(
            status="failed", error=message, failed=now(), resumable_from=resumable
        )
        try:
            write_json(self.folder / "manifest.json", self._manifest)
        except OSError:
            notes.append("manifest.json could not be updated")
        self._release()
        self.failure_note = "; " + "; ".join(notes)
        return self.failure_note

    def _interrupt(self, name: str) -> None:
        where = ""
        if self.folder is not None:
            try:
                self.checkpoint()
            except OSError as err:
                self._fail(f"{name} received; the checkpoint cannot be written: {err}",
                           consistent=False)  # fmt: skip
                raise
            self._manifest.update(
                status="interrupted", interrupted=now(), cpu_s=self._cpu_spent()
            )
            write_json(self.folder / "manifest.json", self._manifest)
            where = f"; resume with: bdlab run --resume {self.folder}"
        algorithm = self.algorithm
        raise RunInterrupted(
            f"{name} received: stopped after generation {algorithm.generation} "
            f"({algorithm.evaluations} evaluations), checkpoint written{where}"
        )

    def _release(self) -> None:
        """Give up the claim on the run folder (the run ended)."""
        if self._lock is not None:
            self._lock.release()

    def _cpu_spent(self) -> float | None:
        """CPU seconds of this run (the main process, and the episodes its
        evaluation workers ran): those of the work the checkpoint it resumed
        from holds, plus this session's so far. Work redone after a kill
        counts once. None where unknown: resumed from a checkpoint of an older
        bdlab that did not record its CPU."""
        before = self._manifest.get("cpu_s_before_resume", 0.0)
        if before is None:
            return None
        evaluator = getattr(self.algorithm, "evaluator", None)
        workers = getattr(evaluator, "worker_cpu_s", 0.0)  # stand-ins: none
        return round(float(before) + process_cpu_s() - self._cpu_start + workers, 1)

    def _finish(self) -> None:
        if self.folder is None:
            return
        from bdlab.plotting import save_archive_figure

        algorithm = self.algorithm
        save_final_archive(algorithm.archive, self.folder, algorithm.evaluations)
        save_archive_figure(
            algorithm.archive,
            self.folder / "archive.png",
            title=f"{self.config.algo} on {algorithm.task.name}: "
            f"{algorithm.evaluations} evaluations",
            labels=tuple(
                f"{n} (normalised)" for n in algorithm.task.descriptor_names[:2]
            ),
        )
        if self.config.keep_checkpoint:
            self.checkpoint()
        self._manifest.update(
            status="finished",
            finished=now(),
            duration_s=round(algorithm.elapsed_s, 3),
            peak_memory_mb=peak_memory_mb(algorithm.evaluator.worker_peak_mb),
            cpu_s=self._cpu_spent(),
        )
        self._manifest["calibration"] = add_calibration(  # after the CPU count
            self._manifest.get("calibration"), measure_host("end")
        )
        write_json(self.folder / "manifest.json", self._manifest)
        # Only now: a kill before this line leaves a resumable run, one after
        # it a finished run (a leftover checkpoint/ is then just disk space).
        if not self.config.keep_checkpoint:
            shutil.rmtree(self.folder / "checkpoint", ignore_errors=True)

    # ------------------------------------------------------------ restarts
    @classmethod
    def resume(
        cls,
        folder: str | Path,
        executor: Executor | None = None,
        workers: int | None = None,
        progress: bool | None = None,
        strict_version: bool = False,
    ) -> Runner:
        """Continue the run in ``folder`` from its newest checkpoint.

        ``workers`` and ``progress`` may differ from the original run (they never
        change results); everything else comes from the folder's config.json.
        The folder is claimed first (a run still going is refused). A commit,
        dirty tree or lock file other than the run's is a warning, or with
        ``strict_version`` a refusal; another CPU model or torch CPU capability
        is a warning (results may differ in the last digits). Each resume is
        recorded in manifest.json's ``resumed`` with the code and machine.

        Args:
            folder: the run folder.
            executor: as for a new :class:`Runner`.
            workers: the run's cores now (None: the config's).
            progress: show a progress bar (None: the config's).
            strict_version: refuse another code version instead of warning.

        Returns:
            The runner, at the checkpoint's generation, holding the folder.

        Raises:
            RunFolderError: no run there, the run is finished or still going,
                its config or manifest is damaged, or (``strict_version``) the
                code differs.
            CheckpointError: no usable checkpoint (missing, damaged, of
                another config or schema).
        """
        folder = Path(folder)
        if not (folder / "config.json").is_file():
            raise RunFolderError(
                f"{str(folder)!r} holds no run to resume (no config.json there)"
            )
        lock = RunLock(folder).acquire(
            "that run is still going: stop it (SIGINT or SIGTERM) or let it end "
            "before resuming"
        )
        try:
            for place in (folder, folder / "checkpoint"):
                remove_debris(place)  # of writes a kill cut short
            return cls._resume(folder, lock, executor, workers, progress,
                               strict_version)  # fmt: skip
        except BaseException:
            lock.release()
            raise

    @classmethod
    def rerun(
        cls,
        source: str | Path,
        out: str | Path,
        executor: Executor | None = None,
        workers: int | None = None,
        progress: bool | None = None,
        strict_version: bool = False,
    ) -> Runner:
        """A new run of the config.json of run folder ``source``, from
        scratch, into ``out``: the same seed and settings give the same
        metrics and archive. The code and machine are compared with
        ``source``'s manifest as for :meth:`resume` (warnings; with
        ``strict_version`` another code version is refused); ``source`` is
        only read.

        Args:
            source: the run folder whose config to run again.
            out: the new run folder (see :class:`Runner`).
            executor: as for a new :class:`Runner`.
            workers: the new run's cores (None: ``source``'s).
            progress: show a progress bar (None: ``source``'s).
            strict_version: refuse another code version instead of warning.

        Returns:
            The new runner, not started, holding ``out``.

        Raises:
            RunFolderError: no run in ``source``, its config or manifest is
                damaged, (``strict_version``) the code differs, or ``out``
                cannot be claimed.
        """
        source = Path(source)
        if not (source / "config.json").is_file():
            raise RunFolderError(
                f"{str(source)!r} holds no run to rerun (no config.json there)"
            )
        config = _folder_config(source, workers, progress)
        recorded = _recorded_manifest(source)
        _, warnings = _compare_code(recorded, config, source, strict_version)
        for line in warnings:
            _warn(line)
        return cls(config, out, executor)

    @classmethod
    def _resume(cls, folder, lock, executor, workers, progress, strict_version):
        hint = "; it cannot be resumed: start the run again with a new --out"
        run_manifest = read_json_object(
            folder / "manifest.json", "the run's manifest", hint
        )
        status = run_manifest.get("status")
        if status == "finished":
            raise RunFolderError(f"the run in {str(folder)!r} is already finished")
        config = _folder_config(folder, workers, progress, hint)
        here, warnings = _compare_code(
            run_manifest, config, folder, strict_version,
            "; resume it with the run's code, or without --strict-version",
        )  # fmt: skip
        state = checkpoint.load(folder, config.to_dict(), run_manifest)
        for line in [lock.stale_message(), *warnings]:  # no refusal now
            _warn(line)
        record = {
            "at": now(),
            "generation": int(state["generation"]),
            "workers": config.n_workers(),
            "previous_status": status,
            **{key: here.get(key) for key in ("git_sha", "git_dirty", "lock_sha256")},
            **machine(config.to_dict()),
        }
        for key in ("error", "failed", "resumable_from"):  # of the last failure
            if key in run_manifest:
                record[f"previous_{key}"] = run_manifest.pop(key)
        if not isinstance(run_manifest.get("resumed"), list):
            run_manifest["resumed"] = []
        run_manifest["resumed"].append(record)
        run_manifest["status"] = "running"
        # CPU seconds of the work the checkpoint holds (None: unknown)
        record["cpu_s_before"] = state["cpu_s"]
        run_manifest["cpu_s_before_resume"] = state["cpu_s"]
        runner = cls.__new__(cls)
        runner._open(config, lock, executor, state, run_manifest)
        return runner


def _recorded_manifest(source: Path) -> dict:
    """The manifest of run folder ``source``, to compare the code and machine
    with; ``{}`` (and a warning) where it has none.

    Raises:
        RunFolderError: the manifest is damaged.
    """
    if not (source / "manifest.json").exists():
        _warn(
            f"{source} has no manifest.json: the code and machine it ran on "
            "are unknown; results may differ"
        )
        return {}
    try:
        return read_json_object(source / "manifest.json", "the run's manifest")
    except RunFolderError as err:
        raise RunFolderError(
            f"{err}; cannot compare the code and machine versions"
        ) from None


def _folder_config(folder: Path, workers, progress, hint: str = "") -> RunConfig:
    """The config.json of run ``folder``, with ``workers`` and ``progress``
    where given (they never change results); a config that cannot be read
    is a :class:`RunFolderError` ending in ``hint``."""
    raw = read_json_object(folder / "config.json", "the run's config", hint)
    try:
        config = RunConfig.from_dict(raw)
    except (ConfigError, TypeError, ValueError) as err:
        raise RunFolderError(
            f"{folder / 'config.json'} is not a bdlab config: {err}{hint}"
        ) from None
    changes = {"workers": workers, "progress": progress}
    return dataclasses.replace(
        config, **{k: v for k, v in changes.items() if v is not None}
    )


def _compare_code(
    recorded: dict, config: RunConfig, folder: Path, strict: bool, advice: str = ""
) -> tuple[dict, list[str]]:
    """``(here, warnings)``: this process's manifest for ``config`` and a line
    for each code and machine difference from ``recorded`` (a run's
    manifest); with ``strict``, a code difference is a
    :class:`RunFolderError` instead, ending in ``advice``."""
    here = manifest(config.to_dict(), config.n_workers())
    code, machine_ = differences(recorded, here, str(folder))
    if code and strict:
        raise RunFolderError(f"--strict-version: {'; '.join(code)}{advice}")
    return here, code + machine_


def run(
    config: RunConfig, out: str | Path | None = None, executor: Executor | None = None
) -> Runner:
    """Run ``config`` to the end, writing the run folder ``out``.

    Args:
        config: the run's settings.
        out: the run folder (None writes nothing).
        executor: as for :class:`Runner`.

    Returns:
        The finished runner (its :attr:`Runner.algorithm` holds the archive).

    Raises:
        As :class:`Runner` and :meth:`Runner.run`.
    """
    return Runner(config, out, executor).run()
