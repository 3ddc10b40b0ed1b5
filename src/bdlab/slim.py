"""Results-only copies of finished runs (``bdlab slim SRC DST``).

A finished run is mostly policy weights: on point-omni at ``small`` its three
archive snapshots hold about 70 MB of genomes (1 024 cells x 17 410 floats
each) and its results (metrics, cells, fitness, descriptors) about 100 kB. A
report needs only the results. :func:`slim_runs` copies every finished run
under ``SRC`` to the same relative folder under ``DST`` with

* ``config.json``, ``metrics.csv`` and the re-evaluation files as they are
  (not ``archive.png``, which is bigger than the rest and drawn again from the
  final snapshot);
* the executed run notebook beside the folder without its images, and with
  the source folder's path as ``<here>``, as a report writes it;
* every ``archive_*.npz`` snapshot without its genomes
  (:meth:`bdlab.archive.Archive.save` with ``genomes=False``);
* ``manifest.json`` with a ``slimmed`` record: the sha256 of the run's own
  ``archive_final.npz`` (the archive a re-evaluation measured).

``bdlab ablate --runs-dir DST`` counts a slimmed run as finished: it is not run
again, and the report is made from it with the same numbers and figures. So a
folder of slimmed runs is small enough to keep, copy or commit beside the
report it made, and a later session can put it back under its runs folder and
go on with the runs still missing. What a slimmed run cannot do is what needs
the policies: be re-evaluated, resumed or rolled out.

Unfinished runs are skipped (they need their checkpoint), a run already in
``DST`` is left as it is, and each copy is written to ``<folder>.slimming``
first and renamed when complete, so a stopped copy leaves no run behind.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

from bdlab.archive import Archive
from bdlab.io import RunFolderError, read_json_object, write_bytes, write_json

KEPT = (
    "config.json",
    "metrics.csv",
    "reevaluation.json",
    "reevaluation.npz",
)
"""The files of a run folder a slimmed copy keeps as they are."""

PARTIAL = ".slimming"
"""The suffix of a copy still being written."""


class SlimError(ValueError):
    """A bad source or destination, said in one line before anything is copied."""


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def finished_runs(src: Path, skip: Path | None = None) -> list[Path]:
    """The folders under ``src`` (not under ``skip``) whose manifest says
    ``finished``, sorted."""
    found = []
    for manifest in sorted(Path(src).rglob("manifest.json")):
        folder = manifest.parent
        if skip is not None and folder.resolve().is_relative_to(skip.resolve()):
            continue
        if (folder / "config.json").is_file() and not folder.name.endswith(PARTIAL):
            try:
                status = read_json_object(manifest, "a run's manifest").get("status")
            except RunFolderError:
                continue  # a damaged run: its own ablation reports it
            if status == "finished":
                found.append(folder)
    return found


def without_images(notebook):
    """The notebook with image outputs dropped (a report's figures are files)."""
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            data = output.get("data")
            if data:
                for key in [k for k in data if k.startswith("image/")]:
                    del data[key]
    return notebook


def slim_run(folder: Path, dest: Path, root: Path) -> None:
    """Write the results-only copy of the finished run ``folder`` to ``dest``
    (which must not exist), atomically; ``root``: the folder of runs it lies
    in, whose path its notebook names as ``<here>``."""
    import nbformat

    partial = dest.with_name(dest.name + PARTIAL)
    if partial.exists():
        shutil.rmtree(partial)
    partial.mkdir(parents=True)
    for name in KEPT:
        if (folder / name).is_file():
            shutil.copy2(folder / name, partial / name)
    for snapshot in sorted(folder.glob("archive_*.npz")):
        Archive.load(snapshot).save(partial / snapshot.name, genomes=False)
    manifest = read_json_object(folder / "manifest.json", "the run's manifest")
    final = folder / "archive_final.npz"
    manifest["slimmed"] = {
        "archive_final_sha256": _digest(final) if final.is_file() else None
    }
    write_json(partial / "manifest.json", manifest)
    executed = folder.with_suffix(".run_experiment.ipynb")
    if executed.is_file():
        nb = without_images(nbformat.reads(executed.read_text(), as_version=4))
        text = nbformat.writes(nb).replace(str(root.resolve()), "<here>")
        write_bytes(dest.with_suffix(".run_experiment.ipynb"), text.encode())
    os.rename(partial, dest)


def slim_runs(src, dst, log=print) -> list[Path]:
    """Slim every finished run under ``src`` into ``dst`` (see the module
    docstring); return the folders written. Runs already in ``dst`` are kept."""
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
        raise SlimError(f"{src} holds no finished run (a folder whose manifest.json "
                        "says 'finished')")  # fmt: skip
    written, kept = [], 0
    for folder in runs:
        dest = dst / folder.relative_to(src)
        if dest.exists():
            kept += 1
            continue
        slim_run(folder, dest, src)
        written.append(dest)
    log(
        f"{dst}: {len(written)} run(s) slimmed, {kept} already there, "
        f"{len(runs)} finished under {src}"
    )
    return written
