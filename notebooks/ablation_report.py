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
# per arm); the archives at 1/10 and 1/2 of the budget (thesis Fig. 5.2, 5.4);
# which operator filled and improved cells (Fig. 4.3); the final metrics
# (median and IQR); and pairwise Mann-Whitney U tests on the final QD-score,
# Holm-corrected, with Vargha-Delaney A12. `bdlab ablate` executes it after
# the runs; every computation is in `bdlab.report`.

# %% tags=["parameters"]
ablation_file: str = "ablations/contrastive_only.toml"  # the ablation's TOML file
budget: str = "smoke"  # budget the runs used
tasks: str = "point-omni"  # comma-separated tasks the runs used
seeds: str = "0,1"  # comma-separated seeds the runs used
runs_dir: str = "runs/ablations"  # where the ablation's runs are
report_dir: str = "reports/example"  # the (new, empty) report folder to fill
started: float = 0.0  # when the ablation started (Unix time), for the manifest

# %%
from pathlib import Path

import matplotlib.pyplot as plt
from IPython.display import Markdown, display

from bdlab import report
from bdlab.ablation import load_ablation

ablation = load_ablation(ablation_file).with_overrides(
    budget=budget,
    tasks=tasks.split(","),
    seeds=[int(s) for s in seeds.split(",")],
)
runs, folder = Path(runs_dir), Path(report_dir)
rows = report.collect(ablation, runs)
display(Markdown(f"**{ablation.name}**: {ablation.description}"))
print(
    f"{len(ablation.arms)} arms x {len(ablation.tasks)} task(s) x {len(ablation.seeds)} seeds, budget {budget}"
)

# %% [markdown]
# ## Curves

# %%
for task in ablation.tasks:
    report.plot_curves(rows, task)
    plt.show()

# %% [markdown]
# ## Archives at 1/10 and 1/2 of the budget (first seed)

# %%
for task in ablation.tasks:
    report.plot_archives(ablation, runs, task)
    plt.show()

# %% [markdown]
# ## Operator contributions

# %%
for task in ablation.tasks:
    report.plot_operators(rows, task)
    plt.show()

# %% [markdown]
# ## Final metrics and statistical tests

# %%
display(Markdown(report.stats_markdown(rows, ablation.tasks)))

# %%
parameters = {"budget": budget, "tasks": tasks, "seeds": seeds}
report.write_report_files(folder, ablation, rows, runs, started, parameters)
print("report files:", sorted(p.name for p in folder.iterdir()))
