"""Running an ablation end to end (bdlab.ablation.run)."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bdlab.ablation import load_ablation, run_ablation
from bdlab.ablation.figures import (
    FIGURES,
    plot_archives,
    plot_descriptor_errors,
    plot_operators,
)
from bdlab.ablation.markdown import stats_markdown
from bdlab.ablation.tidy import collect, median_seed, write_table
from bdlab.cli import main


@pytest.mark.slow
def test_ablate_end_to_end_writes_a_complete_report_and_skips_finished_runs(
    tmp_path, ablation_file
):
    path = ablation_file(ablation_file.text)
    runs, reports = tmp_path / "runs", tmp_path / "reports"
    folder = run_ablation(
        load_ablation(path), runs, reports, jobs=2, log=lambda *a: None
    )
    names = {p.name for p in folder.iterdir()}
    for expected in ("ablation_report.ipynb", "index.html", "metrics.csv", "stats.md",
                     "manifest.json", "figures", "notebooks"):  # fmt: skip
        assert expected in names
    figures = {p.name for p in (folder / "figures").iterdir()}
    assert figures == {f"point-omni_{k}.png" for k in FIGURES}
    notebook_text = (folder / "ablation_report.ipynb").read_text()
    assert "image/png" not in notebook_text  # figures are stored once, as files
    assert "figures/point-omni_curves.png" in (folder / "index.html").read_text()
    assert len(list((folder / "notebooks").glob("*.ipynb"))) == 4
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["seeds"] == [0, 1] and manifest["budget"] == "smoke"
    for key in (
        "git_sha",
        "git_dirty",
        "lock_sha256",
        "packages",
        "machine_cores",
        "duration_s",
        "runs",
        "run_commits",
        "runs_from_several_commits",
    ):
        assert key in manifest
    assert len(manifest["runs"]) == 4 and manifest["baseline"] == "me"
    for run in manifest["runs"]:
        assert run["status"] == "finished" and run["duration_s"] > 0
        assert len(run["config_sha256"]) == 64 and "git_sha" in run
    assert manifest["runs_from_several_commits"] is False
    relative = Path(os.path.relpath(path)).as_posix()  # from where ablate ran
    command = f"bdlab ablate {relative} --task point-omni --budget smoke --seeds 2"
    assert (
        manifest["command"] == command and command in (folder / "stats.md").read_text()
    )
    for notebook in [
        folder / "ablation_report.ipynb",
        *(folder / "notebooks").iterdir(),
    ]:
        assert str(tmp_path) not in notebook.read_text()  # machine paths removed
    html = (folder / "index.html").read_text()
    assert "write_figures(" not in html  # exported without code
    stats = (folder / "stats.md").read_text()
    assert "| me | bd | 2 vs 2 |" in stats  # all pairs
    assert "| QD-score | bd | 2 vs 1 |" not in stats
    assert "| QD-score | bd | 2 vs 2 |" in stats  # against the baseline
    assert "- **bd**: `algo` 'me' -> 'bd-pga'; `greedy_actors` 1 -> 2" in stats
    index = (reports / "index.md").read_text()
    assert folder.name in index and "bd " in index
    # a second invocation reruns nothing and writes nothing: up to date
    logs = []
    second = run_ablation(load_ablation(path), runs, reports, jobs=2, log=logs.append)
    assert second == folder and logs == [f"up to date: {folder}"]
    assert (folder / "stats.md").read_text() == stats  # the first is untouched
    assert len(list((reports / "tiny").iterdir())) == 1
    # each row of archives is its arm's median-QD seed at 1/10, 1/2 and the end
    rows = collect(load_ablation(path), runs)
    fig = plot_archives(load_ablation(path), runs, "point-omni")
    titles = [ax.get_title().splitlines()[0] for ax in fig.axes if ax.get_title()]
    seeds = {arm: median_seed(rows, "point-omni", arm) for arm in ("me", "bd")}
    assert titles == [
        f"{arm} (median seed {seeds[arm]}), {f}"
        for arm in ("me", "bd")
        for f in ("0.1 of budget", "0.5 of budget", "end")
    ]
    assert fig.axes[0].get_xlabel() == "x (m)"


@pytest.mark.slow
def test_bdlab_ablate_from_the_command_line(tmp_path, capsys, ablation_file):
    path = ablation_file(ablation_file.text.replace("seeds = [0, 1]", "seeds = [0]"))
    args = ["ablate", str(path), "--runs-dir", str(tmp_path / "runs")]
    args += ["--reports-dir", str(tmp_path / "reports"), "--jobs", "2"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "2 runs (0 finished already)" in out and "report:" in out
    assert main([*args, "--seeds", "1"]) == 0  # the same runs: nothing new
    assert capsys.readouterr().out.startswith("up to date: ")
    assert len(list((tmp_path / "reports" / "tiny").iterdir())) == 1


def _metrics_without_time(folder):
    from bdlab.io import read_metrics

    m = read_metrics(folder / "metrics.csv")
    return {k: v for k, v in m.items() if "time" not in k}


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT])  # SIGTERM takes the same path
def test_a_signal_stops_an_ablation_and_a_rerun_finishes_it_exactly(
    signum, tmp_path, ablation_file
):
    """SIGINT/SIGTERM to bdlab ablate: queued runs never start, the running one
    checkpoints and stops, no report, exit 130 with how to continue; the same
    command then resumes it to the result of an undisturbed ablation."""
    path = ablation_file(
        ablation_file.text.replace(
            'baseline = "me"', 'baseline = "me"\nevaluations = 600'
        ).replace('algo = "me"', 'algo = "pga-me"')
    )
    runs, reports = tmp_path / "runs", tmp_path / "reports"
    args = [sys.executable, "-m", "bdlab.cli", "ablate", str(path), "--runs-dir",
            str(runs), "--reports-dir", str(reports), "--jobs", "1"]  # fmt: skip
    proc = subprocess.Popen(
        args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    first = runs / "tiny" / "point-omni" / "smoke" / "me" / "s0" / "metrics.csv"
    deadline = time.time() + 120
    while time.time() < deadline and (
        not first.exists() or len(first.read_text().splitlines()) < 4
    ):
        time.sleep(0.2)
    if not first.exists() or len(first.read_text().splitlines()) < 4:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"the first run wrote no 3 generations in 120 s:\n{out}\n{err}")
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (out, err)
    assert "run the same command again" in err
    assert not reports.exists()  # no report of a partial ablation
    assert not (runs / "tiny" / "point-omni" / "smoke" / "bd").exists()  # never started
    assert (first.parent / "checkpoint" / "latest.json").exists()
    # the same command continues: the stopped run resumes, the others start
    assert subprocess.run(args, capture_output=True).returncode == 0
    undisturbed = tmp_path / "undisturbed"
    run_ablation(load_ablation(path), undisturbed, tmp_path / "r2", report=False,
                 log=lambda *a: None)  # fmt: skip
    for job in load_ablation(path).jobs():
        a = _metrics_without_time(job.folder(runs))
        b = _metrics_without_time(job.folder(undisturbed))
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_a_failed_run_stops_the_ablation_before_its_report(
    tmp_path, monkeypatch, ablation_file
):
    import bdlab.ablation.run as ablation_module

    def fail(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(ablation_module, "_run_job", fail)
    with pytest.raises(RuntimeError, match="4 run\\(s\\) of tiny failed, no report"):
        run_ablation(load_ablation(ablation_file(ablation_file.text)), tmp_path / "runs",
                     tmp_path / "reports", log=lambda *a: None)  # fmt: skip
    assert not (tmp_path / "reports").exists()


@pytest.mark.slow
def test_a_report_takes_runs_of_an_older_bdlab_beside_new_ones(tmp_path, ablation_file):
    """An ablation copies finished runs of other ablations, some made before
    metrics.csv had the conditioned actor's columns: the report reads both."""
    import csv

    from bdlab.runner import Runner

    ablation = load_ablation(ablation_file(ablation_file.text.replace("[0, 1]", "[0]")))
    runs = tmp_path / "runs"
    for job in ablation.jobs():
        Runner(dataclasses.replace(job.config, workers=1), job.folder(runs)).run()
    old = ablation.jobs()[0].folder(runs) / "metrics.csv"  # arm me: made "before"
    with open(old) as f:
        table = list(csv.DictReader(f))
    keep = [k for k in table[0] if not k.startswith(("ai_", "dc_"))
            and not k.endswith("_descriptor_error")]  # fmt: skip
    with open(old, "w", newline="") as f:
        writer = csv.DictWriter(f, keep, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(table)
    rows = collect(ablation, runs)
    assert rows[0]["arm"] == "me" and rows[0]["dc_candidates"] == 0
    assert "greedy_descriptor_error" not in rows[0]
    write_table(tmp_path / "metrics.csv", rows)
    with open(tmp_path / "metrics.csv") as f:
        written = list(csv.DictReader(f))
    assert written[0]["greedy_descriptor_error"] == ""  # not recorded
    assert written[-1]["greedy_descriptor_error"] != ""
    stats = stats_markdown(rows, ["point-omni"], ablation, runs)
    assert "| bd | greedy actors (target: their own) | 1 |" in stats
    assert "Not recorded for me: runs made before" in stats
    assert "| bd | greedy | 1 |" in stats  # the operator table
    for plot in (plot_operators, plot_descriptor_errors):
        plot(rows, "point-omni")


@pytest.mark.slow
def test_the_run_notebook_runs_the_config_it_is_sent_whole(ablation_file, tmp_path):
    """bdlab ablate sends a job's config as one JSON parameter; the run it
    makes has exactly that config (with the workers it was given)."""
    from bdlab.ablation.run import _run_job

    job = load_ablation(ablation_file()).jobs()[-1]  # bd-pga, 2 greedy actors
    _run_job(job, tmp_path / "runs", workers=1, state="new")
    written = json.loads((job.folder(tmp_path / "runs") / "config.json").read_text())
    sent = dataclasses.replace(job.config, workers=1).to_dict()
    assert written == json.loads(json.dumps(sent))
    assert written["greedy_actors"] == 2 and written["algo"] == "bd-pga"


def _fake_finished(job, runs_dir, cpu_s):
    """A finished run of ``job`` in ``runs_dir`` as far as an ablation reads it:
    its config and a finished manifest recording ``cpu_s`` (None: none)."""
    folder = job.folder(runs_dir)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(json.dumps(job.config.to_dict()))
    manifest = {"status": "finished"}
    if cpu_s is not None:
        manifest["cpu_s"] = cpu_s
    (folder / "manifest.json").write_text(json.dumps(manifest))


def test_progress_counts_the_runs_and_estimates_from_finished_runs_of_each_arm(
    tmp_path, ablation_file
):
    from bdlab.ablation.jobs import job_state
    from bdlab.ablation.run import Progress

    ablation = load_ablation(ablation_file())
    me0, me1, bd0, bd1 = ablation.jobs()
    runs = tmp_path / "runs"
    _fake_finished(me0, runs, 100.0)  # finished before this ablate
    states = {job: job_state(job, runs) for job in ablation.jobs()}
    progress = Progress(states, runs)
    # me s1 has me s0's 100 s; the bd runs have no finished run of theirs yet
    assert progress.line(running=1) == (
        "0 done, 1 running, 2 left; about 100 CPU-s in 1 of the 3 unfinished "
        "runs (no estimate yet for the others)"
    )
    _fake_finished(me1, runs, 300.0)
    progress.ended(me1, finished=True)
    assert progress.line(running=2) == "1 done, 2 running, 0 left; no estimate yet"
    _fake_finished(bd0, runs, 5400.0)
    progress.ended(bd0, finished=True)
    assert progress.line(running=1) == (
        "2 done, 1 running, 0 left; about 90 CPU-min in the unfinished run"
    )
    progress.ended(bd1, finished=False)  # failed or stopped: not done, not left
    assert progress.line(running=0) == "2 done, 0 running, 0 left"


def test_progress_takes_the_median_of_an_arm_and_leaves_out_runs_without_cpu_s(
    tmp_path, ablation_file
):
    from bdlab.ablation.run import Progress

    text = ablation_file.text.replace("[0, 1]", "[0, 1, 2, 3]")
    ablation = load_ablation(ablation_file(text))
    runs = tmp_path / "runs"
    me = [j for j in ablation.jobs() if j.arm.name == "me"]
    bd = [j for j in ablation.jobs() if j.arm.name == "bd"]
    for job, cpu in zip(me, (3600.0, 7200.0, None), strict=False):
        _fake_finished(job, runs, cpu)  # me s2 predates cpu_s: no estimate from it
    states = {job: "finished" for job in me[:3]} | {me[3]: "new"}
    states |= {job: "new" for job in bd}
    progress = Progress(states, runs)
    cpu, known = progress.estimate()
    assert (cpu, known) == (5400.0, 1)  # median of 3600 and 7200, me s3 only
    for job in bd[:3]:
        _fake_finished(job, runs, 36000.0)
        progress.ended(job, finished=True)
    assert progress.estimate() == (5400.0 + 36000.0, 2)
    assert progress.line(running=0).endswith(
        "about 11.5 CPU-h in the 2 unfinished runs"
    )


def test_ablate_prints_each_finished_run_with_the_progress(
    tmp_path, monkeypatch, ablation_file
):
    import re

    import bdlab.ablation.run as run_module

    cpu = {"me": 100.0, "bd": 50.0}

    def fake(job, runs_dir, workers, state, stop=None):
        _fake_finished(job, runs_dir, cpu[job.arm.name] + job.seed)

    monkeypatch.setattr(run_module, "_run_job", fake)
    ablation = load_ablation(ablation_file())
    logs = []
    run_ablation(ablation, tmp_path / "runs", tmp_path / "r", jobs=1,
                 report=False, log=logs.append)  # fmt: skip
    lines = [line for line in logs if line.startswith("  [")]
    pattern = (
        r"  \[(\d)/4\] (me|bd) point-omni seed (\d): done \(\d+ s so far\); "
        r"(\d) done, (\d) running, (\d) left(; .*)?"
    )
    found = [re.fullmatch(pattern, line) for line in lines]
    assert all(found) and len(found) == 4, lines
    for k, match in enumerate(found, 1):
        counter, done, running, left = (int(match[i]) for i in (1, 4, 5, 6))
        assert counter == done == k and running + left == 4 - k
    tails = [match[7] for match in found]
    # the ThreadPool runs the jobs in order: me 0, me 1, bd 0, bd 1
    assert tails[0] == (
        "; about 100 CPU-s in 1 of the 3 unfinished runs (no estimate yet for "
        "the others)"
    )
    assert tails[1] == "; no estimate yet"
    assert tails[2] == "; about 50 CPU-s in the unfinished run"
    assert tails[3] is None


@pytest.fixture
def fake_notebooks(monkeypatch):
    """bdlab.ablation.run's notebooks, faked: run_experiment writes a finished
    run (config and manifest), ablation_report an empty report notebook and a
    manifest; returns the calls as ``(name, folder the notebook came from)``."""
    import nbformat

    import bdlab.ablation.run as run_module

    calls = []

    def execute(name, output, parameters, stop=None, folder=None):
        calls.append((name, folder))
        if name == "run_experiment":
            config = json.loads(parameters["config"])
            out = Path(parameters["out"])
            out.mkdir(parents=True)
            (out / "config.json").write_text(json.dumps(config))
            (out / "manifest.json").write_text('{"status": "finished", "cpu_s": 1}')
            return
        report = Path(parameters["report_dir"])
        nbformat.write(nbformat.v4.new_notebook(), output)
        manifest = {"ablation": "tiny", "budget": parameters["budget"],
                    "tasks": parameters["tasks"].split(","),
                    "seeds": parameters["seeds"].split(","), "finished": time.time()}  # fmt: skip
        (report / "manifest.json").write_text(json.dumps(manifest))

    monkeypatch.setattr(run_module, "execute_notebook", execute)
    return calls


def test_a_repeated_ablate_with_nothing_new_is_up_to_date_and_writes_nothing(
    tmp_path, ablation_file, fake_notebooks
):
    path = ablation_file()
    runs, reports = tmp_path / "runs", tmp_path / "reports"
    first = run_ablation(load_ablation(path), runs, reports, log=lambda *a: None)
    manifest = json.loads((first / "manifest.json").read_text())
    assert len(manifest["runs_fingerprint"]) == 64
    assert set(manifest["notebooks"]) == {"run_experiment", "ablation_report"}
    assert all(n["shipped"] for n in manifest["notebooks"].values())
    before = sorted(p for p in reports.rglob("*"))
    index = (reports / "index.md").read_text()
    logs = []
    assert run_ablation(load_ablation(path), runs, reports, log=logs.append) == first
    assert logs == [f"up to date: {first}"]
    assert sorted(p for p in reports.rglob("*")) == before
    assert (reports / "index.md").read_text() == index
    # a run made again is something new: a second report
    changed = load_ablation(path).jobs()[0].folder(runs) / "manifest.json"
    changed.write_text('{"status": "finished", "cpu_s": 2}')
    second = run_ablation(load_ablation(path), runs, reports, log=logs.append)
    assert second != first and second.name.startswith(first.name)
    assert logs[-1] == f"report: {second}"
    # and so is a new seed (its run runs first)
    more = load_ablation(path).with_overrides(seeds=[0, 1, 2])
    third = run_ablation(more, runs, reports, log=logs.append)
    assert third not in (first, second)
    assert run_ablation(more, runs, reports, log=logs.append) == third
    assert logs[-1] == f"up to date: {third}"


def test_ablate_runs_the_working_folders_notebooks(
    tmp_path, ablation_file, fake_notebooks
):
    """bdlab init lays out lab/notebooks beside lab/ablations: an ablation
    file in lab/ablations runs lab's notebooks (each that lab has), and the
    report's manifest names them."""
    import hashlib

    from bdlab.ablation.file import NOTEBOOKS

    lab = tmp_path / "lab"
    (lab / "ablations").mkdir(parents=True)
    (lab / "notebooks").mkdir()
    path = lab / "ablations" / "tiny.toml"
    path.write_text(ablation_file.text)
    (lab / "notebooks" / "run_experiment.py").write_text("# mine\n")
    logs = []
    folder = run_ablation(load_ablation(path), lab / "runs", lab / "reports",
                          log=logs.append)  # fmt: skip
    own = (lab / "notebooks").resolve()
    assert logs[0].endswith(f"; the working folder's run_experiment.py ({own})")
    folders = {name: source for name, source in fake_notebooks}
    assert folders == {
        "run_experiment": (lab / "notebooks").resolve(),
        "ablation_report": NOTEBOOKS.resolve(),
    }
    notebooks = json.loads((folder / "manifest.json").read_text())["notebooks"]
    assert notebooks["run_experiment"]["shipped"] is False
    assert (
        notebooks["run_experiment"]["sha256"] == hashlib.sha256(b"# mine\n").hexdigest()
    )
    assert notebooks["ablation_report"]["shipped"] is True


def test_cpu_times_are_written_in_the_unit_that_fits():
    from bdlab.ablation.run import _cpu_time

    assert [_cpu_time(s) for s in (0.42, 9.96, 10.0, 119.0, 120.0, 7199.0, 7200.0)] == [
        "0.4 CPU-s",
        "10.0 CPU-s",
        "10 CPU-s",
        "119 CPU-s",
        "2 CPU-min",
        "120 CPU-min",
        "2.0 CPU-h",
    ]
