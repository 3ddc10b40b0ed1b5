"""Files: atomic writes, run folders, metrics rows, quiet C-level output,
notebooks without machine paths or images.

Nothing bdlab writes is ever half-written: whole files go through a temporary
file, ``fsync`` and ``os.replace``; ``metrics.csv`` grows by whole lines, each one
written with a single ``write`` and flushed to disk. Every file gets the mode a
plain ``open`` would give it (0666 less the umask: 0644 under the usual 022).

A run folder is claimed by :class:`RunLock` (``<folder>/.lock``) before any work
and held for the run's life; every JSON file a run reads back goes through
:func:`read_json_object`, so a damaged one is one clear error, never a traceback.

Symbolic links inside a run, report or ``bdlab init`` folder are never
followed: the lock file, ``metrics.csv`` and every JSON file read back are
opened with ``O_NOFOLLOW``, and :func:`refuse_symlink` refuses the others
(a ``checkpoint/`` link, a file ``bdlab slim`` copies, a file ``bdlab init``
writes), each in one line naming the link. The folder itself may be a link
(runs on another disk); only what lies in it is checked.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import fcntl
import io as _io
import json
import os
import re
import secrets
import socket
import sys
from pathlib import Path
from typing import Any

import numpy as np


class RunFolderError(ValueError):
    """A run folder that cannot be used (it holds another run, is in use, is a
    file, or a file it needs is missing, damaged or a symbolic link)."""


JSON_DEPTH = 64
"""The deepest nesting of lists and objects a JSON file bdlab reads back may
have (bdlab's own files nest 4 deep; deeper is a crafted or damaged file)."""


def symlink_message(path: str | os.PathLike) -> str:
    """'<path> is a symbolic link (to <target>): ...', the refusal of a link
    inside a run, report or init folder."""
    try:
        target = os.readlink(path)
    except OSError:
        target = "?"
    return (
        f"{path} is a symbolic link (to {target!r}); bdlab never follows a link "
        "inside a run, report or init folder: put the file itself there, or "
        "remove the link"
    )


def refuse_symlink(path: str | os.PathLike) -> Path:
    """``path``, or :class:`RunFolderError` when it is a symbolic link
    (dangling or not; see :func:`symlink_message`).

    Args:
        path: a file or folder inside a run, report or init folder.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        RunFolderError: ``path`` is a symbolic link.
    """
    path = Path(path)
    if path.is_symlink():
        raise RunFolderError(symlink_message(path))
    return path


def _open_nofollow(path: Path, flags: int, mode: int = 0o666) -> int:
    """``os.open(path, flags | O_NOFOLLOW)``; a link is :class:`RunFolderError`."""
    try:
        return os.open(path, flags | os.O_NOFOLLOW, mode)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise RunFolderError(symlink_message(path)) from None
        raise


def read_bytes(path: str | os.PathLike) -> bytes:
    """The bytes of the file ``path``, never through a symbolic link.

    Raises:
        RunFolderError: ``path`` is a symbolic link.
        OSError: it cannot be read (missing, a folder, no permission).
    """
    path = Path(path)
    fd = _open_nofollow(path, os.O_RDONLY)
    with os.fdopen(fd, "rb") as f:
        return f.read()


def json_depth_exceeded(obj: Any, limit: int = JSON_DEPTH) -> bool:
    """True when ``obj`` (parsed JSON) nests lists and dicts deeper than
    ``limit`` (checked without recursion)."""
    stack = [(obj, 1)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict | list):
            if depth > limit:
                return True
            values = item.values() if isinstance(item, dict) else item
            stack.extend((v, depth + 1) for v in values)
    return False


class JSONDepthError(ValueError):
    """JSON nested deeper than :data:`JSON_DEPTH`."""


def loads_json(text: str | bytes, what: str) -> Any:
    """Parse JSON that bdlab wrote, bounded in depth (:data:`JSON_DEPTH`).

    Args:
        text: the JSON text.
        what: what it is, for the message.

    Returns:
        The parsed value.

    Raises:
        JSONDepthError: nested deeper than :data:`JSON_DEPTH` (the message
            names ``what``).
        ValueError: not JSON.
    """
    try:
        obj = json.loads(text)
    except RecursionError:
        obj = None
        deep = True
    else:
        deep = json_depth_exceeded(obj)
    if deep:
        raise JSONDepthError(
            f"{what} nests lists or objects more than {JSON_DEPTH} deep"
        )
    return obj


def _create_temporary(folder: Path, name: str) -> Path:
    """A new empty file ``.<name>.<random>.tmp`` in ``folder``, created like a
    plain ``open`` would (mode 0666 less the umask; ``mkstemp`` gives 0600)."""
    while True:
        tmp = folder / f".{name}.{secrets.token_hex(4)}.tmp"
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
            return tmp
        except FileExistsError:
            continue


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; on success, move it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _create_temporary(path.parent, path.name)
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
        fd = _open_nofollow(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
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
    """``metrics.csv`` as columns of floats (one entry per generation).

    Raises:
        RunFolderError: ``path`` is a symbolic link.
    """
    text = read_bytes(path).decode("utf-8")
    rows = list(csv.DictReader(_io.StringIO(text, newline="")))
    if not rows:
        return {}
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def read_json_object(path: str | os.PathLike, what: str, hint: str = "") -> dict:
    """The JSON object in ``path``, or :class:`RunFolderError` saying in one
    line what is wrong with it: missing, unreadable, empty, not text, not JSON,
    or JSON but not an object. ``what`` names the file's role in the message;
    ``hint`` (e.g. "; start again with a new --out") is appended to it."""
    path = Path(path)
    try:
        data = read_bytes(path)
    except RunFolderError as err:
        raise RunFolderError(f"{err} ({what}){hint}") from None
    except FileNotFoundError:
        raise RunFolderError(f"{path} ({what}) is missing{hint}") from None
    except OSError as err:
        raise RunFolderError(
            f"{path} ({what}) cannot be read: {err.strerror or err}{hint}"
        ) from None
    if not data.strip():
        raise RunFolderError(f"{path} ({what}) is damaged: it is empty{hint}")
    try:
        obj = loads_json(data.decode("utf-8"), "it")
    except UnicodeDecodeError:
        raise RunFolderError(
            f"{path} ({what}) is damaged: it is not text (not UTF-8){hint}"
        ) from None
    except JSONDepthError as err:
        raise RunFolderError(f"{path} ({what}) is damaged: {err}{hint}") from None
    except ValueError as err:
        raise RunFolderError(
            f"{path} ({what}) is damaged: it is not valid JSON ({err}){hint}"
        ) from None
    if not isinstance(obj, dict):
        raise RunFolderError(
            f"{path} ({what}) is damaged: it holds a JSON {type(obj).__name__}, "
            f"not an object{hint}"
        )
    return obj


def check_npz(path: str | os.PathLike) -> Path:
    """``path``, checked to be an ``.npz`` file before numpy reads it (numpy
    takes any other bytes for a pickle and advises ``allow_pickle``, which
    would be unsafe advice for a damaged file).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        RunFolderError: a symbolic link, or not a zip file (damaged).
        OSError: it cannot be read.
    """
    path = Path(path)
    fd = _open_nofollow(path, os.O_RDONLY)
    with os.fdopen(fd, "rb") as f:
        head = f.read(4)
    if head != b"PK\x03\x04":
        raise RunFolderError(
            f"{path} is damaged: it is not an .npz archive (a zip file); "
            "delete it or copy it again from where it came"
        )
    return path


def check_writable(folder: str | os.PathLike, what: str) -> None:
    """Refuse, before any work, a folder that cannot be written (read-only,
    no permission, or a read-only file system), by creating and removing a
    temporary file in it.

    Args:
        folder: the folder.
        what: what would be written there, for the message.

    Raises:
        RunFolderError: the folder cannot be written (the message says why).
    """
    try:
        os.unlink(_create_temporary(Path(folder), "probe"))
    except OSError as err:
        raise RunFolderError(
            f"{folder} cannot be written ({err.strerror or err}), so {what} "
            "cannot be saved there; nothing was written"
        ) from None


LOCK_NAME = ".lock"
"""The file of a run folder that :class:`RunLock` holds."""


class RunLock:
    """An exclusive claim on a run folder, held for the run's life.

    ``<folder>/.lock`` is opened and ``flock``-ed (exclusive, non-blocking) and
    then names its holder: ``{"pid", "host", "since"}``. The kernel drops an
    ``flock`` when its process ends, however it ends, so a lock file left by a
    killed run is *stale*: the next claim takes it over and :attr:`stale` names
    the process that left it. :meth:`release` removes the file. The descriptor
    is not inherited by spawned processes (evaluation workers never hold it).
    """

    def __init__(
        self,
        folder: str | os.PathLike,
        name: str = LOCK_NAME,
        what: str = "run folder",
    ):
        self.folder = Path(folder)
        self.path = self.folder / name
        self.what = what
        self.stale: dict | None = None
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self, advice: str) -> RunLock:
        """Claim the folder, or raise :class:`RunFolderError` naming the folder
        and the process that holds it, followed by ``advice``."""
        while True:
            fd = _open_nofollow(self.path, os.O_RDWR | os.O_CREAT)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _holder(_read_fd(fd))
                os.close(fd)
                raise RunFolderError(
                    f"{self.what} {str(self.folder)!r} is in use by {holder} "
                    f"({self.path}); {advice}"
                ) from None
            except BaseException:
                os.close(fd)
                raise
            try:  # the file locked must still be the one at the path (a holder
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:  # that released it may have removed it)
                same = False
            if same:
                break
            os.close(fd)
        text = _read_fd(fd)
        if text.strip():
            self.stale = _parse_holder(text)
        record = {"pid": os.getpid(), "host": socket.gethostname(), "since": _now()}
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(record) + "\n").encode(), 0)
        self._fd = fd
        return self

    def stale_message(self) -> str | None:
        """The warning for a stale lock taken over (None if there was none)."""
        if self.stale is None:
            return None
        return (
            f"{self.path} was left by {_holder(self.stale)}, which no longer runs "
            "(it ended without releasing it); taking the folder over"
        )

    def release(self) -> None:
        """Remove the lock file and drop the lock (again: nothing)."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            if os.path.samestat(os.fstat(fd), os.stat(self.path)):
                os.unlink(self.path)
        except OSError:
            pass
        finally:
            os.close(fd)

    def __del__(self):
        try:
            self.release()
        except Exception:  # noqa: BLE001 - at interpreter exit, os may be gone
            pass


def _now() -> str:
    from datetime import UTC, datetime

    return datetime.now(UTC).isoformat(timespec="seconds")


def _read_fd(fd: int) -> str:
    try:
        return os.pread(fd, 4096, 0).decode("utf-8", "replace")
    except OSError:
        return ""


def _parse_holder(text: str) -> dict:
    try:
        holder = json.loads(text)
    except ValueError:
        holder = None
    return holder if isinstance(holder, dict) else {"text": text.strip()[:80]}


def _holder(holder: str | dict) -> str:
    """'process 123 on host (since ...)' from a lock file's text or record."""
    if isinstance(holder, str):
        if not holder.strip():
            return "another process (still starting)"
        holder = _parse_holder(holder)
    if "pid" not in holder:
        return f"an unknown process ({holder.get('text', '')!r})"
    since = f" since {holder['since']}" if holder.get("since") else ""
    return f"process {holder['pid']} on {holder.get('host', '?')}{since}"


ABLATION_LOCK_NAME = ".ablate.lock"
"""The file of a runs folder that :func:`lock_runs_folder` holds."""


def lock_runs_folder(runs_dir: str | os.PathLike) -> RunLock:
    """Claim the runs folder of ``bdlab ablate`` for this process (a
    :class:`RunLock` on ``<runs_dir>/.ablate.lock``), so a second ablate on
    the same runs folder is refused at once instead of colliding with this
    one's runs, copies and report step. Release it with
    :meth:`RunLock.release` (a process that dies releases it too).

    Args:
        runs_dir: the runs folder (created if missing).

    Returns:
        The held lock.

    Raises:
        RunFolderError: another process holds it (the message names it), or
            the lock file is a symbolic link.
        OSError: the folder cannot be created.
    """
    runs_dir = Path(runs_dir)
    runs_dir.mkdir(parents=True, exist_ok=True)
    return RunLock(runs_dir, ABLATION_LOCK_NAME, "runs folder").acquire(
        "another bdlab ablate is using it: wait for it to end, or give "
        "another --runs-dir"
    )


def is_debris(path: Path) -> bool:
    """A temporary file of :func:`atomic_path` (``.<name>.<8 hex>.tmp``)."""
    name = path.name
    return name.startswith(".") and name.endswith(".tmp") and name.count(".") >= 3


def remove_debris(folder: str | os.PathLike) -> None:
    """Remove the temporary files that writers killed mid-write left in
    ``folder`` (call it holding the folder's :class:`RunLock`: no one else
    writes there then). Nothing is removed through a symbolic link: a folder
    that is one is left alone (its files may lie anywhere; a ``checkpoint/``
    link is refused where it is used, see :func:`bdlab.checkpoint.load`), and
    of its entries only plain files are removed."""
    folder = Path(folder)
    if folder.is_dir() and not folder.is_symlink():
        for path in folder.iterdir():
            if is_debris(path) and path.is_file() and not path.is_symlink():
                path.unlink(missing_ok=True)


def claim_new_run_folder(path: str | os.PathLike) -> RunLock:
    """Create and claim ``path`` for a new run (see :class:`RunLock`), refusing
    a file, a folder in use, and a folder that holds anything (a run, or the
    files of one: a new run never appends to another's ``metrics.csv``; only
    a stale lock and half-written temporary files are taken over)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RunFolderError(f"output path {str(path)!r} is a file, not a folder")
    path.mkdir(parents=True, exist_ok=True)
    lock = RunLock(path).acquire("wait for that run to end, or choose another --out")
    remove_debris(path)  # of a run killed while it wrote its first files
    held = sorted(p.name for p in path.iterdir() if p.name != LOCK_NAME)
    if "config.json" in held:
        lock.release()
        raise RunFolderError(
            f"output folder {str(path)!r} already holds a run (config.json); "
            "choose a new --out or delete that folder"
        )
    if held:
        lock.release()
        names = ", ".join(held[:5]) + (", ..." if len(held) > 5 else "")
        raise RunFolderError(
            f"output folder {str(path)!r} is not empty (it holds {names}) but "
            "holds no run (no config.json); a new run needs a new or empty "
            "folder: choose a new --out or delete that folder"
        )
    return lock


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


# ------------------------------------------------------------------ notebooks


def strip_paths(text: str, paths) -> str:
    """Replace machine paths (and the home folder) with neutral placeholders.
    A Python environment's folder (in warnings' file names) is ``<env>``
    wherever it lies: runs may come from another checkout's venv."""
    text = re.sub(
        r"(?:/[^\s\"'/<>]+)+(?=/lib/python3\.\d+/site-packages/)", "<env>", text
    )
    for path in sorted({str(p) for p in paths}, key=len, reverse=True):
        text = text.replace(path, "<here>")
    return re.sub(r"/(?:home|Users|root)/[^\s\"'/]+", "<home>", text)


def without_images(notebook):
    """The notebook with image outputs dropped (a report's figures are files)."""
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            data = output.get("data")
            if data:
                for key in [k for k in data if k.startswith("image/")]:
                    del data[key]
    return notebook
