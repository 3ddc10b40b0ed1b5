"""Reliability of run folders (issue 14): one run per folder, damaged files,
failures that leave a resumable run, file modes, code and machine versions."""

import errno
import json
import os
import shutil
import signal
import socket
import subprocess
import sys

import numpy as np
import pytest
import torch
from test_resume import assert_same_run, start, wait_for_rows

from bdlab import checkpoint
from bdlab.cli import _parser, main
from bdlab.config import make_config
from bdlab.evaluation import EvaluationError
from bdlab.io import MetricsWriter, RunLock, read_json_object, write_json
from bdlab.manifest import git_state, lock_hash, project_root
from bdlab.runner import RunInterrupted, Runner, run

SMOKE = ["--task", "point-omni", "--budget", "smoke", "--no-progress"]


SMALL_RL = {"critic_hidden": (32, 32), "critic_batch": 32, "pg_batch": 32}
"""Small critics: these tests check files and processes, not learning."""


def smoke(**overrides):
    overrides = {"rl": SMALL_RL, **overrides}
    return make_config("smoke", task="point-omni", progress=False, **overrides)


def cli(args, capsys):
    """``main(args)``'s exit code (SystemExit's included) and its stderr."""
    try:
        code = main(args)
    except SystemExit as exit_:
        code = exit_.code
    return code, capsys.readouterr().err


def dead_pid():
    process = subprocess.Popen(["true"])
    process.wait()
    return process.pid


def write_stale_lock(folder, pid):
    record = {"pid": pid, "host": socket.gethostname(), "since": "earlier"}
    (folder / ".lock").write_text(json.dumps(record))


def stopped(folder, algo="me", generations=2, **overrides):
    """A run stepped ``generations`` times, then let go of (as if killed)."""
    driver = Runner(smoke(algo=algo, checkpoint_every=1, **overrides), folder)
    for _ in range(generations):
        driver.step()
    driver.close()
    return folder


# ------------------------------------------------------------ (2) one run a folder


def test_a_folder_claimed_by_a_starting_run_is_refused_naming_its_pid(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    lock = RunLock(out).acquire("wait")  # a run still setting up: no config.json yet
    code, err = cli(["run", *SMOKE, "--out", str(out)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert f"{str(out)!r} is in use by process {os.getpid()}" in err
    assert sorted(p.name for p in out.iterdir()) == [".lock"]
    lock.release()
    assert main(["run", *SMOKE, "--out", str(out)]) == 0
    assert not (out / ".lock").exists()  # released at the end


def test_a_second_run_or_a_resume_while_a_run_is_going_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    driver = Runner(smoke(evaluations=100, checkpoint_every=1), out)
    driver.step()
    for args in (["run", *SMOKE, "--out", str(out)], ["run", "--resume", str(out)]):
        code, err = cli(args, capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1
        assert f"is in use by process {os.getpid()}" in err, args
    driver.run()
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + driver.algorithm.generation + 1  # no interleaved rows
    assert json.loads((out / "manifest.json").read_text())["status"] == "finished"


def test_a_stale_lock_of_a_dead_process_is_named_and_taken_over(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    pid = dead_pid()
    write_stale_lock(out, pid)
    code, err = cli(["run", *SMOKE, "--out", str(out)], capsys)
    assert code == 0
    assert f"left by process {pid} on {socket.gethostname()}" in err
    assert "no longer runs" in err and not (out / ".lock").exists()


def test_a_resume_takes_over_the_stale_lock_of_a_killed_run(tmp_path, capsys):
    folder = stopped(tmp_path / "run")
    pid = dead_pid()
    write_stale_lock(folder, pid)
    code, err = cli(["run", "--resume", str(folder), "--no-progress"], capsys)
    assert code == 0 and f"left by process {pid}" in err


@pytest.mark.slow
def test_two_processes_one_folder_then_kill_and_resume(tmp_path, capsys):
    args = [*SMOKE[:-1], "--algo", "pga-me", "--evaluations", "400"]
    out = tmp_path / "run"
    process = start(args, out)
    wait_for_rows(out, 2, process)
    code, err = cli(["run", *args, "--no-progress", "--out", str(out)], capsys)
    assert code == 2 and f"in use by process {process.pid}" in err
    code, err = cli(["run", "--resume", str(out)], capsys)
    assert code == 2 and f"in use by process {process.pid}" in err
    process.send_signal(signal.SIGKILL)
    process.wait()
    code, err = cli(["run", "--resume", str(out), "--no-progress"], capsys)
    assert code == 0 and f"left by process {process.pid}" in err
    reference = tmp_path / "reference"
    assert main(["run", *args, "--no-progress", "--out", str(reference)]) == 0
    assert_same_run(out, reference)


def test_the_lock_is_released_when_a_run_fails_or_is_interrupted(tmp_path):
    class Stop:  # SIGTERM arrives during generation 1
        def __init__(self, inner):
            self.inner, self.calls = inner, 0

        def __call__(self, genomes, seeds, collect=True):
            self.calls += 1
            if self.calls == 2:
                os.kill(os.getpid(), signal.SIGTERM)
            return self.inner(genomes, seeds, collect)

        def close(self):
            self.inner.close()

    driver = Runner(smoke(evaluations=100), tmp_path / "a")
    driver.algorithm.evaluator = Stop(driver.algorithm.evaluator)
    with pytest.raises(RunInterrupted, match="SIGTERM received"):
        driver.run()
    assert not (tmp_path / "a" / ".lock").exists()
    assert Runner.resume(tmp_path / "a").algorithm.generation == 1


# ------------------------------------------------------------ (3) damaged files

DAMAGE = {
    "random bytes": lambda text: np.random.default_rng(0).bytes(300),
    "cut in half": lambda text: text[: len(text) // 2],
    "empty": lambda text: b"",
    "a JSON list": lambda text: b"[1, 2, 3]\n",
}


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """One stopped run (a checkpoint after generation 1), copied by each test."""
    with pytest.MonkeyPatch.context() as patch:  # the centroid cache, as conftest's
        patch.setenv("BDLAB_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))
        return stopped(tmp_path_factory.mktemp("template") / "run")


@pytest.mark.parametrize("damage", DAMAGE)
@pytest.mark.parametrize("name", ["config.json", "manifest.json"])
@pytest.mark.parametrize("command", ["resume", "rerun"])
def test_a_damaged_file_is_one_clear_line(
    command, name, damage, template, tmp_path, capsys
):
    folder = tmp_path / "run"
    shutil.copytree(template, folder)
    path = folder / name
    path.write_bytes(DAMAGE[damage](path.read_bytes()))
    if command == "resume":
        args = ["run", "--resume", str(folder)]
    else:
        args = ["rerun", str(folder), "--out", str(tmp_path / "new")]
    code, err = cli(args, capsys)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err and f"{path}" in err and "damaged" in err
    assert not (tmp_path / "new").exists()


def test_a_deleted_manifest_is_named_as_missing_not_as_unwritable(
    template, tmp_path, capsys
):
    folder = tmp_path / "run"
    shutil.copytree(template, folder)
    (folder / "manifest.json").unlink()
    code, err = cli(["run", "--resume", str(folder)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert f"{folder / 'manifest.json'} (the run's manifest) is missing" in err
    assert "cannot write" not in err and "new --out" in err


@pytest.mark.parametrize("damage", DAMAGE)
def test_a_damaged_latest_json_is_one_clear_line(damage, template, tmp_path, capsys):
    folder = tmp_path / "run"
    shutil.copytree(template, folder)
    latest = folder / "checkpoint" / "latest.json"
    latest.write_bytes(DAMAGE[damage](latest.read_bytes()))
    code, err = cli(["run", "--resume", str(folder)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "damaged" in err and "refusing it" in err


def test_read_json_object_names_what_is_wrong(tmp_path):
    path = tmp_path / "x.json"
    path.write_text('{"a": 1}')
    assert read_json_object(path, "x") == {"a": 1}
    path.write_text('"text"')
    with pytest.raises(ValueError, match=r"x\.json \(the x\) is damaged: .* JSON str"):
        read_json_object(path, "the x")


# ------------------------------------------------------------ (5) leftovers


def test_a_folder_with_run_files_but_no_config_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.csv").write_text("generation,old\n0,1\n")
    code, err = cli(["run", *SMOKE, "--out", str(out)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "is not empty (it holds metrics.csv)" in err and "no config.json" in err
    assert (out / "metrics.csv").read_text() == "generation,old\n0,1\n"
    assert sorted(p.name for p in out.iterdir()) == ["metrics.csv"]


def test_a_run_killed_while_writing_its_first_file_leaves_a_usable_folder(
    tmp_path, capsys
):
    out = tmp_path / "run"
    out.mkdir()
    (out / ".config.json.0a1b2c3d.tmp").write_text('{"task": "po')
    write_stale_lock(out, dead_pid())
    code, err = cli(["run", *SMOKE, "--out", str(out)], capsys)
    assert code == 0, err
    assert not (out / ".config.json.0a1b2c3d.tmp").exists()


# ------------------------------------------------------------ (6) -1e3


@pytest.mark.parametrize(
    "values, parsed",
    [
        (["-1e3", "1e3", "-1", "1"], [-1000.0, 1000.0, -1.0, 1.0]),
        (["-4", "4", "-.5", "2.5E-3"], [-4.0, 4.0, -0.5, 0.0025]),
        (["-2.5E-3", "1", "-1E+2", "-7."], [-0.0025, 1.0, -100.0, -7.0]),
    ],
)
def test_negative_numbers_in_scientific_notation_are_values(values, parsed):
    args = _parser().parse_args(["run", "--descriptor-bounds", *values])
    assert args.descriptor_bounds == parsed


def test_descriptor_bounds_in_scientific_notation_reach_the_config(tmp_path):
    out = tmp_path / "run"
    args = [*SMOKE, "--descriptor-bounds", "-1e3", "1e3", "-1", "1"]
    assert main(["run", *args, "--out", str(out)]) == 0
    bounds = json.loads((out / "config.json").read_text())["descriptor_bounds"]
    assert bounds == [[-1000.0, 1000.0], [-1.0, 1.0]]


def test_an_empty_out_is_refused(capsys):
    code, err = cli(["run", *SMOKE, "--out", ""], capsys)
    assert code == 2 and "an empty path is not a folder" in err


# ------------------------------------------------------------ (7) failures


def test_a_full_disk_records_failed_and_resumes_to_the_same_run(
    tmp_path, monkeypatch, capsys
):
    def full(self, row):
        raise OSError(errno.ENOSPC, "No space left on device", str(self.path))

    out = tmp_path / "run"
    with monkeypatch.context() as patch:
        patch.setattr(MetricsWriter, "append", full)
        code, err = cli(["run", *SMOKE, "--out", str(out)], capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1
    assert "No space left on device" in err
    assert (
        f"resumed from generation 0 once the cause is fixed: bdlab run --resume {out}"
        in err
    )  # noqa: E501
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "failed" and "No space left" in manifest["error"]
    assert manifest["resumable_from"] == 0 and not (out / ".lock").exists()
    assert main(["run", "--resume", str(out), "--no-progress"]) == 0
    assert main(["run", *SMOKE, "--out", str(tmp_path / "reference")]) == 0
    assert_same_run(out, tmp_path / "reference")
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "finished" and "error" not in manifest
    assert manifest["resumed"][0]["previous_status"] == "failed"


class _Dying:
    """An evaluator whose workers keep dying from generation ``at`` on."""

    def __init__(self, inner, at):
        self.inner, self.at, self.calls = inner, at, 0

    def __call__(self, genomes, seeds, collect=True):
        self.calls += 1
        if self.calls > self.at:
            raise EvaluationError("evaluation workers died 3 times in a row")
        return self.inner(genomes, seeds, collect)

    def close(self):
        self.inner.close()


@pytest.mark.parametrize("algo, resumable", [("me", 2), ("pga-me", 0)])
def test_dying_workers_record_failed_and_keep_a_consistent_checkpoint(
    algo, resumable, tmp_path
):
    # default checkpoint_every (10): the checkpoint after generation 0, and for
    # me (nothing changed before the evaluation) one at the failure itself
    config = smoke(algo=algo, evaluations=100)
    driver = Runner(config, tmp_path / "run")
    driver.algorithm.evaluator = _Dying(driver.algorithm.evaluator, at=3)
    with pytest.raises(EvaluationError, match="generation 3: evaluation workers died"):
        driver.run()
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["status"] == "failed" and "workers died" in manifest["error"]
    assert manifest["resumable_from"] == resumable
    assert f"resumed from generation {resumable}" in driver.failure_note
    resumed = Runner.resume(tmp_path / "run")
    assert resumed.algorithm.generation == resumable
    resumed.run()
    run(config, tmp_path / "reference")
    assert_same_run(tmp_path / "run", tmp_path / "reference")


def test_a_disk_too_full_for_any_checkpoint_says_to_start_again(
    tmp_path, monkeypatch, capsys
):
    def full(obj, f, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", full)
    out = tmp_path / "run"
    code, err = cli(["run", *SMOKE, "--algo", "pga-me", "--out", str(out)], capsys)
    assert code == 1 and len(err.strip().splitlines()) == 1
    assert "no checkpoint could be written" in err and "new --out" in err
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "failed" and manifest["resumable_from"] is None
    monkeypatch.undo()
    code, err = cli(["run", "--resume", str(out)], capsys)
    assert code == 2 and "start it again with a new --out" in err


KILLED_IN_FIRST_CHECKPOINT = """
import os, signal, sys
import torch
from bdlab.runner import Runner
from bdlab.config import make_config

def killed(obj, f, *a, **k):
    with open(f, "wb") as out:
        out.write(b"half a checkpoint")
    os.kill(os.getpid(), signal.SIGKILL)

torch.save = killed
config = make_config("smoke", task="point-omni", algo="pga-me", progress=False)
Runner(config, sys.argv[1]).run()
"""


@pytest.mark.slow
def test_a_kill_during_the_first_checkpoint_says_what_to_do(tmp_path, capsys):
    out = tmp_path / "run"
    process = subprocess.run(
        [sys.executable, "-c", KILLED_IN_FIRST_CHECKPOINT, str(out)],
        capture_output=True,
    )
    assert process.returncode == -signal.SIGKILL, process.stderr
    assert (out / "config.json").exists() and (out / ".lock").exists()
    code, err = cli(["run", "--resume", str(out)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "stopped before its first checkpoint was complete" in err
    assert "start it again with a new --out" in err
    code, err = cli(["run", *SMOKE, "--out", str(out)], capsys)
    assert code == 2 and "already holds a run" in err
    assert not list((out / "checkpoint").glob(".*.tmp"))  # the half file: gone


def test_the_first_checkpoint_comes_after_generation_0(tmp_path):
    config = smoke(evaluations=100)
    assert config.checkpoint_every == 10  # the default
    driver = Runner(config, tmp_path / "run")
    driver.step()
    driver.close()  # as if killed after the initial population
    assert checkpoint.latest_generation(tmp_path / "run") == 0
    resumed = Runner.resume(tmp_path / "run")
    assert resumed.algorithm.generation == 0
    resumed.run()
    run(config, tmp_path / "reference")
    assert_same_run(tmp_path / "run", tmp_path / "reference")


# ------------------------------------------------------------ (8) code versions


def _edit_manifest(folder, **changes):
    path = folder / "manifest.json"
    write_json(path, {**json.loads(path.read_text()), **changes})


def test_resume_warns_when_the_code_differs_and_records_each_resume(
    template, tmp_path, capsys
):
    folder = tmp_path / "run"
    shutil.copytree(template, folder)
    _edit_manifest(folder, git_sha="0" * 40, lock_sha256="f" * 64)
    code, err = cli(["run", "--resume", str(folder), "--no-progress"], capsys)
    assert code == 0
    assert f"warning: git_sha was '{'0' * 40}' for {folder}" in err
    assert "warning: lock_sha256 was" in err and "results may differ" in err
    manifest = json.loads((folder / "manifest.json").read_text())
    (record,) = manifest["resumed"]
    assert manifest["git_sha"] == "0" * 40  # the run's own, kept
    assert record["git_sha"] == git_state(project_root())["git_sha"]
    assert record["lock_sha256"] == lock_hash(project_root())
    assert record["generation"] == 1 and record["cpu_model"]


def test_strict_version_refuses_a_resume_on_other_code(template, tmp_path, capsys):
    folder = tmp_path / "run"
    shutil.copytree(template, folder)
    _edit_manifest(folder, git_dirty="surely not")
    before = (folder / "manifest.json").read_bytes()
    code, err = cli(["run", "--resume", str(folder), "--strict-version"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "--strict-version: git_dirty was 'surely not'" in err
    assert (folder / "manifest.json").read_bytes() == before
    assert not (folder / ".lock").exists()
    code, err = cli(["run", *SMOKE, "--strict-version"], capsys)
    assert code == 2 and "--strict-version applies to --resume only" in err


# ------------------------------------------------------------ (10) file modes


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600)])
def test_files_written_atomically_get_the_mode_of_a_plain_open(umask, mode, tmp_path):
    previous = os.umask(umask)
    try:
        write_json(tmp_path / "a.json", {"a": 1})
        MetricsWriter(tmp_path / "metrics.csv").append({"a": 1})
    finally:
        os.umask(previous)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == mode
    assert (tmp_path / "metrics.csv").stat().st_mode & 0o777 == mode


def test_every_file_of_a_run_folder_has_one_mode(tmp_path):
    previous = os.umask(0o022)
    try:
        run(smoke(keep_checkpoint=True), tmp_path / "run")
    finally:
        os.umask(previous)
    files = [p for p in (tmp_path / "run").rglob("*") if p.is_file()]
    assert {p.stat().st_mode & 0o777 for p in files} == {0o644}, files
    names = {p.name for p in files}
    assert {"config.json", "manifest.json", "metrics.csv", "latest.json"} <= names


# ------------------------------------------------------------ (11) machines


def test_the_manifest_records_the_machine(tmp_path):
    run(smoke(algo="pga-me"), tmp_path / "run")
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["cpu_model"]
    assert manifest["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    threads = manifest["threads"]
    assert threads["torch"] == torch.get_num_threads()
    assert threads["rl.torch_threads"] == 1
    assert set(threads) == {"torch", "rl.torch_threads", "OMP_NUM_THREADS",
                            "MKL_NUM_THREADS"}  # fmt: skip


def test_the_manifest_never_imports_torch():
    code = (
        "import sys; from bdlab.manifest import manifest; "
        "m = manifest({'rl': {'torch_threads': 1}}, 1); "
        "assert 'torch' not in sys.modules, 'torch imported'; "
        "assert m['torch_cpu_capability'] is None and m['cpu_model']"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


MACHINE_WARNING = (
    "results may differ in the last digits: torch's float arithmetic differs "
    "between CPU instruction sets"
)


@pytest.mark.parametrize("command", ["resume", "rerun"])
def test_another_machine_is_a_warning(command, template, tmp_path, capsys):
    folder = tmp_path / "run"
    shutil.copytree(template, folder)
    _edit_manifest(folder, cpu_model="Some Other CPU", torch_cpu_capability="SSE2")
    if command == "resume":
        args = ["run", "--resume", str(folder), "--no-progress", "--strict-version"]
    else:
        args = ["rerun", str(folder), "--out", str(tmp_path / "b"), "--no-progress"]
    code, err = cli(args, capsys)
    assert code == 0  # a machine's difference is never refused
    assert "cpu_model was 'Some Other CPU'" in err
    assert "torch_cpu_capability was 'SSE2'" in err
    assert err.count(MACHINE_WARNING) == 2


def resume_and_check_cpu(folder, before: float) -> dict:
    """Resume ``folder`` to the end and check its manifest's cpu_s: the
    ``before`` seconds plus this session's. The resume counts from the end of
    its set-up, so the total lies between the session with and without it
    (give or take 0.2 s: ``before`` and the total are each rounded to 0.1 s,
    and the clock ticks in 0.01 s)."""
    from bdlab.manifest import process_cpu_s

    start = process_cpu_s()
    resumed = Runner.resume(folder)
    opened = process_cpu_s()
    resumed.run()
    end = process_cpu_s()
    manifest = json.loads((folder / "manifest.json").read_text())
    total = manifest["cpu_s"]
    assert before + (end - opened) - 0.2 <= total <= before + (end - start) + 0.2
    assert resumed.algorithm.rows[-1]["evaluations"] == 100
    return manifest


def test_the_manifest_records_cpu_seconds_across_a_resume(tmp_path):
    """cpu_s: the run's CPU time, summed over the sessions of a resumed run."""
    folder = tmp_path / "run"
    driver = Runner(smoke(algo="pga-me", evaluations=100), folder)
    for _ in range(2):
        driver.step()
    with pytest.raises(RunInterrupted):
        driver._interrupt("SIGTERM")
    driver.close()
    first = json.loads((folder / "manifest.json").read_text())["cpu_s"]
    assert first > 0
    resume_and_check_cpu(folder, first)  # the first session's CPU plus this one's


def test_cpu_seconds_survive_a_kill_through_the_checkpoint(tmp_path):
    """A run killed without a word (SIGKILL, a session's end) wrote no cpu_s to
    its manifest; its checkpoint carries the CPU spent to reach it, so the
    resumed run counts that work too (and the work redone after it once)."""
    import torch

    from bdlab.manifest import recorded_cpu_s

    folder = tmp_path / "run"
    driver = Runner(smoke(algo="pga-me", evaluations=100), folder)
    for _ in range(2):
        driver.step()
    saved = torch.load(driver.checkpoint(), weights_only=True)["cpu_s"]
    driver.close()  # no interrupt: the manifest still says "running", no cpu_s
    assert json.loads((folder / "manifest.json").read_text())["status"] == "running"
    assert saved > 0
    manifest = resume_and_check_cpu(folder, saved)
    assert manifest["resumed"][0]["cpu_s_before"] == saved
    assert recorded_cpu_s(manifest) == manifest["cpu_s"]


@pytest.mark.slow
def test_a_checkpoint_counts_the_cpu_of_live_evaluation_workers(tmp_path):
    """A pool's workers live until the run ends, and the OS counts a child's
    CPU only once it has ended: the checkpoint (all a kill leaves) must count
    the episodes the workers ran from their own reports."""
    import torch

    config = make_config("smoke", task="walker", progress=False, workers=2)
    driver = Runner(config, tmp_path / "run")
    try:
        driver.step()
        workers = driver.algorithm.evaluator.worker_cpu_s
        saved = torch.load(driver.checkpoint(), weights_only=True)["cpu_s"]
    finally:
        driver.close()
    assert workers > 0.1  # walker episodes of the initial population
    assert saved >= workers


def test_recorded_cpu_seconds_are_none_where_a_resume_lost_them():
    from bdlab.manifest import recorded_cpu_s

    def resumed(*records):
        return {"cpu_s": 100.0, "resumed": list(records)}

    assert recorded_cpu_s({"cpu_s": 100.0}) == 100.0  # never resumed
    assert recorded_cpu_s({}) is None  # predates the record
    assert recorded_cpu_s(resumed({"cpu_s_before": 40.0})) == 100.0
    assert recorded_cpu_s(resumed({"cpu_s_before": None})) is None
    # an older bdlab's resumes: a clean stop had counted the session before
    assert recorded_cpu_s(resumed({"previous_status": "interrupted"})) == 100.0
    for status in ("running", "failed"):  # after a kill or a failure: lost
        assert recorded_cpu_s(resumed({"previous_status": status})) is None
    assert (
        recorded_cpu_s(resumed({"cpu_s_before": 40.0}, {"previous_status": "running"}))
        is None
    )


def test_the_final_archive_is_saved_anew_where_no_snapshot_or_no_hard_link(
    tmp_path, monkeypatch
):
    import os

    from bdlab.archive import Archive, GridArchive
    from bdlab.runner import save_final_archive

    archive = GridArchive(resolution=4, descriptor_dim=2, genome_dim=3)
    save_final_archive(archive, tmp_path, 100)  # no archive_100.npz: saved anew
    assert Archive.load(tmp_path / "archive_final.npz").filled_cells == 0
    archive.save(tmp_path / "archive_100.npz")
    (tmp_path / "archive_final.npz").unlink()

    def no_links(*args):
        raise OSError("this file system has no hard links")

    monkeypatch.setattr(os, "link", no_links)
    save_final_archive(archive, tmp_path, 100)
    final = tmp_path / "archive_final.npz"
    assert final.is_file() and not final.samefile(tmp_path / "archive_100.npz")
    assert Archive.load(final).n_cells == 16
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


KILLED_WHILE_REMOVING_THE_CHECKPOINT = """
import os, signal, sys
from bdlab import runner
from bdlab.config import make_config

def kill_instead(path, *args, **kwargs):  # kill -9 lands on this line
    print(path, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)

runner.shutil.rmtree = kill_instead
config = make_config("smoke", task="point-omni", progress=False, evaluations=60)
runner.Runner(config, sys.argv[1]).run()
"""


@pytest.mark.slow
def test_a_kill_in_the_last_write_window_never_loses_a_finished_run(tmp_path):
    """kill -9 while a finished run removes its checkpoint leaves it
    finished (the manifest is written first), so ``bdlab ablate`` keeps it
    (before that line a kill leaves it resumable, never 'restart', which
    ablate would delete and recompute)."""
    from bdlab.ablation.jobs import job_state

    folder = tmp_path / "a"
    done = subprocess.run(
        [sys.executable, "-c", KILLED_WHILE_REMOVING_THE_CHECKPOINT, str(folder)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == -signal.SIGKILL, done.stderr
    assert done.stdout.strip() == str(folder / "checkpoint")
    manifest = read_json_object(folder / "manifest.json", "the manifest")
    assert manifest["status"] == "finished"
    assert (folder / "archive_final.npz").exists()

    class Job:  # what job_state reads of a job
        def folder(self, runs_dir):
            return folder

    config = make_config("smoke", task="point-omni", progress=False, evaluations=60)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("bdlab.ablation.jobs.job_config", lambda job: config)
        assert job_state(Job(), tmp_path) == "finished"
