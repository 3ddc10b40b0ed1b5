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
# # 01 · MAP-Elites, step by step
#
# **What you will learn.** The QD loop of the thesis's Algorithm 1, one call at
# a time: a random initial population, uniform selection from the archive,
# Iso+LineDD variation, evaluation (fitness, descriptor, transitions) and the
# archive's local competition; then how coverage and QD-score grow.
#
# Every computation is a call into `bdlab`; this notebook only orchestrates and
# plots. Open it in JupyterLab (jupytext reads the `.py` file as a notebook) or
# run it in batch with papermill after `jupytext --to ipynb`.

# %% tags=["parameters"]
task: str = "point-omni"  # 'point-omni' (fast), 'walker', 'ant-omni', 'ant'
budget: str = "smoke"  # budget preset for the cell counts: 'smoke', 'demo', 'small'
evaluations: int = 3000  # total episodes of the run
seed: int = 0  # root of the seed tree
progress: bool = False  # show a progress bar while running

# %%
import matplotlib.pyplot as plt
import numpy as np

from bdlab import seeding
from bdlab.algorithms import Driver
from bdlab.archive import STATUS_NAMES
from bdlab.config import make_config
from bdlab.plotting import plot_archive

config = make_config(
    budget,
    task=task,
    seed=seed,
    evaluations=evaluations,
    batch_size=100,
    initial_population=200,
    n_cells=256,
    cvt_samples=20_000,
    progress=progress,
)
driver = Driver(config)
print(driver.task.description)
print(f"policy: {driver.shape.layer_sizes}, {driver.shape.n_params} parameters")

# %% [markdown]
# ## Generation 0: random policies
# `ask()` returns the genomes to evaluate and the operator that made each one.

# %%
genomes, operators = driver.ask()
seeds = seeding.episode_seeds(config.seed, 0, len(genomes))
results = driver.evaluator(genomes, seeds)
print(
    genomes.shape,
    results.fitness.shape,
    results.descriptors.shape,
    len(results.transitions),
    "transitions",
)
row = driver.tell(genomes, operators, results)
print(f"coverage {row['coverage_frac']:.3f}, QD-score {row['qd_score']:.1f}")

# %%
fig, axes = plt.subplots(1, 2, figsize=(10, 4))
axes[0].scatter(*results.descriptors.T, c=results.fitness, s=8)
axes[0].set(xlim=(0, 1), ylim=(0, 1), title="descriptors of the random policies")
plot_archive(driver.archive, ax=axes[1], title="archive after generation 0")
plt.show()

# %% [markdown]
# ## One generation by hand: select, vary, evaluate, add

# %%
g = driver.generation + 1
parents = driver.archive.sample(
    config.batch_size, seeding.generator(seed, "selection", g)
)
print("parents drawn from", len(np.unique(parents)), "distinct cells")
genomes, operators = (
    driver.ask()
)  # the same selection + Iso+LineDD, seeded by (seed, g)
results = driver.evaluator(genomes, seeding.episode_seeds(seed, g, len(genomes)))
status = driver.archive.add(genomes, results.descriptors, results.fitness)
print({name: int((status == code).sum()) for code, name in STATUS_NAMES.items()})

# %% [markdown]
# `Driver.step()` does all of the above (and `tell` keeps the metrics). The
# hand-made generation added its offspring already, so we start a fresh driver
# and run it to the budget.

# %%
driver = Driver(config).run()
rows = driver.rows
evals = [r["evaluations"] for r in rows]
fig, axes = plt.subplots(1, 3, figsize=(14, 3.5))
for ax, key in zip(axes, ["coverage_frac", "qd_score", "median_fitness"], strict=True):
    ax.plot(evals, [r[key] for r in rows])
    ax.set(xlabel="evaluations", title=key)
plt.show()
plot_archive(driver.archive, title=f"final archive, {evals[-1]} evaluations")
plt.show()

# %% [markdown]
# ## Who made the elites?
# New cells and improvements per generation from the GA operator.

# %%
plt.plot(evals[1:], [r["ga_new_cells"] for r in rows[1:]], label="new cells")
plt.plot(evals[1:], [r["ga_improvements"] for r in rows[1:]], label="improvements")
plt.xlabel("evaluations")
plt.legend()
plt.show()
