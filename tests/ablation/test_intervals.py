"""Intervals, the paired test and the thesis's measures (bdlab.ablation.stats):
the bootstrap and the Wilcoxon test against scipy and by hand."""

import itertools

import numpy as np
import pytest
from scipy import stats as sps

from bdlab.ablation import load_ablation
from bdlab.ablation.markdown import spread_markdown
from bdlab.ablation.stats import (
    BOOTSTRAP_SEED,
    RESAMPLES,
    bootstrap,
    cells_above,
    effect_table,
    evaluations_to_reach,
    median_difference,
    median_ratio,
    percentile_interval,
    reach_table,
    smallest_wilcoxon_p,
    spread_table,
    top_share,
    wilcoxon,
)

ARM = np.array([120.0, 95.0, 143.0, 101.0, 130.0])
BASE = np.array([100.0, 90.0, 111.0, 99.0, 87.0])


def _scipy(samples, statistic, paired):
    result = sps.bootstrap(
        samples, statistic, paired=paired, vectorized=True, method="percentile",
        n_resamples=RESAMPLES, rng=np.random.default_rng(BOOTSTRAP_SEED),
    )  # fmt: skip
    ci = result.confidence_interval
    return ci.low, ci.high


@pytest.mark.parametrize("statistic", [median_difference, median_ratio])
def test_the_paired_bootstrap_is_scipys(statistic):
    ours = bootstrap(statistic, (ARM, BASE), paired=True)
    np.testing.assert_allclose(ours, _scipy((ARM, BASE), statistic, True), rtol=1e-12)


def test_the_unpaired_bootstrap_is_scipys_on_samples_of_two_sizes():
    base = np.append(BASE, 95.0)
    ours = bootstrap(median_difference, (ARM, base), paired=False)
    np.testing.assert_allclose(
        ours, _scipy((ARM, base), median_difference, False), rtol=1e-12
    )
    ours = bootstrap(np.median, (ARM,), paired=False)
    np.testing.assert_allclose(ours, _scipy((ARM,), np.median, False), rtol=1e-12)


def test_a_paired_bootstrap_resamples_seeds_jointly_by_hand():
    # two seeds: each resample is one of (0, 0), (0, 1), (1, 0), (1, 1); paired,
    # the difference of medians is then -1 (seed 0 twice), 0 or +1 (seed 1
    # twice); unpaired it also mixes seed 0 of one arm with seed 1 of the other
    x, y = np.array([0.0, 10.0]), np.array([1.0, 9.0])
    low, high = bootstrap(median_difference, (x, y), paired=True)
    assert (low, high) == (-1.0, 1.0)
    low, high = bootstrap(median_difference, (x, y), paired=False)
    assert (low, high) == (-9.0, 9.0)


def test_the_percentile_interval_is_numpys_and_keeps_a_target_not_reached():
    values = np.random.default_rng(1).normal(size=1001)
    np.testing.assert_allclose(
        percentile_interval(values), np.quantile(values, [0.025, 0.975]), rtol=1e-12
    )
    reached = np.array([1.0] * 90 + [np.inf] * 10)
    assert percentile_interval(reached) == (1.0, np.inf)
    assert percentile_interval([1.0] * 98 + [np.inf] * 2) == (1.0, 1.0)
    assert np.isnan(percentile_interval([1.0, np.nan])).all()


def test_a_ratio_to_a_baseline_median_not_above_zero_is_undefined():
    assert np.isnan(median_ratio([1.0, 2.0], [-1.0, 0.0]))
    assert median_ratio([4.0, 2.0], [1.0, 2.0]) == 2.0


def test_the_exact_wilcoxon_p_for_five_seeds_by_hand():
    # differences 1, 2, -3, 4, 5: W- = 3. Under the null each of the 2^5 sign
    # patterns is equally likely; the negative ranks sum to at most 3 in 5 of
    # them ({}, {1}, {2}, {3}, {1, 2}): p = 2 * 5 / 32
    w, p = wilcoxon([1.0, 2.0, -3.0, 4.0, 5.0], [0.0] * 5)
    assert (w, p) == (3.0, pytest.approx(10 / 32))
    # one sign on every seed: the smallest p five seeds can give
    _, p = wilcoxon(ARM + 50, ARM)
    assert p == pytest.approx(smallest_wilcoxon_p(5)) == pytest.approx(0.0625)
    assert smallest_wilcoxon_p(10) == pytest.approx(2 / 1024)


def test_wilcoxon_is_scipys_and_exact_with_ties_and_zeros():
    w, p = wilcoxon(ARM, BASE)
    expected = sps.wilcoxon(ARM, BASE, method="exact")
    assert (w, p) == (expected.statistic, pytest.approx(expected.pvalue))
    # a zero difference is dropped, tied |differences| share their mean rank,
    # and the p counts all sign flips of the rest: computed here by brute force
    d = np.array([3.0, 3.0, -1.0, 0.0, 5.0, 2.0])
    nonzero = d[d != 0]
    ranks = sps.rankdata(np.abs(nonzero))
    observed = ranks[nonzero < 0].sum()
    flips = [
        ranks[np.array(signs) < 0].sum()
        for signs in itertools.product([1, -1], repeat=len(nonzero))
    ]
    centre = ranks.sum() / 2
    extreme = np.mean([abs(f - centre) >= abs(observed - centre) for f in flips])
    w, p = wilcoxon(d, np.zeros_like(d))
    assert w == observed and p == pytest.approx(extreme)
    assert wilcoxon(ARM, ARM) == (0.0, 1.0)


def test_evaluations_to_reach_a_target_on_a_hand_made_curve():
    evals = np.array([100.0, 200.0, 300.0, 400.0])
    values = np.array([1.0, 5.0, 5.0, 9.0])
    assert evaluations_to_reach(evals, values, 5.0) == 200.0  # at or above
    assert evaluations_to_reach(evals, values, 6.0) == 400.0
    assert evaluations_to_reach(evals, values, 10.0) == np.inf


def _curve_rows(paces):
    """Rows of task 't': arm -> per seed, QD-score pace * generation over
    generations 0-9 of 10 evaluations each (budget 100)."""
    return [
        {"arm": arm, "task": "t", "seed": s, "generation": float(g),
         "evaluations": 10.0 * (g + 1), "qd_score": pace * g}
        for arm, per_seed in paces.items()
        for s, pace in enumerate(per_seed)
        for g in range(10)
    ]  # fmt: skip


def test_the_reach_table_counts_seeds_that_never_reach_the_baselines_median():
    # base ends at 9, 18, 27: median 18. fast (pace 4) reaches 18 at g = 5
    # (60 evaluations); seed 1 of half (pace 1) never does
    rows = _curve_rows({"base": [1, 2, 3], "fast": [4, 4, 4], "half": [2, 1, 3]})
    target, table = reach_table(rows, "t", "base")
    assert target == 18.0
    base, fast, half = table
    assert base["arm"] == "base" and list(base["per_seed"]) == [np.inf, 100, 70]
    assert fast["median"] == 60.0 and fast["ci"] == (60.0, 60.0)
    assert fast["not_reached"] == 0 and fast["budget"] == 100.0
    assert list(half["per_seed"]) == [100.0, np.inf, 70.0]
    assert half["not_reached"] == 1 and half["median"] == 100.0
    assert half["ci"][1] == np.inf  # some resamples draw seed 1 twice or more


def test_cells_above_thresholds_and_the_top_share_of_a_hand_made_archive():
    fitness = np.array([10.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 45.0])
    assert cells_above(fitness, [5.0, 9.0, 100.0]) == [6, 2, 0]  # strictly above
    # 11 cells: the top ceil(1.1) = 2 cells (45 and 10) of a sum of 100
    assert top_share(fitness) == pytest.approx(0.55)
    assert top_share(fitness[:1]) == 1.0
    assert np.isnan(top_share([])) and np.isnan(top_share([-1.0, 0.5]))


def test_the_spread_table_reads_each_runs_snapshots(tmp_path, ablation_file):
    ablation = load_ablation(ablation_file())  # arms me, bd; seeds 0, 1
    rows = []
    for arm in ("me", "bd"):
        for seed in (0, 1):
            folder = ablation.job(arm, "point-omni", seed).folder(tmp_path)
            folder.mkdir(parents=True)
            for g, evals in enumerate((10, 50, 100)):
                rows.append({"arm": arm, "task": "point-omni", "seed": seed,
                             "generation": g, "evaluations": float(evals)})  # fmt: skip
                fitness = np.arange(1.0, 1 + evals // 10) * (2 if arm == "bd" else 1)
                name = "archive_final" if evals == 100 else f"archive_{evals}"
                if arm == "me" and seed == 1 and evals == 10:
                    continue  # an old folder without this snapshot
                filled = np.ones(len(fitness) + 3, bool)
                filled[-3:] = False
                np.savez(folder / f"{name}.npz", filled=filled,
                         fitness=np.append(fitness, [0.0, 0.0, 0.0]))  # fmt: skip
    thresholds, table = spread_table(ablation, rows, "point-omni", tmp_path)
    pooled = np.concatenate([np.arange(1.0, 11)] * 2 + [2 * np.arange(1.0, 11)] * 2)
    np.testing.assert_allclose(thresholds, np.quantile(pooled, [0.5, 0.75, 0.9]))
    by = {(e["arm"], e["fraction"]): e for e in table}
    assert by[("me", 0.1)]["seeds"] == 1 and by[("me", 0.1)]["cells"][0] == 1
    end = by[("bd", 1.0)]
    assert end["seeds"] == 2 and end["evaluations"] == 100 and end["cells"][0] == 10
    assert end["above"][0][0] == sum(2 * np.arange(1, 11) > thresholds[0])
    assert end["top_share"][0] == pytest.approx(20 / 110)
    assert by[("me", 0.5)]["top_share"][0] == pytest.approx(5 / 15)

    text = "\n".join(spread_markdown(ablation, rows, "point-omni", tmp_path))
    assert f"| bd | end | 100 | 2 | 10 [10, 10] | {end['above'][0][0]:.0f} [" in text
    assert "| me | 1/10 | 10 | 1 | 1 [1, 1] |" in text
    assert "Snapshots missing in some runs" in text and "me at 0.1" in text


def test_the_effect_table_pairs_by_seed_and_tests_only_where_seeds_agree(rows_of):
    rows = rows_of({"base": BASE, "arm": ARM})
    (entry,) = effect_table(rows, "t", "base")
    assert entry["paired"] and entry["diff"] == 120.0 - 99.0
    assert entry["diff_ci"] == bootstrap(median_difference, (ARM, BASE), True)
    assert entry["ratio"] == pytest.approx(120 / 99)
    assert (entry["W"], entry["p_w"]) == wilcoxon(ARM, BASE)
    assert entry["p_w_min"] == 0.0625
    assert entry["rho"] == pytest.approx(sps.spearmanr(ARM, BASE)[0])
    fewer = [r for r in rows if not (r["arm"] == "arm" and r["seed"] == 4)]
    (entry,) = effect_table(fewer, "t", "base")
    assert not entry["paired"] and entry["p_w"] is None and entry["rho"] is None
    expected = bootstrap(median_difference, (ARM[:4], BASE), False)
    assert entry["diff_ci"] == expected
