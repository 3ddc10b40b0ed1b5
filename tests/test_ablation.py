"""Ablation files, the papermill runner and the versioned report."""

import json
import textwrap

import numpy as np
import pytest

from bdlab import report
from bdlab.ablation import AblationError, load_ablation, run_ablation
from bdlab.cli import main
from bdlab.report import a12, holm, pairwise_tests

GOOD = """\
name = "tiny"
description = "two arms"
tasks = ["point-omni"]
seeds = [0, 1]
budget = "smoke"

[arms.me]
algo = "me"

[arms.bd]
algo = "bd-pga"
greedy_actors = 2
"""


def write(tmp_path, text):
    path = tmp_path / "ablation.toml"
    path.write_text(textwrap.dedent(text))
    return path


def test_a_good_file_lists_every_job(tmp_path):
    ablation = load_ablation(write(tmp_path, GOOD))
    assert [a.name for a in ablation.arms] == ["me", "bd"]
    jobs = ablation.jobs()
    assert len(jobs) == 4
    assert jobs[-1].config().greedy_actors == 2
    other = ablation.with_overrides(budget="demo", tasks=["walker"], seeds=[5])
    assert [(j.task, j.seed, j.ablation.budget) for j in other.jobs()] == [
        ("walker", 5, "demo"),
        ("walker", 5, "demo"),
    ]


@pytest.mark.parametrize(
    "edit, message",
    [
        (("budget = \"smoke\"", "budget = \"huge\""), "line 5: budget 'huge' is not known"),
        (("tasks = [\"point-omni\"]", "tasks = [\"mars\"]"), "line 3: task 'mars' is not known"),
        (("seeds = [0, 1]", "seeds = [0, -1]"), "line 4: seeds = [0, -1] must be"),
        (("seeds = [0, 1]", "seeds = \"0\""), "line 4: seeds = '0' must be a list"),
        (("seeds = [0, 1]", "seeds = [1, 1]"), "line 4: seeds [1, 1] repeat"),
        (("algo = \"me\"", "algo = \"sac\""), "line 8: algo 'sac' in arm 'me' is not known"),
        (("greedy_actors = 2", "greedy_actors = \"2\""), "line 12: greedy_actors = '2' in arm 'bd' must be a int"),
        (("greedy_actors = 2", "greedy_actor = 2"), "line 12: unknown key 'greedy_actor' in arm 'bd'"),
        (("greedy_actors = 2", "greedy_actors = 0"), "arm 'bd': greedy_actors = 0 must be >= 1"),
        (("greedy_actors = 2", "greedy_actors = 2\npg_settings = \"x\""), "pg_settings 'x' is not known"),
        (("description", "colour = 1\ndescription"), "line 2: unknown key 'colour'"),
        (("name = \"tiny\"", "name = \"a b\""), "line 1: name 'a b' must be letters"),
        (("name = \"tiny\"\n", ""), "missing key 'name'"),
        (("[arms.me]", "[arms.me"), "not valid TOML"),
    ],
)  # fmt: skip
def test_a_bad_ablation_file_names_the_line_and_what_is_allowed(
    edit, message, tmp_path
):
    path = write(tmp_path, GOOD.replace(*edit))
    with pytest.raises(AblationError) as err:
        load_ablation(path)
    assert message in str(err.value)


def test_the_cli_refuses_a_bad_file_before_running(tmp_path, capsys):
    path = write(tmp_path, GOOD.replace('algo = "me"', 'algo = "sac"'))
    with pytest.raises(SystemExit) as exit_:
        main(["ablate", str(path), "--runs-dir", str(tmp_path / "runs")])
    assert exit_.value.code == 2 and "algo 'sac'" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_holm_and_a12_by_hand():
    np.testing.assert_allclose(holm([0.01, 0.04, 0.03]), [0.03, 0.06, 0.06])
    assert a12([3, 4, 5], [1, 2, 3]) == pytest.approx((8 + 0.5) / 9)
    assert a12([1, 1], [1, 1]) == 0.5


def test_pairwise_tests_find_a_clear_difference():
    rows = [
        {"arm": arm, "task": "t", "seed": s, "evaluations": 10.0, "qd_score": v}
        for arm, base in (("low", 0.0), ("high", 100.0))
        for s, v in enumerate(base + np.arange(6.0))
    ]
    (test,) = pairwise_tests(rows, "t")
    assert (test["a"], test["b"], test["n_a"]) == ("low", "high", 6)
    assert test["a12"] == 0.0 and test["p"] < 0.01


@pytest.mark.slow
def test_ablate_end_to_end_writes_a_complete_report_and_skips_finished_runs(tmp_path):
    path = write(tmp_path, GOOD)
    runs, reports = tmp_path / "runs", tmp_path / "reports"
    folder = run_ablation(
        load_ablation(path), runs, reports, jobs=2, log=lambda *a: None
    )
    names = {p.name for p in folder.iterdir()}
    for expected in ("ablation_report.ipynb", "index.html", "metrics.csv", "stats.md",
                     "manifest.json", "figures", "notebooks"):  # fmt: skip
        assert expected in names
    figures = {p.name for p in (folder / "figures").iterdir()}
    assert figures == {
        f"point-omni_{k}.png" for k in ("curves", "archives", "operators")
    }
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
    ):
        assert key in manifest
    for notebook in [
        folder / "ablation_report.ipynb",
        *(folder / "notebooks").iterdir(),
    ]:
        assert str(tmp_path) not in notebook.read_text()  # machine paths removed
    html = (folder / "index.html").read_text()
    assert "report.plot_curves" not in html  # exported without code
    stats = (folder / "stats.md").read_text()
    assert "| me | bd | 2 vs 2 |" in stats
    index = (reports / "index.md").read_text()
    assert folder.name in index and "bd " in index
    # a second invocation reruns nothing and writes a new report beside the first
    logs = []
    second = run_ablation(load_ablation(path), runs, reports, jobs=2, log=logs.append)
    assert "4 runs (4 finished already)" in logs[0]
    assert second != folder and second.name.startswith(folder.name)
    assert (folder / "stats.md").read_text() == stats  # the first is untouched
    # each row of archives is titled with its arm's name, at 1/10 and 1/2 of the budget
    fig = report.plot_archives(load_ablation(path), runs, "point-omni")
    titles = [ax.get_title().splitlines()[0] for ax in fig.axes if ax.get_title()]
    assert titles == [
        f"{arm}, {f} of budget" for arm in ("me", "bd") for f in (0.1, 0.5)
    ]


@pytest.mark.slow
def test_bdlab_ablate_from_the_command_line(tmp_path, capsys):
    path = write(tmp_path, GOOD.replace("seeds = [0, 1]", "seeds = [0]"))
    args = ["ablate", str(path), "--runs-dir", str(tmp_path / "runs")]
    args += ["--reports-dir", str(tmp_path / "reports"), "--jobs", "2"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "2 runs (0 finished already)" in out and "report:" in out
    assert main([*args, "--seeds", "1"]) == 0
    assert "2 runs (2 finished already)" in capsys.readouterr().out
    assert len(list((tmp_path / "reports" / "tiny").iterdir())) == 2
