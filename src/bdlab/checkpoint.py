"""Checkpoints: the complete state of a run, written so that none is ever half-there.

A run folder's ``checkpoint/`` holds ``gen_<generation>.pt`` (a ``torch.save``
of the driver's state: archive, replay buffer, critic and greedy actors with
their targets and optimiser states, generator states, the metrics rows, the
config and a schema version) and ``latest.json``, which names the newest
complete file and its sha256. A new checkpoint is written to a temporary file,
fsync'd and renamed; only then does ``latest.json`` (written the same way)
point at it, and only then is the previous file removed. A crash at any moment
leaves ``latest.json`` naming a complete, verified checkpoint.

Loading refuses, with a message saying why, a checkpoint of another schema,
of another config, whose bytes do not match their recorded digest, or whose
contents do not have the layout this module writes (:func:`check_layout`); a
``checkpoint/`` that is a symbolic link is refused too (see :mod:`bdlab.io`).
A full disk while writing is an ``OSError`` with nothing half-written left.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import torch

from bdlab import migrate
from bdlab.io import (
    RunFolderError,
    atomic_path,
    loads_json,
    read_json_object,
    refuse_symlink,
    write_json,
)

SCHEMA = 1
"""Version of the checkpoint layout; a checkpoint of another is refused."""

RESULT_NEUTRAL = (
    "workers",
    "progress",
    "checkpoint_every",
    "keep_checkpoint",
    "episode_timeout_s",
    "simulator",  # bit-identical episodes (tests/test_bullet.py)
)
"""Config fields that never change results, so a resume may change them."""


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used, and why."""


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _tensors(tree):
    """numpy arrays -> tensors, recursively (``torch.load(weights_only=True)``
    reads tensors and plain Python values only)."""
    if isinstance(tree, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(tree))
    if isinstance(tree, dict):
        return {k: _tensors(v) for k, v in tree.items()}
    return tree


def _arrays(tree):
    """The inverse of :func:`_tensors` for the numpy parts of a state."""
    if isinstance(tree, torch.Tensor):
        return tree.numpy()
    if isinstance(tree, dict):
        return {k: _arrays(v) for k, v in tree.items()}
    return tree


def comparable(config: dict) -> dict:
    """The result-affecting part of a config dict. It is read back through
    ``RunConfig`` first, so fields added since it was written count with their
    defaults (a run folder of an older bdlab still matches its own config)."""
    from bdlab.config import ConfigError, RunConfig

    try:
        config = json.loads(json.dumps(RunConfig.from_dict(config).to_dict()))
    except (ConfigError, TypeError):
        pass  # not a config this bdlab can read: compared as written
    return {k: v for k, v in config.items() if k not in RESULT_NEUTRAL}


def _folder(run_folder: str | Path) -> Path:
    """``<run_folder>/checkpoint``, refused (:class:`CheckpointError`) when it
    is a symbolic link: checkpoints are never written or read outside the run."""
    try:
        return refuse_symlink(Path(run_folder) / "checkpoint")
    except RunFolderError as err:
        raise CheckpointError(str(err)) from None


def _write(payload: dict, path: Path) -> None:
    """``torch.save`` to ``path`` atomically. torch's own file writer reports
    a failed write (a full disk: ENOSPC) as a RuntimeError of its C++ code;
    it is raised as the OSError it is, in one line with the space left."""
    with atomic_path(path) as tmp:
        try:
            torch.save(payload, tmp)
        except RuntimeError as err:
            words = str(err).strip().splitlines()[0][:200]
            try:
                free = f"{shutil.disk_usage(path.parent).free / 2**20:,.0f} MB free"
            except OSError:
                free = "free space unknown"
            raise OSError(
                f"checkpoint {path.name} could not be written (torch: {words}); "
                f"is the disk full? ({free} there); nothing was half-written"
            ) from None


def save(folder: str | Path, state: dict) -> Path:
    """Write ``state`` (from :meth:`bdlab.runner.Runner.state_dict`) as the
    run's newest checkpoint.

    Returns:
        The checkpoint file's path.

    Raises:
        CheckpointError: ``checkpoint/`` is a symbolic link.
        OSError: it cannot be written (a full disk, no permission); the
            previous checkpoint is then still the newest, and no partial file
            is left.
    """
    folder = _folder(folder)
    folder.mkdir(parents=True, exist_ok=True)
    name = f"gen_{state['generation']:06d}.pt"
    payload = {
        **state,
        "archive": _tensors(state["archive"]),
        "buffer": _tensors(state["buffer"]),
    }
    _write(payload, folder / name)
    previous = None
    latest = folder / "latest.json"
    if latest.exists():
        try:
            previous = read_json_object(latest, "the newest checkpoint").get("file")
        except RunFolderError:
            previous = None
    write_json(
        latest,
        {
            "schema": SCHEMA,
            "file": name,
            "sha256": _sha256(folder / name),
            "generation": state["generation"],
            "evaluations": state["evaluations"],
        },
    )
    if _plain_name(previous) and previous != name:
        stale = folder / previous
        if stale.is_file() and not stale.is_symlink():
            stale.unlink()
    return folder / name


def _plain_name(name) -> bool:
    """True for a file name of the checkpoint folder (not '', '.', '..', a
    path or a hidden file)."""
    return (
        isinstance(name, str)
        and bool(name)
        and Path(name).name == name
        and not name.startswith(".")
    )


def latest_generation(folder: str | Path) -> int | None:
    """The generation of run ``folder``'s newest complete checkpoint, as
    ``latest.json`` names it (None where there is none or it is damaged)."""
    folder = Path(folder) / "checkpoint"
    try:
        meta = read_json_object(refuse_symlink(folder) / "latest.json",
                                "the newest checkpoint")  # fmt: skip
    except RunFolderError:
        return None
    generation, name = meta.get("generation"), meta.get("file")
    if not isinstance(generation, int) or not isinstance(name, str):
        return None
    return generation if (folder / Path(name).name).is_file() else None


def save_failure(folder: str | Path, state: dict) -> Path:
    """The state at a failure, for inspection only (never resumed from)."""
    path = _folder(folder) / "failure.pt"
    payload = {**state, "archive": _tensors(state["archive"])}
    payload["buffer"] = _tensors(state["buffer"])
    _write(payload, path)
    return path


def load(folder: str | Path, config: dict, run_manifest: dict | None = None) -> dict:
    """The newest checkpoint of run ``folder``, checked against ``config``,
    as today's bdlab writes it (one of an older bdlab is upgraded by
    :func:`bdlab.migrate.checkpoint_state`).

    Args:
        folder: the run folder.
        config: the run's config as a dict (:meth:`RunConfig.to_dict`).
        run_manifest: the run's manifest.json (an older checkpoint's CPU
            seconds are read from it).

    Returns:
        The state (see :meth:`bdlab.runner.Runner.state_dict`), its archive
        and buffer as numpy arrays.

    Raises:
        CheckpointError: no checkpoint, or one that is damaged, of another
            schema, of another config or of another layout, or a
            ``checkpoint/`` that is a symbolic link.
    """
    path = _newest(Path(folder))
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # noqa: BLE001 - any unreadable file is the same error
        # torch's own text can advise weights_only=False (unsafe): not shown
        raise CheckpointError(
            f"checkpoint {path} is damaged: not a checkpoint bdlab can read "
            f"({type(err).__name__}, though its sha256 matches {path.parent / 'latest.json'}); "
            "refusing it"
        ) from None
    check_layout(state, path)
    _check_config(state, config, path)
    state["archive"] = _arrays(state["archive"])
    state["buffer"] = _arrays(state["buffer"])
    return migrate.checkpoint_state(state, run_manifest)


def _newest(folder: Path) -> Path:
    """The checkpoint file ``latest.json`` names, its digest verified."""
    latest = _folder(folder) / "latest.json"
    if not latest.exists() and (folder / "archive_final.npz").is_file():
        raise CheckpointError(
            f"{str(folder)!r} has no checkpoint ({latest} is missing) but holds "
            "archive_final.npz: the run reached its end and was stopped while "
            "writing its last files (or its checkpoint was removed), so it "
            "cannot be resumed; start it again with a new --out"
        )
    if not latest.exists():
        raise CheckpointError(
            f"{str(folder)!r} has no checkpoint ({latest} is missing): the run "
            "stopped before its first checkpoint was complete, so it cannot be "
            "resumed; start it again with a new --out (or delete that folder)"
        )
    try:
        meta = read_json_object(latest, "the newest checkpoint")
    except RunFolderError as err:
        raise CheckpointError(f"{err}; refusing it") from None
    name, digest = meta.get("file"), meta.get("sha256")
    if not _plain_name(name):
        raise CheckpointError(
            f"{latest} is corrupted (it names no checkpoint file of the folder: "
            f"{str(name)[:80]!r}); refusing it"
        )
    if not isinstance(digest, str):
        raise CheckpointError(f"{latest} is corrupted (no sha256); refusing it")
    if meta.get("schema") != SCHEMA:
        raise CheckpointError(
            f"checkpoint schema {meta.get('schema')!r} is not this bdlab's ({SCHEMA}); "
            "it cannot be resumed by this version"
        )
    path = latest.parent / name
    if path.is_symlink():
        raise CheckpointError(f"checkpoint file {path} named by {latest} is a "
                              "symbolic link; refusing it")  # fmt: skip
    if not path.exists():
        raise CheckpointError(f"checkpoint file {path} named by {latest} is missing")
    if _sha256(path) != digest:
        raise CheckpointError(
            f"checkpoint {path} is truncated or corrupted (its sha256 does not match "
            f"{latest}); refusing it"
        )
    return path


def _check_config(state: dict, config: dict, path: Path) -> None:
    """The checkpoint's config is ``config`` where results depend on it."""
    try:
        saved = loads_json(state["config"], "its config")
    except ValueError as err:
        raise CheckpointError(f"checkpoint {path} is damaged: {err}") from None
    if not isinstance(saved, dict):
        raise CheckpointError(f"checkpoint {path} is damaged: its config is not "
                              "a JSON object")  # fmt: skip
    config = json.loads(json.dumps(config))  # tuples -> lists, as saved
    saved, config = comparable(saved), comparable(config)
    if saved != config:
        differ = sorted(
            k for k in set(saved) | set(config) if saved.get(k) != config.get(k)
        )
        raise CheckpointError(
            f"checkpoint {path} belongs to another config (differs in {differ}); "
            "refusing it"
        )


_NUMBER = (int, float)
_TENSORS = "tensors"
LAYOUT = {
    "schema": int, "config": str, "generation": int, "evaluations": int,
    "env_steps": int, "elapsed_s": _NUMBER, "rows": list,
    "archive": {"fitness": torch.Tensor, "descriptors": torch.Tensor,
                "genomes": torch.Tensor, "filled": torch.Tensor},
    "buffer": dict, "learner": dict,
}  # fmt: skip
"""What every checkpoint holds, by key: a type, or a dict of the keys below
it. Optional keys (older checkpoints lack them) are in :data:`OPTIONAL`."""
OPTIONAL = {
    "pipeline": {"trained_for": int, "learning": dict},
    "snapshot_due": list, "cpu_s": (int, float, type(None)),
}  # fmt: skip
BUFFER = {"size": int, "added": int, "obs": torch.Tensor, "action": torch.Tensor,
          "reward": torch.Tensor, "next_obs": torch.Tensor,
          "not_done": torch.Tensor, "descriptor": torch.Tensor}  # fmt: skip
"""A non-empty replay buffer's state (``intended`` is optional)."""
LEARNER = {
    "critic": _TENSORS, "critic_target": _TENSORS, "greedy": _TENSORS,
    "greedy_target": _TENSORS, "updates": int, "generator": torch.Tensor,
    "critic_optimiser": {"state": dict, "param_groups": list},
    "greedy_optimiser": {"state": dict, "param_groups": list},
}  # fmt: skip
"""A learner's state (:meth:`bdlab.critic.ActorCritic.state_dict`)."""


def check_layout(state, path: Path) -> None:
    """Refuse a checkpoint whose contents are not laid out as :func:`save`
    writes them (a crafted or foreign file with a matching digest), in one
    line naming the first key at fault.

    Args:
        state: what ``torch.load`` read.
        path: the file, for the message.

    Raises:
        CheckpointError: a missing key or a value of the wrong type.
    """
    if not isinstance(state, dict):
        raise CheckpointError(
            f"checkpoint {path} is not a bdlab checkpoint (it holds a "
            f"{type(state).__name__}, not a dict); refusing it"
        )
    if state.get("schema") != SCHEMA:
        raise CheckpointError(f"checkpoint {path} has schema {state.get('schema')!r}")
    wrong = _misfit(state, LAYOUT, "")
    wrong = wrong or _misfit(state, OPTIONAL, "", optional=True)
    if state.get("buffer"):
        wrong = wrong or _misfit(state["buffer"], BUFFER, "buffer.")
    if state.get("learner"):
        wrong = wrong or _misfit(state["learner"], LEARNER, "learner.")
    rows = state.get("rows")
    if not wrong and not all(isinstance(row, dict) for row in rows):
        wrong = "rows (not a list of dicts)"
    if wrong:
        raise CheckpointError(
            f"checkpoint {path} is not laid out as bdlab writes checkpoints "
            f"({wrong}); refusing it"
        )


def _misfit(tree: dict, layout: dict, prefix: str, optional=False) -> str | None:
    """The first key of ``layout`` that ``tree`` lacks or holds wrongly."""
    for key, kind in layout.items():
        if key not in tree:
            if optional:
                continue
            return f"no {prefix}{key}"
        value = tree[key]
        if isinstance(kind, dict):
            if not isinstance(value, dict):
                return f"{prefix}{key} is not a dict"
            wrong = _misfit(value, kind, f"{prefix}{key}.")
            if wrong:
                return wrong
        elif kind == _TENSORS:
            if not isinstance(value, list | tuple) or not all(
                isinstance(v, torch.Tensor) for v in value
            ):
                return f"{prefix}{key} is not a list of tensors"
        elif not isinstance(value, kind) or isinstance(value, bool):
            return f"{prefix}{key} is a {type(value).__name__}"
    return None
