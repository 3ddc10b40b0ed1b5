"""The report's figures (bdlab.ablation.figures)."""

import io
import shutil

import pytest
from PIL import Image

from bdlab import render
from bdlab.ablation import load_ablation
from bdlab.ablation.figures import (
    ELITES,
    STRIP_BUDGET,
    STRIP_SIZES,
    elite_cells,
    encode_strip,
    plot_arm_curves,
    plot_operators,
    write_elite_strips,
)
from bdlab.ablation.tidy import collect
from bdlab.archive import Archive
from bdlab.runner import Runner
from bdlab.slim import SHOWN, slim_runs


def test_a_flat_metric_says_so_instead_of_drawing_noise():
    def texts(step):  # point-omni's max fitness: 99.996 to 100 in every arm
        rows = [
            {"arm": arm, "task": "t", "seed": s, "evaluations": float(g),
             "max_fitness": 100.0 - step * (s + g + i)}
            for i, arm in enumerate(("a", "b")) for s in range(3) for g in range(10)
        ]  # fmt: skip
        fig = plot_arm_curves(rows, "t", metrics=("max_fitness",))
        assert fig.axes[0].get_ylabel() == "max fitness"
        return [t.get_text() for t in fig.axes[0].texts]

    flat = texts(4e-3 / 13)  # a spread of 0.004
    assert flat and flat[0].startswith("all arms at 100 (within 0.01)")
    assert texts(0.5 / 13) == []  # a spread of 0.5 is drawn


def test_operator_figure_shows_injected_actors_only_where_there_are_some(error_rows):
    fig = plot_operators(error_rows, "t")
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["ga", "ai"]


def _curve_rows(arms=("a", "b"), seeds=5, generations=4):
    return [
        {"arm": arm, "task": "t", "seed": s, "evaluations": 10.0 * (g + 1),
         "wall_time_s": 2.0 * (g + 1) * (1 + s), "qd_score": 100.0 * g + 7 * s + i,
         "coverage_frac": 0.1 * g}
        for i, arm in enumerate(arms) for s in range(seeds) for g in range(generations)
    ]  # fmt: skip


def test_the_bootstrap_band_of_the_median_is_a_seeded_percentile_bootstrap():
    import numpy as np

    from bdlab.ablation.figures import bootstrap_median_band

    values = np.array([[1.0, 10.0], [2.0, 30.0], [4.0, 20.0], [8.0, 50.0], [3.0, 40.0]])
    low, high = bootstrap_median_band(values, resamples=500, seed=3)
    # by hand: the same draws, one median per resample and generation
    picks = np.random.default_rng(3).integers(0, 5, size=(500, 5))
    medians = np.array([np.median(values[p], axis=0) for p in picks])
    np.testing.assert_allclose(low, np.percentile(medians, 2.5, axis=0))
    np.testing.assert_allclose(high, np.percentile(medians, 97.5, axis=0))
    median = np.median(values, axis=0)
    assert np.all(low <= median) and np.all(median <= high)
    assert np.all(low >= values.min(axis=0)) and np.all(high <= values.max(axis=0))
    again = bootstrap_median_band(values, resamples=500, seed=3)
    np.testing.assert_array_equal(low, again[0])


def test_the_bootstrap_band_agrees_with_scipys_percentile_bootstrap():
    import numpy as np
    from scipy.stats import bootstrap

    from bdlab.ablation.figures import bootstrap_median_band

    sample = np.random.default_rng(0).normal(size=(41, 1))
    low, high = bootstrap_median_band(sample, resamples=4000, seed=1)
    ci = bootstrap(
        (sample[:, 0],), np.median, n_resamples=4000, method="percentile",
        random_state=np.random.default_rng(2),
    ).confidence_interval  # fmt: skip
    assert abs(low[0] - ci.low) < 0.1 and abs(high[0] - ci.high) < 0.1


def test_curves_draw_the_bootstrap_band_only_when_asked():
    rows = _curve_rows()
    plain = plot_arm_curves(rows, "t", metrics=("qd_score",))
    banded = plot_arm_curves(rows, "t", metrics=("qd_score",), bootstrap=200)
    assert len(banded.axes[0].collections) == 2 * len(plain.axes[0].collections)
    assert "bootstrap band of the median (200 resamples, seed 0)" in (
        banded._suptitle.get_text()
    )
    assert "bootstrap" not in plain._suptitle.get_text()


def test_wall_time_curves_draw_each_host_apart_and_say_so():
    rows = _curve_rows()
    one = {(r["arm"], r["seed"]): "AMD EPYC (AVX2), Linux-1" for r in rows}
    fig = plot_arm_curves(rows, "t", "wall_time_s", ("qd_score",), hosts=one)
    assert "one host: AMD EPYC (AVX2), Linux-1" in fig._suptitle.get_text()
    two = {**one, ("b", 4): "AMD EPYC (AVX512), Linux-2"}
    fig = plot_arm_curves(rows, "t", "wall_time_s", ("qd_score",), hosts=two)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["a, host A (n=5)", "b, host A (n=4)", "b, host B (n=1)"]
    styles = [line.get_linestyle() for line in fig.axes[0].get_lines()]
    assert styles == ["-", "-", "--"]
    assert "2 hosts, drawn apart" in fig._suptitle.get_text()
    unknown = plot_arm_curves(rows, "t", "wall_time_s", ("qd_score",))
    assert "hosts not checked" in unknown._suptitle.get_text()
    # against evaluations a host changes nothing: not split
    fig = plot_arm_curves(rows, "t", "evaluations", ("qd_score",), hosts=two)
    assert len(fig.axes[0].get_lines()) == 2


def test_the_equal_compute_figure_draws_comparable_runs_only():
    from bdlab.ablation.figures import plot_calibrated_curves
    from bdlab.calibration import PREDATES

    rows = _curve_rows()
    keys = {(r["arm"], r["seed"]) for r in rows}
    old = {
        k: {"calibrated_cpu_s": None, "why_not": PREDATES, "host": "h"} for k in keys
    }
    fig = plot_calibrated_curves(rows, "t", old)
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert texts[0].startswith("t: no run of this task recorded a host calibration")
    scaled = {
        k: {"calibrated_cpu_s": 50.0 * (1 + k[1]), "why_not": None, "host": "h"}
        for k in keys
    }
    scaled[("b", 4)] = {"calibrated_cpu_s": None, "why_not": "host speed", "host": "g"}
    fig = plot_calibrated_curves(rows, "t", scaled)
    assert "the 9 of 10 runs whose host speeds agree" in fig._suptitle.get_text()
    a, b = (line.get_xdata() for line in fig.axes[0].get_lines())
    # each run's CPU seconds spread over its generations as its wall time
    assert list(a) == [12.5 * k * 3 for k in (1, 2, 3, 4)]  # median seed 2: 150 s
    assert list(b) == [12.5 * k * 2.5 for k in (1, 2, 3, 4)]  # seeds 0-3: 125 s
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["a (n=5)", "b (n=4)"]


# ---------------------------------------------------------------- elites

ELITE_ABLATION = """\
name = "elites"
description = "one MAP-Elites arm"
tasks = ["point-omni"]
seeds = [0]
budget = "smoke"
baseline = "me"

[arms.me]
algo = "me"
"""


@pytest.fixture(scope="module")
def elite_runs(tmp_path_factory, ablation_file):
    """A tiny ablation's run (point-omni MAP-Elites at smoke, seed 0), its
    results-only copy (``bdlab slim``) and the tidy table."""
    ablation = load_ablation(ablation_file(ELITE_ABLATION))
    runs = tmp_path_factory.mktemp("elite_runs") / "runs"
    for job in ablation.jobs():
        Runner(job.config, job.folder(runs)).run()
    slim = runs.with_name("slim")
    slim_runs(runs, slim, log=lambda *a: None)
    return ablation, runs, slim, collect(ablation, runs)


def test_an_arms_three_distant_elites_are_drawn_the_same_from_its_slimmed_copy(
    elite_runs, tmp_path
):
    ablation, runs, slim, rows = elite_runs
    full = write_elite_strips(tmp_path / "full", ablation, rows, runs)
    again = write_elite_strips(tmp_path / "again", ablation, rows, runs)
    copied = write_elite_strips(tmp_path / "copy", ablation, rows, slim)
    assert list(full) == ["point-omni_me"]
    path = full["point-omni_me"]
    assert path == tmp_path / "full" / "elites" / "point-omni_me.png"
    png = path.read_bytes()
    # deterministic, and made from the results-only copy alone
    assert png == again["point-omni_me"].read_bytes()
    assert png == copied["point-omni_me"].read_bytes()
    assert len(png) <= STRIP_BUDGET
    frames, pixels = STRIP_SIZES[0]
    with Image.open(io.BytesIO(png)) as image:
        assert image.format == "PNG" and image.width == frames * pixels
        assert image.height > ELITES * pixels  # each row's captions
    archive = Archive.load(
        ablation.job("me", "point-omni", 0).folder(runs) / "archive_final.npz"
    )
    cells = elite_cells(archive)
    assert len(cells) == ELITES and cells[0] == render.select_cells(archive)[0]
    # three regions' best among the policies a slimmed copy keeps
    shown = render.select_cells(archive, 4)
    assert len(set(cells)) == ELITES and set(cells) <= set(shown)


def test_a_strip_over_its_budget_is_drawn_smaller_or_refused(elite_runs):
    ablation, runs, _, _ = elite_runs
    folder = ablation.job("me", "point-omni", 0).folder(runs)
    cells = elite_cells(Archive.load(folder / "archive_final.npz"))
    frames, pixels = STRIP_SIZES[0]
    plays = render.rollouts(folder, cells, every=25, width=pixels, height=pixels)
    titles = [f"elite {c}" for c in cells]
    png, size = encode_strip(plays, titles)
    assert size == STRIP_SIZES[0]
    smaller, size = encode_strip(plays, titles, budget=len(png) - 1)
    assert size in STRIP_SIZES[1:] and len(smaller) < len(png)
    with Image.open(io.BytesIO(smaller)) as image:
        assert image.width == size[0] * size[1]
    with pytest.raises(ValueError, match="over its budget of 100"):
        encode_strip(plays, titles, budget=100)


def test_a_copy_slimmed_without_shown_elites_says_how_to_get_them(elite_runs, tmp_path):
    ablation, _, slim, rows = elite_runs
    older = tmp_path / "older"
    shutil.copytree(slim, older)
    (ablation.job("me", "point-omni", 0).folder(older) / SHOWN).unlink()
    said = write_elite_strips(tmp_path / "report", ablation, rows, older)[
        "point-omni_me"
    ]
    assert isinstance(said, str) and said.startswith("me, median-QD seed 0: ")
    assert "`bdlab rerun RUNS/elites/point-omni/smoke/me/s0 --out NEW`" in said
    assert not (tmp_path / "report" / "elites").exists()


def test_the_reports_curves_draw_the_band_when_the_file_asks(
    monkeypatch, tmp_path, ablation_file
):
    """write_figures hands the file's curve_bootstrap to the QD-score curves
    only (None when it is 0), and to no other figure."""
    import matplotlib.pyplot as plt

    from bdlab.ablation import figures

    asked = []

    def fake_curves(rows, task, x="evaluations", metrics=None, **kw):
        asked.append((x, kw.get("bootstrap")))
        return plt.figure()

    def blank(*args, **kwargs):
        return plt.figure()

    monkeypatch.setattr(figures, "plot_arm_curves", fake_curves)
    for name in ("plot_calibrated_curves", "plot_archives", "plot_operators",
                 "plot_descriptor_errors", "plot_final_archives"):  # fmt: skip
        monkeypatch.setattr(figures, name, blank)
    monkeypatch.setattr(figures, "run_compute", lambda *a: {})
    text = ablation_file.text.replace(
        "description", "curve_bootstrap = 300\ndescription", 1
    )
    for path, band in ((ablation_file(), None), (ablation_file(text), 300)):
        asked.clear()
        figures.write_figures(tmp_path, load_ablation(path), [], tmp_path)
        assert asked == [
            ("evaluations", band),
            ("env_steps", None),
            ("wall_time_s", None),
        ]
