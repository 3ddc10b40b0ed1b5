"""``bdlab``: the command line.

    bdlab run --task ant-omni --algo me --budget demo --seed 0 --out runs/demo
    bdlab run --resume runs/demo           # continue from its checkpoint
    bdlab rerun runs/demo --out runs/again # the same config again, from scratch
    bdlab init lab                         # the notebooks and ablation files, to edit

``bdlab run`` has one flag per field of the run configuration
(:class:`~bdlab.config.RunConfig`, its ``rl`` :class:`~bdlab.config.RLConfig`
and its ``variation`` :class:`~bdlab.config.VariationConfig`), made here from
the dataclasses: the flag is the field's name with dashes (``--critic-lr``),
typed from its annotation, documented by its docstring, with the allowed
values that config.py checks (:func:`settings`). Only the flags given reach
:func:`~bdlab.config.make_config`, so the budget preset fills in the rest.

Every flag is checked before any compute; a bad one gets one message naming
the value and what is allowed, and exit code 2, and so does a run folder that
cannot be used (in use by another process, holding another run's files, or
with a damaged config.json, manifest.json or checkpoint). A run stopped by
SIGINT or SIGTERM writes a checkpoint and exits with 130; a run that fails
(non-finite numbers, evaluation workers that keep dying, a disk that is full)
records "failed" in its manifest, says why and how to go on in one line, and
exits with 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import re
import sys
import types
import typing
from datetime import datetime
from pathlib import Path

import bdlab
from bdlab.config import (
    BUDGETS,
    PG_SETTINGS,
    Budget,
    ConfigError,
    RLConfig,
    RunConfig,
    VariationConfig,
    allowed_values,
    field_docs,
    make_config,
    reads,
)
from bdlab.io import RunFolderError, lock_runs_folder


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad input gets one line (and --help stays one flag away),
    and a negative number in scientific notation (``-1e3``) is a value, not a
    flag (argparse's own test knows only ``-4`` and ``-.5``)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")
"""What reads as a negative number, not a flag: -4, -4., -.5, -1e3, -2.5E-3."""


def _folder(text: str) -> Path:
    """A folder argument: any path but the empty one (which would mean '.')."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path is not a folder; name one")
    return Path(text)


# ------------------------------------------------------------------ settings

SECTIONS = (("", RunConfig), ("rl", RLConfig), ("variation", VariationConfig))
"""The config dataclasses, by the path of their fields: ``seed``,
``rl.critic_lr``, ``variation.sigma_iso``."""

ALIASES = {"n_cells": ("--cells",)}
"""Older spellings that keep working beside the field's own flag."""

METAVARS = {"greedy_actors": "M", "checkpoint_every": "G", "rl.reward_offset": "C"}
"""Placeholders of ``--help`` where the kind's (N, X, NAME) says too little."""

RESERVED = ("--help", "--version", "--out", "--resume", "--strict-version",
            "--pg-settings", "--executor", "--scheduler")  # fmt: skip
"""``bdlab run``'s flags that are not config fields."""

RUN_DEFAULTS = {"task": "point-omni", "budget": "smoke"}
"""What plain ``bdlab run`` runs where these flags are not given: a first run
of seconds (the README's quickstart), not :class:`RunConfig`'s own defaults
(``ant-omni`` at ``demo``: 10-15 minutes), which ablations and notebooks never
rely on (they name their task and budget)."""

RESUMABLE = ("workers", "progress")
"""Settings that ``--resume`` and ``bdlab rerun`` may change (they never
change results)."""

ROLE = re.compile(r":\w+:`~?([^`]+)`")


def _plain(text: str) -> str:
    """A docstring's reST as terminal text."""
    return ROLE.sub(r"\1", text).replace("``", "")


def _markdown(text: str) -> str:
    """A docstring's reST as the text of a Markdown table cell."""
    return ROLE.sub(r"`\1`", text).replace("``", "`").replace("|", "\\|")


@dataclasses.dataclass(frozen=True)
class Setting:
    """One field of the run configuration as a flag of ``bdlab run``."""

    path: str
    """Dotted path in the config: ``seed``, ``rl.critic_lr``."""
    flags: tuple[str, ...]
    """Its option strings: the field's name with dashes first, aliases after
    (a bool has ``--x`` and ``--no-x``)."""
    kind: type
    """int, float, str or bool: what each value is read as."""
    count: str
    """'one' value, 'many' (a tuple) or 'pairs' (a tuple of (low, high))."""
    choices: tuple | None
    """The values config.py allows, where it names them."""
    doc: str
    """The field's docstring."""
    default: str
    """The value a run gets without the flag, in words."""

    @property
    def flag(self) -> str:
        return self.flags[0]

    @property
    def section(self) -> str:
        return self.path.rpartition(".")[0]

    @property
    def name(self) -> str:
        return self.path.rpartition(".")[2]

    def help(self) -> str:
        """The flag's ``--help`` text."""
        how = {"many": " One or more values.",
               "pairs": " Give LOW HIGH per dimension, e.g. -3 3 -3 3."}  # fmt: skip
        text = f"{_plain(self.doc)}{how.get(self.count, '')} Default: {self.default}."
        return text.replace("%", "%%")


def _kind(annotation) -> tuple[type | None, str]:
    """(kind, count) of a field's annotation; ``X | None`` reads as X; a type
    that a flag cannot give is (None, 'none')."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        (annotation,) = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) is tuple:
        inner = typing.get_args(annotation)[0]
        if typing.get_origin(inner) is tuple:
            return typing.get_args(inner)[0], "pairs"
        return inner, "many"
    if annotation in (int, float, str, bool):
        return annotation, "one"
    return None, "none"  # no flag (tests/test_cli.py fails on such a field)


def _default_words(path: str, field: dataclasses.Field, kind: type, flag: str) -> str:
    """What a run gets without the flag: the budget preset's number for the
    fields :func:`make_config` takes from it, else the dataclass default."""
    if path in RUN_DEFAULTS:
        return RUN_DEFAULTS[path]
    presets = {f.name for f in dataclasses.fields(Budget)} - {"name"}
    top_level = {f.name for f in dataclasses.fields(RunConfig)}
    # a preset number is a top-level field, or an rl one RunConfig lacks (critic_steps)
    if field.name in presets and (path == field.name) == (field.name in top_level):
        return (
            "the budget's ("
            + ", ".join(f"{b.name} {_words(getattr(b, field.name))}" for b in BUDGETS.values())
            + ")"
        )
    value = field.default
    if value is dataclasses.MISSING:
        value = field.default_factory()
    if kind is bool and value is not None:
        return flag if value else "--no-" + flag[2:]
    return _words(value)


def _words(value) -> str:
    """A default as a user would type it: a tuple as its values, spaced."""
    if isinstance(value, tuple):
        return " ".join(str(v) for v in value)
    return str(value)


@functools.cache
def settings() -> tuple[Setting, ...]:
    """Every field of :class:`RunConfig`, :class:`RLConfig` and
    :class:`VariationConfig` as a :class:`Setting`, in the dataclasses' order.
    A nested field whose name another field has too is ``--<section>-<name>``."""
    # make_config's presets ('custom' is recorded only)
    allowed = {**allowed_values(), "budget": tuple(BUDGETS)}
    fields = []
    for section, cls in SECTIONS:
        hints = typing.get_type_hints(cls)
        docs = field_docs(cls)
        for field in dataclasses.fields(cls):
            if dataclasses.is_dataclass(hints[field.name]):
                continue
            # a field without a docstring still gets a flag (tests/test_cli.py fails)
            doc = docs.get(field.name, "(undocumented)")
            fields.append((section, field, hints[field.name], doc))
    names = [field.name for _, field, _, _ in fields]
    out = []
    for section, field, annotation, doc in fields:
        path = f"{section}.{field.name}" if section else field.name
        name = field.name
        if section and (names.count(name) > 1 or f"--{name}" in RESERVED):
            name = f"{section}_{name}"
        flag = "--" + name.replace("_", "-")
        kind, count = _kind(annotation)
        if kind is None:
            continue
        if path == "budget":  # on the command line: the preset make_config starts from
            presets = ", ".join(
                f"{b.name} ({b.evaluations} evals, {b.n_cells} cells)"
                for b in BUDGETS.values()
            )
            doc = (f"{Budget.__doc__} Presets: {presets}; the other flags "
                   "override its numbers.")  # fmt: skip
        out.append(Setting(
            path=path,
            flags=(flag, *ALIASES.get(path, ())),
            kind=kind,
            count=count,
            choices=allowed.get(path),
            doc=doc,
            default=_default_words(path, field, kind, flag),
        ))  # fmt: skip
    strings = [f for s in out for f in s.flags]
    strings += ["--no-" + s.flag[2:] for s in out if s.kind is bool]
    clashes = {f for f in strings if strings.count(f) > 1 or f in RESERVED}
    if clashes:
        raise TypeError(f"config fields give clashing flags {sorted(clashes)}")
    return tuple(out)


def _setting(path: str) -> Setting:
    return next(s for s in settings() if s.path == path)


def _add_setting(parser, setting: Setting) -> None:
    kwargs = {"dest": setting.path, "default": None, "help": setting.help()}
    if setting.kind is bool:
        kwargs["action"] = argparse.BooleanOptionalAction
    else:
        kwargs["type"] = setting.kind
        if setting.choices is not None:
            kwargs["choices"] = setting.choices
        else:
            kwargs["metavar"] = METAVARS.get(
                setting.path,
                {int: "N", float: "X"}.get(setting.kind, setting.name.upper()),
            )
        if setting.count != "one":
            kwargs["nargs"] = "+"
    parser.add_argument(*setting.flags, **kwargs)


def _add_settings(parser) -> None:
    """One flag per setting, in one group per dataclass."""
    for section, cls in SECTIONS:
        title = f"{cls.__name__} ({section}.*)" if section else cls.__name__
        group = parser.add_argument_group(
            title, _plain(cls.__doc__.strip().splitlines()[0])
        )
        for setting in settings():
            if setting.section == section:
                _add_setting(group, setting)
        if section == "rl":
            group.add_argument(
                "--pg-settings",
                choices=list(PG_SETTINGS),
                help="PG variation preset (steps, learning rate), setting "
                "--pg-steps and --pg-lr: "
                + ", ".join(f"{k} {v}" for k, v in PG_SETTINGS.items())
                + " (the budget's steps and pga22's rate without it)",
            )


def _strict_version(parser, whose: str) -> None:
    parser.add_argument(
        "--strict-version",
        action="store_true",
        help=f"refuse, instead of warning, when the commit, dirty tree or lock "
        f"file differ from {whose}",
    )


def _given(args, argv: list[str], parser) -> dict[str, object]:
    """``{path: value}`` of the settings given on the command line (and only
    those: the budget preset fills in the rest)."""
    given = {}
    for setting in settings():
        value = getattr(args, setting.path, None)
        if value is None:
            continue
        if setting.count == "pairs":
            if len(value) % 2:
                parser.error(
                    f"{_typed(setting, argv)} {value} must be LOW HIGH pairs "
                    "(an even number of values)"
                )
            value = tuple(zip(value[0::2], value[1::2], strict=True))
        elif setting.count == "many":
            value = tuple(value)
        given[setting.path] = value
    return given


def _typed(setting: Setting, argv: list[str]) -> str:
    """The flag as the command line wrote it (an alias, if one was used)."""
    for flag in setting.flags:
        if any(a == flag or a.startswith(flag + "=") for a in argv):
            return flag
    return setting.flag


def settings_table() -> str:
    """docs/cli.md's table of every setting flag, made from :func:`settings`."""
    kinds = {int: "integer", float: "number", str: "text"}
    lines = ["| flag | values | default | meaning |", "| --- | --- | --- | --- |"]
    for s in settings():
        flags = ", ".join(f"`{f}`" for f in s.flags)
        if s.kind is bool:
            flags, values = f"`{s.flag}`, `--no-{s.flag[2:]}`", "on / off"
        elif s.choices is not None:
            values = ", ".join(f"`{c}`" for c in s.choices)
        else:
            values = kinds[s.kind]
            values = {"many": f"{values}s", "pairs": f"{values} pairs LOW HIGH"}.get(
                s.count, values
            )
        default = s.default if s.default.startswith("the budget") else f"`{s.default}`"
        lines.append(f"| {flags} | {values} | {default} | {_markdown(s.doc)} |")
    return "\n".join(lines) + "\n"


TABLE_START = "<!-- settings table: made by bdlab.cli.settings_table -->\n"
TABLE_END = "<!-- end of the settings table -->\n"


def docs_with_settings_table(text: str) -> str:
    """``text`` (docs/cli.md) with the settings table between its markers
    replaced by :func:`settings_table`'s."""
    head, _, rest = text.partition(TABLE_START)
    if TABLE_END not in rest:
        raise ValueError("no settings table markers in the text")
    tail = rest.partition(TABLE_END)[2]
    return f"{head}{TABLE_START}{settings_table()}{TABLE_END}{tail}"


# ------------------------------------------------------------------ parser


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="bdlab", description=_plain(__doc__.split("\n")[0]))
    parser.add_argument(
        "--version", action="version", version=f"bdlab {bdlab.__version__}"
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _run_parser(sub)
    _ablate_parser(sub)
    _rerun_parser(sub)
    _reevaluate_parser(sub)
    _slim_parser(sub)
    _render_parser(sub)
    _init_parser(sub)
    _restate_parser(sub)
    return parser


def _run_parser(sub) -> None:
    """``bdlab run``: settings flags, --out, --resume, executor flags."""
    run = sub.add_parser(
        "run",
        help="run one algorithm on one task into a run folder",
        usage="bdlab run [SETTING FLAGS] [--out FOLDER] [--executor dask ...]\n"
        "       bdlab run --resume FOLDER [--workers N] [--no-progress] "
        "[--strict-version] [--executor dask ...]",
        description="Run one (config, seed) into a run folder: config.json, "
        "manifest.json, metrics.csv, archive_<evals>.npz snapshots, archive.png. "
        "Every field of the run config is a flag (the config dataclasses' "
        "fields, with dashes); the budget preset fills in those not given. "
        "Plain 'bdlab run' is a first run of seconds: MAP-Elites on point-omni "
        "at the smoke budget. A setting that the algorithm does not read gets "
        "a warning line naming it, and the run goes on without it.",
    )
    control = run.add_argument_group("run folder")
    control.add_argument(
        "--out",
        type=_folder,
        default=None,
        metavar="FOLDER",
        help="run folder to create (default: runs/<task>_<algo>_<budget>"
        "_s<seed>_<time>); refused if it already holds a run",
    )
    control.add_argument(
        "--resume",
        type=_folder,
        metavar="FOLDER",
        help="continue the run in FOLDER from its newest checkpoint (only "
        "--workers, --no-progress, --strict-version, --executor and --scheduler "
        "may be given with it); "
        "warns when the code (commit, dirty tree, lock file) or the machine "
        "(CPU model, torch's CPU capability) differ from the run's",
    )
    _strict_version(control, "the run's (with --resume)")
    _executor_flags(control, "evaluations")
    _add_settings(run)


def _ablate_parser(sub) -> None:
    """``bdlab ablate``: an ablation file and what overrides it."""
    from bdlab.tasks import TASKS

    ablate = sub.add_parser(
        "ablate",
        help="run an ablation file's runs (papermill) and write its report",
        description="Run every (arm, task, seed) of an ablation file with "
        "notebooks/run_experiment (skipping finished runs, copying identical "
        "finished runs of other ablations, resuming interrupted ones), then "
        "notebooks/ablation_report into a new "
        "reports/<ablation>/<date>_<sha>[-dirty]_<tasks>_<budget>/ folder.",
    )
    ablate.add_argument(
        "file",
        help="an ablation file, e.g. ablations/greedy_actors.toml, or a shipped "
        "one's name, e.g. greedy_actors",
    )
    ablate.add_argument(
        "--budget", choices=list(BUDGETS), help="override the file's budget"
    )
    ablate.add_argument(
        "--task",
        action="append",
        choices=sorted(TASKS),
        help="override the file's tasks (repeatable)",
    )
    ablate.add_argument(
        "--seeds", type=int, metavar="N", help="use seeds 0..N-1 instead of the file's"
    )
    ablate.add_argument(
        "--jobs", type=int, default=1, help="runs at a time (default 1)"
    )
    ablate.add_argument(
        "--workers", type=int, help="evaluation workers per run (default: cores / jobs)"
    )
    ablate.add_argument(
        "--runs-dir",
        type=_folder,
        default=Path("runs/ablations"),
        help="where runs go",
    )
    ablate.add_argument(
        "--reports-dir",
        type=_folder,
        default=Path("runs/reports"),
        help="where the report and its index.md go (default: runs/reports, "
        "outside the tracked tree; the committed reports are written with "
        "--reports-dir reports)",
    )
    _executor_flags(ablate, "whole runs")


def _rerun_parser(sub) -> None:
    """``bdlab rerun``: a run folder's config again, into --out."""
    rerun = sub.add_parser(
        "rerun",
        help="run a run folder's config again into a new folder",
        description="Run the config.json of SOURCE again, from scratch, into "
        "--out: the same seed and settings give the same metrics and archive. "
        "Warns when the code or the lock file differ from SOURCE's manifest.",
    )
    rerun.add_argument("source", type=_folder, help="a run folder")
    rerun.add_argument("--out", type=_folder, required=True, help="the new run folder")
    _strict_version(rerun, "SOURCE's")
    for path in RESUMABLE:
        _add_setting(rerun, _setting(path))


def _reevaluate_parser(sub) -> None:
    """``bdlab reevaluate``: a finished run's elites rolled out again."""
    reevaluate = sub.add_parser(
        "reevaluate",
        help="roll a finished run's elites out again: how much of its QD-score is luck",
        description="Roll every elite of FOLDER's final archive out ROLLOUTS more "
        "times from fresh reset seeds (not counted in the budget) and write "
        "reevaluation.json (recorded, expected and corrected QD-score, the "
        "spread, the cost) and reevaluation.npz into FOLDER. Meant for the "
        "stochastic tasks; on a deterministic one every rollout repeats the "
        "recorded episode.",
    )
    reevaluate.add_argument("folder", type=_folder, help="a finished run's folder")
    reevaluate.add_argument(
        "--rollouts", type=int, default=10, help="rollouts per elite (default 10)"
    )
    reevaluate.add_argument(
        "--workers", type=int, default=1, help="evaluation processes (default 1)"
    )


def _render_parser(sub) -> None:
    """``bdlab render``: a finished run's elites as one annotated GIF."""
    render = sub.add_parser(
        "render",
        help="watch elites: a finished run's best or chosen elites as one annotated GIF",
        description="Roll elites of RUN's final archive out again with rendering on "
        "and write them side by side as one GIF, each frame captioned with the task, "
        "cell, step, fitness and the descriptor (its names, units and meaning). On "
        "point-omni and ant-omni the replay is the episode the run evaluated (the "
        "archive's fitness and descriptor, bit for bit); on the stochastic tasks it "
        "is the cell's first re-evaluation rollout (another draw of the initial "
        "joints; both fitnesses are written). A results-only copy (bdlab slim) "
        "renders the elites it kept.",
    )
    render.add_argument(
        "run", type=_folder,
        help="a finished run's folder (or one of its archive_*.npz snapshots)",
    )
    render.add_argument(
        "--cells", nargs="+", default=["best"], metavar="best|N|ID",
        help="which elites: 'best' (default), N (the best elite of each of N "
        "far-apart regions of the archive) or two or more cell ids (cell:ID for one)",
    )
    render.add_argument(
        "--out", type=Path, default=None, metavar="FILE.gif",
        help="the GIF to write (default: <run folder's name>_<cells>.gif in the "
        "current folder)",
    )
    render.add_argument(
        "--every", type=int, default=None, metavar="K",
        help="env steps per frame (default: about 15 frames per second of real "
        "time: 4 on the pybullet tasks, 1 on point-omni)",
    )
    render.add_argument(
        "--size", type=int, nargs=2, default=None, metavar=("WIDTH", "HEIGHT"),
        help="frame size in pixels (default 240 180; 240 240 on point-omni)",
    )


def _slim_parser(sub) -> None:
    """``bdlab slim``: results-only copies of finished runs."""
    slim = sub.add_parser(
        "slim",
        help="copy finished runs without their policies: results and the four "
        "shown elites only, ~1/250 of the size",
        description="Copy every finished run under SRC to the same place under "
        "DST without the genomes of its archive snapshots (config, manifest, "
        "metrics and each snapshot's cells, fitness and descriptors, and the "
        "policies of the four elites bdlab render shows): about 390 kB where a "
        "point-omni run at small takes ~95 MB. bdlab ablate "
        "--runs-dir DST counts them as finished and makes its report from "
        "them; they cannot be "
        "re-evaluated or resumed. Unfinished runs are skipped; a run already "
        "in DST is kept as it is.",
    )
    slim.add_argument(
        "src", type=_folder, help="a folder of runs (e.g. runs/ablations)"
    )
    slim.add_argument("dst", type=_folder, help="where the copies go")


def _init_parser(sub) -> None:
    """``bdlab init``: the notebooks and ablation files, to edit."""
    init = sub.add_parser(
        "init",
        help="copy the notebooks and ablation files into a working folder",
        description="Copy bdlab's notebooks (notebooks/*.py, jupytext) and "
        "ablation files (ablations/*.toml) into DIR/notebooks and DIR/ablations, "
        "from the installed package or the checkout; an existing file is "
        "never overwritten. Also registers the Jupyter kernel 'bdlab' (which "
        "the notebooks name) for this Python. 'bdlab ablate ablations/X.toml' "
        "run in DIR then runs DIR's notebooks.",
    )
    init.add_argument("dir", type=_folder, help="the working folder (created)")


def _restate_parser(sub) -> None:
    """``bdlab restate``: a report's uncertainty from its own metrics.csv."""
    restate = sub.add_parser(
        "restate",
        help="restate a report's intervals, paired tests and evaluations to "
        "reach from its own metrics.csv, into its uncertainty.md",
        description="Write REPORT_FOLDER/uncertainty.md from the folder's tidy "
        "metrics.csv and manifest.json (baseline, arms, tasks, seeds), with the "
        "functions that write today's stats.md: per task the final metrics; "
        "each arm against the baseline (Mann-Whitney U, Holm, A12; the offset "
        "QD-score too where the task has a QD offset), said to agree or not "
        "with the folder's stats.md; the difference and ratio of medians with "
        "95 % bootstrap intervals, paired by seed where the arms share seeds, "
        "with the Wilcoxon signed-rank test and Spearman's rho where every arm "
        "ran the same seeds; and the evaluations each arm took to reach the "
        "baseline's final median QD-score. For reports whose runs were not "
        "kept: it reads no run folder, so it cannot count cells above fitness "
        "thresholds (the archive snapshots) nor draw the host-aware compute "
        "view (the runs' calibrations), and says so. The folder's other files "
        "are never changed; an uncertainty.md already there is left as it is "
        "when it holds the same numbers and refused otherwise.",
    )
    restate.add_argument(
        "report",
        type=_folder,
        metavar="REPORT_FOLDER",
        help="a report folder (reports/<ablation>/<name>) with metrics.csv and "
        "manifest.json",
    )


def _executor_flags(parser, what: str) -> None:
    from bdlab.executors import EXECUTORS

    parser.add_argument(
        "--executor",
        choices=EXECUTORS,
        default="local",
        help=f"where {what} run: 'local' (default) or 'dask' (a Dask cluster)",
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="with --executor dask: the scheduler, e.g. tcp://10.0.0.5:8786 "
        "(default: a local Dask cluster, one worker process per core)",
    )


def _client(args, parser):
    """The Dask client the flags ask for (None for local execution)."""
    if args.executor == "local":
        if args.scheduler:
            parser.error("--scheduler needs --executor dask")
        return None
    from bdlab.executors import ExecutorError, dask_client

    try:
        return dask_client(args.scheduler)
    except ExecutorError as err:
        parser.error(str(err))


def _execute(make_runner, parser) -> int:
    """Build the runner (bad input: exit 2), run it, and report the outcome."""
    from bdlab.checkpoint import CheckpointError
    from bdlab.critic import NonFiniteError
    from bdlab.evaluation import EvaluationError
    from bdlab.runner import RunInterrupted

    try:
        runner = make_runner()
    except (ConfigError, RunFolderError, CheckpointError) as err:
        parser.error(str(err))
    except OSError as err:
        return _fail(f"cannot write the run folder: {err}")
    try:
        runner.run()
    except RunInterrupted as err:
        print(f"bdlab: {err}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(
            f"bdlab: interrupted at once (a second SIGINT); resume from the last "
            f"checkpoint with: bdlab run --resume {runner.folder}",
            file=sys.stderr,
        )
        return 130
    except (NonFiniteError, EvaluationError) as err:
        return _fail(str(err))
    except OSError as err:
        return _fail(f"cannot write to {runner.folder}: {err}{runner.failure_note}")
    last = runner.algorithm.rows[-1]
    print(f"run folder: {runner.folder}")
    print(
        f"evaluations {last['evaluations']}, coverage {last['coverage_frac']:.3f} "
        f"({last['filled_cells']} cells), QD-score {last['qd_score']:.6g}, "
        f"max fitness {last['max_fitness']:.6g}"
    )
    return 0


def _condensed(message: str) -> str:
    """A failed ablation's message in one line: a run's notebook error carries
    its whole traceback (papermill's), of which the first line and the error
    itself (the last line) are kept; the traceback stays in the run's
    executed notebook beside its folder."""
    lines = [line.strip() for line in message.strip().splitlines() if line.strip()]
    if len(lines) <= 1:
        return message.strip()
    return (
        f"{lines[0]} {lines[-1]} (the traceback is in that run's executed "
        "notebook, beside its folder)"
    )


def _fail(message: str) -> int:
    print(f"bdlab: error: {message}", file=sys.stderr)
    return 1


def _config(args, given: dict, parser, argv: list[str]) -> RunConfig:
    """The run config of the settings given: ``make_config(budget, **given)``,
    with ``rl.*`` as its ``rl`` dict and ``variation.*`` as a VariationConfig,
    and :data:`RUN_DEFAULTS` for the task and budget not given."""
    top = {**RUN_DEFAULTS, **{p: v for p, v in given.items() if "." not in p}}
    nested = {section: {s.name: given[s.path] for s in settings()
                        if s.section == section and s.path in given}
              for section in ("rl", "variation")}  # fmt: skip
    if args.pg_settings is not None:
        both = [_typed(_setting(f"rl.{n}"), argv) for n in ("pg_steps", "pg_lr")
                if n in nested["rl"]]  # fmt: skip
        if both:
            parser.error(
                f"--pg-settings sets --pg-steps and --pg-lr; give either the "
                f"preset or {' and '.join(both)}, not both"
            )
        nested["rl"]["pg_steps"], nested["rl"]["pg_lr"] = PG_SETTINGS[args.pg_settings]
    try:
        if nested["variation"]:
            top["variation"] = VariationConfig(**nested["variation"])
        config = make_config(rl=nested["rl"], **top)
    except ConfigError as err:
        parser.error(str(err))
    return config


def run_config(argv: list[str]) -> RunConfig:
    """The config that ``bdlab run *argv`` would run, built without running
    it; bad input exits with 2, as the command does.

    >>> run_config(["--task", "point-omni", "--budget", "smoke", "--critic-lr", "1e-3"]).rl.critic_lr
    0.001
    """
    parser = _parser()
    args = parser.parse_args(["run", *argv])
    sub = _subcommand(parser, "run")
    return _config(args, _given(args, argv, sub), sub, argv)


def _subcommand(parser, name: str):
    return parser._subparsers._group_actions[0].choices[name]


def _run(args, parser, argv: list[str]) -> int:
    from bdlab.runner import Runner

    given = _given(args, argv, parser)
    if args.resume is not None:
        refused = [_typed(_setting(p), argv) for p in given if p not in RESUMABLE]
        refused += [f for f, v in (("--out", args.out), ("--pg-settings", args.pg_settings))
                    if v is not None]  # fmt: skip
        if refused:
            parser.error(
                f"--resume continues a run as it was configured; {', '.join(refused)} "
                "cannot be given with it (only --workers, --no-progress, "
                "--strict-version, --executor and --scheduler)"
            )
        return _execute_on(  # where evaluations run never changes results
            lambda executor: Runner.resume(
                args.resume,
                executor=executor,
                workers=given.get("workers"),
                progress=given.get("progress", True),
                strict_version=args.strict_version,
            ),
            args,
            parser,
        )
    if args.strict_version:
        parser.error("--strict-version applies to --resume only")
    config = _config(args, given, parser, argv)
    _warn_unread(config.algo, given, args, argv)
    out = args.out
    if out is None:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        name = f"{config.task}_{config.algo}_{config.budget}_s{config.seed}_{stamp}"
        out = Path("runs") / name
    return _execute_on(lambda executor: Runner(config, out, executor), args, parser)


def _warn_unread(algo: str, given: dict, args, argv: list[str]) -> None:
    """One warning line naming the flags given whose settings ``algo`` does
    not read (:func:`bdlab.config.reads`), as they were typed."""
    unread = [_as_typed(_setting(p), v, argv) for p, v in given.items()
              if not reads(algo, p)]  # fmt: skip
    if args.pg_settings is not None and not reads(algo, "rl.pg_steps"):
        unread.append("--pg-settings")
    if unread:
        print(
            f"bdlab: warning: algo {algo!r} does not read {', '.join(unread)}; "
            f"the run goes on without {'it' if len(unread) == 1 else 'them'}",
            file=sys.stderr,
        )


def _as_typed(setting: Setting, value, argv: list[str]) -> str:
    """The flag of ``setting`` as the command line gave it: an alias, or the
    ``--no-`` form of a bool set to False."""
    if setting.kind is bool and value is False:
        return "--no-" + setting.flag[2:]
    return _typed(setting, argv)


def _execute_on(make_runner, args, parser) -> int:
    """:func:`_execute` of ``make_runner(executor)`` with the executor the
    flags ask for (None: the run's own local workers)."""
    client = _client(args, parser)
    if client is None:
        return _execute(lambda: make_runner(None), parser)
    from bdlab.executors import executor_for

    with client:
        return _execute(lambda: make_runner(executor_for(client)), parser)


def _rerun(args, parser, argv: list[str]) -> int:
    from bdlab.runner import Runner

    given = _given(args, argv, parser)
    return _execute(
        lambda: Runner.rerun(
            args.source,
            args.out,
            workers=given.get("workers"),
            progress=given.get("progress", True),
            strict_version=args.strict_version,
        ),
        parser,
    )


def _ablate(args, parser) -> int:
    """Run an ablation file's runs and write its report: the flags and the
    file checked (exit 2), then the runs on the executor the flags ask for."""
    _check_ablate_flags(args, parser)
    ablation = _ablation(args, parser)
    client = _client(args, parser)
    try:
        return _ablate_locked(ablation, args, client)
    finally:
        if client is not None:
            client.close()


def _check_ablate_flags(args, parser) -> None:
    """``--jobs``, ``--workers`` and ``--seeds`` are >= 1 and the runs and
    reports folders are not files (else exit 2)."""
    if args.jobs < 1:
        parser.error(f"--jobs {args.jobs} must be >= 1")
    if args.workers is not None and args.workers < 1:
        parser.error(f"--workers {args.workers} must be >= 1")
    if args.seeds is not None and args.seeds < 1:
        parser.error(f"--seeds {args.seeds} must be >= 1")
    for flag, folder in (("--runs-dir", args.runs_dir),
                         ("--reports-dir", args.reports_dir)):  # fmt: skip
        if folder.exists() and not folder.is_dir():
            parser.error(f"{flag} {folder} is a file, not a folder")


def _ablation(args, parser):
    """The ablation file with the flags' overrides, every job's folder
    checked before any compute (a folder of another run: exit 2)."""
    from bdlab.ablation import AblationError, ablation_path, job_state, load_ablation

    try:
        ablation = load_ablation(ablation_path(args.file)).with_overrides(
            budget=args.budget,
            tasks=args.task,
            seeds=None if args.seeds is None else range(args.seeds),
        )
        for job in ablation.jobs():  # a folder of another run is refused up front
            job_state(job, args.runs_dir)
    except AblationError as err:
        parser.error(str(err))
    return ablation


def _ablate_locked(ablation, args, client) -> int:
    """:func:`_ablation_outcome` while holding the runs folder's lock (a
    folder another ablate holds, or that cannot be made: exit 1)."""
    executor = None
    if client is not None:
        from bdlab.executors import executor_for

        executor = executor_for(client)
    try:
        lock = lock_runs_folder(args.runs_dir)
    except RunFolderError as err:
        return _fail(str(err))
    except OSError as err:
        return _fail(f"cannot create --runs-dir {args.runs_dir}: {err}")
    if lock.stale_message():  # left by an ablate that was killed
        print(f"bdlab: warning: {lock.stale_message()}", file=sys.stderr)
    try:
        return _ablation_outcome(ablation, args, executor)
    finally:
        lock.release()


def _ablation_outcome(ablation, args, executor) -> int:
    """Run the ablation and its report; the exit code: 0 done, 130 stopped
    (run the command again to go on), 1 failed (one line saying why)."""
    from bdlab.ablation import AblationInterrupted, run_ablation

    try:
        run_ablation(
            ablation,
            args.runs_dir,
            args.reports_dir,
            jobs=args.jobs,
            workers=args.workers,
            executor=executor,
        )
    except AblationInterrupted as err:
        print(f"bdlab: {err}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(
            "bdlab: interrupted; run the same command again to continue",
            file=sys.stderr,
        )
        return 130
    except RuntimeError as err:
        return _fail(_condensed(str(err)))
    return 0


def _reevaluate(args, parser) -> int:
    """Re-evaluate a finished run's final archive."""
    from bdlab.reevaluation import ReevaluationError, reevaluate

    if args.workers < 1:
        parser.error(f"--workers {args.workers}: must be >= 1")
    try:
        summary = reevaluate(args.folder, args.rollouts, args.workers)
    except ReevaluationError as err:
        return _fail(str(err))
    cost = summary["cost"]
    print(
        f"{args.folder}: {summary['elites']} elites x {args.rollouts} rollouts "
        f"({cost['env_steps']:,} env steps, {cost['wall_s']:.0f} s)\n"
        f"QD-score recorded {summary['qd_score_recorded']:,.1f}, expected "
        f"{summary['qd_score_expected']:,.1f}, corrected "
        f"{summary['qd_score_corrected']:,.1f}; coverage "
        f"{summary['coverage_recorded']:.3f} -> {summary['coverage_corrected']:.3f}"
    )
    return 0


def _render(args, parser) -> int:
    """Write a GIF of a finished run's elites."""
    from bdlab.render import RenderError, parse_cells, render_run

    if args.every is not None and args.every < 1:
        parser.error(f"--every {args.every}: must be >= 1")
    if args.size is not None and min(args.size) < 16:
        parser.error(f"--size {args.size[0]} {args.size[1]}: each must be >= 16")
    width, height = args.size or (None, None)
    try:
        cells = parse_cells(args.cells)
        path = render_run(
            args.run, cells, args.out, every=args.every, width=width, height=height
        )
    except RenderError as err:
        return _fail(str(err))
    print(f"wrote {path}")
    return 0


def _init(args, parser) -> int:
    """Copy the notebooks and ablation files into a working folder."""
    import shutil

    from bdlab.ablation import shipped
    from bdlab.io import refuse_symlink

    copied, kept = 0, []
    for name, pattern in (("notebooks", "*.py"), ("ablations", "*.toml")):
        target = args.dir / name
        try:  # never written through a link (dangling or not)
            refuse_symlink(target).mkdir(parents=True, exist_ok=True)
            for path in sorted(shipped(name).glob(pattern)):
                if refuse_symlink(target / path.name).exists():
                    kept.append(str(target / path.name))
                    continue
                shutil.copy2(path, target / path.name)
                copied += 1
        except RunFolderError as err:
            return _fail(str(err))
        except OSError as err:
            return _fail(f"cannot copy into {target}: {err}")
    print(f"{args.dir}: {copied} files copied (notebooks/, ablations/)")
    if kept:
        print(f"kept {len(kept)} existing file(s) as they were, e.g. {kept[0]}")
    from bdlab.ablation.kernels import install_kernel

    print(install_kernel())
    print(f"next: cd {args.dir} && bdlab ablate ablations/contrastive_only.toml "
          "--budget smoke --task point-omni")  # fmt: skip
    return 0


def _slim(args, parser) -> int:
    """Results-only copies of the finished runs under a folder."""
    from bdlab.slim import SlimError, slim_runs

    try:
        slim_runs(args.src, args.dst)
    except (SlimError, OSError) as err:
        return _fail(str(err))
    return 0


def _restate(args, parser) -> int:
    """A report's uncertainty.md from its own metrics.csv."""
    from bdlab.ablation.restate import restate

    try:
        restate(args.report)
    except (ValueError, OSError) as err:
        return _fail(str(err))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _parser()
    args = parser.parse_args(argv)
    sub = _subcommand(parser, args.command)
    if args.command == "run":
        return _run(args, sub, argv)
    if args.command == "rerun":
        return _rerun(args, sub, argv)
    if args.command == "ablate":
        return _ablate(args, sub)
    if args.command == "init":
        return _init(args, sub)
    if args.command == "reevaluate":
        return _reevaluate(args, sub)
    if args.command == "slim":
        return _slim(args, sub)
    if args.command == "render":
        return _render(args, sub)
    if args.command == "restate":
        return _restate(args, sub)
    return 2  # pragma: no cover - argparse rejects unknown commands


if __name__ == "__main__":
    sys.exit(main())
