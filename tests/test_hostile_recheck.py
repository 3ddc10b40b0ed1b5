"""Issue 51's hostile inputs that tests/test_hostile.py leaves out: deeply
nested JSON met by ``bdlab rerun`` and ``bdlab reevaluate`` (not only by a
resume), limits written as ``1e9``, a ``checkpoint`` link in a folder a new
run is asked to use, and a diverging run, alone and as an ablation's arm.
Each is one clear line, and nothing is computed or written."""

import shutil
from pathlib import Path

import pytest

from bdlab.cli import main
from bdlab.config import make_config
from bdlab.runner import Runner

SMOKE = ["--task", "point-omni", "--budget", "smoke", "--no-progress"]
NESTED = '{"a": ' + "[" * 100_000 + "]" * 100_000 + "}"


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


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A finished point-omni smoke run of ``me`` (copy it before damaging it)."""
    config = make_config("smoke", task="point-omni", progress=False, workers=1)
    return Runner(config, tmp_path_factory.mktemp("finished") / "done").run().folder


@pytest.mark.parametrize("name", ["config.json", "manifest.json"])
def test_deeply_nested_json_is_one_line_on_rerun(name, finished, tmp_path, capsys):
    folder = shutil.copytree(finished, tmp_path / "run")
    (folder / name).write_text(NESTED)
    out = tmp_path / "again"
    code, line = _exit(["rerun", str(folder), "--out", str(out)], capsys)
    assert code == 2 and "nests lists or objects more than 64 deep" in line, line
    assert name in line
    assert not out.exists()


def test_a_deeply_nested_config_is_one_line_on_reevaluate(finished, tmp_path, capsys):
    folder = shutil.copytree(finished, tmp_path / "run")
    (folder / "config.json").write_text(NESTED)
    before = sorted(p.name for p in folder.iterdir())
    code, line = _exit(["reevaluate", str(folder), "--rollouts", "1"], capsys)
    assert code == 1 and "config.json" in line
    assert "nests lists or objects more than 64 deep" in line
    assert sorted(p.name for p in folder.iterdir()) == before


@pytest.mark.parametrize(
    "flags",
    [["--evaluations", "1e9"], ["--n-cells", "1e7", "--cvt-samples", "1e8"]],
)
def test_limits_written_in_scientific_notation_are_one_line(flags, capsys):
    from bdlab.cli import run_config

    with pytest.raises(SystemExit) as stop:  # refused before any run
        run_config([*SMOKE, *flags])
    line = _one_line(capsys.readouterr().err)
    assert stop.value.code == 2 and flags[0] in line, line


def test_a_checkpoint_link_in_a_new_runs_folder_is_refused_and_untouched(
    tmp_path, capsys
):
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    debris = outside / ".gen_000000.pt.0123abcd.tmp"  # named like debris
    debris.write_bytes(b"someone's file")
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / "checkpoint").symlink_to(outside)
    code, line = _exit(["run", *SMOKE, "--workers", "1", "--out", str(fresh)], capsys)
    assert code == 2 and "checkpoint" in line
    assert [p.name for p in outside.iterdir()] == [debris.name]
    assert debris.read_bytes() == b"someone's file"
    assert [p.name for p in fresh.iterdir()] == ["checkpoint"]


def test_a_diverging_run_is_one_line_naming_the_loss(tmp_path, capsys):
    out = tmp_path / "div"
    code, line = _exit(
        ["run", *SMOKE, "--algo", "pga-me", "--critic-lr", "1e30", "--workers", "1",
         "--out", str(out)],
        capsys,
    )  # fmt: skip
    assert code == 1, line
    assert "generation 1: the critic loss is inf" in line
    assert f"bdlab run --resume {out}" in line


DIVERGING = """name = "div"
tasks = ["point-omni"]
seeds = [0]
budget = "smoke"
baseline = "pga"

[arms.pga]
algo = "pga-me"
critic_lr = 1e30
"""


@pytest.mark.slow  # 30 s: one run through papermill
def test_a_diverging_arm_of_an_ablation_is_one_line_and_no_report(tmp_path, capsys):
    path = tmp_path / "div.toml"
    path.write_text(DIVERGING)
    reports = tmp_path / "reports"
    code = main(
        ["ablate", str(path), "--workers", "1", "--runs-dir", str(tmp_path / "runs"),
         "--reports-dir", str(reports)]
    )  # fmt: skip
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("bdlab")]
    assert code == 1 and "Traceback" not in err, err
    (line,) = [line for line in lines if "error" in line]
    assert line.startswith("bdlab: error: 1 run(s) of div failed, no report written")
    assert "NonFiniteError: generation 1: the critic loss is inf" in line
    assert not (reports / "div").exists()
