"""Files: atomic writes, run folders, metrics rows, quiet C-level output.

Nothing bdlab writes is ever half-written: whole files go through a temporary
file, ``fsync`` and ``os.replace``; ``metrics.csv`` grows by whole lines, each one
written with a single ``write`` and flushed to disk.
"""

from __future__ import annotations

import contextlib
import csv
import io as _io
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


class RunFolderError(ValueError):
    """An output folder that cannot be used (it holds another run, or is a file)."""


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; on success, move it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)


def write_json(path: str | os.PathLike, obj: Any) -> None:
    write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)


class MetricsWriter:
    """Appends one CSV row per generation to ``metrics.csv``.

    The header is fixed by the first row's keys; every later row must have the
    same keys (a missing or extra column is a bug, not something to paper over).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.columns: list[str] | None = None

    def append(self, row: dict[str, Any]) -> None:
        buf = _io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        if self.columns is None:
            self.columns = list(row)
            if not self.path.exists() or self.path.stat().st_size == 0:
                writer.writerow(self.columns)
        if list(row) != self.columns:
            raise ValueError(
                f"metrics row keys {sorted(row)} differ from header {self.columns}"
            )
        writer.writerow([_fmt(row[c]) for c in self.columns])
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, buf.getvalue().encode())
            os.fsync(fd)
        finally:
            os.close(fd)


def write_metrics(path: str | os.PathLike, rows: list[dict[str, Any]]) -> None:
    """Rewrite ``metrics.csv`` whole (atomically) from ``rows`` (a resume
    drops rows written after its checkpoint)."""
    buf = _io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    if rows:
        writer.writerow(list(rows[0]))
        for row in rows:
            writer.writerow([_fmt(v) for v in row.values()])
    write_bytes(path, buf.getvalue().encode())


def _fmt(value: Any) -> str:
    if isinstance(value, float | np.floating):
        return repr(float(value))
    return str(value)


def read_metrics(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """``metrics.csv`` as columns of floats (one entry per generation)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def prepare_run_folder(path: str | os.PathLike) -> Path:
    """Create ``path`` for a new run, refusing a folder that already holds one."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RunFolderError(f"output path {str(path)!r} is a file, not a folder")
    if (path / "config.json").exists():
        raise RunFolderError(
            f"output folder {str(path)!r} already holds a run (config.json); "
            "choose a new --out or delete that folder"
        )
    path.mkdir(parents=True, exist_ok=True)
    return path


@contextlib.contextmanager
def quiet_c_output():
    """Silence writes to file descriptors 1 and 2, C libraries' included.

    pybullet prints ``argv[0]=`` and its build time from C code when it connects;
    redirecting the Python-level ``sys.stdout`` cannot stop that, so the file
    descriptors themselves are pointed at ``/dev/null`` for the duration.
    """
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved = []
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in (1, 2):
            try:
                saved.append((fd, os.dup(fd)))
                os.dup2(devnull, fd)
            except OSError:
                pass
        yield
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)
