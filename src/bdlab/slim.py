"""Results-only copies of finished runs (``bdlab slim SRC DST``).

A finished run is mostly policy weights: on point-omni at ``small`` each of its
archive snapshots holds 71 MB of genomes (1 024 cells x 17 410 float32), and
the finished folder takes about 95 MB; its results (metrics, cells, fitness,
descriptors) take about 130 kB. A report needs only the results.
:func:`slim_runs` copies every finished run under ``SRC`` to the same relative
folder under ``DST`` with

* ``config.json``, ``metrics.csv`` and the re-evaluation files as they are
  (not ``archive.png``, which is bigger than the rest and drawn again from the
  final snapshot);
* every ``archive_*.npz`` snapshot without its genomes
  (:meth:`bdlab.archive.Archive.save` with ``genomes=False``), the final one a
  hard link to the last snapshot where the run's was;
* the executed run notebook beside the folder without its images and machine
  paths, as a report writes it;
* ``elites_shown.npz`` (:data:`SHOWN`): the policies of the few elites
  ``bdlab render`` shows, the final archive's cells that
  :func:`bdlab.render.select_cells` picks for ``cells=4`` (the best elite and
  the best of three far-apart regions), with their cell ids, fitness and
  descriptors (four float32 policies, deflated: about 260 kB on point-omni,
  320 kB on ant-omni);
* ``manifest.json`` with a ``slimmed`` record: the sha256 of the run's own
  ``archive_final.npz`` (the archive a re-evaluation measured; a copy of a
  copy keeps the first record), and ``elites_shown``: the file, its cells and
  its sha256.

``bdlab ablate --runs-dir DST`` counts a slimmed run as finished: it is not run
again, and the report is made from it with the same numbers and figures. So a
folder of slimmed runs is small enough to keep, copy or commit beside the
report it made, and a later session can put it back under its runs folder and
go on with the runs still missing. What a slimmed run cannot do is what needs
all the policies: be re-evaluated or resumed; only its shown elites can be
rolled out (:func:`bdlab.render.rollout`, ``bdlab render``). So a run on a
stochastic task that an ablation with ``reevaluate = N`` will re-evaluate must
be re-evaluated before it is slimmed: ``bdlab ablate`` refuses such a copy
before any compute (:func:`needs_policies`), and ``slim_runs`` says how many
of the runs it copied have no re-evaluation.

Unfinished runs and the folders of stopped copies are skipped, a run already
in ``DST`` is left as it is, and each copy is written to ``<folder>.slimming``
first and renamed when complete, so a stopped copy leaves no run behind.
"""

from __future__ import annotations

import os
import shutil
import zipfile
from pathlib import Path

import numpy as np

from bdlab.archive import Archive
from bdlab.io import (
    RunFolderError,
    check_npz,
    read_json_object,
    refuse_symlink,
    save_npz,
    strip_paths,
    without_images,
    write_bytes,
    write_json,
)

KEPT = (
    "config.json",
    "metrics.csv",
    "reevaluation.json",
    "reevaluation.npz",
)
"""The files of a run folder a slimmed copy keeps as they are."""

PARTIAL = ".slimming"
"""The suffix of a copy still being written."""
DEBRIS = (PARTIAL, ".copying")
"""Suffixes of folders that stopped copies leave (this module's, ``copy_run``'s)."""
NOTEBOOK = ".run_experiment.ipynb"
"""The suffix of a run's executed notebook, which lies beside its folder."""
RUN_DEPTH = 5
"""A run's folder below the runs folder: ablation/task/budget/arm/seed."""
SHOWN = "elites_shown.npz"
"""The file of a slimmed copy that keeps the policies of the elites shown."""
SHOWN_CELLS = 4
"""How many elites' policies a slimmed copy keeps: those that
``bdlab.render.select_cells(archive, SHOWN_CELLS)`` shows."""


class SlimError(ValueError):
    """A bad source or destination, or a run that cannot be read, in one line."""


def is_slimmed(folder) -> bool:
    """True when ``folder`` is a results-only copy (its manifest says so)."""
    manifest = Path(folder) / "manifest.json"
    try:
        return "slimmed" in read_json_object(manifest, "the run's manifest")
    except RunFolderError:
        return False


def needs_policies(folder, rollouts: int) -> bool:
    """True when ``folder`` is a results-only copy without a current
    re-evaluation of ``rollouts`` rollouts, which it can never get."""
    from bdlab.reevaluation import needs_reevaluation

    return is_slimmed(folder) and needs_reevaluation(folder, rollouts)


def finished_runs(src: Path, skip: Path | None = None) -> list[Path]:
    """The folders under ``src`` (not under ``skip``) whose manifest says
    ``finished``, sorted; never a stopped copy's folder."""
    found = []
    for manifest in sorted(Path(src).rglob("manifest.json")):
        folder = manifest.parent
        if skip is not None and folder.resolve().is_relative_to(skip.resolve()):
            continue
        if any(
            part.startswith(".") or part.endswith(DEBRIS)
            for part in folder.relative_to(src).parts
        ):
            continue
        if not (folder / "config.json").is_file():
            continue
        try:
            status = read_json_object(manifest, "a run's manifest").get("status")
        except RunFolderError:
            continue  # a damaged run: its own ablation reports it
        if status == "finished":
            found.append(folder)
    return found


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def keep_shown(archive: Archive, path) -> None:
    """Write the policies of the elites ``bdlab render`` shows to ``path``.

    Args:
        archive: a run's final archive, with its genomes and at least one elite.
        path: the ``.npz`` to write: ``cells`` ``(k,)`` int64 (the cells
            :func:`bdlab.render.select_cells` picks for ``cells=``
            :data:`SHOWN_CELLS`, fittest first; k is fewer when the archive
            holds fewer elites), ``genomes`` ``(k, genome_dim)`` float32,
            ``fitness`` ``(k,)`` and ``descriptors`` ``(k, d)`` float64, the
            archive's own numbers.
    """
    from bdlab.render import select_cells

    cells = np.array(select_cells(archive, SHOWN_CELLS), dtype=np.int64)
    save_npz(
        path,
        cells=cells,
        genomes=archive.genomes[cells],
        fitness=archive.fitness[cells],
        descriptors=archive.descriptors[cells],
    )


def read_shown(folder) -> dict[str, np.ndarray] | None:
    """The kept policies of a slimmed copy (see :func:`keep_shown`), or None
    when ``folder`` has no :data:`SHOWN` file.

    Returns:
        ``cells`` ``(k,)``, ``genomes`` ``(k, genome_dim)``, ``fitness``
        ``(k,)`` and ``descriptors`` ``(k, d)``.

    Raises:
        RunFolderError: the file is not such an ``.npz``.
    """
    path = Path(folder) / SHOWN
    if not path.is_file():
        return None
    names = ("cells", "genomes", "fitness", "descriptors")
    try:
        with np.load(path) as data:
            return {name: data[name].copy() for name in names}
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as err:
        raise RunFolderError(f"{path} cannot be read: {err}") from None


def _shown_record(path: Path) -> dict:
    import hashlib

    with np.load(path) as data:
        cells = [int(c) for c in data["cells"]]
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    return {"cells": cells, "file": path.name, "sha256": digest}


def slim_run(folder: Path, dest: Path, root: Path) -> None:
    """Write the results-only copy of the finished run ``folder`` to ``dest``,
    atomically: into ``<dest>.slimming``, renamed when complete. The notebook
    beside ``dest`` is written inside the copy and moved out after the rename.

    Args:
        folder: a finished run's folder.
        dest: where its copy goes (must not exist).
        root: the folder of runs it lies in, whose path its notebook names as
            ``<here>``.

    Raises:
        RunFolderError: a file of the run is a symlink or cannot be read.
        OSError: a file cannot be copied or written.
    """
    partial = dest.with_name(dest.name + PARTIAL)
    if partial.exists():
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    for name in (*KEPT, SHOWN, "manifest.json"):  # never what a link points to
        refuse_symlink(folder / name)
    refuse_symlink(folder.with_name(folder.name + NOTEBOOK))
    for name in KEPT:
        if (folder / name).is_file():
            shutil.copy2(folder / name, partial / name)
    last = _slim_snapshots(folder, partial)
    if last is not None and not last.results_only and last.filled.any():
        keep_shown(last, partial / SHOWN)
    elif (folder / SHOWN).is_file():  # a copy of a copy
        shutil.copy2(folder / SHOWN, partial / SHOWN)
    write_json(partial / "manifest.json", _slimmed_manifest(folder, partial))
    staged = _stage_notebook(folder, partial, root)
    os.rename(partial, dest)
    if staged is not None:
        os.replace(dest / staged.name, dest.with_name(dest.name + NOTEBOOK))


def _slim_snapshots(folder: Path, partial: Path) -> Archive | None:
    """Save every ``archive_*.npz`` of ``folder`` into ``partial`` without its
    genomes, ``archive_final.npz`` as a hard link to its twin snapshot where
    it has one; return the final archive as loaded (None: the run has no
    ``archive_final.npz``)."""
    final = folder / "archive_final.npz"
    snapshots = sorted(folder.glob("archive_*.npz"), key=lambda p: p == final)
    for snapshot in snapshots:
        check_npz(snapshot)
    last = None  # the final archive, as loaded
    for snapshot in snapshots:  # archive_final last, to link it to its twin
        twin = next(
            (s for s in snapshots if s != snapshot and _same_file(s, snapshot)), None
        )
        if snapshot == final and twin is not None:
            os.link(partial / twin.name, partial / final.name)
        else:
            archive = Archive.load(snapshot)
            archive.save(partial / snapshot.name, genomes=False)
            if snapshot == final or _same_file(snapshot, final):
                last = archive
    return last


def _slimmed_manifest(folder: Path, partial: Path) -> dict:
    """The run's manifest with its ``slimmed`` record (the digest of the
    archive the copy came from; the shown elites' file, cells and sha256)."""
    from bdlab.reevaluation import archive_digest

    manifest = read_json_object(folder / "manifest.json", "the run's manifest")
    origin = manifest.get("copied_from")
    if origin and Path(origin).is_absolute():
        # written by bdlab before 2026-12-19: the donor's machine path, which
        # may lie outside ``root`` (a run copied from another ablation). Its
        # last parts are the runs-folder form copy_run writes now.
        manifest["copied_from"] = Path(*Path(origin).parts[-RUN_DEPTH:]).as_posix()
    final = folder / "archive_final.npz"
    manifest["slimmed"] = {  # a copy of a copy: the digest its source recorded
        "archive_final_sha256": archive_digest(folder) if final.is_file() else None
    }
    if (partial / SHOWN).is_file():
        manifest["slimmed"]["elites_shown"] = _shown_record(partial / SHOWN)
    return manifest


def _stage_notebook(folder: Path, partial: Path, root: Path) -> Path | None:
    """Write the run's executed notebook, without images and machine paths,
    inside ``partial`` as a hidden file; return its path (None: the run has
    no notebook)."""
    import nbformat

    executed = folder.with_name(folder.name + NOTEBOOK)
    if not executed.is_file():
        return None
    staged = partial / ("." + NOTEBOOK.lstrip("."))
    nb = without_images(nbformat.reads(executed.read_text(), as_version=4))
    # SRC may be the run folder itself; its notebook lies beside it
    here = root.resolve()
    here = here.parent if here == folder.resolve() else here
    write_bytes(staged, strip_paths(nbformat.writes(nb), [here]).encode())
    return staged


def slim_runs(src, dst, log=print) -> list[Path]:
    """Slim every finished run under ``src`` into ``dst`` (see the module
    docstring); return the folders written. Runs already in ``dst`` are kept."""
    from bdlab.config import ConfigError, RunConfig
    from bdlab.reevaluation import SUMMARY
    from bdlab.tasks import TaskError

    src, dst = Path(src), Path(dst)
    if not src.is_dir():
        raise SlimError(f"{src} is not a folder (SRC must be a folder of runs)")
    if dst.resolve() == src.resolve() or src.resolve().is_relative_to(dst.resolve()):
        raise SlimError(
            f"DST {dst} holds SRC {src}: give a folder outside it for the copies"
        )
    if dst.exists() and not dst.is_dir():
        raise SlimError(f"DST {dst} is a file, not a folder")
    runs = finished_runs(src, skip=dst)
    if not runs:
        raise SlimError(
            f"{src} holds no finished run (a folder whose manifest.json says "
            "'finished')"
        )
    written, kept, unevaluated = [], 0, 0
    for folder in runs:
        dest = dst / folder.relative_to(src)
        if dest.exists():
            kept += 1
            continue
        try:
            config = RunConfig.from_dict(
                read_json_object(folder / "config.json", "the run's config")
            )
            stochastic = config.task_spec().stochastic
            slim_run(folder, dest, src)
        except (
            OSError, KeyError, ValueError, zipfile.BadZipFile, RunFolderError,
            ConfigError, TaskError,
        ) as err:  # fmt: skip
            shutil.rmtree(dest.with_name(dest.name + PARTIAL), ignore_errors=True)
            raise SlimError(f"{folder} cannot be slimmed: {err}") from None
        written.append(dest)
        unevaluated += stochastic and not (folder / SUMMARY).is_file()
    log(
        f"{dst}: {len(written)} run(s) slimmed, {kept} already there, "
        f"{len(runs)} finished under {src}"
    )
    if unevaluated:
        log(
            f"  {unevaluated} of the runs slimmed are on a stochastic task and "
            "have no re-evaluation: an ablation with `reevaluate = N` cannot "
            "re-evaluate their copies (bdlab reevaluate the runs first)"
        )
    return written
