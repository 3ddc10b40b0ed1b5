"""``stats.md``, section by section: the tables of :mod:`bdlab.ablation.stats`
in words and markdown (every table through :func:`markdown_table`)."""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from bdlab.ablation.provenance import compute_lines
from bdlab.ablation.stats import (
    BOOTSTRAP_SEED,
    QUANTILES,
    REEVALUATED,
    RESAMPLES,
    TOP,
    baseline_tests,
    compute_table,
    config_differences,
    descriptor_error_table,
    effect_table,
    final_metrics,
    final_table,
    offset_mismatch,
    operator_table,
    pairwise_tests,
    reach_table,
    reevaluation_rows,
    reference_table,
    smallest_wilcoxon_p,
    spread_table,
    tested_metrics,
)
from bdlab.ablation.tables import fmt_p, markdown_table, markdown_text
from bdlab.ablation.tidy import (
    NAMES,
    arms_of,
    arms_without_errors,
    at_fraction,
    errors_recorded,
    finals,
    has_offset,
    same_seeds,
    seeds_of,
    series,
)
from bdlab.metrics import TARGETS
from bdlab.tasks import TASKS

FORMATS = {
    "qd_score": "{:,.0f}",
    "qd_score_offset": "{:,.0f}",
    "coverage_frac": "{:.3f}",
    "filled_cells": "{:.0f}",
    "max_fitness": "{:,.2f}",
    "median_fitness": "{:,.2f}",
    "mean_fitness": "{:,.2f}",
}
"""One number format per column of the final table."""
_WORDS = {3: "three", 4: "four"}


def _signed(metric: str, value: float) -> str:
    """A difference in the metric's format, with its sign."""
    return FORMATS[metric].replace("{:", "{:+").format(value)


def _interval(value: float, ci, fmt) -> str:
    """``value [low, high]``, each written by ``fmt``; the value alone
    without an interval (``ci`` None), ``-`` for a NaN value."""
    if np.isnan(value):
        return "-"
    if ci is not None and np.isinf(value) and np.isinf(ci[0]):
        return fmt(value)  # not reached, nor in any resample's lower end
    return fmt(value) if ci is None else f"{fmt(value)} [{fmt(ci[0])}, {fmt(ci[1])}]"


def stats_markdown(rows, tasks, ablation=None, runs_dir=None) -> str:
    """``stats.md``'s sections of each task.

    Args:
        rows: the tidy table (:func:`bdlab.ablation.tidy.collect`).
        tasks: the tasks, in their order.
        ablation: the ablation; without it, no baseline, thesis's measures,
            compute or re-evaluation sections.
        runs_dir: the runs' folder (CPU times, archive snapshots and
            re-evaluations).

    Returns:
        Per task the final metrics, the tests of every arm against the
        baseline (QD-score, coverage, median fitness and, where the task has
        a QD offset, the offset QD-score) with the size of each difference
        and the paired test, what each arm varies against the baseline, the
        thesis's measures (evaluations to reach the baseline's QD-score;
        where runs_dir is given, cells above fitness thresholds), the compute
        each arm took, the operators, the descriptor errors, the
        re-evaluations and all pairs.
    """
    lines = []
    for task in tasks:
        lines += [f"## {task}", ""]
        lines += final_markdown(rows, task)
        if ablation is not None:
            lines += reference_markdown(ablation, rows, task)
        if ablation is not None and ablation.baseline:
            lines += baseline_markdown(rows, task, ablation)
            lines += effect_markdown(rows, task, ablation.baseline)
            lines += differences_markdown(ablation, task)
            lines += reach_sections(ablation, rows, task)
            if runs_dir is not None:
                lines += spread_markdown(ablation, rows, task, runs_dir)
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

    metrics = final_metrics(rows, task)
    table = markdown_table(
        ["arm", "seeds", *(NAMES[m] for m in metrics)],
        (
            [e["arm"], e["seeds"], *(cell(m, e[m]) for m in metrics)]
            for e in final_table(rows, task, metrics)
        ),
    )
    lines = ["Final metrics, median [Q1, Q3] over seeds:", "", *table, ""]
    if has_offset(rows, task):
        offset = f", {TASKS[task].qd_offset:,.0f} an elite" if task in TASKS else ""
        lines += [
            "Offset QD-score: the sum over the elites of their fitness plus "
            f"the task's QD offset{offset} (QDax's per-step reward offset "
            "times the episode length), as QDax and the DCG-ME and DCRL-ME "
            "papers report it; it weighs coverage more than the QD-score, the "
            "raw sum that the thesis and PGA-MAP-Elites report.",
            "",
        ]
    return lines


def reference_markdown(ablation, rows, task: str) -> list[str]:
    """The arms beside the file's ``[reference]`` numbers (none without one)."""
    table = reference_table(ablation, rows, task)
    if table is None:
        return []
    ref = ablation.reference
    lines = [f"### Next to {markdown_text(ref.source)}", ""]
    if not table:
        return lines + [
            f"Not compared: these runs end before the reference's "
            f"{ref.evaluations:,} evaluations.",
            "",
        ]

    def shown(metric, value):
        return FORMATS[metric].format(value)

    cells = []
    for e in table:
        m = e["metric"]
        name = NAMES[m] + (" (sum / mean)" if e["implied"] else "")
        per_seed = "; ".join(shown(m, v) for v in e["values"])
        spread = (
            f"{shown(m, e['median'])} [{shown(m, e['low'])}, {shown(m, e['high'])}]"
        )
        above = f"{e['above']} of {e['seeds']}"
        cells.append([markdown_text(e["label"]), name, e["arm"], shown(m, e["reference"]),
                      per_seed, spread, f"{e['ratio']:.2f}", above])  # fmt: skip
    header = ["reference", "metric", "arm", "printed", "per seed",
              "median [min, max]", "median / printed", "seeds above"]  # fmt: skip
    return [
        *lines,
        f"At {ref.evaluations:,} evaluations: each arm's seeds beside the number "
        "printed for the algorithm it reads. A printed number is one value, not "
        "a sample: these rows place it among the seeds and test nothing.",
        "",
        *markdown_table(header, cells, left=3),
        "",
    ]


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
    """Every arm against the baseline, on each of
    :func:`bdlab.ablation.stats.tested_metrics`."""
    base, k = ablation.baseline, len(ablation.arms) - 1
    metrics = tested_metrics(rows, task)
    cells = []
    for metric in metrics:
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
        f"{_WORDS[len(metrics)]} metrics are {_WORDS[len(metrics)]} families, "
        "not corrected against each other. Exact p-values (a permutation "
        "test where values tie).",
        "",
    ]


def effect_markdown(rows, task: str, base: str) -> list[str]:
    """How large each arm's difference from the baseline is, with its
    bootstrap interval, and the paired Wilcoxon test where every arm ran the
    same seeds (:func:`bdlab.ablation.stats.effect_table`)."""
    paired = same_seeds(rows, task)
    cells = []
    for metric in tested_metrics(rows, task):
        for e in effect_table(rows, task, base, metric):
            diff = _interval(e["diff"], e["diff_ci"], partial(_signed, metric))
            ratio = _interval(e["ratio"], e["ratio_ci"], "{:.2f}".format)
            test = ["-"] * 3
            if e["p_w"] is not None:
                rho = "-" if e["rho"] is None else f"{e['rho']:+.2f}"
                test = [f"{e['W']:.1f}", fmt_p(e["p_w"]), rho]
            cells.append([NAMES[metric], e["a"], diff, ratio, *test])
    n = len(seeds_of(rows, task, base))
    if paired:
        resampling = (
            "seeds drawn jointly for both arms: a seed's runs share its CVT "
            "and initial population"
        )
        test = (
            "Beside them the paired test, secondary and uncorrected (the "
            "Mann-Whitney test above is primary): a two-sided Wilcoxon "
            "signed-rank test on the per-seed differences (exact; zero "
            "differences dropped, tied ones at their mean rank), which "
            f"{n} seeds cannot take below {fmt_p(smallest_wilcoxon_p(n))}; "
            "rho, Spearman's correlation of the two arms over the seeds, says "
            "how much the pairing holds (near 0: nothing; '-' where an arm "
            "has one value on every seed)."
        )
    else:
        resampling = (
            "seeds drawn jointly where an arm ran the baseline's seeds, else "
            "within each arm"
        )
        test = "No paired test: the arms did not all run the same seeds."
    header = ["metric", "arm", "difference of medians", "ratio of medians"]
    return [
        f"Size of each difference: median(arm) - median({base}) and "
        f"median(arm) / median({base}) of the final value, with 95 % "
        f"percentile bootstrap intervals ({RESAMPLES:,} resamples of the "
        f"seeds, `numpy.random.default_rng({BOOTSTRAP_SEED})`, {resampling}); "
        f"with {n} seeds these intervals are rough, and rather too narrow. "
        f"{test}",
        "",
        *markdown_table([*header, "W", "p (Wilcoxon)", "rho"], cells, left=2),
        "",
    ]


def _evaluations(value: float) -> str:
    return "not reached" if np.isinf(value) else f"{value:,.0f}"


def reach_sections(ablation, rows, task: str) -> list[str]:
    """One "evaluations to reach" section per target of the file's ``reach``
    (the baseline alone by default), in its order."""
    return [line for t in ablation.reach_targets for line in reach_markdown(rows, task, t)]


def reach_markdown(rows, task: str, base: str) -> list[str]:
    """The evaluations each arm took to reach the baseline's final median
    QD-score (:func:`bdlab.ablation.stats.reach_table`)."""
    target, table = reach_table(rows, task, base)
    cells = []
    for e in table:
        share = "-" if np.isinf(e["median"]) else f"{e['median'] / e['budget']:.2f}"
        cells.append(
            [
                e["arm"],
                e["seeds"],
                _interval(e["median"], e["ci"], _evaluations),
                share,
                e["not_reached"],
            ]
        )
    header = ["arm", "seeds", "evaluations", "of the budget", "seeds not reaching it"]
    return [
        f"### Evaluations to reach `{base}`'s final QD-score",
        "",
        f"The thesis's \"reaches the baseline's final QD-score after half the "
        f"evaluations\" (Figs. 5.1, 5.3): the evaluations after which each "
        f"seed's QD-score first reached {target:,.0f}, `{base}`'s final "
        "median; median over the seeds with a 95 % percentile bootstrap "
        f"interval ({RESAMPLES:,} resamples of each arm's seeds), 'not "
        "reached' where at least half the seeds (the median) or the "
        "resamples' upper tail (the interval) never reached it within the "
        f"budget. `{base}`'s own row is the reference: about half its seeds "
        "end below their median (with an even number of seeds exactly half, "
        "so that its median reads 'not reached').",
        "",
        *markdown_table(header, cells),
        "",
    ]


def _quartiles(q, fmt="{:,.0f}") -> str:
    return "-" if q is None else f"{fmt.format(q[0])} [{', '.join(map(fmt.format, q[1:]))}]"


def spread_markdown(ablation, rows, task: str, runs_dir: Path) -> list[str]:
    """Cells above fitness thresholds and the top tenth's share of the
    QD-score, at three snapshots (:func:`bdlab.ablation.stats.spread_table`);
    nothing where the runs hold no final archive."""
    thresholds, table = spread_table(ablation, rows, task, runs_dir)
    if thresholds is None:
        return []
    shown = [f"{t:,.1f}" for t in thresholds]
    cells = [
        [
            e["arm"],
            {0.1: "1/10", 0.5: "1/2", 1.0: "end"}[e["fraction"]],
            "-" if e["evaluations"] is None else f"{e['evaluations']:,.0f}",
            e["seeds"],
            _quartiles(e["cells"]),
            *(_quartiles(a) for a in e["above"] or [None] * len(thresholds)),
            _quartiles(e["top_share"], "{:.2f}"),
        ]
        for e in table
    ]
    quantiles = ", ".join(f"{100 * q:.0f}th" for q in QUANTILES)
    header = ["arm", "at", "evaluations", "seeds", "cells"]
    header += [f"cells > {t}" for t in shown]
    header.append(f"top {100 * TOP:.0f} % share")
    lines = [
        "### Where the good solutions are",
        "",
        "The thesis's \"good solutions are more evenly scattered\" (Figs. 5.2, "
        "5.4, 5.6), counted: the cells whose elite's fitness is above each "
        f"of {', '.join(shown)} (the {quantiles} percentiles of the "
        "fitness of every final elite of every arm and seed here, pooled), "
        f"and the share of the archive's QD-score held by its best {100 * TOP:.0f} % "
        f"of cells (ceil({TOP:g} x cells); the lower, the more evenly the "
        "fitness is spread), in the runs' archive snapshots at 1/10 and 1/2 "
        "of the budget (the first generation at or past it) and at the end. "
        "Median [Q1, Q3] over the seeds with that snapshot; not tested.",
        "",
        *markdown_table(header, cells, left=2),
    ]
    seeds = len(ablation.seeds)
    missing = [f"{e['arm']} at {e['fraction']:g}" for e in table if e["seeds"] < seeds]
    if missing:
        lines += [
            "",
            "Snapshots missing in some runs (older run folders, snapshots at "
            f"other fractions): {', '.join(missing)}.",
        ]
    return [*lines, ""]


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
    lines = [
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
    return lines + compute_lines(ablation, runs_dir, task)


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
