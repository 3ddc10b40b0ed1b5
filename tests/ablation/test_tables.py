"""The one markdown-table helper (bdlab.ablation.tables)."""

import pytest

from bdlab.ablation.tables import fmt_p, markdown_table


def test_a_table_aligns_names_left_and_numbers_right():
    lines = markdown_table(["arm", "operator", "seeds"], [["a", "ga", 3]], left=2)
    assert lines == [
        "| arm | operator | seeds |",
        "| --- | --- | ---: |",
        "| a | ga | 3 |",
    ]


def test_a_row_of_the_wrong_width_is_refused():
    with pytest.raises(ValueError, match="a row of 1 cells in a table of 2 columns"):
        markdown_table(["arm", "seeds"], [["a"]])


def test_p_values_below_1e_4_go_to_scientific_notation():
    assert (fmt_p(0.05), fmt_p(1e-5)) == ("0.0500", "1.0e-05")
