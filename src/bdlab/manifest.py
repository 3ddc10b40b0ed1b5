"""What a run folder records about where and how it ran.

Reproducible means: bit-identical on the same machine type (CPU model and
torch's CPU capability) with the same code and lock; elsewhere statistically
equivalent, not identical (torch's float arithmetic differs between CPU
instruction sets). So the manifest records the code version (commit, dirty
tree, lock file) and the machine (CPU model, torch's CPU capability, thread
settings), and :func:`differences` says what changed since a run was made.
It also records how fast the host was (``calibration``: a short fixed
benchmark, :mod:`bdlab.calibration`, at the run's start, each resume and its
end), so that CPU seconds can be compared across hosts.

This module never imports torch (evaluation workers deliberately never do): it
reads torch's CPU capability and thread count only where torch is already
imported, as it always is in the process that drives a run
(``bdlab.checkpoint`` needs it); elsewhere they are recorded as None. The
calibration imports torch inside its functions, so only :func:`measure_host`
(called by that process) runs it.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import platform
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

from bdlab import migrate
from bdlab.calibration import calibrate, cpu_model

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


def process_cpu_s() -> float:
    """CPU seconds (user + system) of this process, all its threads. The
    evaluation workers report their episodes' CPU themselves
    (:attr:`bdlab.evaluation.Evaluator.worker_cpu_s`): the operating system
    counts a child's only once it has ended, which a kill never lets happen."""
    import resource

    own = resource.getrusage(resource.RUSAGE_SELF)
    return own.ru_utime + own.ru_stime


def recorded_cpu_s(run_manifest: dict) -> float | None:
    """A run's CPU seconds, all its sessions together.

    Args:
        run_manifest: the JSON object of its manifest.json, as written (read
            through :func:`bdlab.migrate.manifest`).

    Returns:
        Its ``cpu_s``, or None where it is missing or known to be short (a
        resume lost the CPU seconds before it).
    """
    cpu = migrate.manifest(run_manifest).get("cpu_s")
    return None if cpu is None else float(cpu)


def peak_memory_mb(largest_worker: float | None) -> dict:
    """``{"main", "largest_worker"}``: peak resident MB of this process and of
    the largest evaluation worker (None without workers)."""
    return {"main": peak_rss_mb(), "largest_worker": largest_worker}


THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS")


def machine(config: dict | None = None) -> dict:
    """``{"cpu_model", "torch_cpu_capability", "threads"}`` of this process.

    torch's values only if torch is already imported (see the module
    docstring): this never imports it."""
    torch = sys.modules.get("torch")
    capability = torch_threads = None
    if torch is not None:
        try:
            capability = torch.backends.cpu.get_cpu_capability()
        except (AttributeError, RuntimeError):
            capability = None
        torch_threads = torch.get_num_threads()
    rl = (config or {}).get("rl")
    return {
        "cpu_model": cpu_model(),
        "torch_cpu_capability": capability,
        "threads": {
            "torch": torch_threads,
            "rl.torch_threads": rl.get("torch_threads")
            if isinstance(rl, dict)
            else None,
            **{name: os.environ.get(name) for name in THREAD_VARIABLES},
        },
    }


CODE_KEYS = ("git_sha", "git_dirty", "lock_sha256")
"""What makes the code a run ran on: a difference may change any result."""

MACHINE_KEYS = ("cpu_model", "torch_cpu_capability")
"""What makes the machine a run ran on: a difference may change the last digits."""


def differences(recorded: dict, here: dict, where: str) -> tuple[list[str], list[str]]:
    """``(code, machine)``: one warning line for each of :data:`CODE_KEYS` and
    of :data:`MACHINE_KEYS` that ``recorded`` (a run's manifest) has and that
    differs in ``here``; ``where`` names the run folder."""
    code = [
        f"{key} was {recorded[key]!r} for {where}, is {here.get(key)!r} now; "
        "results may differ"
        for key in CODE_KEYS
        if key in recorded and recorded[key] != here.get(key)
    ]
    machine_ = [
        f"{key} was {recorded[key]!r} for {where}, is {here.get(key)!r} now; "
        "results may differ in the last digits: torch's float arithmetic "
        "differs between CPU instruction sets"
        for key in MACHINE_KEYS
        if key in recorded and recorded[key] != here.get(key)
    ]
    return code, machine_


CALIBRATION_ENV = "BDLAB_CALIBRATION"
"""The environment variable that, set to ``0``, skips the host calibration
(the manifest's ``calibration`` stays None). For bdlab's own tests only, whose
hundreds of tiny runs would each spend seconds on it; a real run always
measures its host."""


def measure_host(moment: str) -> dict | None:
    """One calibration of this host (:func:`bdlab.calibration.calibrate`).

    Args:
        moment: when in the run: ``"start"``, ``"resume"`` or ``"end"``.

    Returns:
        ``{"moment": moment, **calibrate(), "at": now()}``, or None where
        :data:`CALIBRATION_ENV` is ``0``.
    """
    if os.environ.get(CALIBRATION_ENV) == "0":
        return None
    return {"moment": moment, **calibrate(), "at": now()}


def add_calibration(calibration: list | None, record: dict | None) -> list | None:
    """A manifest's ``calibration`` with one more measurement.

    Args:
        calibration: the manifest's list of measurements (None: none yet).
        record: a :func:`measure_host` result (None: not measured).

    Returns:
        ``calibration`` with ``record`` appended; ``calibration`` itself where
        ``record`` is None.
    """
    if record is None:
        return calibration
    return [*(calibration or []), record]


def manifest(config: dict, workers: int, calibration: list | None = None) -> dict:
    """The manifest of a run that starts now.

    Args:
        config: the run's config, as a dict.
        workers: the evaluation workers it uses.
        calibration: its host calibrations so far (:func:`add_calibration`;
            None: none).

    Returns:
        The manifest.json object.
    """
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
        **machine(config),
        "calibration": calibration,
        "workers": workers,
        "started": now(),
        "finished": None,
        "duration_s": None,
        "status": "running",
    }
