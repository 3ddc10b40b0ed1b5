"""What a run folder records about where and how it ran."""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import platform
import subprocess
from datetime import UTC, datetime
from pathlib import Path

PACKAGES = (
    "bdlab",
    "numpy",
    "scipy",
    "torch",
    "gymnasium",
    "pybullet",
    "pybullet_envs_gymnasium",
    "matplotlib",
)


def project_root() -> Path | None:
    """The source checkout bdlab runs from, if it runs from one."""
    here = Path(__file__).resolve()
    for parent in here.parents:
        if (parent / "pyproject.toml").exists() and (parent / "src" / "bdlab").is_dir():
            return parent
    return None


def git_state(root: Path | None) -> dict:
    """``{"git_sha", "git_dirty"}`` of the checkout (None where not a git checkout)."""
    if root is None:
        return {"git_sha": None, "git_dirty": None}

    def git(*args):
        return subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10
        )

    try:
        sha = git("rev-parse", "HEAD")
        if sha.returncode != 0:
            return {"git_sha": None, "git_dirty": None}
        dirty = git("status", "--porcelain", "--untracked-files=no").stdout.strip()
        return {"git_sha": sha.stdout.strip(), "git_dirty": bool(dirty)}
    except (OSError, subprocess.SubprocessError):
        return {"git_sha": None, "git_dirty": None}


def lock_hash(root: Path | None) -> str | None:
    if root is None or not (root / "environment.lock").exists():
        return None
    return hashlib.sha256((root / "environment.lock").read_bytes()).hexdigest()


def package_versions() -> dict[str, str | None]:
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def peak_rss_mb(pid: int | str = "self") -> float | None:
    """A process's peak resident memory in MB (``VmHWM``; None off Linux).

    Not ``getrusage``: a child's ``ru_maxrss`` counts the memory of the parent
    it was forked from before its ``exec``, so every spawned worker (and git)
    would report at least the main process's size."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return round(int(line.split()[1]) / 1024, 1)  # kB
    except OSError:
        pass
    return None


def peak_memory_mb(largest_worker: float | None) -> dict:
    """``{"main", "largest_worker"}``: peak resident MB of this process and of
    the largest evaluation worker (None without workers)."""
    return {"main": peak_rss_mb(), "largest_worker": largest_worker}


def manifest(config: dict, workers: int) -> dict:
    """The manifest of a run that starts now."""
    root = project_root()
    return {
        "config": config,
        "seed": config.get("seed"),
        **git_state(root),
        "lock_sha256": lock_hash(root),
        "packages": package_versions(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "machine_cores": os.cpu_count(),
        "workers": workers,
        "started": now(),
        "finished": None,
        "duration_s": None,
        "status": "running",
    }
