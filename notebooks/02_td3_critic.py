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
# # 02 · The TD3 critic and the PG variation, one line at a time
#
# **What you will learn.** PGA-MAP-Elites' reinforcement-learning half: one
# step of the critic training of the thesis's Algorithm 4 (TD3, Algorithm 2)
# computed by hand and checked against `bdlab`, a short training of the critic
# and its greedy actor, and Algorithm 3's PG variation of one parent by hand,
# checked against `Algorithm.pg`.
#
# | Algorithm 4 (critic step) | call |
# | --- | --- |
# | Sample $N$ transitions $(s, a, r, s')$ from $\mathcal{B}$ | `buffer.sample(N, rng)` |
# | $\epsilon \sim \text{clip}(\mathcal{N}(0, \tilde\sigma), -c, c)$, $\tilde a = \pi_{\phi'_c}(s') + \epsilon$ | `greedy.act(s', target=True)`, `smoothed_actions` |
# | $y \leftarrow r + \gamma \min_{i=1,2} Q_{\theta'_i}(s', \tilde a)$ | `critic.q(s', ã, target=True)`, `td3_target`; all of it: `ActorCritic.td_targets(batch)` |
# | $\theta_i \leftarrow \arg\min_{\theta_i} \frac{1}{N}\sum_n (y_n - Q_{\theta_i}(s_n, a_n))^2$ | `ActorCritic.step(batch)` |
#
# Every computation is a call into `bdlab`; this notebook only orchestrates,
# checks and plots, except where a line is computed by hand to check it.
#
# Algorithm 2's interaction lines (observe $s$, act $a = \pi(s) + \epsilon$,
# store $(s, a, r, s')$ after every env step) are not here: PGA-ME replaces
# them by whole episodes, those of the archive's offspring, each evaluation
# adding all of its transitions to $\mathcal{B}$ (`Algorithm.evaluate`).
#
# > **Where bdlab differs from the thesis's text.**
# > (1) $\mathcal{N}(0, \tilde\sigma)$ here, as in the thesis, takes a
# > *standard deviation* ($\tilde\sigma$ = `rl.policy_noise` = 0.2, TD3's);
# > in variance notation it is $\mathcal{N}(0, \tilde\sigma^2)$.
# > (2) $y$ gets two things the thesis's Algorithm 4 leaves out, as TD3's and
# > PGA-ME's code do: the smoothed action is clipped to the action box
# > $[-1, 1]$, and $\gamma$ is multiplied by `not_done` (0 after a
# > terminating step).
# > (3) $n_{crit}$ = 300 critic steps a generation (the reports' `demo`) is
# > PGA-ME's value; `teach` takes 100 so that the notebooks run in minutes.

# %%
import time

start = time.perf_counter()  # the notebook's clock (summary["seconds"])

# %% tags=["parameters"]
task: str = "point-omni"  # 'point-omni' (about 15 s at 'teach'), 'walker' (about 30 s), 'ant-omni' (216 episodes of 1 000 steps: about 1 min on 2 idle cores, 3 on busy ones)
budget: str = "teach"  # budget preset: 'teach' (200 initial episodes, 100 critic steps, 10 PG steps) or 'smoke' (CI)
seed: int = 0  # root of the seed tree

# %%
import json
import math

import matplotlib.pyplot as plt
import numpy as np
import torch

from bdlab import nets, seeding
from bdlab.algorithms import Algorithm
from bdlab.config import make_config
from bdlab.critic import smoothed_actions, td3_target
from bdlab.render import select_cells, show_elites

config = make_config(budget, task=task, algo="pga-me", seed=seed)
rl = config.rl  # every setting below is read from here: N, gamma, noise, ...
algorithm = Algorithm(config)
algorithm.step()  # generation 0: random policies fill the archive and the buffer
buffer, learner = algorithm.buffer, algorithm.learner
print(f"replay buffer: {len(buffer)} transitions from {algorithm.evaluations} episodes")
if task == "point-omni":  # every episode runs to the time limit T
    assert len(buffer) == algorithm.evaluations * algorithm.task.episode_length
else:
    print(
        f"note: the 'You should see' lines below are written for point-omni; on "
        f"{task!r} the numbers and pictures differ"
    )

# %% [markdown]
# **You should see** 20 000 transitions from 200 episodes on point-omni at
# `teach` (the cell asserts episodes $\times$ $T$): every step of every
# evaluation, $T = 100$ per episode (01 made this generation by hand).

# %% [markdown]
# ## Sample $N$ transitions from $\mathcal{B}$
#
# Each transition keeps `not_done` (0 only when the episode *terminated*, not
# when it hit the time limit) and the final descriptor of its episode (used by
# the BD-aware critic of notebook 04). The minibatches of generation $g$'s
# critic training come from the stream `(seed, "torch", 3, g)`.

# %%
rng = seeding.generator(seed, "torch", 3, 1)  # generation 1's training stream
batch = buffer.sample(rl.critic_batch, rng)
print(
    {
        k: tuple(getattr(batch, k).shape)
        for k in ("obs", "action", "reward", "next_obs", "not_done")
    }
)
print(
    f"rewards {batch.reward.min():.3f} .. {batch.reward.max():.3f}; terminal: {int((batch.not_done == 0).sum())}"
)
assert batch.obs.shape == (rl.critic_batch, algorithm.task.obs_dim)

# %% [markdown]
# **You should see** $N$ = `rl.critic_batch` = 256 rows, observations of 4
# numbers (position/4 and velocity), actions of 2, rewards close to 1
# ($r_t = 1 - 0.25\lVert a_t\rVert^2$ lies in [0.5, 1]; random policies
# thrust little) and 0 terminal transitions:
# point-omni's episodes only ever stop at the time limit.

# %% [markdown]
# ## The TD3 target $y$, by hand
#
# Target policy smoothing: the greedy actor's *target* network proposes the
# next action and a clipped noise is added,
#
# $$\tilde a = \text{clip}\big(\pi_{\phi'_c}(s') + \epsilon,\ -1, 1\big), \qquad
# \epsilon \sim \text{clip}(\mathcal{N}(0, \tilde\sigma), -c, c)$$
#
# and clipped double Q-learning takes the smaller of the two target critics:
#
# $$y = r + \gamma \, \text{not\_done} \, \min_{i=1,2} Q_{\theta'_i}(s', \tilde a)$$
#
# The noise comes from the learner's own torch generator; we draw from a copy
# of it, so that our $\epsilon$ is the one `ActorCritic.td_targets` draws next.

# %%
noise = torch.Generator().set_state(learner.generator.get_state())
with torch.no_grad():
    next_action = smoothed_actions(
        learner.greedy.act(batch.next_obs, target=True),
        rl.policy_noise,
        rl.noise_clip,
        noise,
    )
    next_q = learner.critic.q(batch.next_obs, next_action, target=True)  # (2, N)
    y_hand = batch.reward + rl.gamma * batch.not_done * next_q.min(dim=0).values
print(f"sigma~ = {rl.policy_noise}, c = {rl.noise_clip}, gamma = {rl.gamma}")
print(
    f"Q'_1 - Q'_2: mean |difference| {float((next_q[0] - next_q[1]).abs().mean()):.3f}"
)
print(f"y - r: {float((y_hand - batch.reward).abs().max()):.3f} at most")

# %% [markdown]
# **You should see** the two target critics disagree a little and $y$
# differ from $r$ by a small fraction of $r$: freshly initialised critics
# output values near 0, so at first $y \approx r$; the bootstrap $\gamma \min_i Q'_i$ grows as
# the critic learns that rewards keep coming.

# %% [markdown]
# ### Check: the hand-made $y$ equals `td3_target` and `ActorCritic.td_targets`

# %%
td3_target_equal = bool(
    torch.equal(y_hand, td3_target(batch.reward, batch.not_done, next_q, rl.gamma))
)
# ActorCritic.td_targets draws the same epsilon, from the learner's own generator
goal, y_api = learner.td_targets(batch)
target_equal = bool(torch.equal(y_hand, y_api))
assert td3_target_equal, "the hand-made y differs from td3_target"
assert target_equal, "the hand-made y differs from ActorCritic.td_targets"
print(
    "y by hand == td3_target:",
    td3_target_equal,
    "== ActorCritic.td_targets:",
    target_equal,
    "(goal:",
    goal,
    ")",
)

# %% [markdown]
# **You should see** `True` twice and `goal: None`: PGA-ME's critic takes no
# descriptor (notebook 04's BD-aware critic gets a goal here).

# %% [markdown]
# ## One critic update
#
# $$\theta_i \leftarrow \arg\min_{\theta_i} \frac{1}{N} \sum_n \big(y_n -
# Q_{\theta_i}(s_n, a_n)\big)^2, \quad i = 1, 2$$
#
# as one Adam step on the loss $L = \text{MSE}(Q_1, y) + \text{MSE}(Q_2, y)$.
# `ActorCritic.step` computes $y$ again, with the generator's *next* noise
# (we save the generator's state and rewind it, so that our $y$ is the one
# `step` computes), takes the step and returns the loss before it.

# %%
state = learner.generator.get_state()
_, y = learner.td_targets(batch)  # the y step() computes (checked above) ...
learner.generator.set_state(state)  # ... once the noise stream is rewound
with torch.no_grad():
    q = learner.critic.q(batch.obs, batch.action)  # (2, N): Q_1 and Q_2
loss_hand = float(((q - y) ** 2).mean(dim=1).sum())
actor_0 = nets.clone(learner.greedy.params)  # to check that they stay put
targets_0 = nets.clone(learner.critic.target + learner.greedy.target)
log = learner.step(batch)
assert learner.updates == 1 and "actor_loss" not in log  # 1 % policy_delay != 0
still_equal = all(
    torch.equal(a, b)
    for a, b in zip(
        actor_0 + targets_0,
        learner.greedy.params + learner.critic.target + learner.greedy.target,
        strict=True,
    )
)
assert still_equal, "critic step 1 moved the actor or a target network"
with torch.no_grad():
    loss_after = float(
        ((learner.critic.q(batch.obs, batch.action) - y) ** 2).mean(dim=1).sum()
    )
loss_equal = math.isclose(log["critic_loss"], loss_hand, rel_tol=1e-6)
assert loss_equal, (
    f"the hand-made loss {loss_hand} differs from step()'s {log['critic_loss']}"
)
print(
    f"loss by hand {loss_hand:.4f} == step()'s {log['critic_loss']:.4f}: {loss_equal}"
)
print(f"the same loss after the update: {loss_after:.4f}")
print(f"twice the mean of y^2: {2 * float((y**2).mean()):.4f}")
print("actor and target networks unchanged by step 1:", still_equal)

# %% [markdown]
# **You should see** a loss close to twice the mean of $y^2$ (as
# $Q \approx 0$), equal to `step()`'s (the cell asserts it to float32
# rounding), and a somewhat lower loss on the same batch after the update:
# one Adam step of learning rate `rl.critic_lr` = 3e-4 moves the critic a
# little towards $y$. The greedy actor and the three target networks did not
# move (asserted): that was critic step 1, and they only move every $d$-th.
#
# ## Every $d$-th step: the delayed actor update and the Polyak steps
#
# On step 2 (`rl.policy_delay` $d$ = 2), after the critic's Adam step,
# Algorithm 4's delayed branch runs:
#
# $$\phi_c \leftarrow \phi_c + \alpha_\pi \nabla_{\phi_c} \frac{1}{N}
# \sum_s Q_{\theta_1}(s, \pi_{\phi_c}(s)), \qquad
# \theta'_i \leftarrow \tau \theta_i + (1 - \tau) \theta'_i, \qquad
# \phi'_c \leftarrow \tau \phi_c + (1 - \tau) \phi'_c$$
#
# with $\tau$ = `rl.tau`. The actor's loss is $-\frac{1}{N} \sum_s
# Q_{\theta_1}(s, \pi_{\phi_c}(s))$ with the critic *just updated* and the
# actor *before* its step: we compute it by hand from a copy of the actor,
# and each Polyak step by hand from a copy of the target networks. torch
# computes $\tau x + (1 - \tau) x'$ as `lerp`, $x' + \tau (x - x')$, the same
# number up to rounding; so we check bdlab's target networks bit for bit
# against `torch.lerp` and print how far the textbook formula lies.

# %%
batch_2 = buffer.sample(rl.critic_batch, rng)  # the training's second minibatch
actor_0 = nets.clone(learner.greedy.params)  # phi_c before its step
critic_target_0 = nets.clone(learner.critic.target)  # theta'_1, theta'_2
actor_target_0 = nets.clone(learner.greedy.target)  # phi'_c
log_2 = learner.step(batch_2)
assert learner.updates % rl.policy_delay == 0 and "actor_loss" in log_2
with torch.no_grad():
    pi_s = nets.forward(actor_0, batch_2.obs, tanh_output=True)  # (1, N, a)
    actor_loss_hand = -learner.critic.q1(batch_2.obs, pi_s).mean(dim=1).mean().item()
actor_loss_equal = actor_loss_hand == log_2["actor_loss"]
pairs = [
    (learner.critic.target, critic_target_0, learner.critic.params),
    (learner.greedy.target, actor_target_0, learner.greedy.params),
]
polyak_equal = all(
    torch.equal(t, torch.lerp(t0, p.detach(), rl.tau))
    for target, target_0, online in pairs
    for t, t0, p in zip(target, target_0, online, strict=True)
)
textbook = max(
    float((rl.tau * p.detach() + (1 - rl.tau) * t0 - t).abs().max())
    for target, target_0, online in pairs
    for t, t0, p in zip(target, target_0, online, strict=True)
)
actor_moved = not all(
    torch.equal(a, b) for a, b in zip(actor_0, learner.greedy.params, strict=True)
)
assert actor_loss_equal, (
    f"the hand-made actor loss {actor_loss_hand} differs from step()'s {log_2['actor_loss']}"
)
assert polyak_equal, "a target network is not tau * theta + (1 - tau) * theta'"
assert actor_moved, "step 2 did not update the greedy actor"
print(
    f"actor loss by hand {actor_loss_hand:.4f} == step()'s: {actor_loss_equal}; "
    f"the actor moved: {actor_moved}"
)
print(
    f"tau = {rl.tau}: targets == lerp(theta', theta, tau) bit for bit: {polyak_equal}; "
    f"|tau theta + (1 - tau) theta' - theta'_new| <= {textbook:.1e}"
)

# %% [markdown]
# **You should see** `True` three times (the cell asserts them) and the
# textbook formula within float32 rounding of the target networks (of the
# order of $10^{-8}$): with $\tau = 0.005$ each target network moves half a
# per cent of the way to its network every $d$ steps, a slowly moving copy
# that keeps $y$ from chasing the critic's own latest changes.

# %% [markdown]
# ## A short training: $n_{crit}$ steps, and the greedy actor
#
# Algorithm 4 repeats that step $n_{crit}$ = `rl.critic_steps` times on fresh
# minibatches (`Algorithm.train_critic(g)` does it; notebook 03 calls it). Every
# $d$-th step (`rl.policy_delay` = 2) also takes one gradient step of the greedy
# actor $\pi_{\phi_c}$ up the critic,
#
# $$\nabla_\phi J(\phi) = \frac{1}{N} \sum \nabla_\phi \pi_\phi(s)\, \nabla_a
# Q_{\theta_1}(s, a)\big|_{a = \pi_\phi(s)}$$
#
# and moves every target network towards its network,
# $\theta'_i \leftarrow \tau \theta_i + (1 - \tau) \theta'_i$,
# $\phi'_c \leftarrow \tau \phi_c + (1 - \tau)\phi'_c$. The two updates
# above were the first two of these steps.

# %%
logs = [log, log_2] + [
    learner.step(buffer.sample(rl.critic_batch, rng))
    for _ in range(rl.critic_steps - 2)
]
fig, axes = plt.subplots(1, 3, figsize=(13, 3.2))
for ax, key, label in zip(
    axes,
    ("critic_loss", "mean_q", "actor_loss"),
    ("critic loss MSE(Q1, y) + MSE(Q2, y)", "mean Q1(s, a) of the batch", "greedy actor loss -Q1(s, pi(s))"),
    strict=True,
):  # fmt: skip
    steps = [i + 1 for i, entry in enumerate(logs) if key in entry]
    ax.plot(steps, [logs[i - 1][key] for i in steps])
    ax.set(xlabel="critic step", ylabel=label)
fig.tight_layout()
plt.show()
critic_loss = [logs[0]["critic_loss"], logs[-1]["critic_loss"]]
mean_q = logs[-1]["mean_q"]
actor_value = -[entry for entry in logs if "actor_loss" in entry][-1]["actor_loss"]
print(
    f"critic loss: step 1 {critic_loss[0]:.3f}, step {len(logs)} {critic_loss[1]:.4f}"
)
print(
    f"last steps: mean Q1 of the data's actions {mean_q:.2f}, of the greedy "
    f"actor's {actor_value:.2f}"
)

# %% [markdown]
# **You should see** the critic loss fall to a small fraction of its first
# value within a few tens of steps (`tests/test_notebooks.py` asserts under
# half at the defaults), the mean
# $Q_1$ of the buffer's actions rise from 0 to about the immediate reward,
# 1, and the actor loss ($-Q_1$ of the greedy actor's actions) fall below
# $-1$. The critic has learned the immediate reward ($\approx 1$) and is
# only starting on the bootstrapped future, which at $\gamma = 0.99$ is worth
# up to about 100. It is a weak critic: 100 steps (`teach`), where the thesis's
# PGA-ME trains 300 per generation. And the greedy actor already values its own
# actions above the actions in the data (the last line printed; the test
# asserts it at the defaults): keep that in mind.

# %% [markdown]
# ## Algorithm 3: the PG variation of one parent, by hand
#
# $$\hat\phi \leftarrow \phi; \quad \text{repeat } n_{grad} \text{ times:}
# \quad \nabla_\phi J(\phi) = \frac{1}{N} \sum \nabla_\phi \pi_\phi(s_t)\,
# \nabla_a Q_{\theta_1}(s_t, a)\big|_{a = \pi_\phi(s_t)}, \quad \hat\phi
# \leftarrow \hat\phi + \alpha \nabla_\phi J(\phi)$$
#
# with Adam of learning rate $\alpha$ = `rl.pg_lr` and $n_{grad}$ =
# `rl.pg_steps`. In generation $g$ every PG offspring sees the same $n_{grad}$
# minibatches of $N$ = `rl.pg_batch` states, from the stream
# `(seed, "torch", 4, g)`. By hand: the parent as a torch network, Adam on
# $-\frac{1}{N}\sum Q_1(s, \pi_{\hat\phi}(s))$.

# %%
g = 1
parents = algorithm.select(8, seeding.generator(seed, "selection", g))
states = buffer.sample_states(
    rl.pg_steps * rl.pg_batch, seeding.generator(seed, "torch", 4, g)
)
states = states.reshape(rl.pg_steps, rl.pg_batch, -1)
net = algorithm.shape.to_torch(algorithm.archive.genomes[parents[0]])
adam = torch.optim.Adam(net.parameters(), lr=rl.pg_lr)
for s in states:  # one minibatch of states per gradient step
    loss = -learner.critic.q1(s, net(s)).mean()
    adam.zero_grad()
    loss.backward()
    adam.step()
offspring_hand = algorithm.shape.from_torch(net)
offspring = algorithm.pg(parents, None, learner.critic, g)  # all 8 parents at once
gap = float(np.abs(offspring_hand - offspring[0]).max())
pg_equal = gap <= 1e-5  # float32 rounding: see below
assert pg_equal, f"the hand-made PG offspring differs from Algorithm.pg's by {gap}"
print(f"n_grad = {rl.pg_steps}, alpha = {rl.pg_lr}, N = {rl.pg_batch}")
print(
    f"offspring of parent 0 by hand == Algorithm.pg: {pg_equal} (max |d| = {gap:.1e})"
)

# %% [markdown]
# **You should see** `True`: `Algorithm.pg` takes the same steps for a whole
# stack of parents at once (and splits it over threads), and each offspring's
# numbers are the ones of its own loop up to float32 rounding. On some CPUs
# they are bit for bit the same (`max |d| = 0.0e+00`, measured on an Intel
# Xeon); on others torch's batched matrix products add in another order and
# the two differ in the last bits (measured on an AMD EPYC with AVX2:
# max |d| = 1.5e-08 at `smoke`, 4.5e-08 at this notebook's defaults).
#
# What did the steps buy? The critic's value of each policy's actions on the
# PG states, before and after:


# %%
def critic_value(genomes):
    """Mean Q1(s, pi(s)) over the first minibatch of PG states, per genome."""
    with torch.no_grad():
        actions = nets.forward(
            nets.from_genomes(genomes, algorithm.shape), states[0], tanh_output=True
        )
        return learner.critic.q1(states[0], actions).mean(dim=1).numpy()


parent_genomes = algorithm.archive.genomes[parents]
x = np.arange(len(parents))
plt.bar(x - 0.2, critic_value(parent_genomes), 0.4, label="parents")
plt.bar(x + 0.2, critic_value(offspring), 0.4, label="PG offspring")
plt.xlabel("parent")
plt.ylabel("mean Q1(s, pi(s))")
plt.legend()
plt.show()

# %% [markdown]
# **You should see** most offspring valued above their parent (the test
# asserts more than half at the defaults): the steps climb this value, on
# minibatches of which this is the first, so an offspring may end a little
# below its parent on it. Does the critic's preference hold in the environment?
# Evaluate both (same reset seeds for parent $i$ and offspring $i$).

# %%
before = algorithm.evaluate(parent_genomes, g)
after = algorithm.evaluate(offspring, g)
print("fitness of the parents:  ", before.fitness.round(1))
print("fitness of the offspring:", after.fitness.round(1))
moved = np.linalg.norm(after.descriptors - before.descriptors, axis=1)
print("descriptor moved by     ", moved.round(3))
valued_higher = int((critic_value(offspring) > critic_value(parent_genomes)).sum())
fitness_change = [float(before.fitness.mean()), float(after.fitness.mean())]

# %% [markdown]
# **You should see** it does not: the offspring's fitness falls far below
# their parents' (the test asserts a lower mean at the defaults), towards 50,
# point-omni's minimum, and their descriptors move far, out towards the edge
# of the box. Fitness 50 is full thrust on both axes at every step.
# The critic was fitted on the small actions of 200 random policies; for
# actions outside that data it extrapolates, and its gradient says "more
# thrust is better" although the reward $1 - 0.25\lVert a \rVert^2$ says the
# opposite. Ten Adam steps of $\alpha = 0.005$ are enough to saturate the
# policy's $\tanh$ output. This is *extrapolation error*, the weakness of a
# young critic: the PG operator is only as good as $Q_{\theta_1}$'s gradient,
# and notebook 03 shows what it costs PGA-ME on point-omni.

# %% [markdown]
# ## Exercise
#
# What is $y$ for a transition whose episode *terminated*? How many terminal
# transitions does the buffer hold on point-omni, and why does a transition at
# the time limit still bootstrap?

# %% jupyter={"source_hidden": true}
# Answer
terminal = int((buffer.not_done[: len(buffer)] == 0).sum())
print(f"terminal transitions in the buffer: {terminal} of {len(buffer)}")

# %% [markdown] jupyter={"source_hidden": true}
# **Answer.** With `not_done` = 0, $y = r$: nothing follows a terminal state.
# point-omni never terminates (the buffer holds 0 terminal transitions; the
# walker's falls would be terminal). An episode cut at the time limit $T$ has
# not ended for the agent, whose state carries no clock: the future it would
# have earned still counts, so $y$ bootstraps from $s'$ (`not_done` = 1), as
# PGA-ME and TD3 do.

# %% [markdown]
# ## Watch the behaviours
#
# `bdlab.render.rollout` replays an archive's elite. This run's archive
# holds only generation 0's random policies (the parents and PG offspring
# above were evaluated, not added); `select_cells(archive, 2)` takes the
# fittest elite of each of its two most distant regions.


# %%
plays = show_elites(algorithm, select_cells(algorithm.archive, 2))
algorithm.close()

# %% [markdown]
# **You should see** on point-omni two random policies of generation 0: the
# fittest, which hardly moves, and one that drifts off to a distant cell.
# Random policies thrust little; the PG offspring above, with their
# saturated $\tanh$, would cross the box at full thrust.

# %%
summary = {
    "seconds": time.perf_counter() - start,
    "critic_loss": critic_loss,
    "mean_q": mean_q,
    "actor_value": actor_value,
    "valued_higher": valued_higher,
    "fitness_change": fitness_change,
    "still_equal": still_equal,
    "actor_loss_equal": actor_loss_equal,
    "polyak_equal": polyak_equal,
    "td3_target_equal": td3_target_equal,
    "target_equal": target_equal,
    "loss_equal": loss_equal,
    "pg_equal": pg_equal,
}
print("summary:", json.dumps(summary))
