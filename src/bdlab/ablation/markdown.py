"""``stats.md``, section by section: the tables of :mod:`bdlab.ablation.stats`
in words and markdown (every table through :func:`markdown_table`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bdlab.ablation.stats import (
    FINAL,
    REEVALUATED,
    TESTED,
    baseline_tests,
    compute_table,
    config_differences,
    descriptor_error_table,
    final_table,
    offset_mismatch,
    operator_table,
    pairwise_tests,
    reevaluation_rows,
)
from bdlab.ablation.tables import fmt_p, markdown_table
from bdlab.ablation.tidy import (
    NAMES,
    arms_of,
    arms_without_errors,
    at_fraction,
    errors_recorded,
    finals,
    series,
)
from bdlab.metrics import TARGETS

FORMATS = {
    "qd_score": "{:,.0f}",
    "coverage_frac": "{:.3f}",
    "filled_cells": "{:.0f}",
    "max_fitness": "{:,.2f}",
    "median_fitness": "{:,.2f}",
}
"""One number format per column of the final table."""


def stats_markdown(rows, tasks, ablation=None, runs_dir=None) -> str:
    """``stats.md``'s sections of each task.

    Args:
        rows: the tidy table (:func:`bdlab.ablation.tidy.collect`).
        tasks: the tasks, in their order.
        ablation: the ablation; without it, no baseline, compute or
            re-evaluation sections.
        runs_dir: the runs' folder (CPU times and re-evaluations).

    Returns:
        Per task the final metrics, the tests of every arm against the
        baseline (QD-score, coverage, median fitness), what each arm varies
        against the baseline, the compute each arm took, the operators, the
        descriptor errors, the re-evaluations and all pairs.
    """
    lines = []
    for task in tasks:
        lines += [f"## {task}", ""]
        lines += final_markdown(rows, task)
        if ablation is not None and ablation.baseline:
            lines += baseline_markdown(rows, task, ablation)
            lines += differences_markdown(ablation, task)
            lines += compute_markdown(ablation, rows, task, runs_dir)
        lines += operator_markdown(rows, task)
        lines += descriptor_error_markdown(rows, task)
        if ablation is not None and runs_dir is not None:
            lines += reevaluation_markdown(ablation, runs_dir, task)
        lines += pairs_markdown(rows, task)
        lines += halfway_markdown(rows, task)
        lines.append("")
    return "\n".join(lines)


def final_markdown(rows, task: str) -> list[str]:
    """The final metrics of each arm, median [Q1, Q3] over seeds."""

    def cell(metric, quartiles):
        shown = [FORMATS[metric].format(v) for v in quartiles]
        return f"{shown[0]} [{', '.join(shown[1:])}]"

    table = markdown_table(
        ["arm", "seeds", *(NAMES[m] for m in FINAL)],
        (
            [e["arm"], e["seeds"], *(cell(m, e[m]) for m in FINAL)]
            for e in final_table(rows, task)
        ),
    )
    return ["Final metrics, median [Q1, Q3] over seeds:", "", *table, ""]


def _tests(tests) -> list[list]:
    """The cells of tests against the baseline: arm, n, U, p, p (Holm) with a
    star below 0.05, A12, smallest p (Holm)."""
    return [
        [
            t["a"],
            f"{t['n_a']} vs {t['n_b']}",
            f"{t['U']:.1f}",
            fmt_p(t["p"]),
            fmt_p(t["p_holm"]) + (" *" if t["p_holm"] < 0.05 else ""),
            f"{t['a12']:.2f}",
            fmt_p(t["p_holm_min"]),
        ]
        for t in tests
    ]


def baseline_markdown(rows, task: str, ablation) -> list[str]:
    """Every arm against the baseline, on each of :data:`TESTED`."""
    base, k = ablation.baseline, len(ablation.arms) - 1
    cells = []
    for metric in TESTED:
        tests = baseline_tests(rows, task, base, metric)
        cells += [[NAMES[metric], *row] for row in _tests(tests)]
    header = ["metric", "arm", "n", "U", "p", "p (Holm)", "A12", "smallest p (Holm)"]
    return [
        f"### Against the baseline `{base}`",
        "",
        f"Two-sided Mann-Whitney U on the final value, Holm over the {k} "
        f"tests of each metric; A12 = P(arm > {base}). 'smallest p' is the "
        "p of a complete separation with these seed counts (after Holm): "
        "a test cannot be significant below it.",
        "",
        *markdown_table(header, cells, left=3),
        "",
        "\\* p (Holm) < 0.05. Holm corrects within each metric; the "
        "three metrics are three families, not corrected against "
        "each other. Exact p-values (a permutation test where "
        "values tie).",
        "",
    ]


def differences_markdown(ablation, task: str) -> list[str]:
    """What each arm's config varies against the baseline's, and a warning
    when the critics' reward offsets differ."""
    base = ablation.baseline
    lines = [f"### What each arm varies against `{base}`", ""]
    for arm, diff in config_differences(ablation, task).items():
        if arm == base:
            continue
        shown = "; ".join(f"`{k}` {a!r} -> {b!r}" for k, (a, b) in diff.items())
        lines.append(f"- **{arm}**: {shown or 'nothing (the same config)'}")
    warning = offset_mismatch(ablation, task)
    if warning:
        lines += ["", f"**Warning:** {warning}."]
    return [*lines, ""]


def compute_markdown(ablation, rows, task: str, runs_dir) -> list[str]:
    """What each arm cost, median over seeds."""
    cells = []
    for e in compute_table(ablation, rows, task, runs_dir):
        cpu = "-" if e["cpu_s"] is None else f"{e['cpu_s']:,.0f}"
        if e["cpu_s"] is not None and e["cpu_runs"][0] < e["cpu_runs"][1]:
            cpu += " ({} of {} runs)".format(*e["cpu_runs"])
        offset = "-" if e["reward_offset"] is None else f"{e['reward_offset']:g}"
        cells.append(
            [
                e["arm"],
                f"{e['evaluations']:,.0f}",
                f"{e['env_steps']:,.0f}",
                f"{e['wall_time_s']:,.0f}",
                cpu,
                f"{e['generations']:.0f}",
                f"{e['critic_steps']:,.0f}",
                f"{e['pg_steps']:,.0f}",
                offset,
            ]
        )
    header = [
        "arm",
        "evaluations",
        "env steps",
        "wall time (s)",
        "CPU time (s)",
        "generations",
        "critic steps",
        "PG gradient steps",
        "critic reward offset",
    ]
    return [
        "### Compute (median over seeds)",
        "",
        *markdown_table(header, cells),
        "",
        "The tests compare arms at equal evaluations (the budget). "
        "Wall time is per run, with the other runs of the ablation "
        "beside it; CPU time is the run's main process and the "
        "episodes its evaluation workers ran, summed over its "
        "sessions, median over the runs that recorded it "
        "('-' where none did: runs that predate the record, or were "
        "resumed by an older bdlab after a kill, which lost the "
        "CPU seconds before it).",
        "",
    ]


def pairs_markdown(rows, task: str) -> list[str]:
    """Every pair of arms on the final QD-score (secondary)."""
    cells = [
        [
            t["a"],
            t["b"],
            f"{t['n_a']} vs {t['n_b']}",
            f"{t['U']:.1f}",
            fmt_p(t["p"]),
            fmt_p(t["p_holm"]),
            f"{t['a12']:.2f}",
        ]
        for t in pairwise_tests(rows, task)
    ]
    header = ["first", "second", "n", "U", "p", "p (Holm)", "A12"]
    return [
        "### All pairs (secondary)",
        "",
        "Final QD-score, two-sided Mann-Whitney U, Holm over all pairs; "
        "A12 = P(first > second):",
        "",
        *markdown_table(header, cells, left=3),
    ]


def halfway_markdown(rows, task: str) -> list[str]:
    """The all-pairs QD-score table at half the budget: where the final values
    saturate (an archive filled before the end), the arms still differ in how
    fast they got there."""
    arms = arms_of(rows, task)
    if len(arms) < 2:
        return []
    evals = series(rows, task, arms[0], "qd_score")[0]
    spent = evals[at_fraction(evals, 0.5)]
    median = {
        arm: np.nanmedian(finals(rows, task, arm, "qd_score", 0.5)) for arm in arms
    }
    cells = [
        [
            t["a"],
            t["b"],
            f"{median[t['a']]:,.0f}",
            f"{median[t['b']]:,.0f}",
            f"{t['U']:.1f}",
            fmt_p(t["p"]),
            fmt_p(t["p_holm"]),
            f"{t['a12']:.2f}",
        ]
        for t in pairwise_tests(rows, task, fraction=0.5)
    ]
    header = ["first", "second", "median (first)", "median (second)", "U", "p"]
    return [
        "",
        f"QD-score at half the budget (after {spent:,.0f} evaluations, "
        "the first generation at or past half), the same tests:",
        "",
        *markdown_table([*header, "p (Holm)", "A12"], cells, left=2),
    ]


def operator_markdown(rows, task: str) -> list[str]:
    """stats.md's table of :func:`bdlab.ablation.stats.operator_table`."""
    cells = [
        [
            e["arm"],
            e["operator"],
            e["seeds"],
            f"{e['candidates']:,.0f}",
            f"{e['new_rate']:.3f}",
            f"{e['improved_rate']:.3f}",
        ]
        for e in operator_table(rows, task)
    ]
    header = ["arm", "operator", "seeds", "evaluations", "new cells / evaluation"]
    return [
        "### Operators (median over seeds)",
        "",
        "What each operator's evaluations bought: offspring evaluated over "
        "the run, and the share of them that filled an empty cell or "
        "replaced a worse elite, over the seeds where the operator made "
        "any. `dc` rollouts never enter the archive.",
        "",
        *markdown_table([*header, "improvements / evaluation"], cells, left=2),
        "",
    ]


def descriptor_error_markdown(rows, task: str) -> list[str]:
    """stats.md's descriptor-error table (nothing when no offspring had a target)."""
    table = descriptor_error_table(rows, task)
    if not table:
        if not errors_recorded(rows, task):
            return [
                "### Descriptor error",
                "",
                "Not recorded: these runs predate the descriptor-error columns "
                "of metrics.csv.",
                "",
            ]
        return []

    def cell(q):
        return "-" if q is None else f"{q[0]:.3f} [{q[1]:.3f}, {q[2]:.3f}]"

    cells = [
        [
            e["arm"],
            TARGETS[e["operator"]],
            e["run_seeds"],
            cell(e["run"]),
            cell(e["last_tenth"]),
        ]
        for e in table
    ]
    header = ["arm", "offspring", "seeds", "whole run", "last tenth"]
    lines = [
        "### Descriptor error (median over seeds)",
        "",
        "||target - achieved descriptor|| of the offspring that had a target, "
        "in the archive's descriptor range scaled to [0, 1] per dimension: each "
        "seed's mean over the run's generations, and over its last tenth. "
        "Not tested: arms differ in which offspring have targets.",
        "",
        *markdown_table(header, cells, left=2),
    ]
    unrecorded = arms_without_errors(rows, task)
    if unrecorded:
        lines += [
            "",
            "Not recorded for " + ", ".join(unrecorded) + ": runs made "
            "before the descriptor-error columns of metrics.csv.",
        ]
    return [*lines, ""]


def reevaluation_markdown(ablation, runs_dir: Path, task: str) -> list[str]:
    """stats.md's re-evaluation section of a stochastic task (nothing when the
    file asks for none or a run lacks its re-evaluation)."""
    rows = reevaluation_rows(ablation, runs_dir, task) if ablation.reevaluate else []
    if not rows:
        return []
    r = ablation.reevaluate
    cells = []
    for arm in ablation.arms:
        mine = [row for row in rows if row["arm"] == arm.name]
        shown = []
        for key, (_, fmt) in REEVALUATED.items():
            q1, med, q3 = np.percentile([row[key] for row in mine], [25, 50, 75])
            shown.append(f"{fmt.format(med)} [{fmt.format(q1)}, {fmt.format(q3)}]")
        cost = [
            f"{sum(row[f'cost_{k}'] for row in mine):,.0f}"
            for k in ("episodes", "env_steps", "wall_s")
        ]
        cells.append([arm.name, *shown, *cost])
    names = [name for name, _ in REEVALUATED.values()]
    header = ["arm", *names, "episodes", "env steps", "wall time (s)"]
    tests = baseline_tests(rows, task, ablation.baseline, "qd_score_offset_corrected")
    return [
        f"### Re-evaluation of the final archives ({r} rollouts per elite)",
        "",
        f"Every elite of every final archive rolled out {r} more times from "
        "fresh reset seeds, not counted in the budget. *Recorded*: the QD-score "
        "above (one rollout per evaluation, as in the thesis). *Expected*: the "
        "sum of each elite's mean fitness in its cell. *Corrected*: the archive "
        "rebuilt from each elite's mean fitness and mean descriptor; *offset*: "
        "each elite's fitness plus the task's QD offset, so that a lost cell "
        "never raises the score. Median [Q1, Q3] over seeds:",
        "",
        *markdown_table(header, cells),
        "",
        "Cost: summed over the arm's seeds. The corrected offset QD-score "
        f"against the baseline `{ablation.baseline}` (Mann-Whitney U, Holm):",
        "",
        *markdown_table(
            ["arm", "n", "U", "p", "p (Holm)", "A12", "smallest p (Holm)"],
            _tests(tests),
            left=2,
        ),
        "",
    ]
