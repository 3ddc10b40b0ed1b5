"""The tidy table of an ablation's runs (bdlab.ablation.tidy)."""

import dataclasses

import pytest

from bdlab.ablation import load_ablation
from bdlab.ablation.tidy import collect, median_seed


def test_the_median_seed_is_the_middle_final_qd_score(rows_of):
    rows = rows_of({"a": [5.0, 1.0, 9.0, 3.0, 7.0]})
    assert median_seed(rows, "t", "a") == 0  # 5 is the median
    rows = rows_of({"a": [4.0, 1.0, 9.0, 3.0]})  # even: the lower middle, 3
    assert median_seed(rows, "t", "a") == 3


def test_a_report_refuses_an_unfinished_run(tmp_path, ablation_file):
    from bdlab.runner import Runner

    ablation = load_ablation(ablation_file(ablation_file.text))
    job = ablation.jobs()[0]
    driver = Runner(
        dataclasses.replace(job.config, workers=1), job.folder(tmp_path / "runs")
    )
    driver.step()
    driver.close()
    with pytest.raises(ValueError, match="'running', not finished"):
        collect(ablation, tmp_path / "runs")
