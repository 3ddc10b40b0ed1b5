"""Tests between arms and the report's tables of numbers (bdlab.ablation.stats)."""

import numpy as np
import pytest

from bdlab.ablation import load_ablation
from bdlab.ablation.markdown import descriptor_error_markdown, operator_markdown
from bdlab.ablation.stats import (
    a12,
    baseline_tests,
    config_differences,
    descriptor_error_table,
    holm,
    mann_whitney,
    offset_mismatch,
    operator_table,
    pairwise_tests,
    smallest_p,
)


def test_holm_and_a12_by_hand():
    np.testing.assert_allclose(holm([0.01, 0.04, 0.03]), [0.03, 0.06, 0.06])
    assert a12([3, 4, 5], [1, 2, 3]) == pytest.approx((8 + 0.5) / 9)
    assert a12([1, 1], [1, 1]) == 0.5


def test_pairwise_tests_find_a_clear_difference():
    rows = [
        {"arm": arm, "task": "t", "seed": s, "evaluations": 10.0, "qd_score": v}
        for arm, base in (("low", 0.0), ("high", 100.0))
        for s, v in enumerate(base + np.arange(6.0))
    ]
    (test,) = pairwise_tests(rows, "t")
    assert (test["a"], test["b"], test["n_a"]) == ("low", "high", 6)
    assert test["a12"] == 0.0 and test["p"] < 0.01


def test_smallest_attainable_p_is_that_of_a_complete_separation():
    assert smallest_p(5, 5) == pytest.approx(2 / 252)
    assert smallest_p(3, 3) == pytest.approx(0.1)
    # 6 arms, 5 seeds, all pairs with Holm: 15 tests cannot reach 0.05 ...
    assert 15 * smallest_p(5, 5) > 0.05
    # ... but 5 tests against a baseline with 10 seeds can
    assert 5 * smallest_p(10, 10) < 0.05


def test_baseline_tests_use_holm_over_k_minus_1_and_name_the_arm(rows_of):
    rows = rows_of({"base": range(10), "win": range(100, 110), "same": range(10)})
    tests = baseline_tests(rows, "t", "base")
    assert [t["a"] for t in tests] == ["win", "same"]  # the file's order
    win, same = tests
    assert win["b"] == "base" and win["a12"] == 1.0 and same["a12"] == 0.5
    assert win["p_holm"] == pytest.approx(2 * win["p"])  # k - 1 = 2 tests
    assert win["p_holm"] < 0.05 and same["p_holm"] == 1.0
    assert win["p_holm_min"] == pytest.approx(2 * smallest_p(10, 10))


def test_identical_constant_arms_give_no_evidence(rows_of):
    rows = rows_of({"base": [100.0] * 5, "same": [100.0] * 5})
    (test,) = baseline_tests(rows, "t", "base")
    assert test["p"] == 1.0 and test["a12"] == 0.5


def test_the_operator_table_gives_what_each_operators_evaluations_bought():
    rows = [
        {"arm": arm, "task": "t", "seed": s, "evaluations": 10 * g,
         "ga_candidates": 10, "ga_new_cells": 2 + s, "ga_improvements": 1,
         "pg_candidates": 5 if arm == "a" else 5 * (s == 0), "pg_new_cells": 1,
         "pg_improvements": 0, "greedy_candidates": 0, "greedy_new_cells": 0,
         "greedy_improvements": 0, "dc_candidates": 4 if arm == "b" else 0,
         "dc_new_cells": 0, "dc_improvements": 0}
        for arm in ("a", "b") for s in range(3) for g in range(2)
    ]  # fmt: skip
    table = {(e["arm"], e["operator"]): e for e in operator_table(rows, "t")}
    assert sorted(table) == [
        ("a", "ga"), ("a", "pg"), ("b", "dc"), ("b", "ga"), ("b", "pg")
    ]  # fmt: skip
    ga = table[("a", "ga")]  # seeds: 4, 6, 8 new cells of 20 evaluations
    assert ga["candidates"] == 20 and ga["new_rate"] == 0.3
    assert ga["improved_rate"] == 0.1 and ga["seeds"] == 3
    assert table[("a", "pg")]["new_rate"] == 0.2
    # b made PG offspring in seed 0 only: both numbers are that seed's
    assert table[("b", "pg")] == {"arm": "b", "operator": "pg", "seeds": 1,
                                  "candidates": 10, "new_rate": 0.2,
                                  "improved_rate": 0.0}  # fmt: skip
    assert table[("b", "dc")]["candidates"] == 8 and table[("b", "dc")]["new_rate"] == 0
    text = "\n".join(operator_markdown(rows, "t"))
    assert "| a | ga | 3 | 20 | 0.300 | 0.100 |" in text


def test_differences_from_the_baseline_and_an_offset_mismatch_are_reported(
    ablation_file,
):
    text = ablation_file.text.replace('tasks = ["point-omni"]', 'tasks = ["ant-omni"]')
    text = text.replace('algo = "me"', 'algo = "pga-me"')
    same = load_ablation(ablation_file(text))
    assert offset_mismatch(same, "ant-omni") is None  # both +3.0
    diffs = config_differences(same, "ant-omni")
    assert diffs["me"] == {}
    assert diffs["bd"] == {"algo": ("pga-me", "bd-pga"), "greedy_actors": (1, 2)}
    mixed = load_ablation(ablation_file(text.replace(
        'algo = "pga-me"', 'algo = "pga-me"\nreward_offset = 0.0')))  # fmt: skip
    warning = offset_mismatch(mixed, "ant-omni")
    assert "me 0" in warning and "bd 3" in warning
    assert config_differences(mixed, "ant-omni")["bd"]["critic reward offset"] == (
        0.0,
        3.0,
    )


def test_holm_treats_a_missing_test_as_no_evidence_and_ties_are_exact():
    adjusted = holm([0.01, float("nan")])
    assert adjusted[1] == 1.0 and adjusted[0] == pytest.approx(0.02)
    # tied values: an exact permutation test never beats the complete separation
    u, p = mann_whitney([1.0] * 5, [2.0] * 5)
    assert p == pytest.approx(smallest_p(5, 5)) and u == 0.0
    _, p = mann_whitney([1, 1, 2, 2, 3], [3, 4, 4, 5, 5])
    assert p >= smallest_p(5, 5)


def test_descriptor_error_table_averages_each_seed_then_takes_the_median(error_rows):
    table = descriptor_error_table(error_rows, "t")
    assert [(e["arm"], e["operator"]) for e in table] == [("aim", "pg"), ("aim", "ai")]
    pg, ai = table
    # seed s: mean of 0.1 s + g / 100 over g = 1..9 is 0.1 s + 0.05; tail g = 9
    assert pg["run_seeds"] == 2
    np.testing.assert_allclose(pg["run"], [0.1, 0.075, 0.125])
    np.testing.assert_allclose(pg["last_tenth"], [0.14, 0.115, 0.165])
    assert ai["run"] == (0.5, 0.5, 0.5) and ai["last_tenth_seeds"] == 2
    text = "\n".join(descriptor_error_markdown(error_rows, "t"))
    assert (
        "| aim | PG offspring (target: their goal, the parent's descriptor or, in bd-pga-explore, an empty cell's) | 2 | 0.100 [0.075, 0.125]"
        in text
    )
    assert "plain" not in text
