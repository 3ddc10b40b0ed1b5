"""A committed report's uncertainty, restated from its own ``metrics.csv``.

Reports made before the effect sizes, the paired test and the evaluations to
reach existed cannot be made again where their runs were not kept; their
folder's tidy ``metrics.csv`` still holds every run's curve, which is all
those tables read. :func:`restate` writes them, by the same functions as
``stats.md`` (:mod:`bdlab.ablation.markdown`), into a new ``uncertainty.md``
beside the report's files, which it never changes (``bdlab restate``).
"""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path
from types import SimpleNamespace

from bdlab import migrate
from bdlab.ablation.file import SAFE_NAME
from bdlab.ablation.markdown import (
    baseline_markdown,
    effect_markdown,
    final_markdown,
    reach_markdown,
)
from bdlab.ablation.stats import tested_metrics
from bdlab.ablation.tidy import NAMES, arms_of, finals, has_offset, seeds_of
from bdlab.io import read_bytes, read_json_object, write_bytes
from bdlab.manifest import git_state, project_root

NAME = "uncertainty.md"
"""The file :func:`restate` writes into the report folder."""
REQUIRED = ("arm", "task", "seed", "generation", "evaluations", "qd_score")
"""The columns of a tidy metrics.csv that the restated tables read."""


def read_tidy(path: Path) -> list[dict]:
    """A report's tidy ``metrics.csv`` as the rows :func:`bdlab.ablation.tidy.collect`
    builds: ``arm`` and ``task`` strings, ``seed`` an int, every other column
    a float (absent where the cell is empty: a run of a bdlab version that did
    not record it), migrated to today's columns as ``collect`` migrates them.

    Args:
        path: the ``metrics.csv`` file (read never through a symbolic link).

    Returns:
        One dict per (arm, task, seed, generation), in the file's order.

    Raises:
        ValueError: no rows, a column of :data:`REQUIRED` missing, a value that
            is not a number, or an arm or task name that is not a bdlab name
            (one path component of letters, digits, ``_``, ``.``, ``-``: it goes
            into markdown tables and code spans unescaped).
    """
    text = read_bytes(path).decode("utf-8")
    table = list(csv.DictReader(io.StringIO(text, newline="")))
    if not table:
        raise ValueError(f"{path} holds no rows")
    missing = [c for c in REQUIRED if c not in table[0]]
    if missing:
        raise ValueError(f"{path} lacks the columns {', '.join(missing)}")
    rows = []
    for line, raw in enumerate(table, start=2):
        for key in ("arm", "task"):
            if not SAFE_NAME.fullmatch(raw[key]):
                raise ValueError(
                    f"{path} line {line}: {key} {raw[key]!r} is no bdlab name"
                )
        try:
            row = {"arm": raw["arm"], "task": raw["task"], "seed": int(raw["seed"])}
            row |= {
                k: float(v)
                for k, v in raw.items()
                if k not in ("arm", "task", "seed") and v != ""
            }
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path} line {line}: {err}") from None
        rows.append(migrate.metrics_row(row, errors=False))
    return rows


def restate(report_folder: str | Path) -> Path:
    """Write ``uncertainty.md`` into a report folder: per task, the final
    metrics, the tests against the baseline (with the offset QD-score where
    the task has an offset), the size of each difference with its bootstrap
    interval and the paired test, and the evaluations to reach the
    baseline's final QD-score, all from the folder's ``metrics.csv``.

    The folder's baseline, arms, tasks and seeds come from its
    ``manifest.json``; its ``stats.md`` is only compared with (the tests'
    rows it already has). An existing ``uncertainty.md`` is kept: one with
    the same content, or the same but for the commit and the path that
    restated it, is left as it is (and said so); another is refused.

    Args:
        report_folder: a report folder (``reports/<ablation>/<name>``).

    Returns:
        The path of ``uncertainty.md``.

    Raises:
        FileExistsError: the folder holds an ``uncertainty.md`` with other
            content.
        ValueError: ``metrics.csv`` cannot be read as a tidy table, or its
            arms, tasks or seeds are not the manifest's.
        bdlab.io.RunFolderError: ``manifest.json`` is missing or damaged.
    """
    folder = Path(report_folder)
    manifest = read_json_object(folder / "manifest.json", "the report's manifest")
    rows = read_tidy(folder / "metrics.csv")
    base, arms, tasks = _design(manifest, rows)
    stats_path = folder / "stats.md"
    stats_text = read_bytes(stats_path).decode("utf-8") if stats_path.exists() else None
    ablation = SimpleNamespace(baseline=base, arms=arms)
    lines = _header(folder, manifest)
    for task in tasks:
        tests = baseline_markdown(rows, task, ablation)
        lines += [f"## {task}", "", *final_markdown(rows, task), *tests]
        lines += [_agreement(rows, task, base, tests, stats_text), ""]
        lines += effect_markdown(rows, task, base)
        lines += reach_markdown(rows, task, base)
    text = "\n".join(lines).rstrip("\n") + "\n"
    path = folder / NAME
    if path.exists():
        old = read_bytes(path).decode("utf-8", errors="replace")
        if old == text:
            print(f"{path} already holds this content: left as it is")
            return path
        if _numbers(old) == _numbers(text):
            print(
                f"{path} already holds these numbers, restated at another commit "
                "or as another path (today's code gives the same): left as it is"
            )
            return path
        raise FileExistsError(
            f"{path} exists with other content: restate never overwrites it "
            "(remove it to write it again)"
        )
    write_bytes(path, text.encode())
    print(f"wrote {path}")
    return path


_WHO = re.compile(
    r"at (commit `[0-9a-f]{7}`( with uncommitted changes)?"
    r"|a bdlab outside a git checkout) by `bdlab restate [^`\n]*`"
)
"""The part of the header that says which code restated the folder, and as
what path."""


def _numbers(text: str) -> str:
    """``text`` without the commit and path that restated it (:data:`_WHO`)."""
    return _WHO.sub("at <commit> by `bdlab restate <folder>`", text, count=1)


def _design(manifest: dict, rows: list[dict]) -> tuple[str, list[str], list[str]]:
    """The baseline, arms and tasks of the manifest, checked against the rows."""
    try:
        base = manifest["baseline"]
        arms = [a["name"] for a in manifest["arms"]]
        tasks = list(manifest["tasks"])
        seeds = [int(s) for s in manifest["seeds"]]
    except (KeyError, TypeError) as err:
        raise ValueError(f"the report's manifest lacks {err}") from None
    if not base or base not in arms:
        raise ValueError(
            f"the report's baseline {base!r} is not one of its arms {arms}"
        )
    found = list(dict.fromkeys(r["task"] for r in rows))
    if found != tasks:
        raise ValueError(f"metrics.csv has the tasks {found}, the manifest {tasks}")
    for task in tasks:
        if arms_of(rows, task) != arms:
            raise ValueError(
                f"metrics.csv has the arms {arms_of(rows, task)} on {task}, "
                f"the manifest {arms}"
            )
        for arm in arms:
            if seeds_of(rows, task, arm) != seeds:
                raise ValueError(
                    f"metrics.csv has the seeds {seeds_of(rows, task, arm)} of "
                    f"{arm} on {task}, the manifest {seeds}"
                )
    return base, arms, tasks


def _shown(folder: Path) -> str:
    """The folder as ``bdlab restate`` is given it: relative to the source
    checkout where it lies inside one, else as it is."""
    root = project_root()
    try:
        return folder.resolve().relative_to(root).as_posix()
    except (TypeError, ValueError):  # no checkout, or the folder lies outside it
        return folder.as_posix()


def _short(shas) -> str:
    return ", ".join(f"`{s[:7]}`" for s in shas) or "an unrecorded commit"


def _header(folder: Path, manifest: dict) -> list[str]:
    """Where the numbers come from, what this file cannot show, and why."""
    state = git_state(project_root())
    now = state["git_sha"] or ""
    commit = f"commit `{now[:7]}`" if now else "a bdlab outside a git checkout"
    if state["git_dirty"]:
        commit += " with uncommitted changes"
    run_commits = manifest.get("run_commits") or []
    report = (manifest.get("git_sha") or "")[:7]
    if run_commits and all(s == now for s in run_commits):
        code = "The runs were made by this same commit."
    else:
        code = (
            f"The runs were made by bdlab at {_short(run_commits)} and the "
            f"report (its stats.md and figures) at `{report}`, not by the code "
            "that restates them: a run of today's bdlab with the same config "
            "and seed need not come out bit-identical to one of these, so a "
            "difference between these numbers and a current report's can come "
            "from the code as well as from the seeds."
        )
    machines = manifest.get("run_machines")
    compute = (
        f"their report names their machines ({', '.join(machines)}), not their speed"
        if machines
        else "these runs predate that record (the report's manifest names no machine)"
    )
    title = manifest.get("ablation")
    if not isinstance(title, str) or not SAFE_NAME.fullmatch(title):
        title = "a report"  # a heading, written unescaped: only a bdlab name
    return [
        f"# {title}: intervals, paired tests and evaluations to reach",
        "",
        f"Restated from this folder's `metrics.csv` at {commit} by "
        f"`bdlab restate {_shown(folder)}`, with the functions that write "
        "today's stats.md (the folder's other files are as the report left "
        f"them). {code}",
        "",
        "What this file cannot show, and why: the cells above fitness "
        "thresholds and the top 10 % share of the QD-score (the thesis's "
        '"good solutions are more evenly scattered") need the runs\' archive '
        "snapshots, which only the run folders hold (a report made from kept "
        "runs has them in its stats.md; runs not kept cannot give them); the host-aware compute view (QD-score against "
        "calibrated CPU time) needs each run's host calibration, and "
        f"{compute}.",
        "",
    ]


def _table_rows(lines: list[str], header: str) -> list[str]:
    """The rows of the first markdown table under ``header`` in ``lines``."""
    if header not in lines:
        return []
    rows = []
    for line in lines[lines.index(header) + 2 :]:
        if not line.startswith("|"):
            break
        rows.append(line)
    return rows


def _agreement(rows, task: str, base: str, tests, stats_text: str | None) -> str:
    """Whether the tests' rows recomputed here are the rows of the folder's
    stats.md (per metric that stats.md tested), and, where they differ, in
    which arms' rows and whether values tie there."""
    if stats_text is None:
        return "This folder has no stats.md to compare these tests with."
    header = next(line for line in tests if line.startswith("| metric | arm | n | U |"))
    section = stats_text.split(f"\n## {task}\n", 1)[-1].split("\n## ", 1)[0]
    theirs = _table_rows(section.splitlines(), header)
    mine = _table_rows(tests, header)
    same, differ, new, tied = [], [], [], True
    for metric in tested_metrics(rows, task):
        name = NAMES[metric]
        own = [r for r in mine if r.startswith(f"| {name} | ")]
        old = [r for r in theirs if r.startswith(f"| {name} | ")]
        if not old:
            new.append(name)
        elif own == old:
            same.append(name)
        else:
            arms = [r.split(" | ")[1] for r in own if r not in old]
            differ.append(f"{name} ({', '.join(arms) or 'its rows'})")
            tied &= all(_ties(rows, task, base, arm, metric) for arm in arms)
    words = []
    if same:
        words.append(
            f"on {', '.join(same)} they are the rows of this folder's stats.md, "
            "line for line"
        )
    if differ:
        words.append(f"on {', '.join(differ)} they differ from stats.md's")
        if tied:
            words[-1] += (
                ", where final values tie: today's p there is an exact permutation "
                "test's, older bdlab versions took the normal approximation"
            )
    if new:
        words.append(f"stats.md did not test {', '.join(new)}")
    offset = (
        " (the offset QD-score is a fourth family)" if has_offset(rows, task) else ""
    )
    return f"These tests, recomputed by today's code{offset}: {'; '.join(words)}."


def _ties(rows, task: str, base: str, arm: str, metric: str) -> bool:
    """Whether the final ``metric`` of ``arm`` and of ``base`` hold a value
    twice."""
    pooled = [*finals(rows, task, arm, metric), *finals(rows, task, base, metric)]
    return len(set(pooled)) < len(pooled)
