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
# # 05 · Many greedy actors
#
# **What you will learn.** The thesis's second mechanism (section 3.2.1): M
# greedy actors, each with a target descriptor (the M centroids of a CVT of
# the descriptor space; M = 1 is its centre), each maximising
# Q(s, pi_m(s), b_target_m); in the critic's TD target, each goal's *closest*
# actor gives the next action. Then BD-aware PGA with M = 1, 4 and 16.

# %% tags=["parameters"]
task: str = "point-omni"  # 'point-omni' (fast), 'walker', 'ant-omni', 'ant'
budget: str = "smoke"  # budget preset for the archive sizes
evaluations: int = 800  # episodes per run
critic_steps: int = 100  # critic steps per generation (thesis: 300)
seed: int = 0  # root of the seed tree
progress: bool = False  # show progress bars

# %%
import matplotlib.pyplot as plt
import numpy as np
import torch

from bdlab import seeding
from bdlab.algorithms import Driver
from bdlab.config import make_config
from bdlab.greedy import target_descriptors

# %% [markdown]
# ## Target descriptors and closest-actor regions

# %%
probe = torch.rand(4000, 2, generator=torch.Generator().manual_seed(0))
fig, axes = plt.subplots(1, 5, figsize=(17, 3.4))
for ax, m in zip(axes, (1, 3, 4, 8, 16), strict=True):
    targets = torch.tensor(target_descriptors(m, 2), dtype=torch.float32)
    closest = torch.cdist(probe, targets).argmin(
        dim=1
    )  # what GreedyActors.closest does
    ax.scatter(*probe.T, c=closest, s=2, cmap="tab20")
    ax.scatter(*targets.T, c="k", marker="x")
    ax.set(title=f"M = {m}", xlim=(0, 1), ylim=(0, 1), aspect="equal")
plt.show()

# %% [markdown]
# ## BD-aware PGA with 1, 4 and 16 greedy actors

# %%
runs = {}
for m in (1, 4, 16):
    config = make_config(budget, task=task, algo="bd-pga", greedy_actors=m, seed=seed,
                         evaluations=evaluations, batch_size=100, initial_population=200,
                         n_cells=256, cvt_samples=20_000, progress=progress,
                         rl={"critic_steps": critic_steps, "pg_steps": 20})  # fmt: skip
    runs[m] = Driver(config).run()
    last = runs[m].rows[-1]
    print(
        f"M = {m:2d}: QD-score {last['qd_score']:8.1f}, coverage {last['coverage_frac']:.3f}"
    )

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.4))
for m, driver in runs.items():
    evals = [r["evaluations"] for r in driver.rows]
    axes[0].plot(evals, [r["qd_score"] for r in driver.rows], label=f"M = {m}")
    axes[1].plot(evals, np.cumsum([r["greedy_new_cells"] + r["greedy_improvements"]
                                   for r in driver.rows]), label=f"M = {m}")  # fmt: skip
axes[0].set(title="QD-score", xlabel="evaluations")
axes[1].set(title="cells found or improved by greedy actors", xlabel="evaluations")
axes[0].legend()
plt.show()

# %% [markdown]
# ## Where the greedy actors go
# The final greedy actors of M = 16, evaluated once: do they reach their targets?

# %%
driver = runs[16]
results = driver.evaluator(driver.learner.greedy.genomes(), seeding.episode_seeds(seed, 10**6, 16),
                           collect=False)  # fmt: skip
targets = driver.learner.greedy.targets.numpy()
plt.scatter(*targets.T, marker="x", c="k", label="target descriptors")
plt.scatter(*results.descriptors.T, c="r", s=12, label="reached")
for t, r in zip(targets, results.descriptors, strict=True):
    plt.plot([t[0], r[0]], [t[1], r[1]], "r-", lw=0.5)
plt.xlim(0, 1)
plt.ylim(0, 1)
plt.legend()
plt.show()
