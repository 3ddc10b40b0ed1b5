"""Ablations: a TOML file of arms x tasks x seeds, run as papermill jobs.

An ablation file (``ablations/*.toml``)::

    name = "contrastive_only"
    description = "Thesis Fig. 5.1: ..."
    tasks = ["ant-omni"]          # overridable with --task
    seeds = [0, 1, 2]
    budget = "small"              # overridable with --budget
    baseline = "pga-me"           # the arm every other arm is tested against
    reevaluate = 10               # optional: rollouts per elite of each final
                                  # archive on stochastic tasks (bdlab.reevaluation)

    [arms.pga-me]
    algo = "pga-me"

    [arms.bd-pga-1]
    algo = "bd-pga"
    greedy_actors = 1

Every value is checked before anything runs; a bad one gets one message
naming the file, the line and what is allowed (:class:`AblationError`).

:func:`run_ablation` executes ``notebooks/run_experiment`` once per
(arm, task, seed) with papermill, each in its own kernel process, at most
``jobs`` at a time; a run folder that already holds a finished run of the
same config is skipped, an interrupted one resumes from its checkpoint. Then
``notebooks/ablation_report`` turns the runs into a versioned report
(:mod:`bdlab.report`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import signal
import sys
import threading
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from bdlab.config import (
    BUDGETS,
    EXECUTION_ONLY,
    PG_SETTINGS,
    RUN_AXES,
    ConfigError,
    make_config,
    normalise_settings,
    override,
)

TOP_KEYS = {"name": str, "description": str, "tasks": list, "seeds": list,
            "budget": str, "baseline": str, "arms": dict,
            "reevaluate": int}  # fmt: skip
"""The keys of an ablation file itself; any other top-level key is a setting
for every arm."""
ARM_KEYS = {"label": str, "pg_settings": str}
"""Keys of an arm that are not config fields: a display label, and a PG preset
(``pg_settings`` expands to ``rl.pg_steps`` and ``rl.pg_lr``)."""
SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
"""Ablation and arm names name folders: one path component, no '..' tricks."""


def shipped(name: str) -> Path:
    """bdlab's ``notebooks`` or ``ablations`` folder: the copy an installed
    package carries (``bdlab/notebooks``, ``bdlab/ablations``: pyproject.toml
    maps the checkout's top-level folders into the wheel), or, in a source
    checkout (an editable install), the top-level folder itself."""
    here = Path(__file__).resolve().parent
    for folder in (here / name, here.parents[1] / name):
        if folder.is_dir():
            return folder
    raise FileNotFoundError(
        f"bdlab's {name}/ is neither in the installed package ({here / name}) "
        f"nor in a source checkout ({here.parents[1] / name}); reinstall bdlab"
    )


NOTEBOOKS = shipped("notebooks")


class AblationError(ValueError):
    """An ablation file that bdlab cannot run, and where it is wrong."""


@dataclass(frozen=True)
class Arm:
    """One configuration of an ablation: its settings on top of the budget.

    ``settings`` holds ``(dotted config path, value)`` pairs, the file's
    top-level settings first and the arm's own on top.
    """

    name: str
    settings: tuple[tuple[str, object], ...]
    label: str | None = None

    @property
    def algo(self) -> str:
        return dict(self.settings).get("algo", "me")

    @property
    def greedy_actors(self) -> int:
        return dict(self.settings).get("greedy_actors", 1)

    @property
    def title(self) -> str:
        """What figures and tables call this arm."""
        return self.label or self.name

    def overrides(self) -> dict:
        """The arm's settings as ``{dotted path: value}``."""
        return dict(self.settings)


@dataclass(frozen=True)
class Ablation:
    name: str
    description: str
    tasks: tuple[str, ...]
    seeds: tuple[int, ...]
    budget: str
    arms: tuple[Arm, ...]
    baseline: str = ""
    """The arm every other arm is tested against."""
    path: str = ""
    reevaluate: int = 0
    """Rollouts per elite of each finished run's final archive on the
    stochastic tasks (:mod:`bdlab.reevaluation`; not counted in the budget);
    0: none."""

    def arm(self, name: str) -> Arm:
        return next(a for a in self.arms if a.name == name)

    def with_overrides(self, budget=None, tasks=None, seeds=None) -> Ablation:
        """The same ablation at another budget, on other tasks or seeds (checked)."""
        from bdlab.tasks import TASKS

        changes = {}
        if budget is not None:
            if budget not in BUDGETS:
                raise AblationError(
                    f"budget {budget!r} is not known; choose one of {list(BUDGETS)}"
                )
            changes["budget"] = budget
        if tasks is not None:
            for t in tasks:
                if t not in TASKS:
                    raise AblationError(
                        f"task {t!r} is not known; choose one of {sorted(TASKS)}"
                    )
            changes["tasks"] = tuple(tasks)
        if seeds is not None:
            changes["seeds"] = tuple(seeds)
        return dataclasses.replace(self, **changes)

    def jobs(self) -> list[Job]:
        return [
            Job(self, arm, task, seed)
            for task in self.tasks
            for arm in self.arms
            for seed in self.seeds
        ]


@dataclass(frozen=True)
class Job:
    """One run of an ablation: (arm, task, seed)."""

    ablation: Ablation
    arm: Arm
    task: str
    seed: int

    def config(self, workers: int = 0):
        base = make_config(
            self.ablation.budget,
            task=self.task,
            seed=self.seed,
            workers=workers,
            progress=False,
        )
        return override(base, self.arm.overrides())

    def folder(self, runs_dir: Path) -> Path:
        a = self.ablation
        return (
            Path(runs_dir)
            / a.name
            / self.task
            / a.budget
            / self.arm.name
            / f"s{self.seed}"
        )


# ------------------------------------------------------------------ parsing


def _line(text: str, key: str, section: str | None = None) -> int | None:
    """The 1-based line where ``key`` is set (inside ``[section]`` if given)."""
    inside = section is None
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if line.startswith("["):
            header = line.split("#")[0].strip().strip("[] ")
            inside = section is not None and header.replace('"', "") == section
            if section is not None and inside and key == "":
                return number
            if section is None:
                break  # top-level keys come before the first table
            continue
        dotted = r"(?:rl\.|variation\.)?"
        if inside and re.match(rf'^{dotted}"?{re.escape(key)}"?\s*=', line):
            return number
    return None


def _where(path, text, key, section=None) -> str:
    number = _line(text, key, section)
    return f"{path}, line {number}" if number else str(path)


def _settings(spec: dict, where, whose: str) -> tuple[dict, str | None]:
    """An arm's (or the file's top-level) config settings as ``{dotted path:
    value}`` and its label. Names are checked here (an unknown one gets the
    nearest known one; execution-only settings and the run axes are refused);
    values are checked when the arm's config is built."""
    spec = dict(spec)
    extra = {k: spec.pop(k) for k in ARM_KEYS if k in spec}
    for key, kind in ARM_KEYS.items():
        if key in extra and not isinstance(extra[key], kind):
            raise AblationError(
                f"{where(key)}: {key} = {extra[key]!r} in {whose} must be a "
                f"{kind.__name__}"
            )
    preset = extra.get("pg_settings")
    if preset is not None and preset not in PG_SETTINGS:
        raise AblationError(
            f"{where('pg_settings')}: pg_settings {preset!r} in {whose} is not "
            f"known; choose one of {list(PG_SETTINGS)}"
        )
    if preset is not None and any(
        k in spec or k in spec.get("rl", {}) for k in ("pg_steps", "pg_lr")
    ):
        raise AblationError(
            f"{where('pg_settings')}: pg_settings in {whose} sets pg_steps and "
            "pg_lr; give either the preset or those settings, not both"
        )
    settings, flat = {}, []
    for key, value in spec.items():  # TOML reads rl.x = 1 as a table rl
        if key in ("rl", "variation") and isinstance(value, dict):
            flat += [(f"{key}.{k}", v, k) for k, v in value.items()]
        else:
            flat.append((key, value, key))
    for key, value, written in flat:
        if key in RUN_AXES:
            raise AblationError(
                f"{where(key)}: {key!r} in {whose} is set for every run by the "
                "file's 'tasks', 'seeds' and 'budget' (and --task, --seeds, --budget)"
            )
        try:
            new = normalise_settings({key: value}, f" in {whose}")
        except ConfigError as err:
            raise AblationError(f"{where(written)}: {err}") from None
        for path in new:
            if path in settings:
                raise AblationError(
                    f"{where(written)}: {whose} sets {path!r} twice (as "
                    f"{path.rpartition('.')[2]!r} and {path!r}); keep one"
                )
        settings |= new
    for path in settings:
        if path in EXECUTION_ONLY:
            raise AblationError(
                f"{where(path.rpartition('.')[2])}: {path!r} in {whose} never "
                "changes results (it is where and how a run executes), so it is "
                "not an ablation setting; bdlab ablate --workers sets workers"
            )
    if preset is not None:
        settings["rl.pg_steps"], settings["rl.pg_lr"] = PG_SETTINGS[preset]
    return settings, extra.get("label")


def _culprit(message: str, settings: dict) -> str | None:
    """The setting (dotted path) a ConfigError message is about: its messages
    start with ``name = value``."""
    for path in settings:
        if message.startswith((f"{path} ", f"{path.rpartition('.')[2]} ")):
            return path
    return None


def _check_name(name, where, what: str) -> None:
    if (
        not isinstance(name, str)
        or not SAFE_NAME.fullmatch(name)
        or name in (".", "..")
    ):
        raise AblationError(
            f"{where}: {what} {name!r} must start with a letter or digit and hold "
            "only letters, digits, '_', '.' or '-' (it names a folder)"
        )


def ablation_path(value: str | os.PathLike) -> Path:
    """The ablation file ``value`` names: a path to a file, or the bare name
    of one that bdlab ships (``greedy_actors`` for its
    ``ablations/greedy_actors.toml``). A path that holds no file and a name that
    bdlab does not ship are refused, naming the shipped ones."""
    path, folder = Path(value), shipped("ablations")
    if path.is_file():
        return path
    names = sorted(p.stem for p in folder.glob("*.toml"))
    if str(value) in names:  # a bare name: no folder, no suffix
        return folder / f"{value}.toml"
    raise AblationError(
        f"ablation file {str(value)!r} does not exist; give a path to a file or "
        f"the name of a shipped ablation: {', '.join(names)}"
    )


def load_ablation(path: str | os.PathLike) -> Ablation:
    """Parse and check an ablation file (see the module docstring)."""
    from bdlab.tasks import TASKS

    path = Path(path)
    if not path.is_file():
        raise AblationError(f"ablation file {str(path)!r} does not exist")
    text = path.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise AblationError(f"{path}: not valid TOML: {err}") from None
    common = {k: v for k, v in data.items() if k not in TOP_KEYS}
    for key, kind in TOP_KEYS.items():
        if key in data and not isinstance(data[key], kind):
            raise AblationError(
                f"{_where(path, text, key)}: {key} = {data[key]!r} must be a "
                f"{kind.__name__}"
            )
    for key in ("name", "tasks", "seeds", "budget", "baseline", "arms"):
        if key not in data:
            hint = ""
            if key == "baseline" and isinstance(data.get("arms"), dict):
                hint = (
                    "; name the arm every other arm is tested against, one of "
                    f"{list(data['arms'])}"
                )
            raise AblationError(f"{path}: missing key {key!r}{hint}")
    _check_name(data["name"], _where(path, text, "name"), "name")
    for task in data["tasks"]:
        if not isinstance(task, str) or task not in TASKS:
            raise AblationError(
                f"{_where(path, text, 'tasks')}: task {task!r} is not known; "
                f"choose from {sorted(TASKS)}"
            )
    if not data["tasks"]:
        raise AblationError(f"{_where(path, text, 'tasks')}: tasks is empty")
    seeds = data["seeds"]
    if not seeds or any(
        not isinstance(s, int) or isinstance(s, bool) or not 0 <= s < 2**32
        for s in seeds
    ):
        raise AblationError(
            f"{_where(path, text, 'seeds')}: seeds = {seeds!r} must be a non-empty "
            "list of integers in [0, 2**32)"
        )
    if len(set(seeds)) != len(seeds):
        raise AblationError(f"{_where(path, text, 'seeds')}: seeds {seeds!r} repeat")
    if data["budget"] not in BUDGETS:
        raise AblationError(
            f"{_where(path, text, 'budget')}: budget {data['budget']!r} is not known; "
            f"choose one of {list(BUDGETS)}"
        )
    if "label" in common:
        raise AblationError(
            f"{_where(path, text, 'label')}: label names one arm; set it in an arm"
        )
    top, _ = _settings(common, lambda k: _where(path, text, k), "the file's top level")
    arms, seen = [], {}
    if not data["arms"]:
        raise AblationError(f"{path}: no arms")
    for name, spec in data["arms"].items():
        section = f"arms.{name}"
        _check_name(name, _where(path, text, "", section), "arm name")
        if name.casefold() in seen:
            raise AblationError(
                f"{_where(path, text, '', section)}: arm {name!r} and arm "
                f"{seen[name.casefold()]!r} would share one folder"
            )
        seen[name.casefold()] = name
        if not isinstance(spec, dict):
            raise AblationError(
                f"{_where(path, text, name, 'arms')}: arm {name!r} must be a table"
            )
        mine, label = _settings(
            spec, lambda k, s=section: _where(path, text, k, s), f"arm {name!r}"
        )
        settings = {**top, **mine}
        if "algo" not in settings:
            raise AblationError(
                f"{_where(path, text, '', section)}: arm {name!r} has no algo"
            )
        for task in data["tasks"]:  # every value must make a valid config
            try:
                override(make_config(data["budget"], task=task), settings)
            except ConfigError as err:
                culprit = _culprit(str(err), settings)
                key = (culprit or "").rpartition(".")[2]
                where = _where(path, text, key, section if culprit in mine else None)
                if culprit is None or where == str(path):
                    where = _where(path, text, "", section)
                raise AblationError(f"{where}: arm {name!r} on {task}: {err}") from None
        arms.append(Arm(name=name, settings=tuple(settings.items()), label=label))
    from bdlab.reevaluation import MAX_ROLLOUTS

    rollouts = data.get("reevaluate", 0)
    if isinstance(rollouts, bool) or not 0 <= rollouts <= MAX_ROLLOUTS:
        raise AblationError(
            f"{_where(path, text, 'reevaluate')}: reevaluate = {rollouts!r} must "
            f"be an integer from 0 (no re-evaluation) to {MAX_ROLLOUTS} rollouts "
            "per elite"
        )
    if data["baseline"] not in data["arms"]:
        raise AblationError(
            f"{_where(path, text, 'baseline')}: baseline {data['baseline']!r} is not "
            f"an arm; choose one of {list(data['arms'])}"
        )
    return Ablation(
        name=data["name"],
        description=data.get("description", ""),
        tasks=tuple(data["tasks"]),
        seeds=tuple(seeds),
        budget=data["budget"],
        arms=tuple(arms),
        baseline=data["baseline"],
        path=str(path),
        reevaluate=rollouts,
    )


# ------------------------------------------------------------------ running


def reevaluate_runs(ablation, runs_dir: Path, workers: int = 1, log=print) -> None:
    """Re-evaluate the final archive of every run of ``ablation`` on a
    stochastic task (``ablation.reevaluate`` rollouts per elite), skipping runs
    that hold a current re-evaluation; nothing when ``reevaluate`` is 0."""
    from bdlab.reevaluation import needs_reevaluation, reevaluate
    from bdlab.tasks import get_task

    if not ablation.reevaluate:
        return
    jobs = [
        job
        for job in ablation.jobs()
        if get_task(job.task).stochastic
        and needs_reevaluation(job.folder(runs_dir), ablation.reevaluate)
    ]
    for i, job in enumerate(jobs, 1):
        summary = reevaluate(job.folder(runs_dir), ablation.reevaluate, workers)
        log(
            f"  re-evaluated [{i}/{len(jobs)}] {job.arm.name} {job.task} seed "
            f"{job.seed}: {summary['elites']} elites x {ablation.reevaluate}, "
            f"{summary['cost']['wall_s']:.0f} s"
        )


def job_config(job: Job):
    """``job.config()``, with a bad combination (an arm that does not fit a
    budget or task given on the command line) as an :class:`AblationError`."""
    try:
        return job.config()
    except ConfigError as err:
        raise AblationError(
            f"arm {job.arm.name!r} on {job.task} at budget {job.ablation.budget!r}: "
            f"{err}"
        ) from None


def job_state(job: Job, runs_dir: Path) -> str:
    """'finished', 'resumable' (a checkpoint), 'new', or raises when the folder
    holds a run of another config (it is never overwritten)."""
    folder = job.folder(runs_dir)
    wanted = json.loads(json.dumps(job_config(job).to_dict()))
    if not (folder / "config.json").exists():
        return "new"
    from bdlab.checkpoint import comparable
    from bdlab.io import RunFolderError, read_json_object

    hint = "; move that folder away, or choose another --runs-dir"
    try:
        saved = read_json_object(folder / "config.json", "the run's config", hint)
        manifest = folder / "manifest.json"
        status = None
        if manifest.exists():
            status = read_json_object(manifest, "the run's manifest", hint).get(
                "status"
            )
    except RunFolderError as err:
        raise AblationError(str(err)) from None
    if comparable(saved) != comparable(wanted):
        raise AblationError(
            f"{folder} holds a run of another config; it is never overwritten "
            "(choose another --runs-dir, or move that folder)"
        )
    if status == "finished":
        return "finished"
    if (folder / "checkpoint" / "latest.json").exists():
        return "resumable"
    return "restart"


def find_donor(job: Job, runs_dir: Path) -> Path | None:
    """A finished run of another ablation under ``runs_dir`` with the same
    result-affecting config as ``job`` (same task, seed, budget and settings):
    its results are the ones ``job`` would compute, so :func:`run_ablation`
    copies it instead of running ``job`` again. None when there is none."""
    from bdlab.checkpoint import comparable
    from bdlab.io import RunFolderError, read_json_object

    own = job.folder(runs_dir).resolve()
    wanted = comparable(json.loads(json.dumps(job_config(job).to_dict())))
    pattern = f"*/{job.task}/{job.ablation.budget}/*/s{job.seed}/manifest.json"
    for manifest in sorted(Path(runs_dir).glob(pattern)):
        folder = manifest.parent
        if folder.resolve() == own:
            continue
        try:
            if (
                read_json_object(manifest, "a run's manifest").get("status")
                != "finished"
            ):
                continue
            saved = read_json_object(folder / "config.json", "a run's config")
        except (RunFolderError, OSError):
            continue  # unreadable: not a donor (its own ablation reports it)
        if comparable(saved) == wanted:
            return folder
    return None


def copy_run(donor: Path, folder: Path, runs_dir: Path) -> None:
    """Copy the finished run ``donor`` (and its executed notebook) to
    ``folder``, which must not exist, atomically: a copy stopped halfway
    leaves only ``<folder>.copying``, removed by the next attempt. The copy's
    manifest names its origin (``copied_from``: the donor's folder relative
    to ``runs_dir``, so that no machine path is recorded)."""
    import shutil

    from bdlab.io import read_json_object, write_json

    folder.parent.mkdir(parents=True, exist_ok=True)
    partial = folder.with_name(folder.name + ".copying")
    if partial.exists():
        shutil.rmtree(partial)
    shutil.copytree(donor, partial, ignore=shutil.ignore_patterns(".lock"))
    manifest = read_json_object(partial / "manifest.json", "the copied manifest")
    manifest["copied_from"] = donor.resolve().relative_to(runs_dir.resolve()).as_posix()
    write_json(partial / "manifest.json", manifest)
    executed = donor.with_suffix(".run_experiment.ipynb")
    if executed.exists():
        shutil.copy2(executed, folder.with_suffix(".run_experiment.ipynb"))
    os.rename(partial, folder)


def notebook(name: str):
    """A jupytext notebook of ``notebooks/`` as an nbformat object."""
    import jupytext

    return jupytext.read(NOTEBOOKS / f"{name}.py")


def execute_notebook(
    name: str, output: Path, parameters: dict, attempts: int = 3, stop=None
) -> None:
    """Execute ``notebooks/<name>.py`` with papermill into ``output`` (its own
    kernel process), retrying when the kernel fails to start.

    papermill rewrites its output file after every cell, so it writes to a
    hidden partial file beside ``output``, moved into place once papermill is
    done (also when the notebook raised: that notebook shows the error). A
    process killed mid-write leaves ``output`` as it was, never truncated."""
    import nbformat
    import papermill

    output.parent.mkdir(parents=True, exist_ok=True)
    source = output.with_name(f".{output.stem}.input.ipynb")
    partial = output.with_name(f".{output.stem}.partial.ipynb")
    nbformat.write(notebook(name), source)
    try:
        for attempt in range(1, attempts + 1):
            try:
                try:
                    papermill.execute_notebook(
                        str(source),
                        str(partial),
                        parameters=parameters,
                        kernel_name="python3",
                        progress_bar=False,
                        # the kernel's start-up warnings are noise in a batch run
                        extra_arguments=["--IPKernelApp.log_level=ERROR"],
                        kernel_manager_class=_quiet()
                        if stop is None
                        else _tracked(stop),
                    )  # no cwd=: papermill's chdir is process-wide; jobs run in threads
                finally:  # papermill saved the whole notebook, failed or not
                    if partial.exists():
                        os.replace(partial, output)
                return
            except (RuntimeError, TimeoutError) as err:
                if "kernel" not in str(err).lower() or attempt == attempts:
                    raise
                print(
                    f"bdlab: kernel failed to start ({err}); retry {attempt}",
                    file=sys.stderr,
                )
                time.sleep(2 * attempt)
    finally:
        source.unlink(missing_ok=True)
        partial.unlink(missing_ok=True)


class AblationInterrupted(RuntimeError):
    """An ablation stopped by SIGINT or SIGTERM: no report was written."""


class _StopRequests:
    """SIGINT / SIGTERM handling of a local ablation: the first signal stops
    queued runs from starting and sends SIGTERM to the running runs' kernels,
    which checkpoint after their current generation and stop (a second SIGINT
    interrupts at once)."""

    def __init__(self):
        self.signal: str | None = None
        self.kernels: set = set()
        self.lock = threading.Lock()
        self.previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.previous[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum, frame):
        if self.signal and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signal = signal.Signals(signum).name
        print(f"\nbdlab: {self.signal}: stopping the ablation (running runs "
              "checkpoint first)", file=sys.stderr, flush=True)  # fmt: skip
        with self.lock:
            for pid in self.kernels:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGTERM)

    def started(self, pid: int) -> None:
        with self.lock:
            self.kernels.add(pid)
            if self.signal:  # started just as the signal came
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGTERM)

    def restore(self) -> None:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)


KERNEL_WARNINGS = ("ignore:IProgress not found",)
"""Warning filters (``PYTHONWARNINGS`` entries) of the kernels that run the
notebooks. tqdm.auto, imported by bdlab.runner, warns in any kernel without
ipywidgets that it cannot draw a notebook bar ("IProgress not found"), and
every executed run notebook carried that TqdmWarning; the runs of an ablation
draw no bar at all, and tqdm falls back to its text bar in any case."""


def _quiet():
    """papermill's kernel manager, without the interrupt that jupyter_client
    sends before every shutdown (the notebook has finished, so it interrupts
    nothing, and the kernel answers it with an ERROR line, "KeyboardInterrupt
    caught in kernel", in every successful ablation), and with
    :data:`KERNEL_WARNINGS` in the kernel's environment."""
    from jupyter_client.manager import AsyncKernelManager

    class Quiet(AsyncKernelManager):
        async def _async_interrupt_kernel(self) -> None:
            if not self.shutting_down:
                await super()._async_interrupt_kernel()

        async def _async_pre_start_kernel(self, **kw):
            kw["env"] = kernel_env(kw.get("env"))
            return await super()._async_pre_start_kernel(**kw)

    return Quiet


def kernel_env(env: dict | None = None) -> dict:
    """``env`` (default: this process's) with :data:`KERNEL_WARNINGS` added
    to its ``PYTHONWARNINGS``."""
    env = dict(os.environ if env is None else env)
    filters = [f for f in env.get("PYTHONWARNINGS", "").split(",") if f]
    env["PYTHONWARNINGS"] = ",".join(
        [*filters, *(f for f in KERNEL_WARNINGS if f not in filters)]
    )
    return env


def _tracked(stop):
    """A kernel manager class that tells ``stop`` its kernel's PID."""

    class Tracked(_quiet()):
        async def _async_launch_kernel(self, kernel_cmd, **kw):
            await super()._async_launch_kernel(kernel_cmd, **kw)
            pid = getattr(self.provisioner, "pid", None)
            if pid is not None:
                stop.started(pid)

    return Tracked


def _run_job(job: Job, runs_dir: Path, workers: int, state: str, stop=None) -> None:
    if stop is not None and stop.signal:
        raise AblationInterrupted("not started")
    folder = job.folder(runs_dir)
    if state == "restart":  # started, stopped before its first checkpoint
        import shutil

        from bdlab.io import RunLock

        # never delete a folder that a live run holds (raises, naming it)
        RunLock(folder).acquire("it is still running; wait for it").release()
        print(f"bdlab: {folder} stopped before its first checkpoint; starting it again",
              file=sys.stderr)  # fmt: skip
        shutil.rmtree(folder)
    options = {
        k: v
        for k, v in job.arm.overrides().items()
        if k not in ("algo", "greedy_actors")
    }
    parameters = {
        "task": job.task,
        "algo": job.arm.algo,
        "greedy_actors": job.arm.greedy_actors,
        "budget": job.ablation.budget,
        "seed": job.seed,
        "out": str(folder.resolve()),
        "options": json.dumps(options),
        "workers": workers,
        "progress": False,
    }
    executed = folder.with_suffix(".run_experiment.ipynb")  # beside the run folder
    execute_notebook("run_experiment", executed, parameters, stop=stop)


def _refuse_copies_that_cannot_be_reevaluated(ablation, jobs, states, runs_dir):
    """An :class:`AblationError` (before any compute) when the ablation will
    re-evaluate a finished run that is a results-only copy (``bdlab slim``)
    without that re-evaluation: it has no policies to roll out."""
    from bdlab.slim import needs_policies
    from bdlab.tasks import get_task

    if not ablation.reevaluate:
        return
    blocked = [
        job.folder(runs_dir)
        for job in jobs
        if states[job] == "finished"
        and get_task(job.task).stochastic
        and needs_policies(job.folder(runs_dir), ablation.reevaluate)
    ]
    if blocked:
        more = f" (and {len(blocked) - 1} more)" if len(blocked) > 1 else ""
        raise AblationError(
            f"{blocked[0]}{more} is a results-only copy (bdlab slim) without the "
            f"re-evaluation this ablation needs (reevaluate = {ablation.reevaluate}"
            "): it has no policies to roll out; move it away to run it again"
        )


def run_ablation(
    ablation: Ablation,
    runs_dir: str | os.PathLike = "runs/ablations",
    reports_dir: str | os.PathLike = "runs/reports",
    jobs: int = 1,
    workers: int | None = None,
    report: bool = True,
    log=print,
    executor=None,
) -> Path | None:
    """Run every job of ``ablation`` (skipping finished ones), then its report.

    Jobs run in a local pool of ``jobs`` threads, each starting its own kernel
    process, or, given a ``concurrent.futures`` ``executor`` (a Dask cluster's),
    as tasks on it; the runs' folders must then be on a file system that the
    executor's workers share. Returns the report folder (None with
    ``report=False``).
    """
    runs_dir = Path(runs_dir).resolve()
    ablation = dataclasses.replace(ablation, path=str(Path(ablation.path).resolve()))
    all_jobs = ablation.jobs()
    states = {
        job: job_state(job, runs_dir) for job in all_jobs
    }  # refuses foreign runs first
    copied = 0
    for job in all_jobs:  # a run another ablation finished is copied, not rerun
        if states[job] == "new" and (donor := find_donor(job, runs_dir)):
            copy_run(donor, job.folder(runs_dir), runs_dir)
            states[job] = "finished"
            copied += 1
    _refuse_copies_that_cannot_be_reevaluated(ablation, all_jobs, states, runs_dir)
    todo = [job for job in all_jobs if states[job] != "finished"]
    reused = f", {copied} of them copied from other ablations' identical runs"
    reused = reused if copied else ""
    cores = os.cpu_count() or 1
    workers = workers or max(1, cores // max(1, jobs))
    log(
        f"ablation {ablation.name}: {len(all_jobs)} runs "
        f"({len(all_jobs) - len(todo)} finished already{reused}), {jobs} at a time, "
        f"{workers} evaluation worker(s) each"
    )
    start = time.time()
    failures = []
    stop = _StopRequests() if executor is None else None
    pool = executor or ThreadPoolExecutor(max_workers=jobs)
    try:
        futures = {
            pool.submit(_run_job, job, runs_dir, workers, states[job], stop): job
            for job in todo
        }
        for done, future in enumerate(as_completed(futures), 1):
            job = futures[future]
            label = f"{job.arm.name} {job.task} seed {job.seed}"
            if future.cancelled():
                continue
            try:
                future.result()
                log(
                    f"  [{done}/{len(todo)}] {label}: done ({time.time() - start:.0f} s so far)"
                )
            except Exception as err:  # noqa: BLE001 - report every failed run, then stop
                if stop is not None and stop.signal:
                    log(f"  [{done}/{len(todo)}] {label}: stopped ({stop.signal})")
                    continue
                failures.append((label, err))
                log(
                    f"  [{done}/{len(todo)}] {label}: FAILED: {str(err).splitlines()[-1]}"
                )
            if stop is not None and stop.signal:
                for other in futures:
                    other.cancel()  # queued runs never start
    finally:
        if executor is None:
            pool.shutdown()
        if stop is not None:
            stop.restore()
    if failures:
        raise RuntimeError(
            f"{len(failures)} run(s) of {ablation.name} failed, no report written; "
            f"first: {failures[0][0]}: {failures[0][1]}"
        )
    if stop is not None and stop.signal:
        unfinished = [j for j in all_jobs if job_state(j, runs_dir) != "finished"]
        raise AblationInterrupted(
            f"{stop.signal} received: {len(all_jobs) - len(unfinished)} of "
            f"{len(all_jobs)} runs finished, the running ones stopped after "
            "writing a checkpoint, no report written; run the same command "
            "again to continue"
        )
    reevaluate_runs(ablation, runs_dir, workers=max(1, jobs) * workers, log=log)
    if not report:
        return None
    from bdlab.report import new_report_folder

    final, folder = new_report_folder(Path(reports_dir), ablation)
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
    )
    from bdlab.report import finalise_report

    run_notebooks = [
        job.folder(runs_dir).with_suffix(".run_experiment.ipynb") for job in all_jobs
    ]
    run_notebooks = [nb for nb in run_notebooks if nb.exists()]
    paths = [runs_dir, Path.cwd().resolve(), Path(ablation.path).parent]
    folder = finalise_report(folder, paths, run_notebooks, final=final)
    log(f"report: {folder}")
    return folder
