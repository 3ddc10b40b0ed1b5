"""The fixtures of the ablation package's tests: one small ablation file, and
tidy tables made by hand."""

import textwrap

import pytest

TINY = """\
name = "tiny"
description = "two arms"
tasks = ["point-omni"]
seeds = [0, 1]
budget = "smoke"
baseline = "me"

[arms.me]
algo = "me"

[arms.bd]
algo = "bd-pga"
greedy_actors = 2
"""


@pytest.fixture
def ablation_file(tmp_path):
    """``ablation_file(text=TINY, name="ablation.toml")`` writes an ablation
    file into the test's folder and returns its path; ``ablation_file.text``
    is the small file itself (two arms, point-omni, seeds 0 and 1, smoke), to
    edit with ``str.replace``."""

    def write(text: str = TINY, name: str = "ablation.toml"):
        path = tmp_path / name
        path.write_text(textwrap.dedent(text))
        return path

    write.text = TINY
    return write


@pytest.fixture
def rows_of():
    """``rows_of({arm: values}, metric="qd_score")``: a tidy table of one
    generation per seed of task 't', ``metric``, coverage and median fitness
    all at each seed's value."""

    def rows(values_by_arm, metric="qd_score"):
        return [
            {
                "arm": arm,
                "task": "t",
                "seed": s,
                "generation": 0.0,
                "evaluations": 10.0,
                metric: float(v),
                "coverage_frac": float(v),
                "median_fitness": float(v),
            }
            for arm, values in values_by_arm.items()
            for s, v in enumerate(values)
        ]

    return rows


@pytest.fixture
def error_rows():
    """Two arms, two seeds, ten generations: 'aim' has PG errors 0.1 * seed +
    generation / 100 (generation 0 has none, as the random population) and an
    injected-actor error only in its last generation; 'plain' has none."""
    nan = float("nan")
    rows = []
    for arm in ("plain", "aim"):
        for seed in (0, 1):
            for g in range(10):
                pg = nan if arm == "plain" or g == 0 else 0.1 * seed + g / 100
                ai = 0.5 if arm == "aim" and g == 9 else nan
                rows.append(
                    {
                        "arm": arm,
                        "task": "t",
                        "seed": seed,
                        "generation": float(g),
                        "evaluations": 10.0 * g,
                        "ga_candidates": 5.0,
                        "ai_candidates": 1.0 if arm == "aim" else 0.0,
                        "ga_new_cells": 1.0,
                        "ga_improvements": 2.0,
                        "ai_new_cells": 0.0,
                        "ai_improvements": 1.0,
                        "pg_descriptor_error": pg,
                        "greedy_descriptor_error": nan,
                        "ai_descriptor_error": ai,
                        "dc_descriptor_error": nan,
                    }
                )
    return rows
