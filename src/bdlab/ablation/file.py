"""An ablation file: arms x tasks x seeds, parsed and checked (the lowest room).

An ablation file (``ablations/*.toml``)::

    name = "contrastive_only"
    description = "Thesis Fig. 5.1: ..."
    tasks = ["ant-omni"]          # overridable with --task
    seeds = [0, 1, 2]
    budget = "small"              # overridable with --budget
    baseline = "pga-me"           # the arm every other arm is tested against
    reevaluate = 10               # optional: rollouts per elite of each final
                                  # archive on stochastic tasks (bdlab.reevaluation)
    curve_bootstrap = 1000        # optional: the curves also draw the 95 %
                                  # bootstrap band of the median (resamples)
    reach = ["pga-me", "me"]      # optional: the arms whose final QD-score the
                                  # report times every arm to (default: baseline)

    [reference]                   # optional: numbers a paper printed, which
    source = "..."                # the report sets beside the arms' own
    task = "ant-omni"
    evaluations = 100000
    [[reference.rows]]
    label = "PGA-ME"
    arms = ["pga-me"]             # the arms that read this row
    qd_score = 226075             # any of REFERENCE_METRICS

    [arms.pga-me]
    algo = "pga-me"

    [arms.bd-pga-1]
    algo = "bd-pga"
    greedy_actors = 1

Every value is checked before anything runs; a bad one gets one message
naming the file, the line and what is allowed (:class:`AblationError`).
:class:`Job` is one (arm, task, seed) of an ablation, with its config
computed once (:attr:`Job.config`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from bdlab.config import (
    BUDGETS,
    EXECUTION_ONLY,
    PG_SETTINGS,
    RUN_AXES,
    ConfigError,
    RunConfig,
    make_config,
    normalise_settings,
    override,
)

TOP_KEYS = {
    "name": str,
    "description": str,
    "tasks": list,
    "seeds": list,
    "budget": str,
    "baseline": str,
    "arms": dict,
    "reevaluate": int,
    "curve_bootstrap": int,
    "reach": list,
    "reference": dict,
}
"""The keys of an ablation file itself; any other top-level key is a setting
for every arm."""
KIND_NAMES = {str: "a string", list: "a list", dict: "a table", int: "an integer"}
"""The TOML words for the types of :data:`TOP_KEYS`, in messages."""
ARM_KEYS = {"label": str, "pg_settings": str}
"""Keys of an arm that are not config fields: a display label, and a PG preset
(``pg_settings`` expands to ``rl.pg_steps`` and ``rl.pg_lr``)."""
MAX_SEEDS = 1000
"""The most seeds an ablation may have (each is a run per arm and task; the
thesis's ablations have 5-10)."""
SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
"""Ablation and arm names name folders: one path component, no '..' tricks."""


def shipped(name: str) -> Path:
    """bdlab's ``notebooks`` or ``ablations`` folder: the copy an installed
    package carries (``bdlab/notebooks``, ``bdlab/ablations``: pyproject.toml
    maps the checkout's top-level folders into the wheel), or, in a source
    checkout (an editable install), the top-level folder itself.

    Args:
        name: ``"notebooks"`` or ``"ablations"``.

    Returns:
        The folder.

    Raises:
        FileNotFoundError: neither copy exists (a broken install).
    """
    here = (
        Path(__file__).resolve().parents[1]
    )  # bdlab/ (this is bdlab/ablation/file.py)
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
        """The arm's algorithm (``"me"`` where its settings name none)."""
        return dict(self.settings).get("algo", "me")

    @property
    def greedy_actors(self) -> int:
        """The arm's number of greedy actors M (1 where its settings name none)."""
        return dict(self.settings).get("greedy_actors", 1)

    @property
    def title(self) -> str:
        """What figures and tables call this arm."""
        return self.label or self.name

    def overrides(self) -> dict:
        """The arm's settings as ``{dotted path: value}``."""
        return dict(self.settings)


REFERENCE_METRICS = (
    "qd_score",
    "filled_cells",
    "coverage_frac",
    "max_fitness",
    "mean_fitness",
    "median_fitness",
)
"""The final metrics a ``[reference]`` row may give (metrics.csv columns)."""


@dataclass(frozen=True)
class ReferenceRow:
    """One algorithm's printed numbers, and the arms that read it."""

    label: str
    arms: tuple[str, ...]
    values: tuple[tuple[str, float], ...]
    """``(metric, value)`` pairs, in :data:`REFERENCE_METRICS`' order."""


@dataclass(frozen=True)
class Reference:
    """Numbers printed elsewhere (a paper's captions), at one task and budget,
    that a report sets beside its arms' (``[reference]``)."""

    source: str
    task: str
    evaluations: int
    rows: tuple[ReferenceRow, ...]


@dataclass(frozen=True)
class Ablation:
    """An ablation file, checked: arms x tasks x seeds at one budget."""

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
    curve_bootstrap: int = 0
    """Resamples of the seeds for the bootstrap band of the median that the
    report's curves draw beside the IQR band; 0: the IQR band only."""
    reference: Reference | None = None
    """Printed numbers the report sets beside the arms' (None: none)."""
    reach: tuple[str, ...] = ()
    """The arms whose final median QD-score the report's "evaluations to
    reach" sections time every arm to; empty: the baseline's alone."""

    @property
    def reach_targets(self) -> tuple[str, ...]:
        """The arms of the "evaluations to reach" sections, in order."""
        return self.reach or ((self.baseline,) if self.baseline else ())

    def arm(self, name: str) -> Arm:
        """The arm called ``name``."""
        return next(a for a in self.arms if a.name == name)

    def with_overrides(
        self,
        budget: str | None = None,
        tasks: Sequence[str] | None = None,
        seeds: Sequence[int] | None = None,
    ) -> Ablation:
        """The same ablation at another budget, on other tasks or seeds.

        Args:
            budget: a budget preset's name (None: the file's).
            tasks: task names, each once (None: the file's).
            seeds: the seeds (None: the file's).

        Returns:
            A new :class:`Ablation`; this one is unchanged.

        Raises:
            AblationError: an unknown budget or task, a task named twice, or
                more than ``MAX_SEEDS`` seeds.
        """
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
            _refuse_repeats("tasks", list(tasks), "task")
            changes["tasks"] = tuple(tasks)
        if seeds is not None:
            if len(seeds) > MAX_SEEDS:
                raise AblationError(
                    f"{len(seeds):,} seeds is more than bdlab allows: an "
                    f"ablation has at most {MAX_SEEDS:,} seeds"
                )
            changes["seeds"] = tuple(seeds)
        return dataclasses.replace(self, **changes)

    @cached_property
    def _jobs(self) -> dict[tuple[str, str, int], Job]:
        return {
            (arm.name, task, seed): Job(self, arm, task, seed)
            for task in self.tasks
            for arm in self.arms
            for seed in self.seeds
        }

    def jobs(self) -> list[Job]:
        """Every (arm, task, seed), tasks outermost, then arms, then seeds;
        the same :class:`Job` objects at every call (each computes its config
        once)."""
        return list(self._jobs.values())

    def job(self, arm: str, task: str, seed: int) -> Job:
        """The job of one run.

        Args:
            arm: the arm's name.
            task: the task's name.
            seed: the seed.

        Returns:
            The :class:`Job` (the same object at every call).

        Raises:
            KeyError: no such (arm, task, seed) in this ablation.
        """
        return self._jobs[arm, task, seed]


@dataclass(frozen=True)
class Job:
    """One run of an ablation: (arm, task, seed)."""

    ablation: Ablation
    arm: Arm
    task: str
    seed: int

    @cached_property
    def config(self) -> RunConfig:
        """The run's config, computed once: the budget's numbers for this
        task and seed, then the arm's settings (0 workers, no progress bar:
        where and how the run executes is set when it runs).

        Raises:
            ConfigError: the arm's settings do not fit this budget or task.
        """
        base = make_config(
            self.ablation.budget,
            task=self.task,
            seed=self.seed,
            workers=0,
            progress=False,
        )
        return override(base, self.arm.overrides())

    def folder(self, runs_dir: str | os.PathLike) -> Path:
        """The run's folder.

        Args:
            runs_dir: the runs' folder (``--runs-dir``).

        Returns:
            ``<runs_dir>/<ablation>/<task>/<budget>/<arm>/s<seed>``.
        """
        a = self.ablation
        return (
            Path(runs_dir)
            / a.name
            / self.task
            / a.budget
            / self.arm.name
            / f"s{self.seed}"
        )


def job_config(job: Job) -> RunConfig:
    """``job.config``, with a bad combination (an arm that does not fit a
    budget or task given on the command line) as an :class:`AblationError`.

    Raises:
        AblationError: the arm's settings do not make a valid config.
    """
    try:
        return job.config
    except ConfigError as err:
        raise AblationError(
            f"arm {job.arm.name!r} on {job.task} at budget {job.ablation.budget!r}: "
            f"{err}"
        ) from None


# ------------------------------------------------------------------ parsing


def parse_seeds(text: str) -> list[int]:
    """Comma-separated seeds, e.g. ``"0,1,2"`` (``ablation_report``'s
    ``seeds`` parameter), checked like an ablation file's.

    Args:
        text: the seeds, comma-separated.

    Returns:
        The seeds.

    Raises:
        AblationError: an entry that is not an integer in [0, 2**32), a
            repeated seed, none, or more than :data:`MAX_SEEDS`.
    """
    parts = [part.strip() for part in str(text).split(",")]
    seeds = []
    for part in parts:
        if not re.fullmatch(r"[0-9]+", part) or int(part) >= 2**32:
            raise AblationError(
                f"seeds = {str(text)[:80]!r}: {part[:40]!r} is not a seed (give "
                "comma-separated integers in [0, 2**32), e.g. '0,1,2')"
            )
        seeds.append(int(part))
    if len(seeds) > MAX_SEEDS:
        raise AblationError(
            f"{len(seeds):,} seeds is more than bdlab allows: an ablation has at "
            f"most {MAX_SEEDS:,} seeds"
        )
    _refuse_repeats("seeds", seeds, "seed")
    return seeds


def _refuse_repeats(key: str, values: list, what: str, where: str = "") -> None:
    """Refuse a value listed twice (two jobs would share one run folder)."""
    repeated = sorted({v for v in values if values.count(v) > 1}, key=str)
    if repeated:
        at = f"{where}: " if where else ""
        raise AblationError(
            f"{at}{key} lists {what} {', '.join(map(str, repeated))} more than "
            "once; list each once"
        )


def _read_text(path: Path) -> str:
    """The ablation file's text, or one line saying why it is not text."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise AblationError(
            f"ablation file {str(path)!r} cannot be read: {err.strerror or err}"
        ) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise AblationError(
            f"{path}: not a text file (byte {err.start} is not UTF-8); an "
            "ablation file is TOML text"
        ) from None
    if "\x00" in text:
        raise AblationError(
            f"{path}: not a text file (it holds NUL bytes); an ablation file "
            "is TOML text"
        )
    return text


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


def _extras(spec: dict, where, whose: str) -> dict:
    """Pop the keys of :data:`ARM_KEYS` (label, pg_settings) off ``spec``,
    checked; returns them."""
    extra = {k: spec.pop(k) for k in ARM_KEYS if k in spec}
    for key, kind in ARM_KEYS.items():
        if key in extra and not isinstance(extra[key], kind):
            raise AblationError(
                f"{where(key)}: {key} = {extra[key]!r} in {whose} must be "
                f"{KIND_NAMES[kind]}"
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
    return extra


def _settings(spec: dict, where, whose: str) -> tuple[dict, str | None]:
    """An arm's (or the file's top-level) config settings as ``{dotted path:
    value}`` and its label. Names are checked here (an unknown one gets the
    nearest known one; execution-only settings and the run axes are refused);
    values are checked when the arm's config is built."""
    spec = dict(spec)
    extra = _extras(spec, where, whose)
    preset = extra.get("pg_settings")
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
                f"{where(path.rpartition('.')[2])}: {path!r} in {whose} is where "
                "and how a run executes, not an ablation setting; bdlab ablate "
                "--workers sets workers"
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
    ``ablations/greedy_actors.toml``).

    Args:
        value: a path or a shipped ablation's name.

    Returns:
        The file's path.

    Raises:
        AblationError: a path that holds no file or a name that bdlab does
            not ship (the message names the shipped ones).
    """
    path, folder = Path(value), shipped("ablations")
    try:
        is_file = path.is_file()
    except OSError as err:  # a name too long for the file system
        raise AblationError(
            f"ablation file {str(value)[:80]!r}... cannot be looked up: "
            f"{err.strerror or err}"
        ) from None
    if is_file:
        return path
    names = sorted(p.stem for p in folder.glob("*.toml"))
    if str(value) in names:  # a bare name: no folder, no suffix
        return folder / f"{value}.toml"
    raise AblationError(
        f"ablation file {str(value)!r} does not exist; give a path to a file or "
        f"the name of a shipped ablation: {', '.join(names)}"
    )


def load_ablation(path: str | os.PathLike) -> Ablation:
    """Parse and check an ablation file (see the module docstring).

    Args:
        path: the TOML file.

    Returns:
        The ablation, every arm's config checked on every task.

    Raises:
        AblationError: the file, with its line, and what is allowed.
    """
    path = Path(path)
    if not path.is_file():
        raise AblationError(f"ablation file {str(path)!r} does not exist")
    text = _read_text(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise AblationError(f"{path}: not valid TOML: {err}") from None
    except RecursionError:
        raise AblationError(
            f"{path}: arrays or tables nest too deep to read; an ablation "
            "file's values nest at most a few levels"
        ) from None

    def where(key: str, section: str | None = None) -> str:
        return _where(path, text, key, section)

    _check_keys(path, data, where)
    _check_axes(data, where)
    common = {k: v for k, v in data.items() if k not in TOP_KEYS}
    if "label" in common:
        raise AblationError(f"{where('label')}: label names one arm; set it in an arm")
    top, _ = _settings(common, where, "the file's top level")
    draft = Ablation(
        name=data["name"],
        description=data.get("description", ""),
        tasks=tuple(data["tasks"]),
        seeds=tuple(data["seeds"]),
        budget=data["budget"],
        arms=(),
        baseline=data["baseline"],
        path=str(path),
    )
    arms = _arms(path, data["arms"], top, draft, where)
    rollouts = _rollouts(data, where)
    resamples = _curve_bootstrap(data, where)
    if data["baseline"] not in data["arms"]:
        raise AblationError(
            f"{where('baseline')}: baseline {data['baseline']!r} is not "
            f"an arm; choose one of {list(data['arms'])}"
        )
    reach = _reach(data, list(data["arms"]), where)
    reference = None
    if "reference" in data:
        reference = _reference(
            data["reference"], draft.tasks, list(data["arms"]), where
        )
    return dataclasses.replace(
        draft,
        arms=arms,
        reevaluate=rollouts,
        curve_bootstrap=resamples,
        reference=reference,
        reach=reach,
    )


def _check_keys(path: Path, data: dict, where) -> None:
    """The file's own keys: their types, the required ones, the name."""
    for key, kind in TOP_KEYS.items():
        if key in data and not isinstance(data[key], kind):
            raise AblationError(
                f"{where(key)}: {key} = {data[key]!r} must be {KIND_NAMES[kind]}"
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
    _check_name(data["name"], where("name"), "name")


def _check_axes(data: dict, where) -> None:
    """The file's tasks, seeds and budget."""
    from bdlab.tasks import TASKS

    for task in data["tasks"]:
        if not isinstance(task, str) or task not in TASKS:
            raise AblationError(
                f"{where('tasks')}: task {task!r} is not known; "
                f"choose from {sorted(TASKS)}"
            )
    if not data["tasks"]:
        raise AblationError(f"{where('tasks')}: tasks is empty")
    _refuse_repeats("tasks", data["tasks"], "task", where("tasks"))
    seeds = data["seeds"]
    if not seeds or any(
        not isinstance(s, int) or isinstance(s, bool) or not 0 <= s < 2**32
        for s in seeds
    ):
        shown = repr(seeds)
        shown = shown if len(shown) <= 120 else shown[:120] + "..."
        raise AblationError(
            f"{where('seeds')}: seeds = {shown} must be a non-empty "
            "list of integers in [0, 2**32)"
        )
    if len(seeds) > MAX_SEEDS:
        raise AblationError(
            f"{where('seeds')}: {len(seeds):,} seeds is more than bdlab allows: "
            f"an ablation has at most {MAX_SEEDS:,} seeds"
        )
    if len(set(seeds)) != len(seeds):
        raise AblationError(f"{where('seeds')}: seeds {seeds!r} repeat")
    if data["budget"] not in BUDGETS:
        raise AblationError(
            f"{where('budget')}: budget {data['budget']!r} is not known; "
            f"choose one of {list(BUDGETS)}"
        )


def _arms(path: Path, specs: dict, top: dict, draft: Ablation, where) -> tuple:
    """The file's arms, each with the top-level settings under its own, and
    each arm's config checked on every task of ``draft``."""
    if not specs:
        raise AblationError(f"{path}: no arms")
    arms, seen = [], {}
    for name, spec in specs.items():
        section = f"arms.{name}"
        _check_name(name, where("", section), "arm name")
        if name.casefold() in seen:
            raise AblationError(
                f"{where('', section)}: arm {name!r} and arm "
                f"{seen[name.casefold()]!r} would share one folder"
            )
        seen[name.casefold()] = name
        if not isinstance(spec, dict):
            raise AblationError(f"{where(name, 'arms')}: arm {name!r} must be a table")
        mine, label = _settings(spec, lambda k, s=section: where(k, s), f"arm {name!r}")
        settings = {**top, **mine}
        if "algo" not in settings:
            raise AblationError(f"{where('', section)}: arm {name!r} has no algo")
        arm = Arm(name=name, settings=tuple(settings.items()), label=label)
        _check_configs(draft, arm, mine, where)
        arms.append(arm)
    return tuple(arms)


def _check_configs(draft: Ablation, arm: Arm, mine: dict, where) -> None:
    """Every value of ``arm`` must make a valid config on every task of
    ``draft`` (its first seed's job); the error names the line of the setting
    at fault, ``mine`` being the arm's own settings (the others are the file's
    top-level ones)."""
    settings, section = arm.overrides(), f"arms.{arm.name}"
    for task in draft.tasks:
        try:
            Job(draft, arm, task, draft.seeds[0]).config  # noqa: B018 - builds it
        except ConfigError as err:
            culprit = _culprit(str(err), settings)
            key = (culprit or "").rpartition(".")[2]
            at = where(key, section if culprit in mine else None)
            if culprit is None or at == draft.path:
                at = where("", section)
            raise AblationError(f"{at}: arm {arm.name!r} on {task}: {err}") from None


def _rollouts(data: dict, where) -> int:
    """The file's ``reevaluate`` (0 when absent), checked."""
    from bdlab.reevaluation import MAX_ROLLOUTS

    rollouts = data.get("reevaluate", 0)
    if isinstance(rollouts, bool) or not 0 <= rollouts <= MAX_ROLLOUTS:
        raise AblationError(
            f"{where('reevaluate')}: reevaluate = {rollouts!r} must "
            f"be an integer from 0 (no re-evaluation) to {MAX_ROLLOUTS} rollouts "
            "per elite"
        )
    return rollouts


MAX_CURVE_BOOTSTRAP = 100_000
"""The most resamples a report's curve band may take (10 000 give a 95 %
band's ends to about a tenth of a percentile; more only cost time)."""


def _curve_bootstrap(data: dict, where) -> int:
    """The file's ``curve_bootstrap`` (0 when absent), checked."""
    resamples = data.get("curve_bootstrap", 0)
    if isinstance(resamples, bool) or not (
        resamples == 0 or 10 <= resamples <= MAX_CURVE_BOOTSTRAP
    ):
        raise AblationError(
            f"{where('curve_bootstrap')}: curve_bootstrap = {resamples!r} must "
            f"be 0 (the IQR band only) or an integer from 10 to "
            f"{MAX_CURVE_BOOTSTRAP:_} resamples"
        )
    return resamples


def _reach(data: dict, names: list[str], where) -> tuple[str, ...]:
    """The file's ``reach`` (empty when absent), checked: arms, each once."""
    if "reach" not in data:
        return ()
    reach = data["reach"]
    if not reach or any(not isinstance(a, str) or a not in names for a in reach):
        raise AblationError(
            f"{where('reach')}: reach = {reach!r} must be a non-empty list of the "
            f"file's arms {names}"
        )
    _refuse_repeats("reach", reach, "arm", where("reach"))
    return tuple(reach)


REFERENCE_KEYS = {"source": str, "task": str, "evaluations": int, "rows": list}


def _reference(spec: dict, tasks, arm_names: list[str], where) -> Reference:
    """The file's ``[reference]``, checked against its tasks and arms."""
    here = where("", "reference")
    for key, kind in REFERENCE_KEYS.items():
        if key not in spec:
            raise AblationError(
                f"{here}: [reference] needs {key!r} ({KIND_NAMES[kind]}); it has "
                f"{sorted(spec)}"
            )
        if not isinstance(spec[key], kind) or isinstance(spec[key], bool):
            raise AblationError(
                f"{where(key, 'reference')}: reference {key} = {spec[key]!r} "
                f"must be {KIND_NAMES[kind]}"
            )
    if unknown := sorted(set(spec) - set(REFERENCE_KEYS)):
        raise AblationError(
            f"{here}: unknown key(s) {unknown} in [reference]; allowed: "
            f"{list(REFERENCE_KEYS)}"
        )
    if spec["task"] not in tasks:
        raise AblationError(
            f"{where('task', 'reference')}: reference task {spec['task']!r} is "
            f"not one of the file's tasks {list(tasks)}"
        )
    if spec["evaluations"] < 1:
        raise AblationError(
            f"{where('evaluations', 'reference')}: reference evaluations = "
            f"{spec['evaluations']!r} must be a positive integer"
        )
    if not spec["rows"]:
        raise AblationError(f"{here}: [reference] has no [[reference.rows]]")
    rows = tuple(
        _reference_row(i, row, arm_names, here) for i, row in enumerate(spec["rows"])
    )
    _refuse_repeats("label", [r.label for r in rows], "reference row", here)
    return Reference(spec["source"], spec["task"], spec["evaluations"], rows)


def _reference_row(i: int, row, names: list[str], here: str) -> ReferenceRow:
    """One ``[[reference.rows]]`` entry: a label, its arms, its numbers."""
    what = f"{here}: reference row {i + 1}"
    if not isinstance(row, dict):
        raise AblationError(f"{what} must be a table ([[reference.rows]])")
    label, arms = row.get("label"), row.get("arms")
    if not isinstance(label, str) or not label.strip():
        raise AblationError(f"{what}: label = {label!r} must be a non-empty string")
    if not isinstance(arms, list) or not arms or any(a not in names for a in arms):
        raise AblationError(
            f"{what} ({label!r}): arms = {arms!r} must be a non-empty list of the "
            f"file's arms {names}"
        )
    values = {k: v for k, v in row.items() if k not in ("label", "arms")}
    if unknown := sorted(set(values) - set(REFERENCE_METRICS)):
        raise AblationError(
            f"{what} ({label!r}): unknown metric(s) {unknown}; allowed: "
            f"{list(REFERENCE_METRICS)}"
        )
    for key, value in values.items():
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not (math.isfinite(value))
        ):
            raise AblationError(
                f"{what} ({label!r}): {key} = {value!r} must be a finite number"
            )
    if not values:
        raise AblationError(
            f"{what} ({label!r}) gives no number; give any of {list(REFERENCE_METRICS)}"
        )
    ordered = tuple((m, float(values[m])) for m in REFERENCE_METRICS if m in values)
    return ReferenceRow(label.strip(), tuple(dict.fromkeys(arms)), ordered)
