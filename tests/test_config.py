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
