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
# # 02 · The TD3 critic, the greedy actor and the PG variation
#
# **What you will learn.** PGA-MAP-Elites' reinforcement-learning half, one
# call at a time (thesis Algorithms 2-4): the replay buffer that every
# evaluation fills, TD3's clipped double-Q target, a few hundred critic steps
# with the greedy actor trained alongside, and the PG variation operator that
# turns a parent into an offspring the critic values more.
#
# Every computation is a call into `bdlab`; this notebook only orchestrates
# and plots.

# %% tags=["parameters"]
task: str = "point-omni"  # 'point-omni' (fast), 'walker', 'ant-omni', 'ant'
budget: str = "smoke"  # budget preset for the archive sizes
critic_steps: int = 600  # critic steps to train for
pg_steps: int = 50  # gradient steps of the PG variation (thesis: 50)
seed: int = 0  # root of the seed tree
progress: bool = False  # show progress bars

# %%
import matplotlib.pyplot as plt
import numpy as np
import torch

from bdlab import nets, seeding
from bdlab.algorithms import Driver
from bdlab.config import make_config
from bdlab.critic import smoothed_actions, td3_target
from bdlab.variation import pg_variation

config = make_config(budget, task=task, algo="pga-me", seed=seed, initial_population=100,
                     evaluations=1000, progress=progress)  # fmt: skip
driver = Driver(config)
driver.step()  # generation 0: random policies fill the archive and the buffer
buffer, learner = driver.buffer, driver.learner
print(f"replay buffer: {len(buffer)} transitions from {driver.evaluations} episodes")

# %% [markdown]
# ## The replay buffer
# Each transition keeps `not_done` (0 only when the episode *terminated*, not
# at the time limit) and the final descriptor of its episode.

# %%
rng = np.random.default_rng(seed)
batch = buffer.sample(256, rng)
print(
    {
        k: tuple(getattr(batch, k).shape)
        for k in ("obs", "action", "reward", "not_done", "descriptor")
    }
)
print("terminal transitions in the batch:", int((batch.not_done == 0).sum()))

# %% [markdown]
# ## The TD3 target, by hand
# y = r + gamma * not_done * min(Q1', Q2')(s', pi'(s') + clipped noise).

# %%
with torch.no_grad():
    next_a = smoothed_actions(learner.greedy.act(batch.next_obs, target=True), 0.2, 0.5,
                              torch.Generator().manual_seed(0))  # fmt: skip
    next_q = learner.critic.q(batch.next_obs, next_a, target=True)
    y = td3_target(batch.reward, batch.not_done, next_q, gamma=0.99)
print(
    "twin targets differ by", float((next_q[0] - next_q[1]).abs().mean()), "on average"
)
print("y:", y[:5].numpy().round(3))

# %% [markdown]
# ## Training the critic and the greedy actor
# `ActorCritic.step` is one critic step; every 2nd also updates the greedy
# actor and the target networks (delayed updates).

# %%
logs = [learner.step(buffer.sample(256, rng)) for _ in range(critic_steps)]
fig, axes = plt.subplots(1, 3, figsize=(13, 3.2))
for ax, key in zip(axes, ("critic_loss", "mean_q", "actor_loss"), strict=True):
    steps = [i for i, log in enumerate(logs) if key in log]
    ax.plot(steps, [logs[i][key] for i in steps])
    ax.set(xlabel="critic step", title=key)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## The PG variation (Algorithm 3)
# Each parent is copied and takes `pg_steps` Adam steps of ascent on
# Q1(s, pi(s)); the offspring of a generation do it together, as one stack.

# %%
parents = driver.archive.genomes[
    driver.archive.sample(8, seeding.generator(seed, "selection", 1))
]
states = buffer.sample_states(pg_steps * 256, rng).reshape(pg_steps, 256, -1)
offspring = pg_variation(parents, driver.shape, learner.critic, states, lr=0.005)


def value(genomes):
    with torch.no_grad():
        actions = nets.forward(
            nets.from_genomes(genomes, driver.shape), states[0], True
        )
        return learner.critic.q1(states[0], actions).mean(dim=1).numpy()


plt.bar(np.arange(8) - 0.2, value(parents), 0.4, label="parents")
plt.bar(np.arange(8) + 0.2, value(offspring), 0.4, label="PG offspring")
plt.ylabel("mean Q1(s, pi(s))")
plt.legend()
plt.show()

# %% [markdown]
# Do the critic's preferences hold in the environment? Evaluate both.

# %%
seeds = seeding.episode_seeds(seed, 99, 8)
before = driver.evaluator(parents, seeds, collect=False)
after = driver.evaluator(offspring, seeds, collect=False)
print("fitness of the parents:  ", before.fitness.round(1))
print("fitness of the offspring:", after.fitness.round(1))
print(
    "descriptor moved by",
    np.linalg.norm(after.descriptors - before.descriptors, axis=1).round(3),
)
