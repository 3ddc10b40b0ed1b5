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
# # ablation_report · an ablation's runs, aggregated
#
# **What it shows.** For each task: QD-score, coverage, max and median fitness
# against evaluations (median and interquartile band over seeds, one colour
# per arm), and against env steps and wall time; the archives of each arm's
# median-QD seed at 1/10, 1/2 and the end of the budget (thesis Fig. 5.2,
# 5.4); which operator filled and improved cells (Fig. 4.3); the final metrics
# (median and IQR); each arm against the file's baseline (Mann-Whitney U,
# Holm over the k - 1 tests, Vargha-Delaney A12, the smallest p the seeds
# allow), what each arm varies against the baseline and what it cost; all
# pairs; and every seed's final archive. `bdlab ablate` executes it after the
# runs; every computation is in the `bdlab.ablation` package (its rooms
# `tidy`, `figures`, `stats`, `markdown`, `publish`). Each figure is written
# once, to `figures/`, and shown here by reference.

# %% tags=["parameters"]
ablation_file: str = "ablations/contrastive_only.toml"  # the ablation's TOML file
budget: str = "smoke"  # budget the runs used
tasks: str = "point-omni"  # comma-separated tasks the runs used
seeds: str = "0,1"  # comma-separated seeds the runs used
runs_dir: str = "runs/ablations"  # where the ablation's runs are
report_dir: str = "runs/reports/example"  # the (new, empty) report folder to fill
started: float = 0.0  # when the ablation started (Unix time), for the manifest

# %%
from pathlib import Path

from IPython.display import Markdown, display

from bdlab.ablation import load_ablation
from bdlab.ablation.figures import write_figures
from bdlab.ablation.file import parse_seeds
from bdlab.ablation.publish import write_report_files
from bdlab.ablation.tidy import collect

ablation = load_ablation(ablation_file).with_overrides(
    budget=budget,
    tasks=tasks.split(","),
    seeds=parse_seeds(seeds),
)
runs, folder = Path(runs_dir), Path(report_dir)
rows = collect(ablation, runs)
figures = write_figures(folder, ablation, rows, runs)
display(Markdown(f"**{ablation.name}**: {ablation.description}"))
print(
    f"{len(ablation.arms)} arms x {len(ablation.tasks)} task(s) x "
    f"{len(ablation.seeds)} seeds, budget {budget}, baseline {ablation.baseline}"
)


def show(task, name, caption):
    path = figures[f"{task}_{name}"].relative_to(folder).as_posix()
    display(Markdown(f"**{task}: {caption}**\n\n![{task} {name}]({path})"))


# %% [markdown]
# ## Curves

# %%
for task in ablation.tasks:
    show(task, "curves", "against evaluations (the budget)")
    show(task, "compute", "against env steps")
    show(task, "compute_time", "against wall time (one core per run)")
    show(task, "compute_cpu", "against calibrated CPU time (equal compute; comparable hosts only)")

# %% [markdown]
# ## Archives of each arm's median-QD seed at 1/10, 1/2 and the end of the budget

# %%
for task in ablation.tasks:
    show(task, "archives", "median-QD seed of each arm")

# %% [markdown]
# ## Operator contributions

# %%
for task in ablation.tasks:
    show(task, "operators", "new cells and improvements per operator")

# %% [markdown]
# ## Descriptor error: how close offspring land to the descriptor they aimed at
#
# $e = \lVert d_{target} - d_{achieved} \rVert$ on the $[0, 1]$ descriptor scale,
# for the offspring that had a target: PG offspring under a BD-aware critic
# (their parent's descriptor), greedy actors, DCRL-ME's injected actors and
# DCG-ME's conditioned-actor rollouts. The table is in the stats below.

# %%
for task in ablation.tasks:
    show(task, "descriptor_error", "descriptor error per operator")

# %% [markdown]
# ## Final metrics, tests against the baseline, compute

# %%
parameters = {"budget": budget, "tasks": tasks, "seeds": seeds}
write_report_files(folder, ablation, rows, runs, started, parameters)
display(Markdown((folder / "stats.md").read_text()))

# %% [markdown]
# ## Appendix: every seed's final archive

# %%
for task in ablation.tasks:
    show(task, "final_archives", "final archive of every seed")

# %% [markdown]
# ## Behaviours: each arm's best elite and two distant ones
#
# Of each arm's median-QD seed's final archive: the best elite and two from
# cells far from it and from each other, their episodes replayed
# (`bdlab.render`), five frames from the start to the end of each episode,
# with fitness, descriptor and what the descriptor measures. `bdlab render RUN` makes the
# animation of any of them.

# %%
from bdlab.ablation.figures import write_elite_strips

strips = write_elite_strips(folder, ablation, rows, runs)
missing = []
for task in ablation.tasks:
    for arm in ablation.arms:
        strip = strips[f"{task}_{arm.name}"]
        if isinstance(strip, str):
            missing.append(f"- {task}, {strip}")
            continue
        path = strip.relative_to(folder).as_posix()
        display(Markdown(f"**{task}: {arm.name}**\n\n![{task} {arm.name}]({path})"))
if missing:
    display(Markdown(
        "**No strip** of these arms: their runs are results-only copies "
        "slimmed before `bdlab slim` kept the shown elites' policies "
        "(`elites_shown.npz`); the command makes the run again (`RUNS`: "
        "the runs' folder), policies and all:\n\n" + "\n".join(missing)
    ))
