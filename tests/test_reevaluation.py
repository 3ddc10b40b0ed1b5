"""Re-evaluating final archives: how much of a stochastic QD-score is luck."""

import json
import os
import textwrap

import numpy as np
import pytest

from bdlab.ablation import AblationError, load_ablation, reevaluate_runs
from bdlab.archive import CVTArchive
from bdlab.cli import main
from bdlab.config import make_config
from bdlab.policy import policy_shape_for
from bdlab.reevaluation import (
    ARRAYS,
    SUMMARY,
    needs_reevaluation,
    reevaluate,
    reevaluation_seeds,
    summarise,
)
from bdlab.report import reevaluation_markdown
from bdlab.runner import Runner
from bdlab.tasks import TASKS, get_task, make_env


def _run(folder, task, algo="me", seed=0):
    config = make_config(
        "smoke", task=task, algo=algo, seed=seed, evaluations=40,
        initial_population=20, batch_size=10, workers=1, progress=False,
    )  # fmt: skip
    Runner(config, folder).run()
    return folder


@pytest.mark.parametrize("name", sorted(TASKS))
def test_a_task_is_stochastic_exactly_when_its_start_depends_on_the_seed(name):
    env = make_env(get_task(name))
    first = [env.reset(seed=s)[0] for s in (1, 2)]
    assert (not np.array_equal(*first)) == get_task(name).stochastic


def test_the_corrected_archive_by_hand():
    """Two elites whose mean descriptors fall in one cell compete again (the
    better mean wins), and the expected score keeps each in its own cell."""
    archive = CVTArchive(np.array([[0.25], [0.75]]), 1)
    archive.add(np.array([[1.0], [2.0]]), [[0.2], [0.8]], [10.0, 8.0])
    fitness = np.array([[6.0, 8.0], [7.0, 9.0]])  # means 7 and 8
    descriptors = np.array([[[0.2], [0.3]], [[0.3], [0.4]]])  # both -> cell 0
    s = summarise(archive, np.array([0, 1]), fitness, descriptors)
    assert s["qd_score_recorded"] == 18.0 and s["qd_score_expected"] == 15.0
    assert s["qd_score_corrected"] == 8.0 and s["coverage_corrected"] == 0.5
    assert s["share_in_own_cell"] == 0.5  # elite 0's two rollouts, none of 1's
    assert s["median_fitness_std"] == 1.0
    assert s["median_recorded_minus_mean"] == 1.5  # 3 and 0


def test_a_deterministic_task_reevaluates_to_its_recorded_archive(tmp_path):
    folder = _run(tmp_path / "run", "point-omni")
    s = reevaluate(folder, rollouts=3)
    assert s["qd_score_expected"] == s["qd_score_recorded"] == s["qd_score_corrected"]
    assert s["coverage_corrected"] == s["coverage_recorded"]
    assert s["share_in_own_cell"] == 1.0 and s["median_fitness_std"] == 0.0
    assert s["cost"]["episodes"] == 3 * s["elites"]
    assert s["cost"]["counted_in_budget"] is False
    assert json.loads((folder / SUMMARY).read_text())["elites"] == s["elites"]


def test_walker_reevaluation_is_reproducible_and_shows_the_luck(tmp_path):
    """Fresh seeds (not the run's), the same numbers on 1 or 2 workers, and
    the recorded QD-score above the expected one (elites kept their best draw)."""
    folder = _run(tmp_path / "run", "walker")
    config = json.loads((folder / "config.json").read_text())
    one = reevaluate(folder, rollouts=4, workers=1)
    arrays = dict(np.load(folder / ARRAYS))
    two = reevaluate(folder, rollouts=4, workers=2)
    for key in one:
        if key != "cost":
            assert one[key] == two[key], key
    np.testing.assert_array_equal(
        arrays["fitness"], np.load(folder / ARRAYS)["fitness"]
    )
    assert arrays["fitness"].shape == (one["elites"], 4)
    assert one["qd_score_recorded"] > one["qd_score_expected"]
    assert one["median_fitness_std"] > 0 and one["share_in_own_cell"] < 1
    # each rollout is a genome's episode from its re-evaluation seed
    from bdlab.archive import Archive
    from bdlab.evaluation import run_episode

    archive = Archive.load(folder / "archive_final.npz")
    cell = int(arrays["cells"][0])
    seed = int(reevaluation_seeds(config["seed"], [cell], 4)[0, 2])
    task = get_task("walker")
    fit = run_episode(task, policy_shape_for(task), archive.genomes[cell], seed)[0]
    assert arrays["fitness"][0, 2] == fit


def test_an_ablation_reevaluates_once_and_reports_it(tmp_path):
    path = tmp_path / "a.toml"
    path.write_text(textwrap.dedent("""\
        name = "luck"
        tasks = ["walker", "point-omni"]
        seeds = [0, 1]
        budget = "smoke"
        baseline = "me"
        reevaluate = 2

        [arms.me]
        algo = "me"

        [arms.me-wide]
        algo = "me"
        variation.sigma_iso = 0.05
        """))  # fmt: skip
    ablation = load_ablation(path)
    assert ablation.reevaluate == 2
    runs = tmp_path / "runs"
    for job in ablation.jobs():
        _run(job.folder(runs), job.task, seed=job.seed)
    log = []
    reevaluate_runs(ablation, runs, log=log.append)
    assert len(log) == 4  # walker only: point-omni is deterministic
    walker = [j for j in ablation.jobs() if j.task == "walker"]
    assert not any(needs_reevaluation(j.folder(runs), 2) for j in walker)
    assert needs_reevaluation(walker[0].folder(runs), 3)  # other rollouts
    stamp = os.path.getmtime(walker[0].folder(runs) / SUMMARY)
    reevaluate_runs(ablation, runs, log=log.append)
    assert len(log) == 4  # nothing redone
    assert os.path.getmtime(walker[0].folder(runs) / SUMMARY) == stamp
    text = "\n".join(reevaluation_markdown(ablation, runs, "walker"))
    assert "2 rollouts per elite" in text
    recorded = [
        json.loads((j.folder(runs) / SUMMARY).read_text())["qd_score_recorded"]
        for j in walker
        if j.arm.name == "me"
    ]
    row = next(line for line in text.splitlines() if line.startswith("| me |"))
    assert row.split(" | ")[1].startswith(f"{np.median(recorded):,.0f} [")
    assert reevaluation_markdown(ablation, runs, "point-omni") == []


@pytest.mark.parametrize("value", ["-1", "true", "2000", '"10"'])
def test_a_bad_reevaluate_value_names_its_line(value, tmp_path):
    path = tmp_path / "a.toml"
    path.write_text(
        f'name = "x"\ntasks = ["walker"]\nseeds = [0]\nbudget = "smoke"\n'
        f'baseline = "me"\nreevaluate = {value}\n\n[arms.me]\nalgo = "me"\n'
    )
    with pytest.raises(AblationError, match="line 6: reevaluate = "):
        load_ablation(path)


def test_the_cli_reevaluates_a_run_and_refuses_bad_input(tmp_path, capsys):
    folder = _run(tmp_path / "run", "walker")
    assert main(["reevaluate", str(folder), "--rollouts", "2"]) == 0
    out = capsys.readouterr().out
    assert "x 2 rollouts" in out and "corrected" in out
    assert main(["reevaluate", str(folder), "--rollouts", "0"]) == 1
    assert "rollouts = 0 must be an integer >= 1" in capsys.readouterr().err
    assert main(["reevaluate", str(tmp_path / "none")]) == 1
    assert "no archive_final.npz" in capsys.readouterr().err
