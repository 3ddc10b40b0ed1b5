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
of another config, or whose bytes do not match their recorded digest.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch

from bdlab import migrate
from bdlab.io import RunFolderError, atomic_path, read_json_object, write_json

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


def save(folder: str | Path, state: dict) -> Path:
    """Write ``state`` (from :meth:`bdlab.runner.Runner.state_dict`) as the
    run's newest checkpoint; returns its path."""
    folder = Path(folder) / "checkpoint"
    folder.mkdir(parents=True, exist_ok=True)
    name = f"gen_{state['generation']:06d}.pt"
    payload = {
        **state,
        "archive": _tensors(state["archive"]),
        "buffer": _tensors(state["buffer"]),
    }
    with atomic_path(folder / name) as tmp:
        torch.save(payload, tmp)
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
    if (
        isinstance(previous, str)
        and previous != name
        and Path(previous).name == previous
        and (folder / previous).exists()
    ):
        (folder / previous).unlink()
    return folder / name


def latest_generation(folder: str | Path) -> int | None:
    """The generation of run ``folder``'s newest complete checkpoint, as
    ``latest.json`` names it (None where there is none or it is damaged)."""
    folder = Path(folder) / "checkpoint"
    try:
        meta = read_json_object(folder / "latest.json", "the newest checkpoint")
    except RunFolderError:
        return None
    generation, name = meta.get("generation"), meta.get("file")
    if not isinstance(generation, int) or not isinstance(name, str):
        return None
    return generation if (folder / Path(name).name).is_file() else None


def save_failure(folder: str | Path, state: dict) -> Path:
    """The state at a failure, for inspection only (never resumed from)."""
    path = Path(folder) / "checkpoint" / "failure.pt"
    payload = {**state, "archive": _tensors(state["archive"])}
    payload["buffer"] = _tensors(state["buffer"])
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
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
            schema or of another config.
    """
    folder = Path(folder)
    latest = folder / "checkpoint" / "latest.json"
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
    if not isinstance(name, str) or Path(name).name != name or not name:
        raise CheckpointError(f"{latest} is corrupted (no file name); refusing it")
    if not isinstance(digest, str):
        raise CheckpointError(f"{latest} is corrupted (no sha256); refusing it")
    if meta.get("schema") != SCHEMA:
        raise CheckpointError(
            f"checkpoint schema {meta.get('schema')!r} is not this bdlab's ({SCHEMA}); "
            "it cannot be resumed by this version"
        )
    path = folder / "checkpoint" / name
    if not path.exists():
        raise CheckpointError(f"checkpoint file {path} named by {latest} is missing")
    if _sha256(path) != digest:
        raise CheckpointError(
            f"checkpoint {path} is truncated or corrupted (its sha256 does not match "
            f"{latest}); refusing it"
        )
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:  # noqa: BLE001 - any unreadable file is the same error
        raise CheckpointError(f"checkpoint {path} cannot be read: {err}") from None
    if state.get("schema") != SCHEMA:
        raise CheckpointError(f"checkpoint {path} has schema {state.get('schema')!r}")
    saved = json.loads(state["config"])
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
    state["archive"] = _arrays(state["archive"])
    state["buffer"] = _arrays(state["buffer"])
    return migrate.checkpoint_state(state, run_manifest)
