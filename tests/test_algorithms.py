import csv
import json

import numpy as np
import pytest

from bdlab.algorithms import Driver, run
from bdlab.archive import Archive
from bdlab.config import make_config
from bdlab.io import read_metrics
from bdlab.metrics import OPERATORS


def test_map_elites_on_point_omni_raises_qd_score_and_coverage():
    config = make_config(
        "smoke",
        task="point-omni",
        evaluations=3000,
        batch_size=100,
        initial_population=200,
        n_cells=256,
        cvt_samples=20_000,
        progress=False,
    )
    driver = run(config)
    first, last = driver.rows[0], driver.rows[-1]
    assert last["evaluations"] == 3000
    assert last["coverage_frac"] > first["coverage_frac"] + 0.1
    assert last["qd_score"] > 1.3 * first["qd_score"]
    # the budget unit is an evaluation, and every one is accounted to an operator
    total = sum(last[f"{op}_candidates"] for op in OPERATORS)
    assert total == config.batch_size
    ga = sum(r["ga_new_cells"] + r["ga_improvements"] for r in driver.rows)
    assert ga > 0


def test_same_seed_same_run_other_seed_other_run():
    config = make_config("smoke", task="point-omni", evaluations=300, progress=False)

    def signature(cfg):
        d = run(cfg)
        drop = {"wall_time_s", "time_evaluation_s", "time_variation_s"}
        return [
            {k: v for k, v in r.items() if k not in drop} for r in d.rows
        ], d.archive

    rows_a, arch_a = signature(config)
    rows_b, arch_b = signature(config)
    assert rows_a == rows_b
    np.testing.assert_array_equal(arch_a.genomes, arch_b.genomes)
    rows_c, _ = signature(
        make_config("smoke", task="point-omni", evaluations=300, seed=1, progress=False)
    )
    assert rows_c != rows_a


@pytest.mark.slow
def test_smoke_map_elites_on_walker_writes_a_well_formed_run_folder(tmp_path):
    out = tmp_path / "walker"
    config = make_config("smoke", task="walker", workers=2, progress=False)
    driver = run(config, out)
    with open(out / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(driver.rows) >= 3
    header = list(rows[0])
    for column in (
        "generation",
        "evaluations",
        "env_steps",
        "wall_time_s",
        "coverage_frac",
        "filled_cells",
        "qd_score",
        "qd_score_offset",
        "max_fitness",
        "mean_fitness",
        "median_fitness",
        "ga_candidates",
        "ga_new_cells",
        "ga_improvements",
        "pg_candidates",
        "greedy_candidates",
    ):
        assert column in header
    m = read_metrics(out / "metrics.csv")
    assert m["evaluations"][-1] == config.evaluations
    assert np.all(np.diff(m["evaluations"]) > 0) and np.all(np.diff(m["env_steps"]) > 0)
    assert np.all(np.diff(m["filled_cells"]) >= 0)
    np.testing.assert_array_equal(m["generation"], np.arange(len(rows)))
    assert np.all((m["coverage_frac"] > 0) & (m["coverage_frac"] <= 1))
    np.testing.assert_allclose(
        m["qd_score_offset"], m["qd_score"] + m["filled_cells"] * 1413.0, rtol=1e-9
    )
    assert (out / "archive.png").stat().st_size > 1000
    final = Archive.load(out / "archive_final.npz")
    assert final.filled_cells == m["filled_cells"][-1]
    assert final.fitness[final.filled].sum() == pytest.approx(m["qd_score"][-1])
    assert sorted(p.name for p in out.glob("archive_*.npz")) == sorted(
        ["archive_final.npz", "archive_20.npz", "archive_40.npz", "archive_60.npz"]
    )
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "finished" and manifest["workers"] == 2
    assert json.loads((out / "config.json").read_text())["task"] == "walker"


def test_a_finished_run_is_finished():
    driver = Driver(make_config("smoke", task="point-omni", progress=False))
    while not driver.finished:
        driver.step()
    with pytest.raises(RuntimeError, match="budget is spent"):
        driver.step()
