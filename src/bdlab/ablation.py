"""Ablations: a TOML file of arms x tasks x seeds, run as papermill jobs.

An ablation file (``ablations/*.toml``)::

    name = "contrastive_only"
    description = "Thesis Fig. 5.1: ..."
    tasks = ["ant-omni"]          # overridable with --task
    seeds = [0, 1, 2]
    budget = "small"              # overridable with --budget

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

import dataclasses
import json
import os
import re
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from bdlab.config import ALGORITHMS, BUDGETS, PG_SETTINGS, ConfigError, make_config

TOP_KEYS = {"name": str, "description": str, "tasks": list, "seeds": list,
            "budget": str, "arms": dict}  # fmt: skip
ARM_KEYS = {"algo": str, "greedy_actors": int, "pg_settings": str,
            "critic_steps": int, "length_scale": float, "label": str}  # fmt: skip
NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"


class AblationError(ValueError):
    """An ablation file that bdlab cannot run, and where it is wrong."""


@dataclass(frozen=True)
class Arm:
    """One configuration of an ablation."""

    name: str
    algo: str
    greedy_actors: int = 1
    pg_settings: str | None = None
    critic_steps: int | None = None
    length_scale: float | None = None
    label: str | None = None

    def overrides(self) -> dict:
        """RunConfig overrides of this arm (on top of a budget and a task)."""
        rl = {"critic_steps": self.critic_steps, "length_scale": self.length_scale}
        if self.pg_settings is not None:
            rl["pg_steps"], rl["pg_lr"] = PG_SETTINGS[self.pg_settings]
        return {"algo": self.algo, "greedy_actors": self.greedy_actors, "rl": rl}


@dataclass(frozen=True)
class Ablation:
    name: str
    description: str
    tasks: tuple[str, ...]
    seeds: tuple[int, ...]
    budget: str
    arms: tuple[Arm, ...]
    path: str = ""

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
        return make_config(
            self.ablation.budget,
            task=self.task,
            seed=self.seed,
            workers=workers,
            progress=False,
            **self.arm.overrides(),
        )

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
            inside = section is not None and line.strip("[] ") == section
            if section is not None and inside and key == "":
                return number
            continue
        if inside and re.match(rf'^"?{re.escape(key)}"?\s*=', line):
            return number
    return None


def _where(path, text, key, section=None) -> str:
    number = _line(text, key, section)
    return f"{path}, line {number}" if number else str(path)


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
    for key, value in data.items():
        if key not in TOP_KEYS:
            raise AblationError(
                f"{_where(path, text, key)}: unknown key {key!r}; allowed: {sorted(TOP_KEYS)}"
            )
        if not isinstance(value, TOP_KEYS[key]):
            raise AblationError(
                f"{_where(path, text, key)}: {key} = {value!r} must be a "
                f"{TOP_KEYS[key].__name__}"
            )
    for key in ("name", "tasks", "seeds", "budget", "arms"):
        if key not in data:
            raise AblationError(f"{path}: missing key {key!r}")
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", data["name"]):
        raise AblationError(
            f"{_where(path, text, 'name')}: name {data['name']!r} must be letters, "
            "digits, '_', '.' or '-' (it names folders)"
        )
    for task in data["tasks"]:
        if task not in TASKS:
            raise AblationError(
                f"{_where(path, text, 'tasks')}: task {task!r} is not known; "
                f"choose from {sorted(TASKS)}"
            )
    if not data["tasks"]:
        raise AblationError(f"{_where(path, text, 'tasks')}: tasks is empty")
    seeds = data["seeds"]
    if not seeds or any(
        not isinstance(s, int) or isinstance(s, bool) or s < 0 for s in seeds
    ):
        raise AblationError(
            f"{_where(path, text, 'seeds')}: seeds = {seeds!r} must be a non-empty "
            "list of integers >= 0"
        )
    if len(set(seeds)) != len(seeds):
        raise AblationError(f"{_where(path, text, 'seeds')}: seeds {seeds!r} repeat")
    if data["budget"] not in BUDGETS:
        raise AblationError(
            f"{_where(path, text, 'budget')}: budget {data['budget']!r} is not known; "
            f"choose one of {list(BUDGETS)}"
        )
    arms = []
    if not data["arms"]:
        raise AblationError(f"{path}: no arms")
    for name, spec in data["arms"].items():
        section = f"arms.{name}"
        if not isinstance(spec, dict):
            raise AblationError(
                f"{_where(path, text, name, 'arms')}: arm {name!r} must be a table"
            )
        for key, value in spec.items():
            where = _where(path, text, key, section)
            if key not in ARM_KEYS:
                raise AblationError(
                    f"{where}: unknown key {key!r} in arm {name!r}; allowed: {sorted(ARM_KEYS)}"
                )
            kind = ARM_KEYS[key]
            ok = isinstance(value, kind) and not isinstance(value, bool)
            if kind is float:
                ok = isinstance(value, int | float) and not isinstance(value, bool)
            if not ok:
                raise AblationError(
                    f"{where}: {key} = {value!r} in arm {name!r} must be a {kind.__name__}"
                )
        if "algo" not in spec:
            raise AblationError(
                f"{_where(path, text, '', section)}: arm {name!r} has no algo"
            )
        if spec["algo"] not in ALGORITHMS:
            raise AblationError(
                f"{_where(path, text, 'algo', section)}: algo {spec['algo']!r} in arm "
                f"{name!r} is not known; choose one of {list(ALGORITHMS)}"
            )
        if spec.get("pg_settings", "pga22") not in PG_SETTINGS:
            raise AblationError(
                f"{_where(path, text, 'pg_settings', section)}: pg_settings "
                f"{spec['pg_settings']!r} is not known; choose one of {list(PG_SETTINGS)}"
            )
        arm = Arm(name=name, **spec)
        try:  # every value the arm sets must make a valid config
            make_config(data["budget"], task=data["tasks"][0], **arm.overrides())
        except ConfigError as err:
            raise AblationError(
                f"{_where(path, text, '', section)}: arm {name!r}: {err}"
            ) from None
        arms.append(arm)
    return Ablation(
        name=data["name"],
        description=data.get("description", ""),
        tasks=tuple(data["tasks"]),
        seeds=tuple(seeds),
        budget=data["budget"],
        arms=tuple(arms),
        path=str(path),
    )


# ------------------------------------------------------------------ running


def job_state(job: Job, runs_dir: Path) -> str:
    """'finished', 'resumable' (a checkpoint), 'new', or raises when the folder
    holds a run of another config (it is never overwritten)."""
    folder = job.folder(runs_dir)
    if not (folder / "config.json").exists():
        return "new"
    from bdlab.checkpoint import comparable

    saved = json.loads((folder / "config.json").read_text())
    wanted = json.loads(json.dumps(job.config().to_dict()))
    if comparable(saved) != comparable(wanted):
        raise AblationError(
            f"{folder} holds a run of another config; it is never overwritten "
            "(choose another --runs-dir, or move that folder)"
        )
    manifest = folder / "manifest.json"
    status = (
        json.loads(manifest.read_text()).get("status") if manifest.exists() else None
    )
    if status == "finished":
        return "finished"
    if (folder / "checkpoint" / "latest.json").exists():
        return "resumable"
    return "restart"


def notebook(name: str):
    """A jupytext notebook of ``notebooks/`` as an nbformat object."""
    import jupytext

    return jupytext.read(NOTEBOOKS / f"{name}.py")


def execute_notebook(
    name: str, output: Path, parameters: dict, attempts: int = 3
) -> None:
    """Execute ``notebooks/<name>.py`` with papermill into ``output`` (its own
    kernel process), retrying when the kernel fails to start."""
    import nbformat
    import papermill

    output.parent.mkdir(parents=True, exist_ok=True)
    source = output.with_name(f".{output.stem}.input.ipynb")
    nbformat.write(notebook(name), source)
    try:
        for attempt in range(1, attempts + 1):
            try:
                papermill.execute_notebook(
                    str(source),
                    str(output),
                    parameters=parameters,
                    kernel_name="python3",
                    progress_bar=False,
                    # the kernel's start-up warnings are noise in a batch run
                    extra_arguments=["--IPKernelApp.log_level=ERROR"],
                )  # no cwd=: papermill's chdir is process-wide, and jobs run in threads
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


def _run_job(job: Job, runs_dir: Path, workers: int, state: str) -> None:
    folder = job.folder(runs_dir)
    if state == "restart":  # started, stopped before its first checkpoint
        import shutil

        print(f"bdlab: {folder} stopped before its first checkpoint; starting it again",
              file=sys.stderr)  # fmt: skip
        shutil.rmtree(folder)
    options = dict(job.arm.overrides())
    options.pop("algo")
    options.pop("greedy_actors")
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
    execute_notebook("run_experiment", executed, parameters)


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
    todo = [job for job in all_jobs if states[job] != "finished"]
    cores = os.cpu_count() or 1
    workers = workers or max(1, cores // max(1, jobs))
    log(
        f"ablation {ablation.name}: {len(all_jobs)} runs "
        f"({len(all_jobs) - len(todo)} finished already), {jobs} at a time, "
        f"{workers} evaluation worker(s) each"
    )
    start = time.time()
    failures = []
    pool = executor or ThreadPoolExecutor(max_workers=jobs)
    try:
        futures = {
            pool.submit(_run_job, job, runs_dir, workers, states[job]): job
            for job in todo
        }
        for done, future in enumerate(as_completed(futures), 1):
            job = futures[future]
            label = f"{job.arm.name} {job.task} seed {job.seed}"
            try:
                future.result()
                log(
                    f"  [{done}/{len(todo)}] {label}: done ({time.time() - start:.0f} s so far)"
                )
            except Exception as err:  # noqa: BLE001 - report every failed run, then stop
                failures.append((label, err))
                log(
                    f"  [{done}/{len(todo)}] {label}: FAILED: {str(err).splitlines()[-1]}"
                )
    finally:
        if executor is None:
            pool.shutdown()
    if failures:
        raise RuntimeError(
            f"{len(failures)} run(s) of {ablation.name} failed; first: {failures[0][0]}: "
            f"{failures[0][1]}"
        )
    if not report:
        return None
    from bdlab.report import new_report_folder

    folder = new_report_folder(Path(reports_dir), ablation)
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
    finalise_report(folder, paths, run_notebooks)
    log(f"report: {folder}")
    return folder
