"""notebooks/run_experiment: its parameters cannot contradict each other, and a
run folder holding another run is never resumed as the one asked for. The
notebook's code runs in this process (its parameters cell, then the values
papermill would inject, then its run cell); the plots are not drawn."""

import json
from pathlib import Path

import jupytext
import pytest

from bdlab.config import ConfigError, make_config
from bdlab.io import read_json_object, read_metrics
from bdlab.runner import Runner

NOTEBOOK = Path(__file__).parent.parent / "notebooks" / "run_experiment.py"


def run_notebook(**parameters) -> dict:
    """The namespace after the notebook's run cell, given ``parameters``."""
    cells = [c for c in jupytext.read(NOTEBOOK).cells if c.cell_type == "code"]
    (first,) = [
        i for i, c in enumerate(cells) if "parameters" in c.metadata.get("tags", ())
    ]
    namespace: dict = {}
    exec(cells[first].source, namespace)
    namespace.update(parameters)  # what papermill's injected cell does
    exec(cells[first + 1].source, namespace)
    return namespace


@pytest.fixture(autouse=True)
def _agg(monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"task": "walker"}, "options sets task = 'walker' but the parameter task = 'point-omni'"),
        ({"seed": 1}, "options sets seed = 1 but the parameter seed = 0"),
        ({"algo": "me", "n_cells": 16}, "options sets algo = 'me' but the parameter algo = 'bd-pga'"),
        ({"budget": "small"}, "options sets budget = 'small' but the parameter budget = 'smoke'"),
        ({"workers": 4}, "options sets workers = 4 but the parameter workers = 0"),
    ],
)  # fmt: skip
def test_options_never_override_a_parameter_of_their_own(options, message, tmp_path):
    out = tmp_path / "run"
    with pytest.raises(ConfigError) as err:
        run_notebook(options=json.dumps(options), out=str(out))
    assert message in str(err.value) and "\n" not in str(err.value)
    assert not out.exists()


def test_options_that_repeat_a_parameter_or_add_settings_are_used(tmp_path):
    out = tmp_path / "run"
    options = {"task": "point-omni", "seed": 0, "evaluations": 40}
    run_notebook(algo="me", options=json.dumps(options), out=str(out))
    saved = read_json_object(out / "config.json", "config")
    assert (saved["task"], saved["seed"], saved["evaluations"]) == ("point-omni", 0, 40)


@pytest.fixture
def stopped_seed_0(tmp_path) -> Path:
    """A point-omni smoke run of ``me``, seed 0, stopped after generation 0
    (its checkpoint written), as a killed notebook leaves it."""
    folder = tmp_path / "run"
    runner = Runner(make_config("smoke", task="point-omni", progress=False), folder)
    runner.step()
    runner.close()
    assert (folder / "checkpoint" / "latest.json").exists()
    return folder


@pytest.mark.parametrize(
    ("parameters", "named"),
    [
        ({"seed": 1}, "seed 0 (not 1)"),
        ({"algo": "pga-me"}, "algo 'me' (not 'pga-me')"),
        ({"options": '{"critic_steps": 7}'}, "rl.critic_steps"),
    ],
)
def test_a_run_of_another_config_in_out_is_refused_not_resumed(
    parameters, named, stopped_seed_0
):
    before = (stopped_seed_0 / "metrics.csv").read_bytes()
    with pytest.raises(ConfigError) as err:
        run_notebook(out=str(stopped_seed_0), **{"algo": "me", **parameters})
    assert f"out = {str(stopped_seed_0)!r} holds a run of another config" in str(
        err.value
    )
    assert named in str(err.value) and "\n" not in str(err.value)
    assert (stopped_seed_0 / "metrics.csv").read_bytes() == before
    assert not (stopped_seed_0 / "archive_final.npz").exists()


@pytest.mark.parametrize("how", ["settings", "config"])
def test_the_same_run_is_resumed_as_bdlab_ablate_resumes_it(
    how, stopped_seed_0, capsys
):
    """The settings parameters, or what ``bdlab ablate`` sends (``config``,
    ``out``, ``workers``, ``progress``): the stopped run is resumed to its end."""
    if how == "settings":
        parameters = {"algo": "me", "seed": 0, "out": str(stopped_seed_0)}
    else:
        config = make_config("smoke", task="point-omni", progress=False)
        parameters = {
            "config": json.dumps(config.to_dict()),
            "out": str(stopped_seed_0.resolve()),
            "workers": 1,
            "progress": False,
        }
    run_notebook(**parameters)
    assert "resuming" in capsys.readouterr().out
    manifest = read_json_object(stopped_seed_0 / "manifest.json", "manifest")
    assert manifest["status"] == "finished"
    assert read_metrics(stopped_seed_0 / "metrics.csv")["evaluations"][-1] == 60
