"""The fixtures of the ablation package's tests: tidy tables made by hand (the
small ablation file, ``ablation_file``, is tests/conftest.py's)."""

import pytest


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
