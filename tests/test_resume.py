"""Checkpoint and resume: a run killed at any generation continues to the same end."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from bdlab import checkpoint
from bdlab.archive import Archive
from bdlab.checkpoint import CheckpointError
from bdlab.cli import main
from bdlab.config import make_config
from bdlab.io import read_metrics
from bdlab.runner import Runner, run

TIMINGS = ("wall_time_s", "time_evaluation_s", "time_critic_s", "time_variation_s")
ARGS = ["--task", "point-omni", "--budget", "smoke", "--evaluations", "240"]


def assert_same_run(folder_a, folder_b):
    a, b = (
        read_metrics(folder_a / "metrics.csv"),
        read_metrics(folder_b / "metrics.csv"),
    )
    assert a.keys() == b.keys()
    for key in a:
        if key not in TIMINGS:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    x = Archive.load(folder_a / "archive_final.npz")
    y = Archive.load(folder_b / "archive_final.npz")
    for field in ("fitness", "descriptors", "genomes", "filled"):
        np.testing.assert_array_equal(getattr(x, field), getattr(y, field))


def start(args, out):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bdlab.cli",
            "run",
            *args,
            "--no-progress",
            "--out",
            str(out),
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def wait_for_rows(folder, n, process, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if process.poll() is not None:
            pytest.fail(f"run ended early: {process.communicate()}")
        path = folder / "metrics.csv"
        if path.exists() and len(path.read_text().splitlines()) - 1 >= n:
            return
        time.sleep(0.05)
    pytest.fail("run did not reach the generation")


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["pga-me", "bd-pga"])
def test_sigkill_at_a_random_generation_then_resume_gives_the_same_run(algo, tmp_path):
    args = [*ARGS, "--algo", algo, "--checkpoint-every", "1"]
    reference = tmp_path / "reference"
    assert main(["run", *args, "--no-progress", "--out", str(reference)]) == 0
    kill_at = int(np.random.default_rng().integers(2, 10))
    print(f"SIGKILL after {kill_at} rows")  # shown with a failure, to rerun it
    out = tmp_path / "killed"
    process = start(args, out)
    wait_for_rows(out, kill_at, process)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert not (out / "archive_final.npz").exists()
    assert main(["run", "--resume", str(out), "--no-progress"]) == 0
    assert_same_run(out, reference)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "finished" and len(manifest["resumed"]) == 1


@pytest.mark.slow
def test_sigterm_writes_a_checkpoint_and_exits_130(tmp_path):
    args = [*ARGS, "--algo", "bd-pga", "--checkpoint-every", "0"]
    out = tmp_path / "stopped"
    process = start(args, out)
    wait_for_rows(out, 3, process)
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 130
    assert b"SIGTERM" in err and b"--resume" in err
    assert json.loads((out / "manifest.json").read_text())["status"] == "interrupted"
    assert (out / "checkpoint" / "latest.json").exists()
    assert main(["run", "--resume", str(out), "--no-progress"]) == 0
    reference = tmp_path / "reference"
    assert main(["run", *args, "--no-progress", "--out", str(reference)]) == 0
    assert_same_run(out, reference)


def _stopped_run(tmp_path, algo="bd-pga", generations=4, close=True, schedule="sync"):
    """A run stepped by hand, then (``close``) let go of, as a stopped process
    would."""
    small = {"critic_hidden": (32, 32), "critic_batch": 32, "pg_batch": 32}
    config = make_config(
        "smoke",
        task="point-omni",
        algo=algo,
        evaluations=240,
        checkpoint_every=2,
        progress=False,
        schedule=schedule,
        rl=small,  # small critics: these tests check resumes, not learning
    )
    driver = Runner(config, tmp_path / "run")
    for _ in range(generations):
        driver.step()
    if close:
        driver.close()
    return config, driver, tmp_path / "run"


@pytest.mark.parametrize(
    "schedule", ["sync", pytest.param("pipelined", marks=pytest.mark.slow)]
)
def test_resume_in_process_equals_the_uninterrupted_run(tmp_path, schedule):
    """Pipelined: the checkpoint holds the critic already trained for the next
    generation, so a resumed run does not train it again."""
    config, _, folder = _stopped_run(tmp_path, generations=5, schedule=schedule)
    resumed = Runner.resume(folder)
    assert resumed.algorithm.generation == 3  # the checkpoint after generation 3
    assert len(resumed.algorithm.rows) == 4
    # rows written after the checkpoint were dropped from metrics.csv
    assert len(read_metrics(folder / "metrics.csv")["generation"]) == 4
    resumed.run()
    reference = run(config, tmp_path / "reference").algorithm
    assert_same_run(folder, tmp_path / "reference")
    np.testing.assert_array_equal(
        resumed.algorithm.learner.greedy.genomes(), reference.learner.greedy.genomes()
    )
    # a finished run removes its checkpoint (it holds the replay buffer)
    assert not (folder / "checkpoint").exists()


def test_a_checkpoint_holds_the_whole_state(tmp_path):
    _, driver, folder = _stopped_run(tmp_path)
    state = torch.load(folder / "checkpoint" / "gen_000003.pt", weights_only=True)
    assert state["schema"] == checkpoint.SCHEMA
    assert state["buffer"]["size"] == driver.algorithm.buffer.size
    learner = state["learner"]
    for key in ("critic", "critic_target", "critic_optimiser", "greedy",
                "greedy_target", "greedy_optimiser", "generator", "updates"):  # fmt: skip
        assert key in learner
    assert learner["critic_optimiser"]["state"]  # Adam moments, not just weights
    assert len(state["rows"]) == 4


def test_a_truncated_checkpoint_is_refused(tmp_path):
    _, _, folder = _stopped_run(tmp_path)
    path = folder / "checkpoint" / "gen_000003.pt"
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="truncated or corrupted"):
        Runner.resume(folder)


def test_a_checkpoint_of_another_config_is_refused(tmp_path):
    _, _, folder = _stopped_run(tmp_path)
    config = json.loads((folder / "config.json").read_text())
    config["seed"] = 7
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(
        CheckpointError, match=r"another config \(differs in \['seed'\]\)"
    ):
        Runner.resume(folder)


def test_a_checkpoint_of_another_schema_is_refused(tmp_path):
    _, _, folder = _stopped_run(tmp_path)
    latest = folder / "checkpoint" / "latest.json"
    meta = json.loads(latest.read_text())
    latest.write_text(json.dumps({**meta, "schema": 99}))
    with pytest.raises(CheckpointError, match="schema 99"):
        Runner.resume(folder)


def test_the_previous_checkpoint_survives_a_crash_while_writing(tmp_path, monkeypatch):
    _, driver, folder = _stopped_run(tmp_path, close=False)
    before = json.loads((folder / "checkpoint" / "latest.json").read_text())

    def crash(obj, f, *a, **k):
        with open(f, "wb") as out:
            out.write(b"half a checkpoint")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(torch, "save", crash)
    driver.step()
    with pytest.raises(OSError, match="No space"):
        driver.step()  # generation 5's checkpoint fails half-way
    monkeypatch.undo()
    assert json.loads((folder / "checkpoint" / "latest.json").read_text()) == before
    assert sorted(p.name for p in (folder / "checkpoint").iterdir()) == [
        "gen_000003.pt",
        "latest.json",
    ]
    assert Runner.resume(folder).algorithm.generation == 3


def test_resume_without_a_checkpoint_or_of_a_finished_run_is_refused(tmp_path, capsys):
    config = make_config("smoke", task="point-omni", checkpoint_every=0, progress=False)
    driver = Runner(config, tmp_path / "fresh")
    driver.step()
    driver.close()
    with pytest.raises(CheckpointError, match="has no checkpoint"):
        Runner.resume(tmp_path / "fresh")
    run(config, tmp_path / "done")
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--resume", str(tmp_path / "done")])
    assert exit_.value.code == 2 and "already finished" in capsys.readouterr().err


@pytest.mark.slow
def test_rerun_reproduces_a_run_folder(tmp_path, capsys):
    args = [*ARGS, "--algo", "bd-input", "--greedy-actors", "2"]
    assert main(["run", *args, "--no-progress", "--out", str(tmp_path / "a")]) == 0
    assert (
        main(
            [
                "rerun",
                str(tmp_path / "a"),
                "--out",
                str(tmp_path / "b"),
                "--no-progress",
            ]
        )
        == 0
    )
    assert_same_run(tmp_path / "a", tmp_path / "b")
    assert json.loads((tmp_path / "b" / "config.json").read_text()) == json.loads(
        (tmp_path / "a" / "config.json").read_text()
    )


def test_runner_rerun_runs_a_folders_config_again_and_compares_the_code(
    tmp_path, capsys
):
    from bdlab.io import RunFolderError

    config = make_config("smoke", task="point-omni", algo="pga-me", progress=False)
    run(config, tmp_path / "a")
    again = Runner.rerun(tmp_path / "a", tmp_path / "b", workers=1)
    assert again.config == dataclasses.replace(config, workers=1)
    again.run()
    assert_same_run(tmp_path / "a", tmp_path / "b")
    assert capsys.readouterr().err == ""  # same code, same machine
    manifest = tmp_path / "a" / "manifest.json"
    recorded = json.loads(manifest.read_text())
    manifest.write_text(json.dumps({**recorded, "git_sha": "0" * 40}))
    with pytest.raises(RunFolderError, match=r"^--strict-version: git_sha was '0{40}'"):
        Runner.rerun(tmp_path / "a", tmp_path / "c", strict_version=True)
    assert not (tmp_path / "c").exists()  # refused before the folder is claimed
    Runner.rerun(tmp_path / "a", tmp_path / "d").close()
    assert "git_sha was '0000" in capsys.readouterr().err
    manifest.unlink()
    Runner.rerun(tmp_path / "a", tmp_path / "e").close()
    assert "has no manifest.json" in capsys.readouterr().err
    with pytest.raises(RunFolderError, match="holds no run to rerun"):
        Runner.rerun(tmp_path / "nothing", tmp_path / "f")
