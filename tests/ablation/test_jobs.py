"""Run folders' states and copies of finished runs (bdlab.ablation.jobs)."""

import json

import pytest

from bdlab.ablation import AblationError, load_ablation, run_ablation


def test_a_run_folder_of_the_old_reward_policy_is_not_taken_for_a_new_run(
    tmp_path, ablation_file
):
    """A config.json written before one reward policy (no rl.reward_clip) is read
    as it ran: a PGA-ME critic on raw rewards, not today's offset + clip."""
    from bdlab.ablation import job_state
    from bdlab.config import RunConfig

    text = ablation_file.text.replace('tasks = ["point-omni"]', 'tasks = ["walker"]')
    text = text.replace('algo = "me"', 'algo = "pga-me"')
    job = load_ablation(ablation_file(text)).jobs()[0]
    old = job.config.to_dict()
    del old["rl"]["reward_clip"]
    assert RunConfig.from_dict(old).critic_reward_offset() == 0.0  # as it ran
    folder = job.folder(tmp_path / "runs")
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(old))
    with pytest.raises(AblationError, match="holds a run of another config"):
        job_state(job, tmp_path / "runs")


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
