"""Ablation files, the papermill runner and the versioned report."""

import json
import signal
import subprocess
import sys
import textwrap
import time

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
baseline = "me"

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
        (("algo = \"me\"", "algo = \"sac\""), "line 9: arm 'me' on point-omni: algo = 'sac' is not known"),
        (("greedy_actors = 2", "greedy_actors = \"2\""), "line 13: arm 'bd' on point-omni: greedy_actors = '2' must be an integer"),
        (("greedy_actors = 2", "greedy_actor = 2"), "line 13: unknown setting 'greedy_actor' in arm 'bd'; did you mean 'greedy_actors'?"),
        (("greedy_actors = 2", "rl.critic_step = 2"), "line 13: unknown setting 'rl.critic_step' in arm 'bd'; did you mean 'rl.critic_steps'?"),
        (("greedy_actors = 2", "greedy_actors = 0"), "arm 'bd' on point-omni: greedy_actors = 0 must be >= 1"),
        (("greedy_actors = 2", "critic_steps = -1"), "line 13: arm 'bd' on point-omni: rl.critic_steps = -1 must be >= 0"),
        (("greedy_actors = 2", "greedy_actors = 2\npg_settings = \"x\""), "pg_settings 'x' in arm 'bd' is not known"),
        (("description", "colour = 1\ndescription"), "line 2: unknown setting 'colour' in the file's top level"),
        (("description", "workers = 2\ndescription"), "line 2: 'workers' in the file's top level never changes results"),
        (("greedy_actors = 2", "device = \"cpu\""), "line 13: 'rl.device' in arm 'bd' never changes results"),
        (("greedy_actors = 2", "checkpoint_every = 1"), "'checkpoint_every' in arm 'bd' never changes results"),
        (("greedy_actors = 2", "seed = 3"), "line 13: 'seed' in arm 'bd' is set for every run by the file's"),
        (("greedy_actors = 2", "task = \"walker\""), "'task' in arm 'bd' is set for every run"),
        (("name = \"tiny\"", "name = \"a b\""), "line 1: name 'a b' must start with a letter or digit"),
        (("name = \"tiny\"", "name = \"..\""), "line 1: name '..' must start"),
        (("[arms.me]", "[arms.\"../../esc\"]"), "line 8: arm name '../../esc' must start"),
        (("[arms.me]", "[arms.\"\"]"), "arm name '' must start"),
        (("[arms.bd]", "[arms.ME]"), "line 11: arm 'ME' and arm 'me' would share one folder"),
        (("baseline = \"me\"", "baseline = \"pga\""), "line 6: baseline 'pga' is not an arm; choose one of ['me', 'bd']"),
        (("baseline = \"me\"\n", ""), "missing key 'baseline'; name the arm every other arm is tested against"),
        (("algo = \"me\"", "greedy_actors = 1"), "arm 'me' has no algo"),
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
    assert exit_.value.code == 2 and "algo = 'sac'" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_a_shipped_ablation_is_named_by_its_name(tmp_path, monkeypatch):
    from pathlib import Path

    from bdlab.ablation import ablation_path, shipped

    monkeypatch.chdir(tmp_path)  # no ablations/ folder here
    assert ablation_path("greedy_actors") == shipped("ablations") / "greedy_actors.toml"
    assert load_ablation(ablation_path("greedy_actors")).name == "greedy_actors"
    # a file in the working folder wins over a shipped name; a path is a path
    Path("greedy_actors").write_text(GOOD)
    assert ablation_path("greedy_actors") == Path("greedy_actors")
    for bad in ("greedy_actorz", "ablations/greedy_actors", "greedy_actors.tom"):
        with pytest.raises(AblationError) as err:
            ablation_path(bad)
        assert f"{bad!r} does not exist" in str(err.value)
        assert "contrastive_only" in str(err.value)  # the shipped names


def test_the_cli_refuses_an_unknown_ablation_name_before_running(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["ablate", "greedy", "--runs-dir", str(tmp_path / "runs")])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "'greedy' does not exist" in err
    assert "greedy_actors, greedy_slots" in err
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
    assert figures == {f"point-omni_{k}.png" for k in report.FIGURES}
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
    command = "bdlab ablate ablation.toml --task point-omni --budget smoke --seeds 2"
    assert (
        manifest["command"] == command and command in (folder / "stats.md").read_text()
    )
    for notebook in [
        folder / "ablation_report.ipynb",
        *(folder / "notebooks").iterdir(),
    ]:
        assert str(tmp_path) not in notebook.read_text()  # machine paths removed
    html = (folder / "index.html").read_text()
    assert "report.plot_curves" not in html  # exported without code
    stats = (folder / "stats.md").read_text()
    assert "| me | bd | 2 vs 2 |" in stats  # all pairs
    assert "| QD-score | bd | 2 vs 1 |" not in stats
    assert "| QD-score | bd | 2 vs 2 |" in stats  # against the baseline
    assert "- **bd**: `algo` 'me' -> 'bd-pga'; `greedy_actors` 1 -> 2" in stats
    index = (reports / "index.md").read_text()
    assert folder.name in index and "bd " in index
    # a second invocation reruns nothing and writes a new report beside the first
    logs = []
    second = run_ablation(load_ablation(path), runs, reports, jobs=2, log=logs.append)
    assert "4 runs (4 finished already)" in logs[0]
    assert second != folder and second.name.startswith(folder.name)
    assert (folder / "stats.md").read_text() == stats  # the first is untouched
    # each row of archives is its arm's median-QD seed at 1/10, 1/2 and the end
    rows = report.collect(load_ablation(path), runs)
    fig = report.plot_archives(load_ablation(path), runs, "point-omni")
    titles = [ax.get_title().splitlines()[0] for ax in fig.axes if ax.get_title()]
    seeds = {arm: report.median_seed(rows, "point-omni", arm) for arm in ("me", "bd")}
    assert titles == [
        f"{arm} (median seed {seeds[arm]}), {f}"
        for arm in ("me", "bd")
        for f in ("0.1 of budget", "0.5 of budget", "end")
    ]
    assert fig.axes[0].get_xlabel() == "x (m)"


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


# ------------------------------------------------------------------ arm schema

from bdlab.config import EXECUTION_ONLY, RUN_AXES, make_config, setting_paths  # noqa: E402


def _science_settings():
    config = make_config("smoke", task="point-omni", algo="bd-pga").to_dict()
    for name, path in sorted(setting_paths().items()):
        if path in EXECUTION_ONLY or name in RUN_AXES or "." in name:
            continue
        section, _, field = path.rpartition(".")
        value = (config[section] if section else config)[field]
        yield name, path, value


def _default(path):
    config = make_config("smoke", task="point-omni", algo="bd-pga").to_dict()
    section, _, field = path.rpartition(".")
    return (config[section] if section else config)[field]


def _toml(value) -> str:
    if value is None:
        return None
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return json.dumps(value)


OTHER = {"descriptor_bounds": ((-2.0, 2.0), (-2.0, 2.0)), "reward_offset": 1.5,
         "greedy_actors": 2, "archive": "grid", "operator": "gaussian",
         "greedy_slots": "extra", "schedule": "pipelined", "policy_hidden": (8, 8), "critic_hidden": (16, 16),
         "snapshots": (0.5, 1.0), "n_cells": 36, "algo": "pga-me",
         "greedy_kind": "conditioned", "negatives": "intended"}  # fmt: skip


def _different(name, value):
    """A valid value of setting ``name`` other than its default."""
    if name in OTHER:
        return OTHER[name]
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 0.5
    raise AssertionError(f"no other value for {name} = {value!r}")


@pytest.mark.parametrize(("name", "path", "value"), list(_science_settings()))
def test_every_science_setting_is_an_arm_key(name, path, value, tmp_path):
    """Any config field (flat or dotted) can be set per arm, here to a value of
    the right type, and reaches the run's config; the schema comes from the
    dataclasses, so it cannot drift from them."""
    value = _different(name, value)
    text = GOOD.replace("greedy_actors = 2", f"{name} = {_toml(value)}")
    if name == "algo":
        text = text.replace('algo = "bd-pga"\n', "")
    if name == "archive":
        text = text.replace("archive = ", "n_cells = 36\narchive = ")
    ablation = load_ablation(write(tmp_path, text))
    config = ablation.jobs()[-1].config().to_dict()
    section, _, field = path.rpartition(".")
    got = (config[section] if section else config)[field]
    assert json.loads(json.dumps(got)) == json.loads(json.dumps(value))
    assert got != _default(path)  # it really changed


def test_top_level_settings_apply_to_every_arm_and_arms_override_them(tmp_path):
    text = GOOD.replace(
        'baseline = "me"', 'baseline = "me"\ncritic_steps = 7\nrl.pg_lr = 0.01'
    )
    text = text.replace("greedy_actors = 2", "greedy_actors = 2\ncritic_steps = 9")
    ablation = load_ablation(write(tmp_path, text))
    me, bd = ablation.jobs()[0].config(), ablation.jobs()[-1].config()
    assert (me.rl.critic_steps, me.rl.pg_lr) == (7, 0.01)
    assert (bd.rl.critic_steps, bd.rl.pg_lr) == (9, 0.01)


def test_every_committed_ablation_file_loads_and_names_its_baseline():
    from pathlib import Path

    files = sorted(Path(__file__).parents[1].glob("ablations/*.toml"))
    assert len(files) >= 6
    for path in files:
        ablation = load_ablation(path)
        assert ablation.baseline in [a.name for a in ablation.arms]
        for job in ablation.jobs()[:: len(ablation.seeds)]:
            job.config()  # every arm makes a valid config on every task


# ------------------------------------------------------------------ statistics


def _rows(values_by_arm, metric="qd_score"):
    return [
        {"arm": arm, "task": "t", "seed": s, "generation": 0.0, "evaluations": 10.0,
         metric: float(v), "coverage_frac": float(v), "median_fitness": float(v)}
        for arm, values in values_by_arm.items()
        for s, v in enumerate(values)
    ]  # fmt: skip


def test_smallest_attainable_p_is_that_of_a_complete_separation():
    assert report.smallest_p(5, 5) == pytest.approx(2 / 252)
    assert report.smallest_p(3, 3) == pytest.approx(0.1)
    # 6 arms, 5 seeds, all pairs with Holm: 15 tests cannot reach 0.05 ...
    assert 15 * report.smallest_p(5, 5) > 0.05
    # ... but 5 tests against a baseline with 10 seeds can
    assert 5 * report.smallest_p(10, 10) < 0.05


def test_baseline_tests_use_holm_over_k_minus_1_and_name_the_arm():
    rows = _rows({"base": range(10), "win": range(100, 110), "same": range(10)})
    tests = report.baseline_tests(rows, "t", "base")
    assert [t["a"] for t in tests] == ["win", "same"]  # the file's order
    win, same = tests
    assert win["b"] == "base" and win["a12"] == 1.0 and same["a12"] == 0.5
    assert win["p_holm"] == pytest.approx(2 * win["p"])  # k - 1 = 2 tests
    assert win["p_holm"] < 0.05 and same["p_holm"] == 1.0
    assert win["p_holm_min"] == pytest.approx(2 * report.smallest_p(10, 10))


def test_identical_constant_arms_give_no_evidence():
    rows = _rows({"base": [100.0] * 5, "same": [100.0] * 5})
    (test,) = report.baseline_tests(rows, "t", "base")
    assert test["p"] == 1.0 and test["a12"] == 0.5


def test_the_median_seed_is_the_middle_final_qd_score():
    rows = _rows({"a": [5.0, 1.0, 9.0, 3.0, 7.0]})
    assert report.median_seed(rows, "t", "a") == 0  # 5 is the median
    rows = _rows({"a": [4.0, 1.0, 9.0, 3.0]})  # even: the lower middle, 3
    assert report.median_seed(rows, "t", "a") == 3


def test_the_operator_table_gives_what_each_operators_evaluations_bought():
    rows = [
        {"arm": arm, "task": "t", "seed": s, "evaluations": 10 * g,
         "ga_candidates": 10, "ga_new_cells": 2 + s, "ga_improvements": 1,
         "pg_candidates": 5 if arm == "a" else 5 * (s == 0), "pg_new_cells": 1,
         "pg_improvements": 0, "greedy_candidates": 0, "greedy_new_cells": 0,
         "greedy_improvements": 0, "dc_candidates": 4 if arm == "b" else 0,
         "dc_new_cells": 0, "dc_improvements": 0}
        for arm in ("a", "b") for s in range(3) for g in range(2)
    ]  # fmt: skip
    table = {(e["arm"], e["operator"]): e for e in report.operator_table(rows, "t")}
    assert sorted(table) == [
        ("a", "ga"), ("a", "pg"), ("b", "dc"), ("b", "ga"), ("b", "pg")
    ]  # fmt: skip
    ga = table[("a", "ga")]  # seeds: 4, 6, 8 new cells of 20 evaluations
    assert ga["candidates"] == 20 and ga["new_rate"] == 0.3
    assert ga["improved_rate"] == 0.1 and ga["seeds"] == 3
    assert table[("a", "pg")]["new_rate"] == 0.2
    # b made PG offspring in seed 0 only: both numbers are that seed's
    assert table[("b", "pg")] == {"arm": "b", "operator": "pg", "seeds": 1,
                                  "candidates": 10, "new_rate": 0.2,
                                  "improved_rate": 0.0}  # fmt: skip
    assert table[("b", "dc")]["candidates"] == 8 and table[("b", "dc")]["new_rate"] == 0
    text = "\n".join(report.operator_markdown(rows, "t"))
    assert "| a | ga | 3 | 20 | 0.300 | 0.100 |" in text


def test_a_flat_metric_says_so_instead_of_drawing_noise():
    def texts(step):  # point-omni's max fitness: 99.996 to 100 in every arm
        rows = [
            {"arm": arm, "task": "t", "seed": s, "evaluations": float(g),
             "max_fitness": 100.0 - step * (s + g + i)}
            for i, arm in enumerate(("a", "b")) for s in range(3) for g in range(10)
        ]  # fmt: skip
        fig = report.plot_curves(rows, "t", metrics=("max_fitness",))
        assert fig.axes[0].get_ylabel() == "max fitness"
        return [t.get_text() for t in fig.axes[0].texts]

    flat = texts(4e-3 / 13)  # a spread of 0.004
    assert flat and flat[0].startswith("all arms at 100 (within 0.01)")
    assert texts(0.5 / 13) == []  # a spread of 0.5 is drawn


def test_differences_from_the_baseline_and_an_offset_mismatch_are_reported(tmp_path):
    text = GOOD.replace('tasks = ["point-omni"]', 'tasks = ["ant-omni"]')
    text = text.replace('algo = "me"', 'algo = "pga-me"')
    same = load_ablation(write(tmp_path, text))
    assert report.offset_mismatch(same, "ant-omni") is None  # both +3.0
    diffs = report.config_differences(same, "ant-omni")
    assert diffs["me"] == {}
    assert diffs["bd"] == {"algo": ("pga-me", "bd-pga"), "greedy_actors": (1, 2)}
    mixed = load_ablation(write(tmp_path, text.replace(
        'algo = "pga-me"', 'algo = "pga-me"\nreward_offset = 0.0')))  # fmt: skip
    warning = report.offset_mismatch(mixed, "ant-omni")
    assert "me 0" in warning and "bd 3" in warning
    assert report.config_differences(mixed, "ant-omni")["bd"][
        "critic reward offset"
    ] == (0.0, 3.0)


def test_index_keeps_superseded_reports_and_marks_them(tmp_path):
    def fake(name, finished, budget="small"):
        folder = tmp_path / "abl" / name
        folder.mkdir(parents=True)
        (folder / "manifest.json").write_text(json.dumps({
            "ablation": "abl", "tasks": ["point-omni"], "budget": budget,
            "seeds": [0, 1], "finished": finished}))  # fmt: skip
        (folder / "headline.json").write_text(json.dumps(
            {"point-omni": [{"arm": "z", "qd_score": 1.0, "coverage_frac": 0.5},
                            {"arm": "a", "qd_score": 2.0, "coverage_frac": 0.6}]}))  # fmt: skip
        return folder

    fake("old", "2026-12-01T00:00:00+00:00")
    fake("new", "2026-12-02T00:00:00+00:00")
    fake("other", "2026-11-01T00:00:00+00:00", budget="demo")
    report.update_index(tmp_path)
    text = (tmp_path / "index.md").read_text()
    lines = [line for line in text.splitlines() if line.startswith("- ")]
    assert [line.split("/")[1].split("]")[0].strip() for line in lines] == [
        "new",
        "old",
        "other",
    ]
    assert "(abl/new/index.html)" in lines[0] and "Superseded" not in lines[0]
    assert "**Superseded by [new](abl/new/index.html).**" in lines[1]
    assert "Superseded" not in lines[2]  # another budget: its own current report
    assert "z 1 (0.50), a 2 (0.60)" in lines[0]  # the file's order, one format


# ------------------------------------------------------------------ interrupts

LONG = GOOD.replace('baseline = "me"', 'baseline = "me"\nevaluations = 600')


def _metrics_without_time(folder):
    from bdlab.io import read_metrics

    m = read_metrics(folder / "metrics.csv")
    return {k: v for k, v in m.items() if "time" not in k}


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT])  # SIGTERM takes the same path
def test_a_signal_stops_an_ablation_and_a_rerun_finishes_it_exactly(signum, tmp_path):
    """SIGINT/SIGTERM to bdlab ablate: queued runs never start, the running one
    checkpoints and stops, no report, exit 130 with how to continue; the same
    command then resumes it to the result of an undisturbed ablation."""
    path = write(tmp_path, LONG.replace('algo = "me"', 'algo = "pga-me"'))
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


# ------------------------------------------------------------------ review fixes


def test_a_failed_run_stops_the_ablation_before_its_report(tmp_path, monkeypatch):
    import bdlab.ablation as ablation_module

    def fail(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(ablation_module, "_run_job", fail)
    with pytest.raises(RuntimeError, match="4 run\\(s\\) of tiny failed, no report"):
        run_ablation(load_ablation(write(tmp_path, GOOD)), tmp_path / "runs",
                     tmp_path / "reports", log=lambda *a: None)  # fmt: skip
    assert not (tmp_path / "reports").exists()


def test_a_report_refuses_an_unfinished_run(tmp_path):
    from bdlab.runner import Runner

    ablation = load_ablation(write(tmp_path, GOOD))
    job = ablation.jobs()[0]
    driver = Runner(job.config(workers=1), job.folder(tmp_path / "runs"))
    driver.step()
    driver.close()
    with pytest.raises(ValueError, match="'running', not finished"):
        report.collect(ablation, tmp_path / "runs")


@pytest.mark.slow
def test_a_report_takes_runs_of_an_older_bdlab_beside_new_ones(tmp_path):
    """An ablation copies finished runs of other ablations, some made before
    metrics.csv had the conditioned actor's columns: the report reads both."""
    import csv

    from bdlab.runner import Runner

    ablation = load_ablation(write(tmp_path, GOOD.replace("[0, 1]", "[0]")))
    runs = tmp_path / "runs"
    for job in ablation.jobs():
        Runner(job.config(workers=1), job.folder(runs)).run()
    old = ablation.jobs()[0].folder(runs) / "metrics.csv"  # arm me: made "before"
    with open(old) as f:
        table = list(csv.DictReader(f))
    keep = [k for k in table[0] if not k.startswith(("ai_", "dc_"))
            and not k.endswith("_descriptor_error")]  # fmt: skip
    with open(old, "w", newline="") as f:
        writer = csv.DictWriter(f, keep, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(table)
    rows = report.collect(ablation, runs)
    assert rows[0]["arm"] == "me" and rows[0]["dc_candidates"] == 0
    assert "greedy_descriptor_error" not in rows[0]
    report.write_table(tmp_path / "metrics.csv", rows)
    with open(tmp_path / "metrics.csv") as f:
        written = list(csv.DictReader(f))
    assert written[0]["greedy_descriptor_error"] == ""  # not recorded
    assert written[-1]["greedy_descriptor_error"] != ""
    stats = report.stats_markdown(rows, ["point-omni"], ablation, runs)
    assert "| bd | greedy actors (target: their own) | 1 |" in stats
    assert "Not recorded for me: runs made before" in stats
    assert "| bd | greedy | 1 |" in stats  # the operator table
    for plot in (report.plot_operators, report.plot_descriptor_errors):
        plot(rows, "point-omni")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("greedy_actors = 2", "critic_steps = 3\nrl.critic_steps = 4"), "sets 'rl.critic_steps' twice"),
        (("greedy_actors = 2", "pg_settings = \"gecco21\"\npg_steps = 3"), "give either the preset"),
        (("description", "label = \"x\"\ndescription"), "line 2: label names one arm"),
        (("greedy_actors = 2", "snapshots = [0.5, 1.0]"), "'snapshots' in arm 'bd' never changes results"),
        (("tasks = [\"point-omni\"]", "tasks = [[\"point-omni\"]]"), "task ['point-omni'] is not known"),
        (("seeds = [0, 1]", "seeds = [4294967296]"), "must be a non-empty list of integers in [0, 2**32)"),
        (("greedy_actors = 2", "descriptor_bounds = [[0, 1], [0, \"x\"]]"), "line 13: arm 'bd' on point-omni: descriptor_bounds"),
        (("[arms.bd]", "[arms.bd]  # a comment"), None),
    ],
)  # fmt: skip
def test_conflicting_or_odd_settings_are_refused_or_read_right(edit, message, tmp_path):
    path = write(tmp_path, GOOD.replace(*edit))
    if message is None:
        assert load_ablation(path).arms[1].greedy_actors == 2
        return
    with pytest.raises(AblationError) as err:
        load_ablation(path)
    assert message in str(err.value)


def test_an_override_that_breaks_an_arm_is_an_ablation_error(tmp_path):
    from bdlab.ablation import job_state

    text = GOOD.replace(
        "greedy_actors = 2", "greedy_actors = 2\ninitial_population = 100"
    )
    ablation = load_ablation(write(tmp_path, text.replace('"smoke"', '"demo"', 1)))
    smoke = ablation.with_overrides(budget="smoke")
    with pytest.raises(AblationError, match="arm 'bd' on point-omni at budget 'smoke'"):
        job_state(smoke.jobs()[-1], tmp_path / "runs")


def test_a_run_folder_of_the_old_reward_policy_is_not_taken_for_a_new_run(tmp_path):
    """A config.json written before one reward policy (no rl.reward_clip) is read
    as it ran: a PGA-ME critic on raw rewards, not today's offset + clip."""
    from bdlab.ablation import job_state
    from bdlab.config import RunConfig

    text = GOOD.replace('tasks = ["point-omni"]', 'tasks = ["walker"]')
    text = text.replace('algo = "me"', 'algo = "pga-me"')
    job = load_ablation(write(tmp_path, text)).jobs()[0]
    old = job.config().to_dict()
    del old["rl"]["reward_clip"]
    assert RunConfig.from_dict(old).critic_reward_offset() == 0.0  # as it ran
    folder = job.folder(tmp_path / "runs")
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(old))
    with pytest.raises(AblationError, match="holds a run of another config"):
        job_state(job, tmp_path / "runs")


def test_holm_treats_a_missing_test_as_no_evidence_and_ties_are_exact():
    adjusted = holm([0.01, float("nan")])
    assert adjusted[1] == 1.0 and adjusted[0] == pytest.approx(0.02)
    # tied values: an exact permutation test never beats the complete separation
    u, p = report.mann_whitney([1.0] * 5, [2.0] * 5)
    assert p == pytest.approx(report.smallest_p(5, 5)) and u == 0.0
    _, p = report.mann_whitney([1, 1, 2, 2, 3], [3, 4, 4, 5, 5])
    assert p >= report.smallest_p(5, 5)


# ------------------------------------------------------------------ reuse

SHARED = """\
name = "{name}"
description = "shares the arm 'me' with the other file"
tasks = ["point-omni"]
seeds = [0]
budget = "smoke"
baseline = "{me}"

[arms.{me}]
algo = "me"

[arms.{other}]
algo = "me"
operator = "{operator}"
"""


@pytest.mark.slow
def test_a_run_another_ablation_finished_is_copied_not_rerun(tmp_path):
    """An arm of the same config, task, seed and budget as a finished run of
    another ablation under the same runs dir is copied (its manifest says from
    where); an arm that differs in any setting runs."""
    runs = tmp_path / "runs"
    first = tmp_path / "first.toml"
    first.write_text(
        SHARED.format(name="first", me="me", other="me-gauss", operator="gaussian")
    )
    run_ablation(load_ablation(first), runs, report=False, log=lambda m: None)
    second = tmp_path / "second.toml"
    second.write_text(
        SHARED.format(
            name="second", me="map-elites", other="me-line", operator="iso_line_dd"
        )
    )
    logs = []
    # 'me-line' (iso_line_dd, the default) has the config of first's 'me' too
    run_ablation(load_ablation(second), runs, report=False, log=logs.append)
    assert "2 runs (2 finished already, 2 of them copied" in logs[0]
    donor = runs / "first" / "point-omni" / "smoke" / "me" / "s0"
    for arm in ("map-elites", "me-line"):
        copy = runs / "second" / "point-omni" / "smoke" / arm / "s0"
        manifest = json.loads((copy / "manifest.json").read_text())
        assert (
            manifest["copied_from"] == "first/point-omni/smoke/me/s0"
        )  # no machine path
        assert (copy / "metrics.csv").read_bytes() == (
            donor / "metrics.csv"
        ).read_bytes()
        assert not (copy / ".lock").exists()
        assert not copy.with_name("s0.copying").exists()
    # a third file whose arm differs (gaussian GA with another sigma) runs it
    third = tmp_path / "third.toml"
    third.write_text(
        SHARED.format(name="third", me="me", other="me-wide", operator="gaussian")
        + "sigma_gauss = 0.05\n"
    )
    logs = []
    run_ablation(load_ablation(third), runs, report=False, log=logs.append)
    assert "2 runs (1 finished already, 1 of them copied" in logs[0]
    wide = runs / "third" / "point-omni" / "smoke" / "me-wide" / "s0"
    assert "copied_from" not in json.loads((wide / "manifest.json").read_text())


def test_bdlabs_kernel_managers_send_no_interrupt_at_shutdown(monkeypatch):
    """jupyter_client interrupts a kernel before shutting it down; a kernel
    that gets the SIGINT while it handles the shutdown request logs an ERROR
    line ("KeyboardInterrupt caught in kernel") in a run that succeeded, as
    often happens at the end of a papermill run. bdlab's kernel managers pass
    an interrupt on only while the kernel is not shutting down."""
    import asyncio

    from jupyter_client.manager import AsyncKernelManager

    from bdlab.ablation import _quiet, _tracked

    calls = []

    async def interrupt(self):
        calls.append(self.shutting_down)

    monkeypatch.setattr(AsyncKernelManager, "_async_interrupt_kernel", interrupt)
    for manager_class in (_quiet(), _tracked(stop=None)):
        manager = manager_class()
        for shutting_down in (True, False):
            manager.shutting_down = shutting_down
            asyncio.run(manager._async_interrupt_kernel())
    assert calls == [False, False]


def test_a_run_notebook_killed_mid_write_is_never_left_truncated(tmp_path):
    """papermill rewrites its output after every cell; an ablate killed while
    it writes must leave the executed notebook whole (the report step reads
    every run's notebook, so a truncated one would fail every later report)."""
    output = tmp_path / "s0.run_experiment.ipynb"
    output.write_text('{"old": "complete"}')
    code = textwrap.dedent("""\
        import os, signal, sys
        from pathlib import Path
        import papermill
        from bdlab import ablation

        def killed_mid_write(source, out, **kwargs):
            Path(out).write_text('{"cells": [')
            os.kill(os.getpid(), signal.SIGKILL)

        papermill.execute_notebook = killed_mid_write
        ablation.execute_notebook("run_experiment", Path(sys.argv[1]), {})
        """)
    done = subprocess.run([sys.executable, "-c", code, str(output)])
    assert done.returncode == -signal.SIGKILL
    assert output.read_text() == '{"old": "complete"}'


def test_a_report_is_built_aside_and_a_stopped_one_is_never_listed(tmp_path):
    """The report step fills a hidden partial folder that becomes the report
    only when whole; one left by a stopped step is not a report (index.md
    skips it) and the next step of that name starts it afresh."""
    ablation = load_ablation(write(tmp_path, GOOD))
    reports = tmp_path / "reports"
    final, partial = report.new_report_folder(reports, ablation)
    assert partial.is_dir() and not final.exists()
    assert partial.name == f".{final.name}.partial" and partial.parent == final.parent
    (partial / "manifest.json").write_text("{half a report")  # stopped mid-step
    report.update_index(reports)
    assert final.name not in (reports / "index.md").read_text()
    again, fresh = report.new_report_folder(reports, ablation)
    assert (again, fresh) == (final, partial) and list(fresh.iterdir()) == []
    fresh.rename(final)  # a finished report keeps its name: the next one is -2
    third, _ = report.new_report_folder(reports, ablation)
    assert third.name == f"{final.name}-2"


# ------------------------------------------------------------ descriptor error


def _error_rows():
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
                rows.append({
                    "arm": arm, "task": "t", "seed": seed, "generation": float(g),
                    "evaluations": 10.0 * g, "ga_candidates": 5.0,
                    "ai_candidates": 1.0 if arm == "aim" else 0.0,
                    "ga_new_cells": 1.0, "ga_improvements": 2.0,
                    "ai_new_cells": 0.0, "ai_improvements": 1.0,
                    "pg_descriptor_error": pg, "greedy_descriptor_error": nan,
                    "ai_descriptor_error": ai, "dc_descriptor_error": nan,
                })  # fmt: skip
    return rows


def test_descriptor_error_table_averages_each_seed_then_takes_the_median():
    table = report.descriptor_error_table(_error_rows(), "t")
    assert [(e["arm"], e["operator"]) for e in table] == [("aim", "pg"), ("aim", "ai")]
    pg, ai = table
    # seed s: mean of 0.1 s + g / 100 over g = 1..9 is 0.1 s + 0.05; tail g = 9
    assert pg["run_seeds"] == 2
    np.testing.assert_allclose(pg["run"], [0.1, 0.075, 0.125])
    np.testing.assert_allclose(pg["last_tenth"], [0.14, 0.115, 0.165])
    assert ai["run"] == (0.5, 0.5, 0.5) and ai["last_tenth_seeds"] == 2
    text = "\n".join(report.descriptor_error_markdown(_error_rows(), "t"))
    assert (
        "| aim | PG offspring (target: their goal, the parent's descriptor or, in bd-pga-explore, an empty cell's) | 2 | 0.100 [0.075, 0.125]"
        in text
    )
    assert "plain" not in text


def test_no_descriptor_error_section_without_targets_or_for_old_runs():
    rows = [r for r in _error_rows() if r["arm"] == "plain"]
    assert report.descriptor_error_markdown(rows, "t") == []
    old = [{k: v for k, v in r.items() if "descriptor_error" not in k}
           for r in _error_rows()]  # fmt: skip
    assert report.descriptor_error_table(old, "t") == []
    assert "predate" in "\n".join(report.descriptor_error_markdown(old, "t"))
    fig = report.plot_descriptor_errors(old, "t")  # says so instead of failing
    assert "predate" in fig.axes[0].texts[0].get_text()
    fig = report.plot_descriptor_errors(rows, "t")
    assert "no arm" in fig.axes[0].texts[0].get_text()


def test_operator_figure_shows_injected_actors_only_where_there_are_some():
    fig = report.plot_operators(_error_rows(), "t")
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["ga", "ai"]


def test_the_reproduce_command_names_the_shipped_file_and_every_override(
    tmp_path, monkeypatch
):
    from pathlib import Path

    shipped = Path(__file__).parents[1] / "ablations" / "successors.toml"
    ablation = load_ablation(shipped).with_overrides(
        budget="demo", tasks=["ant-omni"], seeds=[0, 1, 2, 3, 4]
    )
    assert report.reproduce_command(ablation) == (
        "bdlab ablate ablations/successors.toml --task ant-omni --budget demo --seeds 5"
    )
    # seeds that are not 0..N-1 are the file's own: no --seeds
    odd = load_ablation(write(tmp_path, GOOD.replace("[0, 1]", "[3, 7]")))
    assert report.reproduce_command(odd) == (
        "bdlab ablate ablation.toml --task point-omni --budget smoke"
    )
    from bdlab.cli import _parser

    args = _parser().parse_args(report.reproduce_command(ablation).split()[1:])
    assert (args.task, args.budget, args.seeds) == (["ant-omni"], "demo", 5)
    # from an installed package (no checkout) a shipped file goes by its name
    monkeypatch.setattr(report, "project_root", lambda: None)
    assert report.reproduce_command(ablation).startswith(
        "bdlab ablate successors --task"
    )


def test_report_texts_name_no_machine_path_not_even_another_checkouts_venv():
    text = (
        '"/tmp/x/wt/.venv/lib/python3.11/site-packages/tqdm/auto.py:21: Warning", '
        "/work/main/.venv/lib/python3.11/site-packages/a.py /work/main/runs/r "
        "/home/ann/notes"
    )
    out = report.strip_paths(text, ["/work/main"])
    assert out == (
        '"<env>/lib/python3.11/site-packages/tqdm/auto.py:21: Warning", '
        "<env>/lib/python3.11/site-packages/a.py <here>/runs/r <home>/notes"
    )


def test_provenance_names_run_time_cpu_hours_and_every_commit():
    runs = [
        {
            "git_sha": "a" * 40,
            "git_dirty": False,
            "duration_s": 5400.0,
            "cpu_s": 1800.0,
        },
        {"git_sha": "b" * 40, "git_dirty": True, "duration_s": 1800.0, "cpu_s": 1800.0},
    ]
    text = report.provenance_markdown(runs)
    assert text.startswith("2 runs, 2.00 h of run time in all (1.00 CPU-hours")
    assert "2 commits (aaaaaaa, bbbbbbb)" in text and "1 of them" in text
    runs[0]["cpu_s"] = None  # a run that predates the record: the others' total
    text = report.provenance_markdown(runs)
    assert "(0.50 CPU-hours in the 1 of 2 runs that recorded it" in text
    runs[1]["cpu_s"] = None
    assert "CPU-hours" not in report.provenance_markdown(runs)


def test_provenance_names_the_machine_types_the_runs_computed_on(tmp_path):
    intel = {
        "cpu_model": "Intel(R) Xeon(R) Processor",
        "torch_cpu_capability": "AVX512",
    }
    amd = {"cpu_model": "AMD EPYC", "torch_cpu_capability": "AVX2"}
    assert report.run_machines({**amd, "resumed": [amd]}) == ["AMD EPYC (AVX2)"]
    moved = {**intel, "resumed": [{"generation": 3, **amd}]}  # resumed elsewhere
    assert report.run_machines(moved) == [
        "Intel(R) Xeon(R) Processor (AVX512)",
        "AMD EPYC (AVX2)",
    ]
    assert report.run_machines({"git_sha": "a"}) == ["unknown"]  # an older run
    run = {"git_sha": "a" * 40, "git_dirty": False, "duration_s": 60.0, "cpu_s": 50.0}
    one = [{**run, "machines": ["AMD EPYC (AVX2)"]}] * 2
    assert report.provenance_markdown(one).endswith("; computed on AMD EPYC (AVX2).")
    old = {**run, "machines": ["unknown"]}  # made before runs recorded it
    text = report.provenance_markdown([one[0], old])
    assert "computed on AMD EPYC (AVX2); 1 of them did not record" in text
    two = [one[0], {**run, "machines": report.run_machines(moved)}]
    text = report.provenance_markdown(two)
    assert "on 2 machine types (AMD EPYC (AVX2), Intel(R) Xeon(R) Processor" in text
    assert "machine types" not in report.provenance_markdown([one[0], old])
    assert "two samples, not one result" in text
    manifest = report.report_manifest(
        load_ablation(write(tmp_path, GOOD)), time.time(), {}, runs=two
    )
    assert manifest["runs_from_several_machines"] is True
    assert manifest["run_machines"] == sorted(report.run_machines(moved))


def test_the_halfway_table_separates_arms_whose_final_values_tie():
    # Both arms end at 100 on every seed; "fast" gets there by half the
    # budget, "slow" only at the end: the final test sees nothing, the halfway
    # one (the generation at 5 of 10 evaluations) a complete separation.
    from bdlab.report import finals, halfway_markdown

    rows = [
        {"arm": arm, "task": "t", "seed": s, "evaluations": e, "qd_score": v}
        for arm, pace in (("slow", 10.0), ("fast", 20.0))
        for s in range(6)
        for e in (2.0, 5.0, 8.0, 10.0)
        for v in [min(100.0, pace * e + s)]
    ]
    (final,) = pairwise_tests(rows, "t")
    (half,) = pairwise_tests(rows, "t", fraction=0.5)
    assert final["p"] == 1.0 and final["a12"] == 0.5
    assert half["a12"] == 0.0 and half["p"] < 0.01
    np.testing.assert_array_equal(finals(rows, "t", "slow", "qd_score", 0.5),
                                  50.0 + np.arange(6))  # fmt: skip
    table = "\n".join(halfway_markdown(rows, "t"))
    assert "after 5 evaluations" in table
    assert "| slow | fast | 52 | 100 | 0.0 |" in table
