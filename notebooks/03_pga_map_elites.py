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
# # 03 · PGA-MAP-Elites against MAP-Elites
#
# **What you will learn.** What the PG operator adds to MAP-Elites: the same
# budget run by both, their QD-score and coverage, which operator (GA, PG or
# the greedy actor) found new cells or improved old ones (thesis Fig. 4.3), and
# the path the greedy actor takes through the descriptor space.

# %% tags=["parameters"]
task: str = "point-omni"  # 'point-omni' (fast), 'walker', 'ant-omni', 'ant'
budget: str = "smoke"  # budget preset for the archive sizes
evaluations: int = 1200  # episodes per run
critic_steps: int = 100  # critic steps per generation (thesis: 300)
pg_steps: int = 20  # PG steps per offspring (thesis: 50)
seed: int = 0  # root of the seed tree
progress: bool = False  # show progress bars

# %%
import matplotlib.pyplot as plt
import numpy as np

from bdlab import seeding
from bdlab.algorithms import Driver
from bdlab.config import make_config
from bdlab.plotting import plot_archive

common = dict(task=task, seed=seed, evaluations=evaluations, batch_size=100,
              initial_population=200, n_cells=256, cvt_samples=20_000, progress=progress,
              rl={"critic_steps": critic_steps, "pg_steps": pg_steps})  # fmt: skip
runs, greedy_path = {}, []
for algo in ("me", "pga-me"):
    driver = Driver(make_config(budget, algo=algo, **common))
    while not driver.finished:
        genomes, operators = driver.ask()
        results = driver.evaluator(
            genomes, seeding.episode_seeds(seed, driver.generation + 1, len(genomes)),
            collect=driver.buffer is not None,
        )  # fmt: skip
        driver.tell(genomes, operators, results)
        if algo == "pga-me" and driver.generation > 0:
            greedy_path.append(results.descriptors[operators == "greedy"][0])
    runs[algo] = driver
    last = driver.rows[-1]
    print(
        f"{algo:7s} QD-score {last['qd_score']:9.1f}  coverage {last['coverage_frac']:.3f}"
    )

# %%
fig, axes = plt.subplots(1, 3, figsize=(13, 3.3))
for algo, driver in runs.items():
    evals = [r["evaluations"] for r in driver.rows]
    for ax, key in zip(
        axes, ("qd_score", "coverage_frac", "median_fitness"), strict=True
    ):
        ax.plot(evals, [r[key] for r in driver.rows], label=algo)
        ax.set(xlabel="evaluations", title=key)
axes[0].legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Operator contributions
# New cells and improvements per generation for each operator of PGA-ME.

# %%
rows = runs["pga-me"].rows[1:]
evals = [r["evaluations"] for r in rows]
fig, axes = plt.subplots(1, 2, figsize=(11, 3.3), sharey=True)
for ax, kind in zip(axes, ("new_cells", "improvements"), strict=True):
    for op in ("ga", "pg", "greedy"):
        ax.plot(evals, np.cumsum([r[f"{op}_{kind}"] for r in rows]), label=op)
    ax.set(xlabel="evaluations", title=f"cumulative {kind.replace('_', ' ')}")
axes[0].legend()
plt.show()

# %% [markdown]
# ## The greedy path
# The greedy actor is evaluated every generation; where do its episodes end?

# %%
fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
plot_archive(runs["me"].archive, ax=axes[0], title="MAP-Elites")
plot_archive(runs["pga-me"].archive, ax=axes[1], title="PGA-MAP-Elites + greedy path")
path = np.array(greedy_path)
axes[1].plot(*path.T, "r.-", lw=0.8, ms=4)
plt.show()
