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
# # 04 · The BD-aware critic and its contrastive loss
#
# **What you will learn.** How the thesis makes the critic *behaviour-aware*
# (chapter 3): the critic takes a descriptor b as a goal, Q(s, a, b); a
# contrastive minibatch pairs positives (their own descriptor is the goal)
# with negatives whose rewards are weighted by the kernel
# delta = exp(-||b_goal - b|| / l) (Algorithm 6); and, trained that way, the
# critic prefers different actions from the same state for different goals.

# %% tags=["parameters"]
task: str = "point-omni"  # 'point-omni' (the action plot needs its 2-D actions)
budget: str = "smoke"  # budget preset for the archive sizes
evaluations: int = 800  # episodes of the short bd-pga run that trains the critic
critic_steps: int = 200  # critic steps per generation (thesis: 300)
length_scale: float = 0.1  # kernel length scale l, descriptors in [-1, 1]
seed: int = 0  # root of the seed tree
progress: bool = False  # show progress bars

# %%
import matplotlib.pyplot as plt
import numpy as np
import torch

from bdlab.algorithms import Driver
from bdlab.config import make_config
from bdlab.critic import contrastive_goals, kernel

config = make_config(budget, task=task, algo="bd-pga", seed=seed, evaluations=evaluations,
                     batch_size=100, initial_population=200, n_cells=256, cvt_samples=20_000,
                     rl={"critic_steps": critic_steps, "pg_steps": 20,
                         "length_scale": length_scale}, progress=progress)  # fmt: skip
driver = Driver(config).run()
print(
    f"bd-pga: coverage {driver.archive.coverage:.3f}, {len(driver.buffer)} transitions"
)

# %% [markdown]
# ## The kernel
# delta is 1 for the goal itself and falls with distance (here on the
# critic's [-1, 1] descriptor scale).

# %%
d = torch.linspace(0, 0.5, 200)
goal = torch.zeros(200, 2) + 0.5
other = goal + torch.stack([d, torch.zeros(200)], 1)
for ls in (0.05, 0.1, 0.3):
    plt.plot(d, kernel(goal, other, ls), label=f"l = {ls}")
plt.xlabel("distance in [0, 1] descriptor units")
plt.ylabel("delta")
plt.legend()
plt.show()

# %% [markdown]
# ## A contrastive minibatch
# Half positives, half negatives contrasted against the positives' goals.

# %%
batch = driver.buffer.sample(256, np.random.default_rng(seed))
goals, delta = contrastive_goals(batch.descriptor, length_scale)
fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
axes[0].scatter(*batch.descriptor[128:].T, s=6, label="negatives' own descriptors")
axes[0].scatter(*goals[128:].T, s=6, label="their goals")
axes[0].legend(fontsize=8)
axes[1].hist(delta[128:].numpy(), bins=30)
axes[1].set(title="delta of the negatives", xlabel="delta")
plt.show()

# %% [markdown]
# ## Two goals, one state
# Q(s0, a, b) over the whole action square from the start state, for a goal
# to the left and a goal to the right of the start.

# %%
grid = torch.linspace(-1, 1, 41)
actions = torch.cartesian_prod(grid, grid)
s0 = torch.zeros(len(actions), driver.task.obs_dim)
fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
for ax, (name, b) in zip(
    axes, (("left", (0.2, 0.5)), ("right", (0.8, 0.5))), strict=True
):
    with torch.no_grad():
        q = driver.learner.critic.q(s0, actions, torch.tensor([b]).float())[0]
    image = ax.imshow(q.reshape(41, 41).T, origin="lower", extent=(-1, 1, -1, 1))
    best = actions[q.argmax()]
    ax.plot(*best, "r*", ms=14)
    ax.set(title=f"Q(s0, a, b), goal {name} b = {b}\nbest action {best.numpy().round(2)}",
           xlabel="action x", ylabel="action y")  # fmt: skip
    plt.colorbar(image, ax=ax)
plt.show()
