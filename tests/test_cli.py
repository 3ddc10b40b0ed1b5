import json

import pytest
import torch

from bdlab.cli import main
from bdlab.config import ConfigError, RunConfig, make_config


def run_cli(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", *args])
    return exc.value.code, capsys.readouterr().err


@pytest.mark.parametrize(
    "args, message",
    [
        (["--task", "humanoid"], "invalid choice: 'humanoid'"),
        (["--algo", "sac"], "invalid choice: 'sac'"),
        (["--budget", "huge"], "invalid choice: 'huge'"),
        (["--evaluations", "0"], "evaluations = 0 must be >= 1"),
        (["--evaluations", "-5"], "evaluations = -5 must be >= 1"),
        (["--batch-size", "0"], "batch_size = 0 must be >= 1"),
        (["--cells", "0"], "n_cells = 0 must be >= 1"),
        (["--seed", "-1"], "seed = -1 must be >= 0"),
        (["--workers", "-2"], "workers = -2 must be >= 0"),
        (
            ["--initial-population", "500", "--evaluations", "100"],
            "initial_population = 500 exceeds the budget",
        ),
        (["--descriptor-bounds", "-4", "4"], "needs 2 (low, high) pairs"),
        (["--descriptor-bounds", "-4", "4", "1"], "must be LOW HIGH pairs"),
        (["--descriptor-bounds", "4", "-4", "-4", "4"], "low < high"),
        (["--archive", "grid", "--cells", "1000"], "not resolution^2"),
        (["--evaluations", "ten"], "invalid int value: 'ten'"),
        (["--algo", "pga-me", "--greedy-actors", "4"], "needs a BD-aware critic"),
        (["--algo", "me", "--greedy-actors", "2"], "has no critic"),
        (
            ["--algo", "bd-pga", "--greedy-actors", "0"],
            "greedy_actors = 0 must be >= 1",
        ),
        (
            ["--algo", "bd-pga", "--greedy-actors", "100"],
            "greedy_actors = 100 does not fit a batch of 100",
        ),
        (["--pg-settings", "fast"], "invalid choice: 'fast'"),
        (["--critic-steps", "-1"], "rl.critic_steps = -1 must be >= 0"),
        (["--length-scale", "0"], "rl.length_scale = 0.0 must be a finite number > 0"),
        (["--checkpoint-every", "-1"], "checkpoint_every = -1 must be >= 0"),
        (["--greedy-actors", "two"], "invalid int value: 'two'"),
        (
            ["--resume", "/nonexistent/run"],
            "holds no run to resume (no config.json there)",
        ),
        (["--resume", "/tmp", "--seed", "2"], "--seed cannot be given with it"),
        (
            ["--cells", "6000", "--budget", "smoke"],
            "cvt_samples = 5000 must be >= 6000",
        ),
        (["--batch-size", "-3"], "batch_size = -3 must be >= 1"),
        (
            ["--length-scale", "-1"],
            "rl.length_scale = -1.0 must be a finite number > 0",
        ),
        (["--critic-steps", "many"], "invalid int value: 'many'"),
        (["--descriptor-bounds", "a", "b", "c", "d"], "invalid float value: 'a'"),
        (["--scheduler", "tcp://x:1"], "--scheduler needs --executor dask"),
    ],
)
def test_bad_input_gets_one_clear_message_and_exit_2(args, message, capsys, tmp_path):
    out = [] if "--resume" in args else ["--out", str(tmp_path / "x")]
    code, err = run_cli([*args, *out], capsys)
    assert code == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()  # nothing was created before the check


def test_a_folder_holding_a_run_is_refused(capsys, tmp_path):
    out = tmp_path / "run"
    args = [
        "--task",
        "point-omni",
        "--budget",
        "smoke",
        "--no-progress",
        "--out",
        str(out),
    ]
    assert main(["run", *args]) == 0
    cli_out = capsys.readouterr().out
    assert "coverage" in cli_out and str(out) in cli_out
    metrics_before = (out / "metrics.csv").read_bytes()
    code, err = run_cli(args, capsys)
    assert code == 2 and "already holds a run" in err
    assert (out / "metrics.csv").read_bytes() == metrics_before


def test_config_round_trips_through_json():
    config = make_config("smoke", task="ant-omni", descriptor_bounds=((-3, 3), (-3, 3)))
    again = RunConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    assert again == config


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"task": 3}, "task = 3 is not known"),
        ({"evaluations": 10.5}, "must be an integer"),
        ({"progress": "yes"}, "must be true or false"),
        ({"snapshots": (0.0,)}, "fractions in (0, 1]"),
        ({"policy_hidden": ()}, "positive integers"),
        ({"cvt_samples": 10, "n_cells": 32}, "cvt_samples = 10 must be >= 32"),
        ({"colour": "red"}, "unknown config keys ['colour']"),
        ({"rl": {"gamma": 1.5}}, "rl.gamma = 1.5 must be a number in [0, 1]"),
        ({"rl": {"pg_share": -0.1}}, "rl.pg_share = -0.1 must be a number in [0, 1]"),
        ({"rl": {"critic_lr": 0}}, "rl.critic_lr = 0 must be a finite number > 0"),
        ({"rl": {"critic_batch": 0}}, "rl.critic_batch = 0 must be >= 1"),
        ({"rl": {"reward_offset": "big"}}, "rl.reward_offset = 'big' must be a number"),
        ({"rl": {"critic_hidden": (0,)}}, "rl.critic_hidden = (0,) must be positive"),
        ({"rl": {"speed": 2}}, "unknown rl keys ['speed']"),
        ({"rl": {"device": "tpu"}}, "rl.device = 'tpu' is not a device; choose"),
        ({"simulator": "mujoco"}, "simulator = 'mujoco' is not known"),
    ],
)
def test_config_validation_names_the_value(overrides, message):
    with pytest.raises(ConfigError) as err:
        make_config("smoke", **overrides)
    assert message in str(err.value)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_a_gpu_device_without_a_gpu_is_refused_before_any_compute():
    with pytest.raises(ConfigError, match="rl.device = 'cuda' but torch sees no GPU"):
        make_config("smoke", algo="pga-me", rl={"device": "cuda"})


def test_an_older_config_without_the_newer_fields_still_matches():
    # run folders written before `simulator` and `rl.device` existed
    from bdlab.checkpoint import comparable

    config = json.loads(json.dumps(make_config("smoke", algo="bd-pga").to_dict()))
    older = {k: v for k, v in config.items() if k != "simulator"}
    older["rl"] = {k: v for k, v in config["rl"].items() if k != "device"}
    assert comparable(older) == comparable(config)
    other = {**config, "rl": {**config["rl"], "critic_steps": 3}}
    assert comparable(other) != comparable(config)


def test_pg_settings_and_greedy_actors_reach_the_config(capsys, tmp_path):
    out = tmp_path / "run"
    args = ["--task", "point-omni", "--budget", "smoke", "--algo", "bd-pga"]
    args += ["--greedy-actors", "3", "--pg-settings", "gecco21", "--critic-steps", "7"]
    assert main(["run", *args, "--no-progress", "--out", str(out)]) == 0
    config = RunConfig.from_dict(json.loads((out / "config.json").read_text()))
    assert config.greedy_actors == 3 and config.algo == "bd-pga"
    assert (config.rl.pg_steps, config.rl.pg_lr) == (10, 0.001)
    assert config.rl.critic_steps == 7


@pytest.mark.parametrize(
    "files, message",
    [
        ({}, "holds no run to rerun (no config.json there)"),
        (
            {"config.json": '{"task": "point-omni", "colour": 1}'},
            "unknown config keys ['colour']",
        ),
        ({"config.json": '{"task": "mars"}'}, "task = 'mars' is not known"),
        ({"config.json": '{"seed": -4}'}, "seed = -4 must be >= 0"),
    ],
)
def test_rerun_of_a_bad_folder_is_refused(files, message, tmp_path, capsys):
    source = tmp_path / "source"
    source.mkdir()
    for name, text in files.items():
        (source / name).write_text(text)
    with pytest.raises(SystemExit) as exit_:
        main(["rerun", str(source), "--out", str(tmp_path / "new")])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and message in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "new").exists()
