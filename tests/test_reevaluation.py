"""Re-evaluating final archives: how much of a stochastic QD-score is luck."""

import json
import os
import shutil
import textwrap
from pathlib import Path

import numpy as np
import pytest

from bdlab.ablation import AblationError, load_ablation, reevaluate_runs
from bdlab.ablation.markdown import reevaluation_markdown
from bdlab.archive import CVTArchive, GridArchive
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
from bdlab.runner import Runner
from bdlab.tasks import TASKS, get_task, make_env


def _run(folder, task, algo="me", seed=0):
    config = make_config(
        "smoke", task=task, algo=algo, seed=seed, evaluations=40,
        initial_population=20, batch_size=10, workers=1, progress=False,
    )  # fmt: skip
    Runner(config, folder).run()
    return folder


@pytest.fixture(scope="module")
def walker_run(tmp_path_factory):
    """``walker_run(folder)``: a copy in ``folder`` of one walker run (made
    once for the module), to re-evaluate or damage."""
    run = _run(tmp_path_factory.mktemp("walker") / "run", "walker")

    def copy(folder):
        return Path(shutil.copytree(run, folder))

    return copy


@pytest.mark.parametrize("name", sorted(TASKS))
def test_a_task_is_stochastic_exactly_when_its_start_depends_on_the_seed(name):
    env = make_env(get_task(name))
    first = [env.reset(seed=s)[0] for s in (1, 2)]
    assert (not np.array_equal(*first)) == get_task(name).stochastic


def test_the_corrected_archive_by_hand():
    """Two elites whose mean descriptors fall in one cell compete again (the
    better mean wins), and the expected score keeps each in its own cell."""
    archive = CVTArchive(np.array([[0.25], [0.75]]), 1)
    archive.add(
        genomes=np.array([[1.0], [2.0]]),
        descriptors=[[0.2], [0.8]],
        fitness=[10.0, 8.0],
    )
    fitness = np.array([[6.0, 8.0], [7.0, 9.0]])  # means 7 and 8
    descriptors = np.array([[[0.2], [0.3]], [[0.3], [0.4]]])  # both -> cell 0
    s = summarise(archive, np.array([0, 1]), fitness, descriptors, qd_offset=100)
    assert s["qd_score_recorded"] == 18.0 and s["qd_score_expected"] == 15.0
    assert s["qd_score_corrected"] == 8.0 and s["coverage_corrected"] == 0.5
    assert s["qd_score_offset_recorded"] == 218.0
    assert s["qd_score_offset_expected"] == 215.0
    assert s["qd_score_offset_corrected"] == 108.0
    assert s["share_in_own_cell"] == 0.5  # elite 0's two rollouts, none of 1's
    assert s["median_fitness_std"] == pytest.approx(2**0.5)  # sample std
    assert s["median_recorded_minus_mean"] == 1.5  # 3 and 0


def test_a_lost_cell_lowers_the_offset_score_even_with_negative_fitness():
    archive = CVTArchive(np.array([[0.25], [0.75]]), 1)
    archive.add(
        genomes=np.array([[1.0], [2.0]]),
        descriptors=[[0.2], [0.8]],
        fitness=[-10.0, -20.0],
    )
    fitness = np.array([[-10.0, -10.0], [-20.0, -20.0]])
    descriptors = np.full((2, 2, 1), 0.2)  # both elites now land in cell 0
    s = summarise(archive, [0, 1], fitness, descriptors, qd_offset=100)
    assert s["qd_score_corrected"] > s["qd_score_recorded"]  # raw: -10 > -30
    assert s["qd_score_offset_corrected"] == 90 < s["qd_score_offset_recorded"]


def test_a_grid_archive_is_corrected_with_its_own_cells():
    """Contact fractions k / T fall on grid borders, where the nearest centre
    and the grid's floor disagree: the corrected archive uses the grid's."""
    archive = GridArchive(4, 1, 1)
    border = [[0.25], [0.5], [0.75]]  # each on a border between two cells
    archive.add(genomes=np.zeros((3, 1)), descriptors=border, fitness=[1.0, 2.0, 3.0])
    cells = np.flatnonzero(archive.filled)
    fitness = archive.fitness[cells][:, None].repeat(2, axis=1)
    descriptors = np.asarray(border)[:, None, :].repeat(2, axis=1)
    s = summarise(archive, cells, fitness, descriptors)
    assert s["qd_score_corrected"] == s["qd_score_recorded"] == 6.0
    assert s["coverage_corrected"] == s["coverage_recorded"]
    assert s["share_in_own_cell"] == 1.0


def test_a_deterministic_task_reevaluates_to_its_recorded_archive(tmp_path):
    folder = _run(tmp_path / "run", "point-omni")
    s = reevaluate(folder, rollouts=3)
    assert s["qd_score_expected"] == s["qd_score_recorded"] == s["qd_score_corrected"]
    assert s["coverage_corrected"] == s["coverage_recorded"]
    assert s["share_in_own_cell"] == 1.0 and s["median_fitness_std"] == 0.0
    assert s["cost"]["episodes"] == 3 * s["elites"]
    assert s["cost"]["counted_in_budget"] is False
    assert json.loads((folder / SUMMARY).read_text())["elites"] == s["elites"]


@pytest.mark.slow
def test_the_deterministic_ant_reevaluates_to_its_recorded_archive(tmp_path):
    """ant-omni on pybullet: every reset seed gives the recorded episode."""
    config = make_config(
        "smoke", task="ant-omni", algo="me", evaluations=20,
        initial_population=20, batch_size=10, workers=2, progress=False,
    )  # fmt: skip
    folder = tmp_path / "run"
    Runner(config, folder).run()
    s = reevaluate(folder, rollouts=2, workers=2)
    assert s["qd_score_expected"] == s["qd_score_recorded"] == s["qd_score_corrected"]
    assert s["share_in_own_cell"] == 1.0 and s["median_fitness_std"] == 0.0


def test_a_reevaluation_of_an_older_archive_is_redone(walker_run, tmp_path):
    folder = walker_run(tmp_path / "run")
    reevaluate(folder, rollouts=2)
    assert not needs_reevaluation(folder, 2)
    from bdlab.archive import Archive

    archive = Archive.load(folder / "archive_final.npz")
    archive.fitness[archive.filled] += 1.0  # the run's archive changed
    archive.save(folder / "archive_final.npz")
    assert needs_reevaluation(folder, 2)
    reevaluate(folder, rollouts=2)
    assert not needs_reevaluation(folder, 2)
    (folder / ARRAYS).unlink()
    assert needs_reevaluation(folder, 2)


def test_a_damaged_run_folder_gets_one_clear_message(walker_run, tmp_path, capsys):
    folder = walker_run(tmp_path / "run")
    (folder / "archive_final.npz").write_bytes(b"not a zip")
    assert main(["reevaluate", str(folder)]) == 1
    err = capsys.readouterr().err
    assert "archive_final.npz cannot be read as an archive" in err
    assert "Traceback" not in err
    (folder / "config.json").write_text('{"task": "mars"}')
    assert main(["reevaluate", str(folder)]) == 1
    assert "task = 'mars' is not known" in capsys.readouterr().err


def test_walker_reevaluation_is_reproducible_and_shows_the_luck(walker_run, tmp_path):
    """Fresh seeds (not the run's), the same numbers on 1 or 2 workers, and
    the recorded QD-score above the expected one (elites kept their best draw)."""
    folder = walker_run(tmp_path / "run")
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


@pytest.mark.slow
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
def test_a_bad_reevaluate_value_names_its_line(value, ablation_file):
    text = ablation_file.text.replace(
        'baseline = "me"\n', f'baseline = "me"\nreevaluate = {value}\n'
    )
    path = ablation_file(text)
    with pytest.raises(AblationError, match="line 7: reevaluate = "):
        load_ablation(path)


def test_the_cli_reevaluates_a_run_and_refuses_bad_input(walker_run, tmp_path, capsys):
    folder = walker_run(tmp_path / "run")
    assert main(["reevaluate", str(folder), "--rollouts", "2"]) == 0
    out = capsys.readouterr().out
    assert "x 2 rollouts" in out and "corrected" in out
    assert main(["reevaluate", str(folder), "--rollouts", "0"]) == 1
    assert "rollouts = 0 must be an integer from 1 to 1000" in capsys.readouterr().err
    assert main(["reevaluate", str(tmp_path / "none")]) == 1
    assert "no archive_final.npz" in capsys.readouterr().err
