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
            ["--algo", "bd-pga", "--greedy-actors", "20"],
            "greedy_actors = 20 does not fit a batch of 20",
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


# ------------------------------------------------------------- every setting a flag

import dataclasses  # noqa: E402
import re  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from bdlab import cli  # noqa: E402
from bdlab.config import (  # noqa: E402
    GA_OPERATORS,
    SCHEDULES,
    RLConfig,
    VariationConfig,
    field_docs,
)

ROOT = Path(__file__).resolve().parents[1]


def _paths() -> list[str]:
    """Every leaf field of the run config, as a dotted path."""
    paths = []
    for section, cls in cli.SECTIONS:
        for f in dataclasses.fields(cls):
            if not dataclasses.is_dataclass(f.default_factory):
                paths.append(f"{section}.{f.name}" if section else f.name)
    return paths


def test_every_config_field_is_a_flag_of_bdlab_run_with_its_docstring():
    settings = {s.path: s for s in cli.settings()}
    assert set(settings) == set(_paths())
    assert len(settings) >= 46
    run = cli._subcommand(cli._parser(), "run")
    by_dest = {a.dest: a for a in run._actions}
    for section, cls in cli.SECTIONS:
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            if dataclasses.is_dataclass(f.default_factory):
                continue
            path = f"{section}.{f.name}" if section else f.name
            assert f.name in docs, f"{cls.__name__}.{f.name} has no docstring"
            action = by_dest[path]
            assert action.option_strings[0] == "--" + f.name.replace("_", "-")
            if path != "budget":
                assert cli._plain(docs[f.name]) in action.help.replace("%%", "%")
    assert settings["rl.critic_lr"].flag == "--critic-lr"
    assert settings["variation.sigma_iso"].flag == "--sigma-iso"
    assert settings["variation.operator"].choices == GA_OPERATORS
    assert settings["schedule"].choices == SCHEDULES
    assert settings["n_cells"].flags == ("--n-cells", "--cells")


def test_a_nested_name_that_clashes_gets_its_section_as_a_prefix(monkeypatch):
    @dataclasses.dataclass(frozen=True)
    class Other:
        seed: int = 1
        """A seed of its own."""
        tau: float = 0.1
        """Another tau."""

    monkeypatch.setattr(cli, "SECTIONS", (*cli.SECTIONS, ("other", Other)))
    cli.settings.cache_clear()
    try:
        flags = {s.path: s.flag for s in cli.settings()}
    finally:
        cli.settings.cache_clear()
    assert flags["seed"] == "--seed" and flags["other.seed"] == "--other-seed"
    assert flags["rl.tau"] == "--rl-tau" and flags["other.tau"] == "--other-tau"


def _other(setting):
    """A valid value other than the default: (command-line words, config value)."""
    special = {
        "task": (["walker"], "walker"),
        "budget": (["teach"], "teach"),
        "algo": (["bd-input"], "bd-input"),
        "archive": (["grid", "--n-cells", "36"], "grid"),
        "descriptor_bounds": (["-2", "2", "-1", "1"], ((-2.0, 2.0), (-1.0, 1.0))),
        "snapshots": (["0.5", "1"], (0.5, 1.0)),
        "greedy_actors": (["2"], 2),
        "rl.reward_offset": (["1.5"], 1.5),
        "rl.device": (["cpu"], "cpu"),  # the only device every machine has
        "rl.buffer_capacity": (["5000"], 5000),
    }
    if setting.path in special:
        return special[setting.path]
    config = make_config("smoke", task="point-omni", algo="bd-pga").to_dict()
    section, _, name = setting.path.rpartition(".")
    default = (config[section] if section else config)[name]
    if setting.choices is not None:
        value = next(c for c in setting.choices if c != default)
        return [value], value
    if setting.kind is bool:
        return [], not default
    if setting.count == "many":
        return ["8", "8"], (8, 8)
    if setting.kind is int:
        return [str(default + 1)], default + 1
    if setting.kind is float:
        return [repr(default * 0.5)], default * 0.5
    raise AssertionError(f"no other value for {setting.path}")


@pytest.mark.parametrize("path", _paths())
def test_each_flag_reaches_its_field(path):
    setting = cli._setting(path)
    words, value = _other(setting)
    flag = setting.flag
    if setting.kind is bool:
        flag = setting.flag if value else "--no-" + setting.flag[2:]
    base = ["--task", "point-omni", "--budget", "smoke", "--algo", "bd-pga"]
    config = cli.run_config([*base, flag, *words])
    section, _, name = path.rpartition(".")
    got = getattr(getattr(config, section) if section else config, name)
    assert got == value


def test_only_the_flags_given_reach_make_config(monkeypatch):
    """The flags given, and the front door's task and budget where not given."""
    calls = []
    monkeypatch.setattr(cli, "make_config", lambda **kw: calls.append(kw) or kw)
    cli.run_config([])
    cli.run_config(["--budget", "teach", "--seed", "3", "--critic-lr", "1e-3"])
    cli.run_config(["--sigma-line", "0.1", "--pg-settings", "gecco21"])
    front = {"task": "point-omni", "budget": "smoke"}
    assert calls[0] == {**front, "rl": {}}
    assert calls[1] == {
        "task": "point-omni", "budget": "teach", "seed": 3, "rl": {"critic_lr": 0.001}
    }
    assert calls[2] == {
        **front,
        "rl": {"pg_steps": 10, "pg_lr": 0.001},
        "variation": VariationConfig(sigma_line=0.1),
    }


def test_plain_bdlab_run_is_a_quick_point_omni_run_and_says_so():
    """Issue 51: no flags is MAP-Elites on point-omni at smoke (seconds), not
    RunConfig's own ant-omni at demo (10-15 minutes); flags still win."""
    assert cli.run_config([]) == make_config("smoke", task="point-omni")
    assert cli.run_config([]).task != RunConfig().task == "ant-omni"
    assert cli.run_config(["--task", "ant-omni"]) == make_config("smoke", task="ant-omni")
    assert cli.run_config(["--budget", "demo"]) == make_config("demo", task="point-omni")
    flags = {s.path: s for s in cli.settings()}
    assert "Default: point-omni." in flags["task"].help()
    assert "Default: smoke." in flags["budget"].help()
    run_help = cli._subcommand(cli._parser(), "run").description
    assert "Plain 'bdlab run' is a first run of seconds" in run_help
    assert "on point-omni at the smoke budget" in run_help


def test_no_flags_give_the_budgets_numbers_and_the_dataclass_defaults():
    smoke = cli.run_config(["--budget", "smoke"])
    assert smoke == make_config("smoke", task="point-omni")
    assert (smoke.evaluations, smoke.rl.critic_steps) == (60, 20)
    config = cli.run_config(["--budget", "smoke", "--evaluations", "80",
                             "--no-reward-clip", "--operator", "gaussian"])  # fmt: skip
    assert config == make_config(
        "smoke",
        task="point-omni",
        evaluations=80,
        rl=RLConfig(critic_steps=20, pg_steps=5, reward_clip=False),
        variation=VariationConfig(operator="gaussian"),
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["--operator", "blend"], "invalid choice: 'blend'"),
        (["--sigma-iso", "-1"], "variation.sigma_iso = -1.0 must be a finite number >= 0"),
        (["--critic-lr", "0"], "rl.critic_lr = 0.0 must be a finite number > 0"),
        (["--gamma", "2"], "rl.gamma = 2.0 must be a number in [0, 1]"),
        (["--policy-hidden", "0"], "policy_hidden = (0,) must be positive integers"),
        (["--critic-hidden", "8", "x"], "invalid int value: 'x'"),
        (["--snapshots", "0"], "snapshots = (0.0,) must be fractions in (0, 1]"),
        (["--schedule", "async"], "invalid choice: 'async'"),
        (["--pg-settings", "gecco21", "--pg-lr", "0.1"], "give either the preset or --pg-lr"),
        (["--resume", "/tmp", "--cells", "16"], "--cells cannot be given with it"),
        (["--resume", "/tmp", "--critic-lr", "1e-3", "--out", "/tmp/x"],
         "--critic-lr, --out cannot be given with it"),
        (["--resume", "/tmp", "--pg-settings", "pga22"], "--pg-settings cannot be given"),
        (["--resume", "/tmp", "--no-reward-clip"], "--reward-clip cannot be given"),
    ],
)  # fmt: skip
def test_a_bad_setting_gets_one_message_and_exit_2(args, message, capsys, tmp_path):
    out = [] if "--resume" in args else ["--out", str(tmp_path / "x")]
    code, err = run_cli([*args, *out], capsys)
    assert code == 2 and message in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_version(capsys):
    import bdlab

    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out == f"bdlab {bdlab.__version__}\n"


@pytest.mark.parametrize("command", [[], ["run"], ["rerun"], ["ablate"], ["init"]])
def test_help_is_plain_text(command, capsys):
    with pytest.raises(SystemExit):
        main([*command, "--help"])
    text = capsys.readouterr().out
    assert "``" not in text and not re.search(r":\w+:`", text)


def test_rerun_takes_the_shared_flags_from_the_same_settings():
    args = cli._parser().parse_args(
        ["rerun", "src", "--out", "new", "--workers", "2", "--no-progress"]
    )
    assert (args.workers, args.progress) == (2, False)
    rerun = cli._subcommand(cli._parser(), "rerun")
    helps = {a.dest: a.help for a in rerun._actions}
    assert helps["workers"] == cli._setting("workers").help()


def test_every_setting_flag_is_in_docs_cli_md():
    text = (ROOT / "docs" / "cli.md").read_text()
    named = set(re.findall(r"`(--[a-z][a-z-]*)`", text))
    flags = {f for s in cli.settings() for f in s.flags}
    flags |= {"--no-" + s.flag[2:] for s in cli.settings() if s.kind is bool}
    assert flags <= named, sorted(flags - named)


def test_docs_cli_md_settings_table_is_current():
    path = ROOT / "docs" / "cli.md"
    text = path.read_text()
    assert cli.docs_with_settings_table(text) == text, (
        "docs/cli.md's settings table is out of date (a config field or its "
        "docstring changed); rewrite it with the command docs/cli.md gives "
        "under 'Every setting'"
    )


# ------------------------------------------------------------- quiet success

NOISE = re.compile(r"error|warning", re.I)


def _noise(text: str) -> list[str]:
    return [line for line in text.splitlines() if NOISE.search(line)]


@pytest.mark.slow  # a whole run in its own process, its workers on every core
def test_a_successful_run_prints_no_error_or_warning_line(tmp_path):
    """Plain `bdlab run`, no flag at all (MAP-Elites on point-omni at smoke,
    the progress bar on, into runs/ under the current folder), in its own
    process so that the evaluation workers' output counts too. The
    algorithms with a critic run quietly in the ablation test below."""
    done = subprocess.run(
        [sys.executable, "-m", "bdlab.cli", "run"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "coverage" in done.stdout
    assert not _noise(done.stdout + done.stderr)
    (folder,) = (tmp_path / "runs").iterdir()
    assert folder.name.startswith("point-omni_me_smoke_s0_")


UNREAD_BY_ME = ["--critic-lr", "1e-3", "--no-reward-clip", "--greedy-slots", "extra"]


def test_settings_the_algorithm_does_not_read_get_one_warning_line(tmp_path, capsys):
    """Issue 51: --critic-lr and --no-reward-clip (and greedy slots) with me,
    which has no critic: one line naming exactly those flags, as typed (in
    the settings' order), and the run still happens."""
    base = ["run", "--algo", "me", "--budget", "smoke", "--workers", "1",
            "--no-progress", "--sigma-iso", "0.01", "--cells", "16"]  # fmt: skip
    assert main([*base, *UNREAD_BY_ME, "--out", str(tmp_path / "a")]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if line]
    assert warnings == [
        "bdlab: warning: algo 'me' does not read --greedy-slots, --critic-lr, "
        "--no-reward-clip; the run goes on without them"
    ]
    assert main([*base, "--out", str(tmp_path / "b")]) == 0
    assert capsys.readouterr().err == ""
    metrics = [(tmp_path / f / "metrics.csv").read_text().splitlines() for f in "ab"]
    assert [len(m) for m in metrics] == [4, 4]  # the header and three generations


@pytest.mark.parametrize(
    "algo, flags, unread",
    [
        ("me", ["--pg-settings", "gecco21"], "--pg-settings"),
        ("pga-me", ["--explore-share", "0.2", "--critic-lr", "1e-3"], "--explore-share"),
        ("bd-pga", ["--actor-rollouts", "0.5"], "--actor-rollouts"),
        ("pga-me", ["--critic-lr", "1e-3", "--no-reward-clip", "--seed", "2"], None),
        ("bd-pga-explore", ["--explore-share", "0.2", "--length-scale", "0.2"], None),
        ("dcg-me", ["--actor-rollouts", "0.5", "--negatives", "synthetic"], None),
        ("me", ["--sigma-iso", "0.01", "--cells", "16", "--task", "walker"], None),
    ],
)
def test_the_warning_names_the_unread_flags_and_only_those(
    algo, flags, unread, monkeypatch, capsys
):
    """No warning when every setting given is read (defaults never count)."""
    from bdlab import runner

    monkeypatch.setattr(runner.Runner, "__init__", _no_run)
    with pytest.raises(_NotRun):
        main(["run", "--algo", algo, *flags])
    err = capsys.readouterr().err
    if unread is None:
        assert "warning" not in err
    else:
        assert err == (
            f"bdlab: warning: algo {algo!r} does not read {unread}; the run goes "
            "on without it\n"
        )


class _NotRun(Exception):
    pass


def _no_run(self, *args, **kwargs):
    raise _NotRun


def _notebook_outputs(path: Path) -> str:
    notebook = json.loads(path.read_text())
    texts = []
    for cell in notebook["cells"]:
        for output in cell.get("outputs", []):
            if output["output_type"] == "stream":
                texts.append("".join(output["text"]))
            elif output["output_type"] == "error":
                texts.append(f"error {output['ename']}")
    return "\n".join(texts)


@pytest.mark.slow
def test_a_successful_ablation_prints_no_error_or_warning_line(tmp_path):
    """`make demo`'s command (`bdlab ablate ablations/contrastive_only.toml
    --budget demo --task point-omni --jobs 2`, several minutes) at smoke and
    one seed: nothing it prints, and nothing in the notebooks it executes
    (three runs and the report), is an error or a warning line."""
    done = subprocess.run(
        [sys.executable, "-m", "bdlab.cli", "ablate",
         str(ROOT / "ablations" / "contrastive_only.toml"), "--budget", "smoke",
         "--task", "point-omni", "--seeds", "1", "--jobs", "2",
         "--runs-dir", str(tmp_path / "runs"), "--reports-dir", str(tmp_path / "reports")],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "report:" in done.stdout
    assert not _noise(done.stdout + done.stderr)
    notebooks = sorted(tmp_path.rglob("*.ipynb"))
    assert len(notebooks) >= 4
    for path in notebooks:
        assert not _noise(_notebook_outputs(path)), path.name


def test_render_writes_a_gif_of_a_runs_best_elite_and_refuses_bad_flags(
    tmp_path, capsys
):
    from PIL import Image

    run = tmp_path / "run"
    args = ["--task", "point-omni", "--budget", "smoke", "--workers", "1"]
    assert main(["run", *args, "--no-progress", "--out", str(run)]) == 0
    gif = tmp_path / "best.gif"
    argv = ["render", str(run), "--out", str(gif), "--size", "96", "96"]
    assert main([*argv, "--every", "20"]) == 0
    assert f"wrote {gif}" in capsys.readouterr().out
    with Image.open(gif) as image:
        assert image.n_frames > 1 and image.size[0] == 96
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--every", "0"])
    assert exc.value.code == 2
    assert "--every 0: must be >= 1" in capsys.readouterr().err
    assert main(["render", str(tmp_path / "nothing-here")]) == 1
    assert "nothing-here" in capsys.readouterr().err
