"""Hostile inputs (issue 51): each is refused in one clear line, or harmless.

Symbolic links inside run, report and init folders are never followed;
user text is escaped in a report's HTML; no accepted run needs more than
about 1e9 env steps or 64 GiB; ablation files that are not text, repeat a
task or nest too deep are refused; JSON read back is bounded in depth and
checkpoints are checked for their layout; a full disk, a read-only folder,
a damaged report or archive file is one line; a second ``bdlab ablate`` on
one runs folder is refused naming the first one's PID.
"""

import errno
import json
import os
from pathlib import Path

import nbformat
import numpy as np
import pytest
import torch

from bdlab import checkpoint, io
from bdlab.ablation import AblationError, load_ablation
from bdlab.ablation.file import MAX_SEEDS, parse_seeds
from bdlab.ablation.publish import export_html, update_index
from bdlab.checkpoint import CheckpointError
from bdlab.cli import main
from bdlab.config import (
    BUDGETS,
    MAX_MEMORY_BYTES,
    ConfigError,
    make_config,
)
from bdlab.io import RunFolderError, lock_runs_folder, read_json_object
from bdlab.runner import Runner

SMOKE = ["--task", "point-omni", "--budget", "smoke", "--no-progress"]


def _stopped(tmp_path, name="run", **settings) -> Path:
    """A run folder stopped after generation 1 (checkpointed every generation)."""
    config = make_config(
        "smoke", task="point-omni", checkpoint_every=1, progress=False, workers=1,
        **settings,
    )  # fmt: skip
    runner = Runner(config, tmp_path / name)
    runner.step()
    runner.step()
    runner.close()
    return tmp_path / name


def _one_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    assert len(lines) == 1, text
    assert "Traceback" not in text
    return lines[0]


def _exit(argv, capsys) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as stop:
        code = stop.code
    return code, _one_line(capsys.readouterr().err)


# ------------------------------------------------------------------ symlinks


def test_a_lock_symlink_is_refused_and_its_target_untouched(tmp_path, capsys):
    folder = _stopped(tmp_path)
    outside = tmp_path / "precious.txt"
    outside.write_text("keep me\n")
    (folder / ".lock").symlink_to(outside)
    code, line = _exit(["run", "--resume", str(folder), "--no-progress"], capsys)
    assert code == 2 and "is a symbolic link" in line and ".lock" in line
    assert outside.read_text() == "keep me\n"
    fresh = tmp_path / "fresh"  # a new run into a folder holding only the link
    fresh.mkdir()
    (fresh / ".lock").symlink_to(outside)
    code, line = _exit(["run", *SMOKE, "--out", str(fresh)], capsys)
    assert code == 2 and "symbolic link" in line
    assert outside.read_text() == "keep me\n"
    assert sorted(p.name for p in fresh.iterdir()) == [".lock"]


def test_a_checkpoint_symlink_is_refused_and_nothing_outside_is_touched(tmp_path):
    folder = _stopped(tmp_path)
    outside = tmp_path / "elsewhere"
    (folder / "checkpoint").rename(outside)
    (folder / "checkpoint").symlink_to(outside)
    debris = outside / ".gen_000009.pt.0123abcd.tmp"  # named like debris
    debris.write_bytes(b"someone's file")
    with pytest.raises(CheckpointError, match="checkpoint is a symbolic link"):
        Runner.resume(folder)
    assert debris.read_bytes() == b"someone's file"
    with pytest.raises(CheckpointError, match="symbolic link"):
        checkpoint.save(folder, {"generation": 9})
    assert checkpoint.latest_generation(folder) is None
    assert sorted(p.name for p in outside.iterdir()) == sorted(
        ["latest.json", "gen_000001.pt", debris.name]
    )


@pytest.mark.slow
def test_slim_refuses_a_metrics_symlink_and_copies_nothing_it_points_to(tmp_path):
    from bdlab.slim import SlimError, slim_runs

    config = make_config("smoke", task="point-omni", progress=False, workers=1)
    Runner(config, tmp_path / "runs" / "a").run()
    secret = tmp_path / "secret.txt"
    secret.write_text("password\n")
    metrics = tmp_path / "runs" / "a" / "metrics.csv"
    metrics.unlink()
    metrics.symlink_to(secret)
    with pytest.raises(SlimError, match=r"metrics.csv is a symbolic link"):
        slim_runs(tmp_path / "runs", tmp_path / "slim", log=lambda _: None)
    copies = (
        list((tmp_path / "slim").rglob("*")) if (tmp_path / "slim").exists() else []
    )
    assert not [p for p in copies if p.is_file() and p.read_bytes() == b"password\n"]


def test_init_refuses_to_write_through_a_dangling_symlink(tmp_path, capsys):
    lab = tmp_path / "lab"
    (lab / "notebooks").mkdir(parents=True)
    target = tmp_path / "outside.py"
    (lab / "notebooks" / "run_experiment.py").symlink_to(target)
    code, line = _exit(["init", str(lab)], capsys)
    assert code == 1 and "run_experiment.py is a symbolic link" in line
    assert not target.exists()
    linked = tmp_path / "lab2"
    linked.mkdir()
    (linked / "ablations").symlink_to(tmp_path / "nowhere")
    code, line = _exit(["init", str(linked)], capsys)
    assert code == 1 and "ablations is a symbolic link" in line
    assert not (tmp_path / "nowhere").exists()


def test_json_and_metrics_are_never_read_through_a_symlink(tmp_path):
    (tmp_path / "real.json").write_text("{}")
    (tmp_path / "config.json").symlink_to(tmp_path / "real.json")
    with pytest.raises(RunFolderError, match="config.json is a symbolic link"):
        read_json_object(tmp_path / "config.json", "the run's config")
    (tmp_path / "real.csv").write_text("a\n1\n")
    (tmp_path / "metrics.csv").symlink_to(tmp_path / "real.csv")
    with pytest.raises(RunFolderError, match="symbolic link"):
        io.read_metrics(tmp_path / "metrics.csv")
    with pytest.raises(RunFolderError, match="symbolic link"):
        io.MetricsWriter(tmp_path / "metrics.csv").append({"a": 2})
    assert (tmp_path / "real.csv").read_text() == "a\n1\n"


# ------------------------------------------------------------------ HTML


def test_report_html_escapes_the_description_and_labels():
    attack = "<script>alert('description')</script><img src=x onerror=alert(1)>"
    label = "<iframe src=javascript:alert(2)></iframe>"
    nb = nbformat.v4.new_notebook()
    cell = nbformat.v4.new_code_cell("")
    cell.outputs = [
        nbformat.v4.new_output(
            "display_data",
            data={
                "text/markdown": f"**ablation**: {attack}\n\n| arm |\n|---|\n| {label} |"
            },
        ),
        nbformat.v4.new_output("display_data", data={"text/html": f"<p>{label}</p>"}),
    ]
    nb.cells = [nbformat.v4.new_markdown_cell(f"# Report\n\n{attack}"), cell]
    html = export_html(nb)
    for dangerous in ("<script>alert", '<img src="x"', "onerror=", "<iframe"):
        assert dangerous not in html
    assert "&lt;script&gt;alert('description')&lt;/script&gt;" in html
    assert "<strong>ablation</strong>" in html and "<table>" in html  # kept


# ------------------------------------------------------------------ limits


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--evaluations", "1000000000"], "env steps, more than bdlab allows"),
        (["--evaluations", "10000001"], "env steps, more than bdlab allows"),
        (["--n-cells", "10000000", "--cvt-samples", "100000000"],
         "cvt_samples = 100000000 is more than bdlab allows"),
        (["--n-cells", "5000000", "--cvt-samples", "10000000"],
         "the archive's genomes (n_cells x policy_hidden)"),
        (["--evaluations", "1000000", "--initial-population", "1000000"],
         "a generation's genomes (batch_size or initial_population"),
        (["--task", "ant", "--algo", "pga-me", "--evaluations", "1000000",
          "--buffer-capacity", "1000000000"], "the replay buffer (rl.buffer_capacity)"),
        (["--algo", "pga-me", "--critic-steps", "1000000", "--critic-batch",
          "1000000"], "rl.critic_steps x rl.critic_batch"),
        (["--policy-hidden", "100000"], "policy_hidden = (100000,) is more than"),
        (["--algo", "pga-me", "--critic-hidden", "100000", "100000"],
         "rl.critic_hidden = (100000, 100000) is more than"),
        (["--descriptor-bounds", "-1e308", "1e308", "-1e308", "1e308"],
         "overflows to infinity"),
        (["--seed", "4294967296"], "a seed is an integer from 0 to 4,294,967,295"),
        (["--workers", "5000"], "a run uses at most 4,096 cores"),
    ],
)  # fmt: skip
def test_a_run_past_the_limits_is_refused_in_one_line(flags, message, capsys):
    from bdlab.cli import run_config

    with pytest.raises(SystemExit) as stop:  # built, never run
        run_config([*SMOKE, *flags])
    line = _one_line(capsys.readouterr().err)
    assert stop.value.code == 2 and message in line, line
    assert "never finish" not in line or "seed" not in flags[0]


def test_the_limits_say_what_is_allowed_for_seeds_and_workers():
    for settings in ({"seed": 2**32}, {"workers": 4097}):
        with pytest.raises(ConfigError) as err:
            make_config("smoke", task="point-omni", **settings)
        assert "never finish" not in str(err.value)


@pytest.mark.parametrize("budget", list(BUDGETS))
def test_every_budget_of_every_task_and_algo_is_inside_the_limits(budget):
    from bdlab.config import ALGORITHM_SPECS
    from bdlab.tasks import TASKS

    for task in TASKS:
        for algo in ALGORITHM_SPECS:
            config = make_config(budget, task=task, algo=algo)
            assert sum(config.memory_estimate().values()) < MAX_MEMORY_BYTES / 16


def test_ablate_refuses_a_billion_seeds_in_one_line(tmp_path, capsys):
    code, line = _exit(
        ["ablate", "contrastive_only", "--budget", "smoke", "--task", "point-omni",
         "--seeds", "1000000000", "--runs-dir", str(tmp_path / "runs")],
        capsys,
    )  # fmt: skip
    assert code == 2
    assert f"an ablation has at most {MAX_SEEDS:,} seeds" in line
    assert "never finish" not in line


# ------------------------------------------------------------------ ablation files

ABLATION = """name = "hostile"
tasks = {tasks}
seeds = {seeds}
budget = "smoke"
baseline = "me"

[arms.me]
algo = "me"
"""


def _ablation(tmp_path, tasks='["point-omni"]', seeds="[0]") -> Path:
    path = tmp_path / "hostile.toml"
    path.write_text(ABLATION.format(tasks=tasks, seeds=seeds))
    return path


def test_an_ablation_listing_a_task_twice_is_refused(tmp_path):
    path = _ablation(tmp_path, tasks='["point-omni", "point-omni"]')
    with pytest.raises(AblationError, match=r"line 2: tasks lists task point-omni"):
        load_ablation(path)
    ablation = load_ablation(_ablation(tmp_path))
    with pytest.raises(AblationError, match="more than once"):
        ablation.with_overrides(tasks=["point-omni", "point-omni"])


def test_a_binary_or_non_utf8_ablation_file_is_one_line(tmp_path):
    path = tmp_path / "binary.toml"
    path.write_bytes(b'name = "x"\n\xff\xfe\x00garbage')
    with pytest.raises(AblationError, match="not a text file"):
        load_ablation(path)
    path.write_bytes(os.urandom(256) + b"\x00")
    with pytest.raises(AblationError, match="not a text file"):
        load_ablation(path)
    path.write_bytes(b'name = "x"\x00\n')
    with pytest.raises(AblationError, match="NUL"):
        load_ablation(path)


def test_seeds_nested_50000_deep_are_one_line(tmp_path):
    path = _ablation(tmp_path, seeds="[" * 50_000 + "0" + "]" * 50_000)
    with pytest.raises(AblationError, match="nest too deep"):
        load_ablation(path)
    path = _ablation(tmp_path, seeds="[" * 40 + "0" + "]" * 40)
    with pytest.raises(AblationError) as err:
        load_ablation(path)
    assert len(str(err.value)) < 400 and "integers in [0, 2**32)" in str(err.value)


@pytest.mark.parametrize(
    ("text", "message"),
    [("a,b", "'a' is not a seed"), ("0,0", "seed 0 more than once"),
     ("", "'' is not a seed"), ("1,-2", "'-2' is not a seed"),
     (",".join(map(str, range(MAX_SEEDS + 1))), "at most 1,000 seeds")],
)  # fmt: skip
def test_report_seeds_are_parsed_in_one_line(text, message):
    with pytest.raises(AblationError, match=message):
        parse_seeds(text)
    assert parse_seeds(" 0, 1,2") == [0, 1, 2]


# ------------------------------------------------------------------ JSON, checkpoints


@pytest.mark.parametrize("name", ["config.json", "manifest.json", "latest.json"])
def test_deeply_nested_json_is_one_line_on_resume(name, tmp_path, capsys):
    folder = _stopped(tmp_path)
    path = folder / ("checkpoint/" + name if name == "latest.json" else name)
    path.write_text('{"a": ' + "[" * 100_000 + "]" * 100_000 + "}")
    code, line = _exit(["run", "--resume", str(folder), "--no-progress"], capsys)
    assert code == 2 and "nests lists or objects more than 64 deep" in line
    assert name in line


def test_json_depth_is_bounded_without_recursion():
    deep = []
    for _ in range(100):
        deep = [deep]
    assert io.json_depth_exceeded(deep) and not io.json_depth_exceeded([[[]]])
    with pytest.raises(ValueError, match="more than 64 deep"):
        io.loads_json(json.dumps(deep), "it")
    assert io.loads_json('{"a": [1, {"b": 2}]}', "it") == {"a": [1, {"b": 2}]}


def _forge(folder: Path, state) -> None:
    """Replace the newest checkpoint with ``state``, its digest recorded."""
    latest = folder / "checkpoint" / "latest.json"
    meta = json.loads(latest.read_text())
    path = folder / "checkpoint" / meta["file"]
    torch.save(state, path)
    latest.write_text(json.dumps({**meta, "sha256": checkpoint._sha256(path)}))


def test_crafted_checkpoints_with_the_right_digest_are_one_line(tmp_path, capsys):
    folder = _stopped(tmp_path)
    path = (
        folder
        / "checkpoint"
        / json.loads((folder / "checkpoint" / "latest.json").read_text())["file"]
    )
    good = torch.load(path, weights_only=True)
    forgeries = {
        "a list": [1, 2, 3],
        "no learner": {k: v for k, v in good.items() if k != "learner"},
        "archive.genomes is a str": {**good, "archive": {**good["archive"], "genomes": "x"}},
        "learner.critic is not a list of tensors": {
            **good, "learner": {**good["learner"], "critic": [1, 2]}},
        "no buffer.size": {**good, "buffer": {"obs": torch.zeros(1)}},
        "rows (not a list of dicts)": {**good, "rows": [1]},
        "its config is not a JSON object": {**good, "config": "[1]"},
        "more than 64 deep": {**good, "config": "[" * 10_000 + "]" * 10_000},
    }  # fmt: skip
    config = json.loads((folder / "config.json").read_text())
    for why, state in forgeries.items():
        _forge(folder, state)
        with pytest.raises(CheckpointError) as err:
            checkpoint.load(folder, config)
        assert why in str(err.value), (why, str(err.value))
    code, line = _exit(["run", "--resume", str(folder), "--no-progress"], capsys)
    assert code == 2 and "its config is more than 64 deep" not in line
    assert "nests lists or objects more than 64 deep" in line  # the last forgery
    _forge(folder, good)
    assert checkpoint.load(folder, config)["generation"] == 1


def test_random_bytes_with_the_right_digest_are_one_line_without_unsafe_advice(
    tmp_path, capsys
):
    folder = _stopped(tmp_path)
    latest = folder / "checkpoint" / "latest.json"
    meta = json.loads(latest.read_text())
    path = folder / "checkpoint" / meta["file"]
    path.write_bytes(np.random.default_rng(0).bytes(500))
    latest.write_text(json.dumps({**meta, "sha256": checkpoint._sha256(path)}))
    code, line = _exit(["run", "--resume", str(folder), "--no-progress"], capsys)
    assert code == 2, line
    assert f"checkpoint {path} is damaged: not a checkpoint bdlab can read" in line
    assert "weights_only" not in line and "arbitrary code" not in line


# ------------------------------------------------------------------ files and folders


def test_a_full_disk_while_checkpointing_is_one_line_and_nothing_half_written(
    tmp_path, monkeypatch, capsys
):
    real = torch.save

    def full(obj, f, *args, **kwargs):  # what torch's own writer raises on ENOSPC
        if str(f).endswith(".tmp") and "gen_000001" in str(f):
            Path(f).write_bytes(b"half a checkpoint")
            raise RuntimeError("[enforce fail at inline_container.cc:672] . "
                               "unexpected pos 704 vs 598")  # fmt: skip
        return real(obj, f, *args, **kwargs)

    monkeypatch.setattr(torch, "save", full)
    out = tmp_path / "r"
    code, line = _exit(
        ["run", *SMOKE, "--algo", "pga-me", "--checkpoint-every", "1",
         "--workers", "1", "--out", str(out)], capsys,
    )  # fmt: skip
    assert code == 1 and "is the disk full?" in line and "gen_000001.pt" in line
    names = sorted(p.name for p in (out / "checkpoint").iterdir())
    assert names in (["gen_000000.pt", "latest.json"], ["failure.pt", "gen_000000.pt",
                                                        "latest.json"])  # fmt: skip
    assert (
        json.loads((out / "checkpoint" / "latest.json").read_text())["generation"] == 0
    )


def test_a_full_disk_as_oserror_is_one_line_too(tmp_path, monkeypatch, capsys):
    real = torch.save

    def full(obj, f, *args, **kwargs):
        if "gen_000001" in str(f):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(obj, f, *args, **kwargs)

    monkeypatch.setattr(torch, "save", full)
    out = tmp_path / "r"
    code, line = _exit(
        ["run", *SMOKE, "--algo", "me", "--checkpoint-every", "1", "--workers", "1",
         "--out", str(out)], capsys,
    )  # fmt: skip
    assert code == 1 and "No space left on device" in line
    assert not [p for p in (out / "checkpoint").iterdir() if io.is_debris(p)]


def test_reports_dir_a_file_and_an_empty_runs_dir_are_refused(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("")
    base = ["ablate", "contrastive_only", "--budget", "smoke", "--task", "point-omni",
            "--seeds", "1"]  # fmt: skip
    code, line = _exit([*base, "--reports-dir", str(afile)], capsys)
    assert code == 2 and f"--reports-dir {afile} is a file, not a folder" in line
    code, line = _exit([*base, "--runs-dir", str(afile)], capsys)
    assert code == 2 and "--runs-dir" in line and "is a file" in line
    code, line = _exit([*base, "--runs-dir", ""], capsys)
    assert code == 2 and "an empty path is not a folder" in line


def _report(reports: Path, name: str, manifest: dict | bytes) -> Path:
    folder = reports / "abl" / name
    folder.mkdir(parents=True)
    text = manifest if isinstance(manifest, bytes) else json.dumps(manifest).encode()
    (folder / "manifest.json").write_bytes(text)
    (folder / "headline.json").write_text(
        json.dumps(
            {"point-omni": [{"arm": "me", "qd_score": 1.0, "coverage_frac": 0.5}]}
        )
    )
    return folder


@pytest.mark.parametrize(
    "damage", [b"", b"{not json", b"[1, 2]", b"\xff\xfe", b'{"ablation": "abl"}',
               b'{"ablation": "abl", "tasks": [[1]], "budget": "smoke", "seeds": [0]}'],
)  # fmt: skip
def test_a_damaged_report_manifest_is_skipped_with_a_warning(damage, tmp_path, capsys):
    reports = tmp_path / "reports"
    good = {"ablation": "abl", "tasks": ["point-omni"], "budget": "smoke",
            "seeds": [0], "arms": [{"name": "me"}], "finished": "2026-12-25"}  # fmt: skip
    _report(reports, "good", good)
    _report(reports, "bad", damage)
    update_index(reports)
    index = (reports / "index.md").read_text()
    assert "abl / good" in index and "abl / bad" not in index
    line = _one_line(capsys.readouterr().err)
    assert "warning" in line and "bad" in line and "left out of index.md" in line


def _finished(tmp_path) -> Path:
    config = make_config("smoke", task="point-omni", progress=False, workers=1)
    return Runner(config, tmp_path / "done").run().folder


def test_random_bytes_in_an_archive_are_one_line_without_pickle_advice(
    tmp_path, capsys
):
    folder = _finished(tmp_path)
    (folder / "archive_final.npz").write_bytes(np.random.default_rng(0).bytes(4096))
    code, line = _exit(["reevaluate", str(folder), "--rollouts", "1"], capsys)
    assert code == 1 and "is not an .npz archive" in line
    assert "pickle" not in line
    from bdlab.slim import SlimError, slim_runs

    with pytest.raises(SlimError, match="is not an .npz archive") as err:
        slim_runs(tmp_path, tmp_path / "slim", log=lambda _: None)
    assert "pickle" not in str(err.value)


def test_reevaluate_in_a_read_only_folder_is_one_line_before_compute(
    tmp_path, monkeypatch, capsys
):
    from bdlab import evaluation

    folder = _finished(tmp_path)

    def read_only(folder, name):
        raise OSError(errno.EROFS, "Read-only file system")

    def no_rollouts(*args, **kwargs):
        raise AssertionError("rolled out in a folder it cannot write")

    monkeypatch.setattr(io, "_create_temporary", read_only)
    monkeypatch.setattr(evaluation.Evaluator, "__init__", no_rollouts)
    code, line = _exit(["reevaluate", str(folder), "--rollouts", "1"], capsys)
    assert code == 1 and "cannot be written (Read-only file system)" in line
    assert not (folder / "reevaluation.json").exists()


def test_reevaluate_that_cannot_write_its_results_is_one_line(
    tmp_path, monkeypatch, capsys
):
    from bdlab import reevaluation

    folder = _finished(tmp_path)

    def full(path, **arrays):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(reevaluation, "save_npz", full)
    code, line = _exit(["reevaluate", str(folder), "--rollouts", "1"], capsys)
    assert code == 1 and "No space left on device" in line
    assert not (folder / "reevaluation.json").exists()


# ------------------------------------------------------------------ ablation lock


def test_a_second_ablate_on_one_runs_folder_is_refused_naming_the_pid(tmp_path, capsys):
    runs = tmp_path / "runs"
    held = lock_runs_folder(runs)  # the first ablate (this process)
    try:
        code, line = _exit(
            ["ablate", str(_ablation(tmp_path)), "--runs-dir", str(runs),
             "--reports-dir", str(tmp_path / "reports")], capsys,
        )  # fmt: skip
        assert code == 1
        assert f"process {os.getpid()}" in line and "another bdlab ablate" in line
        assert not (runs / "hostile").exists()  # nothing ran
    finally:
        held.release()
    assert not (runs / ".ablate.lock").exists()
    lock_runs_folder(runs).release()  # free again


def test_the_ablation_lock_refuses_a_symlink(tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / ".ablate.lock").symlink_to(tmp_path / "target")
    with pytest.raises(RunFolderError, match="symbolic link"):
        lock_runs_folder(runs)
    assert not (tmp_path / "target").exists()


# ------------------------------------------------------------------ misleading


def test_a_latest_json_naming_dotdot_is_called_corrupted(tmp_path, capsys):
    folder = _stopped(tmp_path)
    latest = folder / "checkpoint" / "latest.json"
    for name in ("..", ".", ".lock"):
        latest.write_text(json.dumps({**json.loads(latest.read_text()), "file": name}))
        code, line = _exit(["run", "--resume", str(folder), "--no-progress"], capsys)
        assert code == 2 and "latest.json is corrupted" in line, line
        assert "cannot write" not in line
    assert folder.is_dir() and (folder / "config.json").is_file()


def test_saving_never_removes_what_a_damaged_latest_json_names(tmp_path):
    folder = _stopped(tmp_path)
    latest = folder / "checkpoint" / "latest.json"
    latest.write_text(json.dumps({**json.loads(latest.read_text()), "file": ".."}))
    state = torch.load(
        next((folder / "checkpoint").glob("gen_*.pt")), weights_only=True
    )
    checkpoint.save(folder, {**state, "generation": 7})
    assert checkpoint.latest_generation(folder) == 7 and folder.is_dir()


def test_a_finished_run_without_its_checkpoint_is_not_called_unstarted(
    tmp_path, capsys
):
    folder = _finished(tmp_path)
    manifest = json.loads((folder / "manifest.json").read_text())
    (folder / "manifest.json").write_text(json.dumps({**manifest, "status": "running"}))
    code, line = _exit(["run", "--resume", str(folder), "--no-progress"], capsys)
    assert code == 2 and "reached its end" in line
    assert "stopped before its first checkpoint" not in line


def test_a_300_character_ablation_path_is_one_line(tmp_path, capsys):
    code, line = _exit(["ablate", str(tmp_path / ("a" * 300 + ".toml"))], capsys)
    assert code == 2 and "cannot be looked up: File name too long" in line


def test_a_failed_run_of_an_ablation_is_one_line():
    from bdlab.cli import _condensed

    message = (
        "1 run(s) of x failed, no report written; first: me point-omni seed 0: \n"
        '-----------\nException encountered at "In [3]":\n  File ...\n'
        "NonFiniteError: the critic loss is nan at generation 3\n"
    )
    line = _condensed(message)
    assert "\n" not in line and line.startswith("1 run(s) of x failed")
    assert "NonFiniteError: the critic loss is nan at generation 3" in line
    assert _condensed("one line") == "one line"


def test_a_donor_run_holding_a_link_is_not_copied(tmp_path):
    import dataclasses

    from bdlab.ablation.jobs import copy_run, find_donor

    runs = tmp_path / "runs"
    job = load_ablation(_ablation(tmp_path)).jobs()[0]
    donor = runs / "other" / "point-omni" / "smoke" / "me" / "s0"
    Runner(dataclasses.replace(job.config, workers=1), donor).run()
    assert find_donor(job, runs) == donor
    secret = tmp_path / "secret.txt"
    secret.write_text("password\n")
    (donor / "notes.txt").symlink_to(secret)
    assert find_donor(job, runs) is None  # the run is computed instead
    copy_run(donor, job.folder(runs), runs)  # and a copy never follows it
    copied = job.folder(runs) / "notes.txt"
    assert copied.is_symlink() and os.readlink(copied) == str(secret)


def test_a_lock_left_by_a_killed_ablate_is_taken_over_with_a_warning(tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / ".ablate.lock").write_text('{"pid": 999999, "host": "h", "since": "x"}\n')
    lock = lock_runs_folder(runs)
    try:
        assert "process 999999 on h" in lock.stale_message()
        assert json.loads((runs / ".ablate.lock").read_text())["pid"] == os.getpid()
    finally:
        lock.release()
