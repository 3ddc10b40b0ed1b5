"""Ablation files: parsing, checking, the arm schema (bdlab.ablation.file)."""

import json

import pytest

from bdlab.ablation import AblationError, load_ablation
from bdlab.cli import main
from bdlab.config import EXECUTION_ONLY, RUN_AXES, make_config, setting_paths


def test_a_good_file_lists_every_job(ablation_file):
    ablation = load_ablation(ablation_file(ablation_file.text))
    assert [a.name for a in ablation.arms] == ["me", "bd"]
    jobs = ablation.jobs()
    assert len(jobs) == 4
    assert jobs[-1].config.greedy_actors == 2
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
        (("description", "workers = 2\ndescription"), "line 2: 'workers' in the file's top level is where and how a run executes"),
        (("greedy_actors = 2", "device = \"cpu\""), "line 13: 'rl.device' in arm 'bd' is where and how a run executes"),
        (("greedy_actors = 2", "checkpoint_every = 1"), "'checkpoint_every' in arm 'bd' is where and how a run executes"),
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
        (("description", "curve_bootstrap = 5\ndescription"), "line 2: curve_bootstrap = 5 must be 0 (the IQR band only) or an integer from 10 to 100_000"),
        (("description", "curve_bootstrap = true\ndescription"), "line 2: curve_bootstrap = True must be"),
        (("description", "curve_bootstrap = 1.5\ndescription"), "line 2: curve_bootstrap = 1.5 must be an integer"),
        (("description", "reach = [\"pga\"]\ndescription"), "line 2: reach = ['pga'] must be a non-empty list of the file's arms ['me', 'bd']"),
        (("description", "reach = []\ndescription"), "line 2: reach = [] must be a non-empty list"),
        (("description", "reach = \"me\"\ndescription"), "line 2: reach = 'me' must be a list"),
        (("description", "reach = [\"me\", \"me\"]\ndescription"), "line 2: reach lists arm me more than once"),
    ],
)  # fmt: skip
def test_a_bad_ablation_file_names_the_line_and_what_is_allowed(
    edit, message, ablation_file
):
    path = ablation_file(ablation_file.text.replace(*edit))
    with pytest.raises(AblationError) as err:
        load_ablation(path)
    assert message in str(err.value)


def test_the_cli_refuses_a_bad_file_before_running(tmp_path, capsys, ablation_file):
    path = ablation_file(ablation_file.text.replace('algo = "me"', 'algo = "sac"'))
    with pytest.raises(SystemExit) as exit_:
        main(["ablate", str(path), "--runs-dir", str(tmp_path / "runs")])
    assert exit_.value.code == 2 and "algo = 'sac'" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_a_shipped_ablation_is_named_by_its_name(tmp_path, monkeypatch, ablation_file):
    from pathlib import Path

    from bdlab.ablation import ablation_path, shipped

    monkeypatch.chdir(tmp_path)  # no ablations/ folder here
    assert ablation_path("greedy_actors") == shipped("ablations") / "greedy_actors.toml"
    assert load_ablation(ablation_path("greedy_actors")).name == "greedy_actors"
    # a file in the working folder wins over a shipped name; a path is a path
    Path("greedy_actors").write_text(ablation_file.text)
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
def test_every_science_setting_is_an_arm_key(name, path, value, ablation_file):
    """Any config field (flat or dotted) can be set per arm, here to a value of
    the right type, and reaches the run's config; the schema comes from the
    dataclasses, so it cannot drift from them."""
    value = _different(name, value)
    text = ablation_file.text.replace("greedy_actors = 2", f"{name} = {_toml(value)}")
    if name == "algo":
        text = text.replace('algo = "bd-pga"\n', "")
    if name == "archive":
        text = text.replace("archive = ", "n_cells = 36\narchive = ")
    ablation = load_ablation(ablation_file(text))
    config = ablation.jobs()[-1].config.to_dict()
    section, _, field = path.rpartition(".")
    got = (config[section] if section else config)[field]
    assert json.loads(json.dumps(got)) == json.loads(json.dumps(value))
    assert got != _default(path)  # it really changed


def test_top_level_settings_apply_to_every_arm_and_arms_override_them(ablation_file):
    text = ablation_file.text.replace(
        'baseline = "me"', 'baseline = "me"\ncritic_steps = 7\nrl.pg_lr = 0.01'
    )
    text = text.replace("greedy_actors = 2", "greedy_actors = 2\ncritic_steps = 9")
    ablation = load_ablation(ablation_file(text))
    me, bd = ablation.jobs()[0].config, ablation.jobs()[-1].config
    assert (me.rl.critic_steps, me.rl.pg_lr) == (7, 0.01)
    assert (bd.rl.critic_steps, bd.rl.pg_lr) == (9, 0.01)


def test_every_committed_ablation_file_loads_and_names_its_baseline():
    from pathlib import Path

    files = sorted(Path(__file__).parents[2].glob("ablations/*.toml"))
    assert len(files) >= 6
    for path in files:
        ablation = load_ablation(path)
        assert ablation.baseline in [a.name for a in ablation.arms]
        for job in ablation.jobs()[:: len(ablation.seeds)]:
            assert job.config.task == job.task  # every arm makes a valid config


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("greedy_actors = 2", "critic_steps = 3\nrl.critic_steps = 4"), "sets 'rl.critic_steps' twice"),
        (("greedy_actors = 2", "pg_settings = \"gecco21\"\npg_steps = 3"), "give either the preset"),
        (("description", "label = \"x\"\ndescription"), "line 2: label names one arm"),
        (("greedy_actors = 2", "snapshots = [0.5, 1.0]"), "'snapshots' in arm 'bd' is where and how a run executes"),
        (("tasks = [\"point-omni\"]", "tasks = [[\"point-omni\"]]"), "task ['point-omni'] is not known"),
        (("seeds = [0, 1]", "seeds = [4294967296]"), "must be a non-empty list of integers in [0, 2**32)"),
        (("greedy_actors = 2", "descriptor_bounds = [[0, 1], [0, \"x\"]]"), "line 13: arm 'bd' on point-omni: descriptor_bounds"),
        (("[arms.bd]", "[arms.bd]  # a comment"), None),
    ],
)  # fmt: skip
def test_conflicting_or_odd_settings_are_refused_or_read_right(
    edit, message, ablation_file
):
    path = ablation_file(ablation_file.text.replace(*edit))
    if message is None:
        assert load_ablation(path).arms[1].greedy_actors == 2
        return
    with pytest.raises(AblationError) as err:
        load_ablation(path)
    assert message in str(err.value)


def test_an_override_that_breaks_an_arm_is_an_ablation_error(tmp_path, ablation_file):
    from bdlab.ablation import job_state

    text = ablation_file.text.replace(
        "greedy_actors = 2", "greedy_actors = 2\ninitial_population = 100"
    )
    ablation = load_ablation(ablation_file(text.replace('"smoke"', '"demo"', 1)))
    smoke = ablation.with_overrides(budget="smoke")
    with pytest.raises(AblationError, match="arm 'bd' on point-omni at budget 'smoke'"):
        job_state(smoke.jobs()[-1], tmp_path / "runs")


def test_curve_bootstrap_is_read_and_kept_through_overrides(ablation_file):
    plain = load_ablation(ablation_file())
    path = ablation_file(
        ablation_file.text.replace(
            "description", "curve_bootstrap = 500\ndescription", 1
        )
    )
    banded = load_ablation(path)
    assert (plain.curve_bootstrap, banded.curve_bootstrap) == (0, 500)
    assert banded.with_overrides(seeds=[0, 1, 2]).curve_bootstrap == 500


REFERENCE = """
[reference]
source = "a paper's Fig. 2"
task = "point-omni"
evaluations = 40

[[reference.rows]]
label = "MAP-Elites"
arms = ["me"]
qd_score = 1200
mean_fitness = 30.0
"""


def test_a_reference_is_read_in_its_metrics_order(ablation_file):
    path = ablation_file(ablation_file.text + REFERENCE.replace(
        'arms = ["me"]', 'arms = ["me", "bd"]\nmax_fitness = 50'))  # fmt: skip
    reference = load_ablation(path).reference
    assert (reference.source, reference.task, reference.evaluations) == (
        "a paper's Fig. 2", "point-omni", 40)  # fmt: skip
    (row,) = reference.rows
    assert row.label == "MAP-Elites" and row.arms == ("me", "bd")
    assert row.values == (("qd_score", 1200.0), ("max_fitness", 50.0),
                          ("mean_fitness", 30.0))  # fmt: skip
    assert load_ablation(ablation_file()).reference is None


@pytest.mark.parametrize(
    "edit, message",
    [
        (('task = "point-omni"\n', ""), "[reference] needs 'task' (a string)"),
        (('evaluations = 40', 'evaluations = "40"'), "line 18: reference evaluations = '40' must be an integer"),
        (('evaluations = 40', 'evaluations = 0'), "reference evaluations = 0 must be a positive integer"),
        (('task = "point-omni"', 'task = "walker"'), "reference task 'walker' is not one of the file's tasks ['point-omni']"),
        (('source', 'colour = 1\nsource'), "unknown key(s) ['colour'] in [reference]"),
        (('arms = ["me"]', 'arms = ["pga"]'), "reference row 1 ('MAP-Elites'): arms = ['pga'] must be a non-empty list of the file's arms ['me', 'bd']"),
        (('arms = ["me"]', 'arms = []'), "arms = [] must be a non-empty list"),
        (('qd_score = 1200', 'qd_scor = 1200'), "unknown metric(s) ['qd_scor']; allowed: ['qd_score', 'filled_cells'"),
        (('qd_score = 1200', 'qd_score = true'), "qd_score = True must be a finite number"),
        (('qd_score = 1200', 'qd_score = nan'), "qd_score = nan must be a finite number"),
        (('qd_score = 1200\nmean_fitness = 30.0\n', ''), "('MAP-Elites') gives no number"),
        (('label = "MAP-Elites"', 'label = " "'), "reference row 1: label = ' ' must be a non-empty string"),
        (('[[reference.rows]]', 'rows = 3\n[reference.other]'), "reference rows = 3 must be a list"),
    ],
)  # fmt: skip
def test_a_bad_reference_names_what_is_allowed(edit, message, ablation_file):
    path = ablation_file(ablation_file.text + REFERENCE.replace(*edit))
    with pytest.raises(AblationError) as err:
        load_ablation(path)
    assert message in str(err.value)


def test_two_reference_rows_may_not_share_a_label(ablation_file):
    twice = REFERENCE + '[[reference.rows]]\nlabel = "MAP-Elites"\narms = ["bd"]\nqd_score = 1\n'
    with pytest.raises(AblationError, match="label lists reference row MAP-Elites"):
        load_ablation(ablation_file(ablation_file.text + twice))


def test_reach_names_the_arms_every_arm_is_timed_to(ablation_file):
    plain = load_ablation(ablation_file())
    assert plain.reach == () and plain.reach_targets == ("me",)
    both = ablation_file(ablation_file.text.replace(
        "description", 'reach = ["bd", "me"]\ndescription'))  # fmt: skip
    assert load_ablation(both).reach_targets == ("bd", "me")
