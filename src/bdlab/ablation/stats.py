"""The numbers of a report: tests between arms and the tables of finals, cost,
operators, descriptor errors and re-evaluations.

Statistics follow QD practice: final values as median and interquartile range
over seeds; each arm against the ablation's named baseline with a two-sided
Mann-Whitney U test on the final QD-score, coverage and median fitness,
Holm's step-down correction over the k - 1 tests of each metric, and the
Vargha-Delaney A12 effect size (A12 = P(X > Y) + P(X = Y) / 2; 0.5 is no
effect, > 0.71 a large one). With few seeds even a total separation cannot
reach p < 0.05, so every test also shows the smallest p its seed counts allow.
All pairs follow as a secondary table, on the final QD-score and on the
QD-score at half the budget (where archives fill before the end, the final
values tie and only the pace differs). Arms are compared at equal evaluations
(the budget); the compute table shows what each arm cost. Each table is a
list of dicts; :mod:`bdlab.ablation.markdown` writes them out.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

from bdlab.ablation.tidy import (
    arms_of,
    at_fraction,
    curves,
    descriptor_errors,
    finals,
    has_offset,
    operators_used,
    same_seeds,
    seeds_of,
    series,
    snapshot_file,
    snapshot_fitness,
)
from bdlab.io import read_json_object
from bdlab.manifest import recorded_cpu_s
from bdlab.metrics import CONDITIONED_OPERATORS, OPERATORS, TARGETED

FINAL = ("qd_score", "coverage_frac", "filled_cells", "max_fitness", "median_fitness")
"""The final metrics of the final table."""
TESTED = ("qd_score", "coverage_frac", "median_fitness")
"""Final metrics tested against the baseline."""
OFFSET = "qd_score_offset"
"""The offset QD-score (the successors' papers' and QDax's): the sum over
elites of fitness plus the task's QD offset, the lowest fitness an episode can
have; added to the final table and the tests on tasks whose offset is not 0."""


def final_metrics(rows, task: str) -> tuple[str, ...]:
    """:data:`FINAL`, with the offset QD-score after the QD-score where the
    task has an offset (the two differ)."""
    if not has_offset(rows, task):
        return FINAL
    return (FINAL[0], OFFSET, *FINAL[1:])


def tested_metrics(rows, task: str) -> tuple[str, ...]:
    """:data:`TESTED`, with the offset QD-score last where the task has an
    offset: a fourth family of tests, so the other three stay as they were."""
    return (*TESTED, OFFSET) if has_offset(rows, task) else TESTED


def a12(x, y) -> float:
    """Vargha-Delaney A12: P(X > Y) + P(X = Y) / 2.

    Args:
        x: ``(n,)`` values of the first sample.
        y: ``(m,)`` values of the second.

    Returns:
        The effect size in [0, 1]; 0.5 is no effect.
    """
    x, y = np.asarray(x)[:, None], np.asarray(y)[None, :]
    return float((x > y).mean() + 0.5 * (x == y).mean())


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjusted p-values (family-wise error), in input order.

    Args:
        p_values: ``(k,)`` raw p-values; a NaN (no test) counts as 1.

    Returns:
        ``(k,)`` adjusted p-values, each at most 1.
    """
    p = np.asarray(p_values, dtype=float)
    p = np.where(np.isnan(p), 1.0, p)  # no test (e.g. NaN finals): no evidence
    order = np.argsort(p)
    adjusted = np.empty_like(p)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, (len(p) - rank) * p[i])
        adjusted[i] = min(1.0, running)
    return adjusted


EXACT_LIMIT = 200_000
"""Permutations up to which a tied Mann-Whitney test is computed exactly."""


def mann_whitney(x, y):
    """Two-sided Mann-Whitney U and its p.

    Exact without ties, an exact permutation test with ties (up to
    :data:`EXACT_LIMIT` arrangements), else the normal approximation. Exact
    p-values can never go below :func:`smallest_p`.

    Args:
        x: ``(n,)`` values of the first sample.
        y: ``(m,)`` values of the second.

    Returns:
        ``(U, p)``.
    """
    from scipy.stats import PermutationMethod, mannwhitneyu

    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(np.unique(np.concatenate([x, y]))) == len(x) + len(y):
        method = "exact"
    elif math.comb(len(x) + len(y), len(x)) <= EXACT_LIMIT:
        method = PermutationMethod(n_resamples=np.inf)
    else:
        method = "asymptotic"
    result = mannwhitneyu(x, y, alternative="two-sided", method=method)
    return float(result.statistic), float(result.pvalue)


def smallest_p(n_a: int, n_b: int) -> float:
    """The smallest two-sided Mann-Whitney p that samples of these sizes can
    give at all: a complete separation, 2 / C(n_a + n_b, n_a)."""
    return min(1.0, 2 / math.comb(n_a + n_b, n_a))


def final_table(rows, task: str, metrics=FINAL) -> list[dict]:
    """Median and interquartile range of the final ``metrics`` of each arm
    (``(median, Q1, Q3)`` under each metric's name, and ``arm``, ``seeds``)."""
    table = []
    for arm in arms_of(rows, task):
        entry = {"arm": arm, "seeds": len(finals(rows, task, arm, "qd_score"))}
        for metric in metrics:
            q1, med, q3 = np.nanpercentile(
                finals(rows, task, arm, metric), [25, 50, 75]
            )
            entry[metric] = (float(med), float(q1), float(q3))
        table.append(entry)
    return table


def _mwu(rows, task, a, b, metric, fraction: float = 1.0) -> dict:
    x = finals(rows, task, a, metric, fraction)
    y = finals(rows, task, b, metric, fraction)
    if np.isnan(x).any() or np.isnan(y).any():
        u, p = float("nan"), float("nan")  # an empty archive has no median
    elif len(set(x) | set(y)) == 1:
        u, p = len(x) * len(y) / 2, 1.0  # identical constants: no evidence
    else:
        u, p = mann_whitney(x, y)
    return {
        "a": a,
        "b": b,
        "metric": metric,
        "n_a": len(x),
        "n_b": len(y),
        "U": float(u),
        "p": float(p),
        "a12": a12(x, y),
        "p_min": smallest_p(len(x), len(y)),
    }


def baseline_tests(rows, task: str, baseline: str, metric: str = "qd_score"):
    """Each arm against ``baseline`` on the final ``metric``.

    Args:
        rows: the tidy table.
        task: the task.
        baseline: the baseline arm's name.
        metric: a metrics.csv column.

    Returns:
        One dict per other arm, in the table's order: ``a`` (the arm), ``b``
        (the baseline), ``n_a``, ``n_b``, ``U`` and ``p`` (Mann-Whitney,
        two-sided), ``p_holm`` (Holm over the k - 1 tests), ``a12`` (of the arm
        over the baseline), ``p_min`` and ``p_holm_min`` (the smallest p, raw
        and after Holm, those seed counts allow).
    """
    others = [arm for arm in arms_of(rows, task) if arm != baseline]
    tests = [_mwu(rows, task, arm, baseline, metric) for arm in others]
    for t, adjusted in zip(tests, holm([t["p"] for t in tests]), strict=True):
        t["p_holm"] = float(adjusted)
        t["p_holm_min"] = min(1.0, t["p_min"] * len(tests))
    return tests


def pairwise_tests(
    rows, task: str, metric: str = "qd_score", fraction: float = 1.0
) -> list[dict]:
    """Every pair of arms on the final ``metric`` (or its value once
    ``fraction`` of the budget was spent).

    Args:
        rows: the tidy table.
        task: the task.
        metric: a metrics.csv column.
        fraction: of the budget; 1 is the final value.

    Returns:
        One dict per pair, as :func:`baseline_tests`' (``p_holm``: Holm over all
        pairs; ``a12``: of the first arm over the second).
    """
    arms = arms_of(rows, task)
    pairs = itertools.combinations(arms, 2)
    tests = [_mwu(rows, task, a, b, metric, fraction) for a, b in pairs]
    for test, adjusted in zip(tests, holm([t["p"] for t in tests]), strict=True):
        test["p_holm"] = float(adjusted)
    return tests


RESAMPLES = 10_000
"""Bootstrap resamples of every interval of a report."""
BOOTSTRAP_SEED = 0
"""The seed of every bootstrap (``numpy.random.default_rng(BOOTSTRAP_SEED)``,
drawn afresh for each interval, so an interval does not depend on which were
computed before it)."""
LEVEL = 0.95
"""The confidence level of the intervals."""


def percentile_interval(values, level: float = LEVEL) -> tuple[float, float]:
    """The central ``level`` interval of a bootstrap distribution: its
    quantiles at (1 - level) / 2 and (1 + level) / 2, linearly interpolated
    (numpy's and scipy.stats.bootstrap's default). A value of +inf (a target
    not reached) is allowed: a quantile that touches one is +inf; any NaN
    (an undefined statistic) makes both ends NaN.

    Args:
        values: ``(B,)`` the statistic on each resample.
        level: the confidence level.

    Returns:
        ``(low, high)``.
    """
    v = np.sort(np.asarray(values, dtype=float))
    if np.isnan(v).any():
        return float("nan"), float("nan")
    out = []
    for q in ((1 - level) / 2, (1 + level) / 2):
        h = (len(v) - 1) * q
        lo = int(np.floor(h))
        hi, t = min(lo + 1, len(v) - 1), h - lo
        if np.isinf(v[lo]) or (t > 0 and np.isinf(v[hi])):
            out.append(float("inf"))  # sorted: only +inf sorts last
        else:
            out.append(float(v[lo] + t * (v[hi] - v[lo])))
    return out[0], out[1]


def bootstrap(
    statistic,
    samples,
    paired: bool,
    resamples: int = RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    level: float = LEVEL,
) -> tuple[float, float]:
    """A percentile bootstrap interval of ``statistic`` over seeds.

    Draws as ``scipy.stats.bootstrap(samples, statistic, paired=paired,
    vectorized=True, method="percentile", n_resamples=resamples,
    rng=np.random.default_rng(seed))`` does, so the two agree.

    Args:
        statistic: ``statistic(*resampled, axis=-1)``, each resampled sample
            ``(resamples, n_i)``, returning ``(resamples,)``.
        samples: the samples, each ``(n_i,)``.
        paired: resample the seed indices jointly (all samples of one length,
            the i-th value of each from seed i), else each sample on its own.
        resamples: how many resamples.
        seed: the generator's seed.
        level: the confidence level.

    Returns:
        ``(low, high)`` (:func:`percentile_interval`).
    """
    rng = np.random.default_rng(seed)
    samples = [np.asarray(s, dtype=float) for s in samples]
    if paired:
        idx = rng.integers(0, len(samples[0]), (resamples, len(samples[0])))
        drawn = [s[idx] for s in samples]
    else:
        drawn = [s[rng.integers(0, len(s), (resamples, len(s)))] for s in samples]
    return percentile_interval(statistic(*drawn, axis=-1), level)


def median_difference(x, y, axis=-1):
    """median(x) - median(y) along ``axis``."""
    return np.median(x, axis=axis) - np.median(y, axis=axis)


def median_ratio(x, y, axis=-1):
    """median(x) / median(y) along ``axis``; NaN where median(y) <= 0 (a
    ratio to a non-positive median says nothing)."""
    den = np.median(y, axis=axis)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, np.median(x, axis=axis) / den, np.nan)


def wilcoxon(x, y) -> tuple[float, float]:
    """Two-sided Wilcoxon signed-rank test of the paired differences x - y.

    Zero differences (the arms tie on a seed) are dropped (Wilcoxon's own
    treatment, scipy's ``zero_method="wilcox"``); tied absolute differences
    get their mean rank. Exact (the null distribution of the statistic)
    without zeros or ties; with either, an exact permutation test over all
    2^n sign flips up to n = 20; beyond that the normal approximation.

    Args:
        x: ``(n,)`` the first arm's values, seed i at i.
        y: ``(n,)`` the second arm's, the same seeds.

    Returns:
        ``(W, p)``: W the smaller of the two signed-rank sums.
    """
    from scipy.stats import PermutationMethod
    from scipy.stats import wilcoxon as scipy_wilcoxon

    d = np.asarray(x, float) - np.asarray(y, float)
    nonzero = d[d != 0]
    if not len(nonzero):
        return 0.0, 1.0  # identical on every seed: no evidence
    ties = len(np.unique(np.abs(nonzero))) < len(nonzero)
    if not ties and len(nonzero) == len(d):
        method = "exact"
    elif len(d) <= 20:
        method = PermutationMethod(n_resamples=np.inf)
    else:
        method = "asymptotic"
    result = scipy_wilcoxon(d, zero_method="wilcox", method=method)
    return float(result.statistic), float(result.pvalue)


def smallest_wilcoxon_p(n: int) -> float:
    """The smallest two-sided Wilcoxon signed-rank p that n paired seeds can
    give: every difference of one sign, 2 / 2^n (0.0625 for 5 seeds)."""
    return min(1.0, 2 / 2**n)


def effect_table(rows, task: str, baseline: str, metric: str = "qd_score"):
    """How large each arm's difference from ``baseline`` is, with its
    uncertainty, and the paired test.

    Args:
        rows: the tidy table.
        task: the task.
        baseline: the baseline arm's name.
        metric: a metrics.csv column.

    Returns:
        One dict per other arm, in the table's order: ``a`` (the arm), ``b``
        (the baseline), ``paired`` (both ran the same seeds: the bootstrap
        resamples seeds jointly, else each arm's on their own), ``diff`` and
        ``ratio`` (median(arm) - median(baseline), median(arm) /
        median(baseline); the ratio NaN where the baseline's median is not
        positive) with ``diff_ci`` and ``ratio_ci`` (95 % percentile
        bootstrap, :data:`RESAMPLES` resamples; ``ratio_ci`` None where a
        resampled baseline median is not positive), and where every arm of
        the task ran the same seeds ``W``, ``p_w`` (:func:`wilcoxon`),
        ``p_w_min`` (:func:`smallest_wilcoxon_p`) and ``rho`` (Spearman's
        correlation of the two arms' values over the seeds: how much the
        pairing holds), else those four None.
    """
    from scipy.stats import spearmanr

    all_paired = same_seeds(rows, task)
    table = []
    for arm in arms_of(rows, task):
        if arm == baseline:
            continue
        x = finals(rows, task, arm, metric)
        y = finals(rows, task, baseline, metric)
        paired = seeds_of(rows, task, arm) == seeds_of(rows, task, baseline)
        entry = {"a": arm, "b": baseline, "metric": metric, "paired": paired}
        if np.isnan(x).any() or np.isnan(y).any():  # an empty archive's median
            nan = float("nan")
            entry |= {"diff": nan, "ratio": nan, "diff_ci": None, "ratio_ci": None}
        else:
            entry["diff"] = float(median_difference(x, y))
            entry["ratio"] = float(median_ratio(x, y))
            entry["diff_ci"] = bootstrap(median_difference, (x, y), paired)
            ratio_ci = bootstrap(median_ratio, (x, y), paired)
            entry["ratio_ci"] = None if np.isnan(ratio_ci).any() else ratio_ci
        entry |= {"W": None, "p_w": None, "p_w_min": None, "rho": None}
        if all_paired and entry["diff_ci"] is not None:
            entry["W"], entry["p_w"] = wilcoxon(x, y)
            entry["p_w_min"] = smallest_wilcoxon_p(len(x))
            constant = len(set(x)) == 1 or len(set(y)) == 1
            entry["rho"] = None if constant else float(spearmanr(x, y)[0])
        table.append(entry)
    return table


def evaluations_to_reach(evals, values, target: float) -> float:
    """The evaluations after which a curve first reached ``target``.

    Args:
        evals: ``(G,)`` evaluations at the end of each generation.
        values: ``(G,)`` the metric then.
        target: the value to reach.

    Returns:
        ``evals`` at the first generation whose value is at least ``target``;
        +inf where none is (not reached within the run).
    """
    reached = np.flatnonzero(np.asarray(values) >= target)
    return float(np.asarray(evals)[reached[0]]) if len(reached) else float("inf")


def reach_table(rows, task: str, baseline: str, metric: str = "qd_score"):
    """Evaluations each arm's seeds took to reach the baseline's final median
    ``metric`` (the thesis's "reaches PGA-ME's final QD-score after half the
    evaluations", Figs. 5.1, 5.3).

    Args:
        rows: the tidy table.
        task: the task.
        baseline: the baseline arm's name.
        metric: a metrics.csv column.

    Returns:
        ``(target, table)``: the baseline's final median, and one dict per
        arm (the baseline first, as a reference: its median seed reaches its
        own median only at the end): ``arm``, ``seeds``, ``budget`` (the
        arm's median final evaluations), ``per_seed`` (evaluations, +inf
        where not reached), ``median`` (+inf where at least half the seeds did
        not reach it), ``ci`` (95 % percentile bootstrap of the median over
        seeds; +inf where an end reaches past the run) and ``not_reached``
        (how many seeds never did).
    """
    target = float(np.median(finals(rows, task, baseline, metric)))
    table = []
    arms = [baseline] + [a for a in arms_of(rows, task) if a != baseline]
    for arm in arms:
        runs = curves(rows, task, arm, metric)
        per_seed = np.array([evaluations_to_reach(e, v, target) for e, v in runs])
        table.append(
            {
                "arm": arm,
                "seeds": len(per_seed),
                "budget": float(np.median([e[-1] for e, _ in runs])),
                "per_seed": per_seed,
                "median": float(np.median(per_seed)),
                "ci": bootstrap(np.median, (per_seed,), paired=False),
                "not_reached": int(np.isinf(per_seed).sum()),
            }
        )
    return target, table


QUANTILES = (0.5, 0.75, 0.9)
"""The fitness thresholds of the spread table: these quantiles of the pooled
fitness of every final elite of every arm and seed of the task."""
SNAPSHOTS = (0.1, 0.5, 1.0)
"""The fractions of the budget at which the spread table reads the archives
(the snapshots every run folder holds: 10 %, 50 % and the end)."""
TOP = 0.1
"""The top share of the spread table: the share of an archive's summed
fitness (its QD-score) held by its best ceil(TOP * filled) cells."""


def top_share(fitness, top: float = TOP) -> float:
    """The share of an archive's summed fitness (its QD-score) held by its
    best ``ceil(top * filled)`` cells.

    Args:
        fitness: ``(filled,)`` the elites' fitness.
        top: the fraction of the filled cells counted.

    Returns:
        The share (above 1 where the other cells sum below 0); NaN for an
        empty archive or one whose sum is not positive.
    """
    f = np.sort(np.asarray(fitness, dtype=float))[::-1]
    total = f.sum()
    if not len(f) or total <= 0:
        return float("nan")
    return float(f[: math.ceil(top * len(f))].sum() / total)


def cells_above(fitness, thresholds) -> list[int]:
    """How many elites have a fitness strictly above each threshold.

    Args:
        fitness: ``(filled,)`` the elites' fitness.
        thresholds: ``(k,)`` fitness values.

    Returns:
        ``k`` counts.
    """
    f = np.asarray(fitness, dtype=float)
    return [int((f > t).sum()) for t in thresholds]


def spread_table(ablation, rows, task: str, runs_dir: Path):
    """Where the good solutions are (the thesis's "more evenly scattered",
    Figs. 5.2, 5.4, 5.6): per arm and snapshot, the cells above fitness
    thresholds and the share of the QD-score in the best tenth of the cells.

    Args:
        ablation: the ablation (its jobs' folders).
        rows: the tidy table (each seed's evaluations at each snapshot).
        task: the task.
        runs_dir: the runs' folder.

    Returns:
        ``(thresholds, table)``: the :data:`QUANTILES` of the pooled final
        elites' fitness (None where no run holds a final archive), and one
        dict per arm and fraction of :data:`SNAPSHOTS`: ``arm``,
        ``fraction``, ``evaluations`` (the median seed's at the snapshot),
        ``seeds`` (how many had that snapshot) and, as median [Q1, Q3] over
        them (None where none did), ``cells``, ``above`` (one per threshold)
        and ``top_share``.
    """
    found = {}  # (arm, fraction) -> [(evaluations, fitness) per seed with it]
    for arm in arms_of(rows, task):
        runs = curves(rows, task, arm, "evaluations")
        for seed, (evals, _) in zip(seeds_of(rows, task, arm), runs, strict=True):
            folder = ablation.job(arm, task, seed).folder(runs_dir)
            for fraction in SNAPSHOTS:
                i = at_fraction(evals, fraction)
                path = snapshot_file(folder, evals[i], final=i == len(evals) - 1)
                if path is not None:
                    found.setdefault((arm, fraction), []).append(
                        (evals[i], snapshot_fitness(path))
                    )
    finals_ = [f for (_, fr), runs in found.items() if fr == 1.0 for _, f in runs]
    if not finals_:
        return None, []
    thresholds = [float(t) for t in np.quantile(np.concatenate(finals_), QUANTILES)]

    def quartiles(values):
        q1, med, q3 = np.nanpercentile(values, [25, 50, 75])
        return float(med), float(q1), float(q3)

    table = []
    for arm in arms_of(rows, task):
        for fraction in SNAPSHOTS:
            runs = found.get((arm, fraction), [])
            entry = {"arm": arm, "fraction": fraction, "seeds": len(runs)}
            if runs:
                counts = np.array([cells_above(f, thresholds) for _, f in runs])
                entry["evaluations"] = float(np.median([e for e, _ in runs]))
                entry["cells"] = quartiles([len(f) for _, f in runs])
                entry["above"] = [quartiles(c) for c in counts.T]
                shares = [top_share(f) for _, f in runs]
                entry["top_share"] = (
                    quartiles(shares) if not np.isnan(shares).all() else None
                )
            else:
                entry |= {"evaluations": None, "cells": None, "above": None}
                entry["top_share"] = None
            table.append(entry)
    return thresholds, table


def compute_table(ablation, rows, task: str, runs_dir=None) -> list[dict]:
    """What each arm cost, median over seeds.

    Args:
        ablation: the ablation (its jobs' configs give the steps per generation).
        rows: the tidy table.
        task: the task.
        runs_dir: the runs' folder, for the CPU seconds of the run manifests
            (None: not read).

    Returns:
        One dict per arm: evaluations, env steps, wall seconds, CPU seconds
        (where recorded; ``cpu_runs``: how many of how many runs recorded it),
        generations, critic steps, PG gradient steps and the critic's reward
        offset (None without a critic).
    """
    table = []
    for arm in ablation.arms:
        jobs = [ablation.job(arm.name, task, seed) for seed in ablation.seeds]
        cpu = []
        for job in jobs if runs_dir is not None else ():
            manifest = job.folder(runs_dir) / "manifest.json"
            cpu.append(recorded_cpu_s(read_json_object(manifest, "the run's manifest")))
        config = jobs[0].config
        gens = series(rows, task, arm.name, "generation")[1]
        pg = series(rows, task, arm.name, "pg_candidates")[1].sum(axis=1)
        learns = config.spec.critic is not None
        entry = {"arm": arm.name}
        for key in ("evaluations", "env_steps", "wall_time_s"):
            entry[key] = float(np.median(finals(rows, task, arm.name, key)))
        entry["generations"] = float(np.median(gens[:, -1] + 1))
        entry["critic_steps"] = (
            float(np.median(gens[:, -1])) * config.rl.critic_steps if learns else 0.0
        )
        entry["pg_steps"] = float(np.median(pg)) * config.rl.pg_steps
        entry["reward_offset"] = config.critic_reward_offset() if learns else None
        known = [c for c in cpu if c is not None]
        entry["cpu_s"] = float(np.median(known)) if known else None
        entry["cpu_runs"] = (len(known), len(cpu))
        table.append(entry)
    return table


def config_differences(ablation, task: str) -> dict[str, dict]:
    """For each arm, the settings whose value differs from the baseline arm's
    (dotted paths, seed 0's config): what the comparison with the baseline
    varies. An empty dict is the baseline itself or an identical arm."""

    def flat(config):
        out = {}
        for key, value in config.to_dict().items():
            if isinstance(value, dict):
                out |= {f"{key}.{k}": v for k, v in value.items()}
            else:
                out[key] = value
        if config.spec.critic is not None:  # no critic: no reward transform
            out["critic reward offset"] = config.critic_reward_offset()
        return out

    seed = ablation.seeds[0]
    base = flat(ablation.job(ablation.baseline, task, seed).config)
    diffs = {}
    for arm in ablation.arms:
        mine = flat(ablation.job(arm.name, task, seed).config)
        diffs[arm.name] = {
            k: (base.get(k), v) for k, v in mine.items() if base.get(k) != v
        }
    return diffs


def offset_mismatch(ablation, task: str) -> str | None:
    """A warning when the arms that train a critic do not all use the same
    reward offset (then a comparison also varies the reward transform)."""
    offsets = {}
    for arm in ablation.arms:
        config = ablation.job(arm.name, task, ablation.seeds[0]).config
        if config.spec.critic is not None:
            offsets[arm.name] = config.critic_reward_offset()
    if len(set(offsets.values())) <= 1:
        return None
    shown = ", ".join(f"{a} {o:g}" for a, o in offsets.items())
    return (
        f"the arms that train a critic use different reward offsets ({shown}): "
        "a difference between them is also a difference of reward transform"
    )


AFTER_START = tuple(op for op in (*OPERATORS, *CONDITIONED_OPERATORS) if op != "random")
"""Every operator but the initial population's (``random``)."""


def operator_table(rows, task: str) -> list[dict]:
    """Per arm and operator with offspring: the evaluations it spent (summed
    over the run) and the share of them that filled an empty cell or replaced
    a worse elite, each the median over the seeds where it made any. It says
    what an evaluation of each operator was worth, which the final metrics
    alone do not."""
    table = []
    for arm in arms_of(rows, task):
        for op in operators_used(rows, task, AFTER_START):
            candidates, new, improved = (
                series(rows, task, arm, f"{op}_{kind}")[1].sum(axis=1)
                for kind in ("candidates", "new_cells", "improvements")
            )
            if not candidates.any():
                continue
            made = candidates > 0
            table.append(
                {
                    "arm": arm,
                    "operator": op,
                    "seeds": int(made.sum()),
                    "candidates": float(np.median(candidates[made])),
                    "new_rate": float(np.median(new[made] / candidates[made])),
                    "improved_rate": float(
                        np.median(improved[made] / candidates[made])
                    ),
                }
            )
    return table


def descriptor_error_table(rows, task: str) -> list[dict]:
    """Per arm and targeted operator that had a target: each seed's mean
    descriptor error ||target - achieved|| over the whole run and over its last
    tenth of generations, as median [Q1, Q3] over the seeds that had one."""
    table = []
    for arm in arms_of(rows, task):
        for op in TARGETED:
            values = descriptor_errors(rows, task, arm, op)
            if values is None:
                continue
            tail = values[:, int(0.9 * values.shape[1]) :]
            entry = {"arm": arm, "operator": op}
            for key, part in (("run", values), ("last_tenth", tail)):
                per_seed = [
                    np.mean(v[np.isfinite(v)]) for v in part if np.isfinite(v).any()
                ]
                quartiles = np.percentile(per_seed, [50, 25, 75]) if per_seed else None
                entry[key] = None if quartiles is None else tuple(map(float, quartiles))
                entry[f"{key}_seeds"] = len(per_seed)
            table.append(entry)
    return table


REEVALUATED = {
    "qd_score_recorded": ("recorded QD-score", "{:,.0f}"),
    "qd_score_expected": ("expected QD-score", "{:,.0f}"),
    "qd_score_corrected": ("corrected QD-score", "{:,.0f}"),
    "qd_score_offset_corrected": ("corrected QD-score, offset", "{:,.0f}"),
    "coverage_corrected": ("corrected coverage", "{:.3f}"),
    "median_fitness_std": ("fitness std per elite", "{:,.1f}"),
    "share_in_own_cell": ("rollouts in own cell", "{:.2f}"),
}
"""The columns of a re-evaluation table (:mod:`bdlab.reevaluation`)."""


def reevaluation_rows(ablation, runs_dir: Path, task: str) -> list[dict]:
    """One row per run of ``task`` with its re-evaluation summary, in the
    shape :func:`baseline_tests` reads; empty unless every run has one with
    the file's number of rollouts."""
    from bdlab.reevaluation import load_summary, needs_reevaluation

    rows = []
    for job in ablation.jobs():
        if job.task != task:
            continue
        if needs_reevaluation(job.folder(runs_dir), ablation.reevaluate):
            return []
        summary = load_summary(job.folder(runs_dir))
        cost = summary["cost"]
        rows.append(
            {"arm": job.arm.name, "task": task, "seed": job.seed, "evaluations": 0}
            | {key: float(summary[key]) for key in REEVALUATED}
            | {f"cost_{k}": float(cost[k]) for k in ("episodes", "env_steps", "wall_s")}
        )
    return rows


def headline(rows, tasks) -> dict:
    """Median final QD-score and coverage per task and arm, arms in the file's
    order (for reports/index.md)."""
    return {
        task: [
            {
                "arm": e["arm"],
                "qd_score": e["qd_score"][0],
                "coverage_frac": e["coverage_frac"][0],
            }
            for e in final_table(rows, task)
        ]
        for task in tasks
    }


def reference_table(ablation, rows, task: str) -> list[dict] | None:
    """The arms beside the numbers of the file's ``[reference]``, at its
    evaluations: per reference row, metric and arm, the arm's value per seed,
    their median, min and max, the median over the reference's value, and
    how many seeds lie above it. Where a row gives the sum and the mean
    fitness, the cells they imply (sum / mean) come beside the arm's cells.

    Args:
        ablation: the ablation (its ``reference``).
        rows: the tidy table.
        task: the task.

    Returns:
        One dict per (row, metric, arm): ``label``, ``metric``, ``reference``,
        ``implied`` (True for the cells sum / mean), ``arm``, ``values``
        (per seed, in seed order), ``seeds``, ``median``, ``low``, ``high``,
        ``ratio`` and ``above`` (seeds above the reference's value); an
        empty list where the runs stop before the reference's evaluations;
        None without a reference on this task.
    """
    reference = ablation.reference
    if reference is None or reference.task != task:
        return None
    table = []
    for row in reference.rows:
        printed = dict(row.values)
        given = dict(printed)
        if "qd_score" in given and "mean_fitness" in given and given["mean_fitness"]:
            given.setdefault("filled_cells", given["qd_score"] / given["mean_fitness"])
        for metric, value in given.items():
            for arm in row.arms:
                evals, per_seed = series(rows, task, arm, metric)
                if evals[-1] < reference.evaluations:
                    return []
                values = per_seed[:, at_fraction(evals, reference.evaluations / evals[-1])]
                table.append({
                    "label": row.label, "metric": metric, "reference": value,
                    "implied": metric not in printed, "arm": arm,
                    "values": values.tolist(),
                    "seeds": len(values), "median": float(np.median(values)),
                    "low": float(values.min()), "high": float(values.max()),
                    "ratio": float(np.median(values)) / value if value else math.nan,
                    "above": int((values > value).sum()),
                })  # fmt: skip
    return table
