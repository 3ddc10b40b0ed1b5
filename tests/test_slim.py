"""Results-only copies of finished runs (``bdlab slim``): a report made from
them is the report made from the full runs."""

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from bdlab.ablation import AblationError, load_ablation, run_ablation
from bdlab.ablation.figures import plot_archives, plot_final_archives, snapshot_at
from bdlab.ablation.markdown import stats_markdown
from bdlab.ablation.tidy import collect, write_table
from bdlab.archive import Archive, CVTArchive, GridArchive, cvt_centroids
from bdlab.cli import main
from bdlab.reevaluation import ReevaluationError, needs_reevaluation, reevaluate
from bdlab.runner import Runner
from bdlab.slim import SlimError, slim_runs


def _snapshot_bytes(folder):
    return sum(p.stat().st_size for p in folder.rglob("archive_*.npz"))


@pytest.mark.parametrize("kind", ["cvt", "grid"])
def test_a_results_only_snapshot_keeps_everything_but_the_genomes(kind, tmp_path):
    rng = np.random.default_rng(0)
    if kind == "cvt":
        archive = CVTArchive(cvt_centroids(16, 2, 2_000, seed=0), genome_dim=5)
    else:
        archive = GridArchive(resolution=4, descriptor_dim=2, genome_dim=5)
    archive.add(
        genomes=rng.normal(size=(30, 5)),
        descriptors=rng.uniform(size=(30, 2)),
        fitness=rng.normal(size=30),
    )
    archive.save(tmp_path / "full.npz")
    archive.save(tmp_path / "slim.npz", genomes=False)
    full, slim = (
        Archive.load(tmp_path / "full.npz"),
        Archive.load(tmp_path / "slim.npz"),
    )
    assert type(slim) is type(archive) and slim.genome_dim == 5
    assert not full.results_only and slim.results_only and slim.genomes is None
    np.testing.assert_array_equal(full.genomes, archive.genomes)
    for name in ("centroids", "fitness", "descriptors", "filled"):
        np.testing.assert_array_equal(getattr(slim, name), getattr(archive, name))
    if kind == "grid":
        assert slim.resolution == 4
    np.testing.assert_array_equal(
        slim.index_of([[0.3, 0.9]]), archive.index_of([[0.3, 0.9]])
    )


@pytest.fixture(scope="module")
def finished(tmp_path_factory, ablation_file):
    """An ablation's finished full runs (two arms, seed 0), and one unfinished
    run beside them. The baseline's run is its notebook's, in a kernel, as
    `bdlab ablate` runs it; the other arm's is the runner's, as `bdlab run`
    makes it (the ablation takes it as finished): one kernel start less."""
    text = ablation_file.text.replace("seeds = [0, 1]", "seeds = [0]")
    ablation = load_ablation(ablation_file(text))
    runs = tmp_path_factory.mktemp("slim") / "runs"
    _, bd = ablation.jobs()
    Runner(dataclasses.replace(bd.config, workers=1), bd.folder(runs)).run()
    run_ablation(ablation, runs, report=False, workers=1, log=lambda m: None)
    job = ablation.with_overrides(seeds=[7]).jobs()[0]
    driver = Runner(dataclasses.replace(job.config, workers=1), job.folder(runs))
    driver.step()
    driver.close()
    return ablation, runs


def test_a_report_from_slimmed_runs_has_the_full_runs_numbers(finished, tmp_path):
    ablation, runs = finished
    slim = tmp_path / "slim"
    written = slim_runs(runs, slim, log=lambda m: None)
    assert sorted(p.relative_to(slim) for p in written) == sorted(
        job.folder(runs).relative_to(runs) for job in ablation.jobs()
    )  # the unfinished seed-7 run is not copied
    assert _snapshot_bytes(slim) < 0.05 * _snapshot_bytes(runs)
    notebooks = 0
    for job in ablation.jobs():
        full, copy = job.folder(runs), job.folder(slim)
        assert not (copy / "checkpoint").exists()
        manifest = json.loads((copy / "manifest.json").read_text())
        assert (
            manifest["slimmed"]["archive_final_sha256"]
            == hashlib.sha256((full / "archive_final.npz").read_bytes()).hexdigest()
        )
        notebook = copy.with_suffix(".run_experiment.ipynb")
        assert notebook.is_file() == full.with_suffix(".run_experiment.ipynb").is_file()
        if notebook.is_file():  # the runs the ablation ran (not the runner's)
            notebooks += 1
            text = notebook.read_text()
            assert "image/png" not in text and str(runs) not in text
        assert manifest["status"] == "finished"
        for fraction in (0.1, 0.5, 1.0):
            a, b = (
                snapshot_at(full, fraction),
                snapshot_at(copy, fraction),
            )
            assert b.results_only
            np.testing.assert_array_equal(a.fitness, b.fitness)
            np.testing.assert_array_equal(a.descriptors, b.descriptors)
    assert notebooks == 1  # the baseline's, with its figures in the full run
    rows_full, rows_slim = (
        collect(ablation, runs),
        collect(ablation, slim),
    )
    write_table(tmp_path / "full.csv", rows_full)
    write_table(tmp_path / "slim.csv", rows_slim)
    assert (tmp_path / "full.csv").read_text() == (tmp_path / "slim.csv").read_text()
    assert stats_markdown(rows_slim, ["point-omni"], ablation, slim) == (
        stats_markdown(rows_full, ["point-omni"], ablation, runs)
    )
    for plot in (plot_archives, plot_final_archives):
        images = []
        for folder in (runs, slim):
            fig = plot(ablation, folder, "point-omni")
            fig.canvas.draw()
            images.append(np.asarray(fig.canvas.buffer_rgba()).copy())
        np.testing.assert_array_equal(*images)  # the same figures
    logs = []
    run_ablation(ablation, slim, report=False, log=logs.append)
    assert "2 runs (2 finished already)" in logs[0]  # nothing is run again


def test_slimming_again_keeps_what_is_there_and_skips_unfinished_runs(
    finished, tmp_path
):
    _, runs = finished
    slim = tmp_path / "slim"
    assert len(slim_runs(runs, slim, log=lambda m: None)) == 2
    target = next(slim.rglob("metrics.csv"))
    target.write_text("kept\n")
    logs = []
    assert slim_runs(runs, slim, log=logs.append) == []
    assert target.read_text() == "kept\n"  # never overwritten
    assert "0 run(s) slimmed, 2 already there, 2 finished" in logs[0]
    assert not list(slim.rglob("*.slimming"))


def test_a_copied_runs_machine_path_becomes_relative_to_the_runs_folder(
    finished, tmp_path
):
    """Copies made before copy_run recorded a relative origin named the
    donor's absolute path; the slimmed manifest names it relative to SRC."""
    import shutil

    ablation, runs = finished
    src = tmp_path / "runs"
    shutil.copytree(runs, src)
    me, bd = (job.folder(src) for job in ablation.jobs())  # arms in file order
    manifest = json.loads((bd / "manifest.json").read_text())
    manifest["copied_from"] = str(me.resolve())  # as bdlab wrote it before
    (bd / "manifest.json").write_text(json.dumps(manifest))
    slim = tmp_path / "slim"
    slim_runs(src, slim, log=lambda m: None)
    copied = json.loads((slim / bd.relative_to(src) / "manifest.json").read_text())
    assert copied["copied_from"] == me.relative_to(src).as_posix()
    assert (
        str(tmp_path) not in (slim / bd.relative_to(src) / "manifest.json").read_text()
    )


def test_a_copy_from_another_ablation_names_its_donor_in_the_runs_folder_form(
    finished, tmp_path
):
    """Slimming one budget's folder (SRC below the runs folder) of a run that
    bdlab before 2026-12-19 copied from another ablation: the donor's machine
    path lies outside SRC; the slimmed manifest names it as
    ablation/task/budget/arm/seed, never the machine path."""
    import shutil

    ablation, runs = finished
    src = tmp_path / "runs"
    shutil.copytree(runs, src)
    me, bd = (job.folder(src) for job in ablation.jobs())
    donor = (
        tmp_path / "elsewhere" / "runs" / "other" / "point-omni" / "smoke" / "me" / "s0"
    )
    manifest = json.loads((bd / "manifest.json").read_text())
    manifest["copied_from"] = str(donor)
    (bd / "manifest.json").write_text(json.dumps(manifest))
    budget_folder = bd.parents[1]  # runs/tiny/point-omni/smoke
    slim = tmp_path / "slim"
    slim_runs(budget_folder, slim, log=lambda m: None)
    written = (slim / bd.relative_to(budget_folder) / "manifest.json").read_text()
    assert json.loads(written)["copied_from"] == "other/point-omni/smoke/me/s0"
    assert str(tmp_path) not in written


def test_slimming_one_run_folder_names_no_machine_path_in_its_notebook(
    finished, tmp_path
):
    """SRC may be a single run's folder: its executed notebook lies beside it
    and names paths in its parent (papermill's input and output paths)."""
    ablation, runs = finished
    run = next(iter(ablation.jobs())).folder(runs)
    notebook = run.with_name(run.name + ".run_experiment.ipynb")
    assert str(run.parent.resolve()) in notebook.read_text()  # what must go
    dest = tmp_path / "slim" / "s0"
    slim_runs(run, dest, log=lambda m: None)
    written = dest.with_name("s0.run_experiment.ipynb").read_text()
    assert str(run.parent.resolve()) not in written and "<here>" in written


def test_bad_folders_are_refused_before_anything_is_written(finished, tmp_path, capsys):
    _, runs = finished
    (tmp_path / "file").write_text("x")
    (tmp_path / "empty").mkdir()
    cases = [
        ([str(tmp_path / "missing"), str(tmp_path / "out")], "is not a folder"),
        ([str(runs), str(runs)], "holds SRC"),
        ([str(runs), str(runs.parent)], "holds SRC"),
        ([str(runs), str(tmp_path / "file")], "is a file, not a folder"),
        ([str(tmp_path / "empty"), str(tmp_path / "out")], "holds no finished run"),
    ]
    for argv, message in cases:
        assert main(["slim", *argv]) == 1
        err = capsys.readouterr().err
        assert err.startswith("bdlab: error: ") and message in err
        assert err.count("\n") == 1
    assert not (tmp_path / "out").exists()
    with pytest.raises(SlimError):
        slim_runs(tmp_path / "empty", tmp_path / "out")


WALKER = """\
name = "walk"
description = "one arm on a stochastic task"
tasks = ["walker"]
seeds = [0]
budget = "smoke"
baseline = "me"
reevaluate = 2
evaluations = 30
initial_population = 20
batch_size = 10

[arms.me]
algo = "me"
"""


@pytest.mark.slow
def test_a_slimmed_run_keeps_its_reevaluation_and_refuses_a_new_one(tmp_path):
    path = tmp_path / "walk.toml"
    path.write_text(WALKER)
    runs, slim, again = tmp_path / "runs", tmp_path / "slim", tmp_path / "again"
    run_ablation(load_ablation(path), runs, report=False, log=lambda m: None)
    slim_runs(runs, slim, log=lambda m: None)
    slim_runs(slim, again, log=lambda m: None)  # a copy of a copy
    for folder in (slim, again):
        copy = load_ablation(path).jobs()[0].folder(folder)
        assert not needs_reevaluation(copy, 2)  # the same archive was measured
        assert needs_reevaluation(copy, 3)
        with pytest.raises(ReevaluationError, match="results-only copy"):
            reevaluate(copy, rollouts=3)
    logs = []
    run_ablation(load_ablation(path), again, report=False, log=logs.append)
    assert "1 runs (1 finished already)" in logs[0]
    path.write_text(WALKER.replace("reevaluate = 2", "reevaluate = 3"))
    logs = []
    with pytest.raises(AblationError, match=r"results-only copy .*\(reevaluate = 3\)"):
        run_ablation(load_ablation(path), again, report=False, log=logs.append)
    assert logs == []  # refused before any compute


def test_stopped_copies_are_never_taken_for_runs(finished, tmp_path):
    """A stopped copy_run or slim_run leaves <folder>.copying / .slimming with a
    finished manifest inside: neither is slimmed."""
    import shutil

    _, runs = finished
    src = tmp_path / "src"
    shutil.copytree(runs, src)
    run = next(p.parent for p in src.rglob("manifest.json") if p.parent.name == "s0")
    shutil.copytree(run, run.with_name("s0.copying"))
    shutil.copytree(run, run.with_name("s5.slimming"))
    written = slim_runs(src, tmp_path / "dst", log=lambda m: None)
    assert sorted(p.name for p in written) == ["s0", "s0"]  # the two arms' seed 0
    assert not list((tmp_path / "dst").rglob("*.copying"))
    assert not list((tmp_path / "dst").rglob("*.slimming"))


def test_a_damaged_snapshot_is_one_message_and_leaves_no_copy(
    finished, tmp_path, capsys
):
    import shutil

    _, runs = finished
    src = tmp_path / "src"
    shutil.copytree(runs, src)
    run = next(p.parent for p in src.rglob("manifest.json") if p.parent.name == "s0")
    (run / "archive_final.npz").unlink()
    (run / "archive_final.npz").write_bytes(b"not a zip")
    assert main(["slim", str(src), str(tmp_path / "dst")]) == 1
    err = capsys.readouterr().err
    assert "cannot be slimmed" in err and err.count("\n") == 1
    assert not list((tmp_path / "dst").rglob("*.slimming"))


def test_the_committed_results_only_copies_name_no_machine_path():
    """reports/run-results/ is committed: every copied run names its donor
    relative to the runs folder (ablation/task/budget/arm/seed), never the
    path of the machine that made it."""
    results = Path(__file__).resolve().parents[1] / "reports" / "run-results"
    manifests = sorted(results.rglob("manifest.json"))
    assert len(manifests) > 100  # the committed runs are there
    copied = 0
    for manifest in manifests:
        origin = json.loads(manifest.read_text()).get("copied_from")
        if origin is not None:
            copied += 1
            assert not Path(origin).is_absolute(), (manifest, origin)
            assert len(Path(origin).parts) == 5, (manifest, origin)
    assert copied >= 20
    for notebook in sorted(results.rglob("*.ipynb")):  # papermill's paths too
        assert "/tmp/" not in notebook.read_text(), notebook
