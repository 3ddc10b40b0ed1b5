"""Settings as data: the allowed values live on the config fields, one check
enforces them, and :func:`bdlab.config.allowed_values` gives them to the CLI,
the ablation schema and the docs."""

import dataclasses
import inspect

import pytest

from bdlab import config as config_module
from bdlab.config import (
    ConfigError,
    RLConfig,
    RunConfig,
    VariationConfig,
    allowed_values,
    make_config,
)

# What the CLI read from config.py's source (``cli._allowed_values``) before
# the values moved onto the fields: the same, key for key.
EXPECTED = {
    "task": ("ant", "ant-omni", "halfcheetah", "hopper", "point-omni", "walker"),
    "simulator": ("fast", "reference"),
    "algo": ("me", "pga-me", "bd-input", "bd-pga", "bd-pga-explore", "dcg-me",
             "dcrl-me"),
    "budget": ("smoke", "teach", "demo", "small", "large", "paper", "custom"),
    "archive": ("cvt", "grid"),
    "greedy_slots": ("shared", "extra"),
    "schedule": ("sync", "pipelined"),
    "greedy_kind": ("greedy", "conditioned"),
    "rl.negatives": ("synthetic", "intended"),
    "variation.operator": ("iso_line_dd", "gaussian"),
}  # fmt: skip


def test_allowed_values_are_those_the_cli_offered():
    assert allowed_values() == EXPECTED
    assert all(isinstance(v, tuple) for v in allowed_values().values())


def test_config_py_evaluates_nothing_and_no_field_is_checked_by_hand():
    assert "eval(" not in inspect.getsource(config_module)
    for _, cls in _sections():  # the fields' choices are checked in one place
        assert "_choice(" not in inspect.getsource(cls), cls.__name__


def _sections():
    return (("", RunConfig), ("rl", RLConfig), ("variation", VariationConfig))


def _bad(path: str, value) -> dict:
    """make_config keywords setting ``path`` to ``value`` on a config that is
    otherwise good (a contrastive one, so that rl.negatives applies)."""
    section, _, name = path.rpartition(".")
    base = {"task": "point-omni", "algo": "bd-pga"}
    if section == "rl":
        return {**base, "rl": {name: value}}
    if section == "variation":
        return {**base, "variation": VariationConfig(**{name: value})}
    return {**base, name: value}


CASES = [
    (path, value)
    for path in EXPECTED
    for value in ("nonsense", 3)
    if path != "budget"  # make_config's own argument: tested below
]


@pytest.mark.parametrize(("path", "value"), CASES)
def test_every_declared_choice_is_enforced_naming_value_and_choices(path, value):
    with pytest.raises(ConfigError) as err:
        make_config("smoke", **_bad(path, value))
    allowed = list(EXPECTED[path])
    assert str(err.value) == (
        f"{path} = {value!r} is not known; choose one of {allowed}"
    )


def test_the_recorded_budget_allows_custom_and_make_config_the_presets():
    good = make_config("smoke", task="point-omni")
    assert dataclasses.replace(good, budget="custom").budget == "custom"
    with pytest.raises(
        ConfigError,
        match=r"budget = 'huge' is not known; choose one "
        r"of \['smoke', 'teach', 'demo', 'small', 'large', 'paper', 'custom'\]",
    ):
        dataclasses.replace(good, budget="huge")
    with pytest.raises(
        ConfigError,
        match=r"budget = 'custom' is not known; choose "
        r"one of \['smoke', 'teach', 'demo', 'small', 'large', 'paper'\]$",
    ):
        make_config("custom")  # fmt: skip


def test_a_choice_that_defaults_to_none_allows_none():
    config = make_config("smoke", task="point-omni", algo="bd-pga")
    assert config.greedy_kind is None and config.rl.negatives is None
    for section, cls in _sections():
        for f in dataclasses.fields(cls):
            path = f"{section}.{f.name}" if section else f.name
            assert (path in EXPECTED) == ("choices" in f.metadata), path


def test_every_default_is_one_of_its_choices():
    for section, cls in _sections():
        for f in dataclasses.fields(cls):
            path = f"{section}.{f.name}" if section else f.name
            if path in EXPECTED and f.default is not None:
                assert f.default in EXPECTED[path], path


def test_the_choices_leave_config_json_as_it_was():
    config = make_config("smoke", task="point-omni", algo="bd-pga")
    data = config.to_dict()
    assert data["task"] == "point-omni" and data["rl"]["negatives"] is None
    assert RunConfig.from_dict(data) == config


# ------------------------------------------------ which algorithms read a setting


def _settings() -> list[str]:
    """Every setting's dotted path (the sections themselves left out)."""
    return [
        f"{section}.{f.name}" if section else f.name
        for section, cls in _sections()
        for f in dataclasses.fields(cls)
        if f.name not in ("rl", "variation")
    ]


def test_every_only_if_names_an_algorithm_spec_attribute():
    attributes = {f.name for f in dataclasses.fields(config_module.AlgorithmSpec)}
    conditions = [
        f.metadata["only_if"]
        for _, cls in _sections()
        for f in dataclasses.fields(cls)
        if f.metadata.get("only_if") is not None
    ]
    assert len(conditions) >= 10
    for condition in conditions:
        attribute = condition[0] if isinstance(condition, tuple) else condition
        assert attribute in attributes, condition


def test_reads_follows_the_algorithm_specs():
    from bdlab.config import ALGORITHM_SPECS, reads

    for algo, spec in ALGORITHM_SPECS.items():
        unread = {p for p in _settings() if not reads(algo, p)}
        rl = {p for p in _settings() if p.startswith("rl.")}
        if spec.critic is None:  # me: nothing of the critic's
            assert unread == rl | {"greedy_actors", "greedy_slots", "greedy_kind",
                                   "schedule"}  # fmt: skip
            continue
        assert reads(algo, "rl.explore_share") == spec.explore
        assert reads(algo, "rl.injection_share") == spec.injection
        assert reads(algo, "rl.actor_rollouts") == spec.actor_rollouts
        contrastive = spec.critic == "contrastive"
        assert reads(algo, "rl.length_scale") == reads(algo, "rl.negatives") == contrastive
        assert unread <= {"rl.explore_share", "rl.injection_share",
                          "rl.actor_rollouts", "rl.length_scale", "rl.negatives"}  # fmt: skip
    assert all(reads(algo, "variation.sigma_iso") for algo in ALGORITHM_SPECS)


# A value other than the default for each setting that some algorithm does
# not read (where the config refuses it for an algorithm, it is left out).
OTHER = {
    "greedy_actors": 2, "greedy_slots": "extra", "greedy_kind": "greedy",
    "schedule": "pipelined", "rl.critic_hidden": (16,), "rl.critic_lr": 1e-3,
    "rl.greedy_lr": 1e-3, "rl.critic_batch": 64, "rl.critic_steps": 3,
    "rl.gamma": 0.9, "rl.tau": 0.05, "rl.policy_noise": 0.3, "rl.noise_clip": 0.3,
    "rl.policy_delay": 1, "rl.pg_steps": 2, "rl.pg_lr": 1e-3, "rl.pg_batch": 64,
    "rl.pg_share": 0.3, "rl.length_scale": 0.5, "rl.reward_offset": 2.0,
    "rl.reward_clip": False, "rl.buffer_capacity": 5_000, "rl.explore_share": 0.2,
    "rl.negatives": "intended", "rl.injection_share": 0.2,
    "rl.actor_rollouts": 0.5, "rl.torch_threads": 2, "rl.device": "cpu:0",
}  # fmt: skip


def _tiny(algo, **settings):
    rl = {k.removeprefix("rl."): v for k, v in settings.items() if k.startswith("rl.")}
    top = {k: v for k, v in settings.items() if "." not in k}
    return make_config(
        "smoke", task="point-omni", algo=algo, evaluations=40, batch_size=10,
        workers=1, progress=False, rl={"critic_steps": 3, "pg_steps": 2, **rl}, **top,
    )  # fmt: skip


@pytest.mark.parametrize("algo", config_module.ALGORITHMS)
def test_the_settings_an_algorithm_does_not_read_leave_its_run_as_it_was(algo):
    """Every setting :func:`reads` calls unread, changed at once: the same
    metrics and archive (so the warning of bdlab run tells the truth)."""
    import numpy as np

    from bdlab.runner import run

    unread = {p: OTHER[p] for p in _settings() if not config_module.reads(algo, p)}
    assert set(unread) <= set(OTHER), "give OTHER a value for each unread setting"
    changed = {}
    for path, value in unread.items():
        try:
            _tiny(algo, **changed, **{path: value})
        except ConfigError:  # refused with a message: never silently unread
            continue
        changed[path] = value
    assert changed, algo
    drop = {"wall_time_s", "time_evaluation_s", "time_critic_s", "time_variation_s"}
    a, b = (run(_tiny(algo, **s)).algorithm for s in ({}, changed))
    rows = [[{k: v for k, v in r.items() if k not in drop} for r in x.rows] for x in (a, b)]
    np.testing.assert_equal(rows[0], rows[1])
    np.testing.assert_array_equal(a.archive.genomes, b.archive.genomes)
