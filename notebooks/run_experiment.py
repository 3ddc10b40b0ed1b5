# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: bdlab
#     language: python
#     name: bdlab
# ---

# %% [markdown]
# # run_experiment · one parameterised run
#
# **What it does.** One `(task, algo, greedy actors, budget, seed)` run into the
# run folder `out`: `bdlab ablate` executes this notebook once per run of an
# ablation, with papermill, sending the run's whole config as `config` (then
# the settings parameters, `task` to `options`, are not read). A folder that
# holds an unfinished run of the same config with a checkpoint is resumed; one
# that holds a finished run is left as it is. A folder that holds a run of
# *another* config (another seed, task or setting) is refused, naming what
# differs: it is never resumed as this run (give each run its own `out`).
# `options` holds the settings without a parameter of their own: one that
# names a parameter (`task`, `algo`, `greedy_actors`, `budget`, `seed`,
# `workers`, `progress`) with another value is refused, naming both.
# The run is exactly `bdlab run` (see the README); this notebook only
# orchestrates and plots.

# %% tags=["parameters"]
config: str = ""  # a whole RunConfig as JSON (bdlab ablate sends its job's); "": the settings below
task: str = "point-omni"  # 'point-omni', 'walker', 'ant-omni', 'ant'
algo: str = "bd-pga"  # 'me', 'pga-me', 'bd-input', 'bd-pga', 'bd-pga-explore'
greedy_actors: int = 1  # M greedy actors (BD-aware algorithms)
budget: str = "smoke"  # 'smoke', 'demo', 'small', 'paper'
seed: int = 0  # root of the seed tree
out: str = "runs/run_experiment"  # run folder to create (or resume)
options: str = "{}"  # JSON object of more settings, e.g. {"critic_steps": 100}
workers: int = 0  # evaluation worker processes (0: one per core)
progress: bool = False  # show a progress bar

# %%
import json
from pathlib import Path

import matplotlib.pyplot as plt

from bdlab.checkpoint import comparable
from bdlab.config import ConfigError, RunConfig, make_config, override
from bdlab.io import read_json_object, read_metrics
from bdlab.runner import Runner


def json_object(name: str, text: str) -> dict:
    """The JSON object of parameter ``name``."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise ConfigError(f"parameter {name} = {text!r} is not JSON: {err}") from None
    if not isinstance(value, dict):
        raise ConfigError(f"parameter {name} = {text!r} must be a JSON object")
    return value


def differences(saved: dict, wanted: dict, prefix: str = "") -> list[str]:
    """Each setting whose value differs, as 'name saved (not wanted)'."""
    found = []
    for key in sorted(set(saved) | set(wanted)):
        a, b = saved.get(key), wanted.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            found += differences(a, b, f"{prefix}{key}.")
        elif a != b:
            found.append(f"{prefix}{key} {a!r} (not {b!r})")
    return found


folder = Path(out)
execution = {"workers": workers, "progress": progress}  # never change results
if config:  # bdlab ablate: the job's config (bdlab.ablation.file.Job.config)
    run_config = override(RunConfig.from_dict(json_object("config", config)), execution)
else:  # the budget, then every setting
    settings = json_object("options", options)
    own = {"task": task, "algo": algo, "greedy_actors": greedy_actors}
    own |= {"budget": budget, "seed": seed, **execution}
    for name, value in own.items():  # a parameter is set by itself, not by options
        if name in settings and settings[name] != value:
            raise ConfigError(
                f"options sets {name} = {settings[name]!r} but the parameter "
                f"{name} = {value!r}: set the parameter {name} instead"
            )
    run_config = make_config(budget, task=task, seed=seed, **execution)
    run_config = override(
        run_config, {"algo": algo, "greedy_actors": greedy_actors, **settings}
    )
if (folder / "config.json").exists():  # never resume another run as this one
    saved = read_json_object(folder / "config.json", "the run's config")
    changed = differences(comparable(saved), comparable(run_config.to_dict()))
    if changed:
        raise ConfigError(
            f"out = {out!r} holds a run of another config: "
            f"{'; '.join(changed[:4])}{'; ...' if len(changed) > 4 else ''}; "
            "choose another out (or delete that folder)"
        )
if (folder / "checkpoint" / "latest.json").exists():
    runner = Runner.resume(folder, workers=workers, progress=progress)
    print(f"resuming {folder} after generation {runner.algorithm.generation}")
else:
    runner = Runner(run_config, folder)
runner.run()
last = runner.algorithm.rows[-1]
print(
    f"{run_config.algo} on {run_config.task}, seed {run_config.seed}: "
    f"{last['evaluations']} evaluations, "
    f"coverage {last['coverage_frac']:.3f}, QD-score {last['qd_score']:.6g}"
)

# %% [markdown]
# ## The run's curves and final archive

# %%
m = read_metrics(folder / "metrics.csv")
fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
for ax, key in zip(axes, ("qd_score", "coverage_frac", "max_fitness"), strict=True):
    ax.plot(m["evaluations"], m[key])
    ax.set_xlabel("evaluations")
    ax.set_title(key)
fig.tight_layout()
plt.show()

# %%
from IPython.display import Image  # noqa: E402

Image(filename=str(folder / "archive.png"))
