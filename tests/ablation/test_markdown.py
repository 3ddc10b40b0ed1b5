"""stats.md's sections (bdlab.ablation.markdown)."""

from types import SimpleNamespace

import numpy as np
import pytest

from bdlab.ablation.figures import plot_descriptor_errors
from bdlab.ablation.file import Reference, ReferenceRow
from bdlab.ablation.markdown import descriptor_error_markdown, reference_markdown
from bdlab.ablation.stats import descriptor_error_table, reference_table


def test_no_descriptor_error_section_without_targets_or_for_old_runs(error_rows):
    rows = [r for r in error_rows if r["arm"] == "plain"]
    assert descriptor_error_markdown(rows, "t") == []
    old = [{k: v for k, v in r.items() if "descriptor_error" not in k}
           for r in error_rows]  # fmt: skip
    assert descriptor_error_table(old, "t") == []
    assert "predate" in "\n".join(descriptor_error_markdown(old, "t"))
    fig = plot_descriptor_errors(old, "t")  # says so instead of failing
    assert "predate" in fig.axes[0].texts[0].get_text()
    fig = plot_descriptor_errors(rows, "t")
    assert "no arm" in fig.axes[0].texts[0].get_text()


def test_the_halfway_table_separates_arms_whose_final_values_tie():
    # Both arms end at 100 on every seed; "fast" gets there by half the
    # budget, "slow" only at the end: the final test sees nothing, the halfway
    # one (the generation at 5 of 10 evaluations) a complete separation.
    from bdlab.ablation.markdown import halfway_markdown
    from bdlab.ablation.stats import pairwise_tests
    from bdlab.ablation.tidy import finals

    rows = [
        {"arm": arm, "task": "t", "seed": s, "evaluations": e, "qd_score": v}
        for arm, pace in (("slow", 10.0), ("fast", 20.0))
        for s in range(6)
        for e in (2.0, 5.0, 8.0, 10.0)
        for v in [min(100.0, pace * e + s)]
    ]
    (final,) = pairwise_tests(rows, "t")
    (half,) = pairwise_tests(rows, "t", fraction=0.5)
    assert final["p"] == 1.0 and final["a12"] == 0.5
    assert half["a12"] == 0.0 and half["p"] < 0.01
    np.testing.assert_array_equal(finals(rows, "t", "slow", "qd_score", 0.5),
                                  50.0 + np.arange(6))  # fmt: skip
    table = "\n".join(halfway_markdown(rows, "t"))
    assert "after 5 evaluations" in table
    assert "| slow | fast | 52 | 100 | 0.0 |" in table


def test_the_final_table_and_the_tests_add_the_offset_qd_score_where_it_differs(
    rows_of, ablation_file
):
    from bdlab.ablation import load_ablation
    from bdlab.ablation.markdown import baseline_markdown, final_markdown

    rows = rows_of({"me": [1.0, 2.0], "bd": [3.0, 4.0]})
    for r in rows:
        r |= {"filled_cells": 1.0, "max_fitness": 1.0, "qd_score_offset": r["qd_score"]}
    assert "offset QD-score" not in "\n".join(final_markdown(rows, "t"))
    for r in rows:
        r["qd_score_offset"] += 10
    text = "\n".join(final_markdown(rows, "t"))
    assert "| arm | seeds | QD-score | offset QD-score | coverage |" in text
    assert "| bd | 2 | 4 [3, 4] | 14 [13, 14] |" in text
    ablation = load_ablation(ablation_file())  # baseline me, arm bd
    text = "\n".join(baseline_markdown(rows, "t", ablation))
    assert "| offset QD-score | bd | 2 vs 2 |" in text
    assert "the four metrics are four families" in text


def test_the_size_of_a_difference_and_the_paired_test_in_words(rows_of):
    from bdlab.ablation.markdown import effect_markdown

    rows = rows_of({"base": [100.0, 90.0, 111.0, 99.0, 87.0],
                    "arm": [120.0, 95.0, 143.0, 101.0, 130.0]})  # fmt: skip
    text = "\n".join(effect_markdown(rows, "t", "base"))
    assert "10,000 resamples of the seeds" in text and "default_rng(0)" in text
    assert "seeds drawn jointly" in text and "cannot take below 0.0625" in text
    # all five differences positive: W = 0 and the floor of five seeds; rho from
    # the ranks 3 1 5 2 4 and 4 2 5 3 1: 1 - 6 * 12 / (5 * 24) = 0.4
    assert "| QD-score | arm | +21 [" in text and "| 0.0 | 0.0625 | +0.40 |" in text
    fewer = [r for r in rows if not (r["arm"] == "arm" and r["seed"] == 4)]
    text = "\n".join(effect_markdown(fewer, "t", "base"))
    assert "No paired test" in text and "| - | - | - |" in text


def test_the_reach_section_names_the_target_and_seeds_that_never_reach_it():
    from bdlab.ablation.markdown import reach_markdown

    rows = [
        {"arm": arm, "task": "t", "seed": s, "generation": float(g),
         "evaluations": 10.0 * (g + 1), "qd_score": pace * g}
        for arm, paces in (("base", [1, 2, 3]), ("fast", [4, 4, 4]), ("slow", [0, 0, 1]))
        for s, pace in enumerate(paces)
        for g in range(10)
    ]  # fmt: skip
    text = "\n".join(reach_markdown(rows, "t", "base"))
    assert "first reached 18, `base`'s final median" in text
    assert "| fast | 3 | 60 [60, 60] | 0.60 | 0 |" in text
    assert "| slow | 3 | not reached | - | 3 |" in text
    assert "| base | 3 | 100 [70, not reached] | 1.00 | 1 |" in text


def _reference_rows():
    """Arms 'me' and 'bd' on task 't', seeds 0-2, generations at 20 and 40
    evaluations: qd_score 100 * (seed + 1) at 20 and 1 000 * (seed + 1) at 40
    for 'me' (twice that for 'bd'); 10 * (seed + 1) cells, mean = sum / cells."""
    rows = []
    for arm, scale in (("me", 1.0), ("bd", 2.0)):
        for seed in range(3):
            for evals, qd in ((20.0, 100.0), (40.0, 1000.0)):
                cells = 10.0 * (seed + 1)
                score = scale * qd * (seed + 1)
                rows.append({"arm": arm, "task": "t", "seed": seed, "evaluations": evals,
                             "generation": evals / 20, "qd_score": score,
                             "filled_cells": cells, "mean_fitness": score / cells})  # fmt: skip
    return rows


def _with_reference(evaluations=40, arms=("me", "bd"), task="t"):
    row = ReferenceRow("The <paper>'s | algo", arms,
                       (("qd_score", 2500.0), ("mean_fitness", 50.0)))  # fmt: skip
    return SimpleNamespace(reference=Reference("Fig. *2*", task, evaluations, (row,)))


def test_the_reference_table_places_the_printed_number_among_the_seeds():
    table = reference_table(_with_reference(), _reference_rows(), "t")
    by = {(e["metric"], e["arm"]): e for e in table}
    me = by[("qd_score", "me")]
    assert me["values"] == [1000.0, 2000.0, 3000.0] and me["median"] == 2000.0
    assert (me["low"], me["high"], me["above"]) == (1000.0, 3000.0, 1)
    assert me["ratio"] == pytest.approx(2000 / 2500)
    assert by[("qd_score", "bd")]["above"] == 2  # 2 000, 4 000, 6 000 against 2 500
    cells = by[("filled_cells", "me")]  # implied: 2 500 / 50 = 50 cells
    assert cells["implied"] and cells["reference"] == 50.0
    assert cells["values"] == [10.0, 20.0, 30.0] and cells["above"] == 0
    assert not by[("mean_fitness", "me")]["implied"]
    # at 20 evaluations: the first generation that spent them
    early = reference_table(_with_reference(evaluations=20), _reference_rows(), "t")
    assert early[0]["values"] == [100.0, 200.0, 300.0]
    assert reference_table(_with_reference(evaluations=41), _reference_rows(), "t") == []
    assert reference_table(_with_reference(task="u"), _reference_rows(), "t") is None
    assert reference_table(SimpleNamespace(reference=None), [], "t") is None


def test_the_reference_section_escapes_its_text_and_says_what_it_cannot_test():
    lines = reference_markdown(_with_reference(), _reference_rows(), "t")
    text = "\n".join(lines)
    assert lines[0] == "### Next to Fig. \\*2\\*"
    assert "The &lt;paper&gt;'s \\| algo" in text and "<paper>" not in text
    assert (
        "| QD-score | me | 2,500 | 1,000; 2,000; 3,000 | 2,000 [1,000, 3,000] | 0.80 "
        "| 1 of 3 |" in text
    )
    assert "| cells (sum / mean) | bd | 50 | 10; 20; 30 |" in text
    assert "| --- | --- | --- | ---: |" in text  # names left, numbers right
    assert "test nothing" in text
    late = reference_markdown(_with_reference(evaluations=100), _reference_rows(), "t")
    late = "\n".join(late)
    assert "Not compared: these runs end before the reference's 100 evaluations." in late
    assert reference_markdown(_with_reference(task="u"), _reference_rows(), "t") == []


def test_the_report_times_every_arm_to_each_reach_target(rows_of, ablation_file):
    from bdlab.ablation import load_ablation
    from bdlab.ablation.markdown import reach_sections

    rows = rows_of({"me": [1.0, 2.0], "bd": [3.0, 4.0]})
    heading = "### Evaluations to reach `{}`'s final QD-score"
    plain = "\n".join(reach_sections(load_ablation(ablation_file()), rows, "t"))
    assert plain.count("### Evaluations to reach") == 1 and heading.format("me") in plain
    both = ablation_file(ablation_file.text.replace(
        "description", 'reach = ["bd", "me"]\ndescription'))  # fmt: skip
    text = "\n".join(reach_sections(load_ablation(both), rows, "t"))
    first, second = text.index(heading.format("bd")), text.index(heading.format("me"))
    assert first < second and text.count("### Evaluations to reach") == 2
    assert "first reached 4, `bd`'s final median" in text  # bd's seeds: 3 and 4
