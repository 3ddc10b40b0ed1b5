"""stats.md's sections (bdlab.ablation.markdown)."""

import numpy as np

from bdlab.ablation.figures import plot_descriptor_errors
from bdlab.ablation.markdown import descriptor_error_markdown
from bdlab.ablation.stats import descriptor_error_table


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
