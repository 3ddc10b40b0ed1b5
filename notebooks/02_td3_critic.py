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
# **What you will learn.** PGA-MAP-Elites' reinforcement-learning half: the
# critic steps of the thesis's Algorithm 4 (TD3, Algorithm 2) and Algorithm
# 3's PG variation of one parent, by hand against `bdlab`.
#
# | Algorithm 4 (critic step) | call |
# | --- | --- |
# | Sample $N$ transitions $(s, a, r, s')$ from $\mathcal{B}$ | `buffer.sample(N, rng)` |
# | $\epsilon \sim \text{clip}(\mathcal{N}(0, \tilde\sigma), -c, c)$, $\tilde a = \pi_{\phi'_c}(s') + \epsilon$ | `greedy.act(s', target=True)`, `smoothed_actions` |
# | $y \leftarrow r + \gamma \min_{i=1,2} Q_{\theta'_i}(s', \tilde a)$ | `critic.q(s', ã, target=True)`, `td3_target`; all of it: `ActorCritic.td_targets(batch)` |
# | $\theta_i \leftarrow \arg\min_{\theta_i} \frac{1}{N}\sum_n (y_n - Q_{\theta_i}(s_n, a_n))^2$ | `ActorCritic.step(batch)` |
#
# Algorithm 2's interaction lines (act $a = \pi(s) + \epsilon$, store
# $(s, a, r, s')$ after every env step) are not here: PGA-ME replaces them by
# the archive's offspring's whole episodes, each evaluation adding all of its
# transitions to $\mathcal{B}$ (`Algorithm.evaluate`).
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
    print(f"note: 'You should see' is written for point-omni; {task!r} differs")

# %% [markdown]
# **You should see** 20 000 transitions from 200 episodes (asserted: $T = 100$
# steps each; 01 made this generation by hand).

# %% [markdown]
# ## Sample $N$ transitions from $\mathcal{B}$
#
# Each transition keeps `not_done` (0 only when the episode *terminated*, not
# at the time limit) and its episode's final descriptor (for notebook 04).
# Generation $g$'s minibatches come from the stream `(seed, "torch", 3, g)`.

# %%
rng = seeding.generator(seed, "torch", 3, 1)  # generation 1's training stream
batch = buffer.sample(rl.critic_batch, rng)
print(f"obs {tuple(batch.obs.shape)}, action {tuple(batch.action.shape)}")
print(f"rewards {batch.reward.min():.3f} .. {batch.reward.max():.3f}")
assert batch.obs.shape == (rl.critic_batch, algorithm.task.obs_dim)

# %% [markdown]
# **You should see** $N$ = 256 rows (asserted), observations of 4 numbers
# (position/4 and velocity), actions of 2 and rewards
# $r_t = 1 - 0.25\lVert a_t\rVert^2$ close to 1: random policies thrust little.

# %% [markdown]
# ## The TD3 target $y$, by hand
#
# The greedy actor's *target* network proposes the next action, plus a
# clipped noise (target policy smoothing),
#
# $$\tilde a = \text{clip}\big(\pi_{\phi'_c}(s') + \epsilon,\ -1, 1\big), \qquad
# \epsilon \sim \text{clip}(\mathcal{N}(0, \tilde\sigma), -c, c)$$
#
# and clipped double Q-learning takes the smaller target critic:
#
# $$y = r + \gamma \, \text{not\_done} \, \min_{i=1,2} Q_{\theta'_i}(s', \tilde a)$$
#
# We draw $\epsilon$ from a copy of the learner's torch generator, so that
# ours is the one `ActorCritic.td_targets` draws next.

# %%
noise = torch.Generator().set_state(learner.generator.get_state())
with torch.no_grad():
    next_action = learner.greedy.act(batch.next_obs, target=True)  # pi_phi'_c(s')
    next_action = smoothed_actions(next_action, rl.policy_noise, rl.noise_clip, noise)
    next_q = learner.critic.q(batch.next_obs, next_action, target=True)  # (2, N)
    y_hand = batch.reward + rl.gamma * batch.not_done * next_q.min(dim=0).values
print(f"y - r: {float((y_hand - batch.reward).abs().max()):.3f} at most")
y_td3 = td3_target(batch.reward, batch.not_done, next_q, rl.gamma)
td3_target_equal = bool(torch.equal(y_hand, y_td3))
goal, y_api = learner.td_targets(batch)  # draws the same epsilon, from the learner
target_equal = bool(torch.equal(y_hand, y_api))
assert td3_target_equal, "the hand-made y differs from td3_target"
assert target_equal, "the hand-made y differs from ActorCritic.td_targets"
print(f"y by hand == td3_target, == td_targets: {td3_target_equal}, {target_equal}")
print(f"goal: {goal}")

# %% [markdown]
# **You should see** $y$ close to $r$ (fresh critics output values near 0),
# both checks hold (asserted), and `goal: None`: PGA-ME's critic takes no
# descriptor (notebook 04's gets one here).

# %% [markdown]
# ## One critic update
#
# $$\theta_i \leftarrow \arg\min_{\theta_i} \frac{1}{N} \sum_n \big(y_n -
# Q_{\theta_i}(s_n, a_n)\big)^2, \quad i = 1, 2$$
#
# as one Adam step on $L = \text{MSE}(Q_1, y) + \text{MSE}(Q_2, y)$.
# `ActorCritic.step` draws its own $\epsilon$: we rewind the generator so
# that our $y$ is the one it computes.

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
after_1 = learner.greedy.params + learner.critic.target + learner.greedy.target
still_equal = all(
    torch.equal(a, b) for a, b in zip(actor_0 + targets_0, after_1, strict=True)
)
assert still_equal, "critic step 1 moved the actor or a target network"
loss_equal = math.isclose(log["critic_loss"], loss_hand, rel_tol=1e-6)
assert loss_equal, f"hand-made loss {loss_hand} != step()'s {log['critic_loss']}"
print(f"loss by hand {loss_hand:.4f} == step()'s: {loss_equal}")
print(f"twice the mean of y^2: {2 * float((y**2).mean()):.4f}")

# %% [markdown]
# **You should see** the loss equal `step()`'s (asserted, to float32
# rounding) and close to twice the mean of $y^2$, as $Q \approx 0$. The
# greedy actor and the three target networks did not move (asserted): they
# move only every $d$-th step.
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
# with $\tau$ = `rl.tau`; the actor's loss uses the critic *just updated*.
# torch computes $\tau x + (1 - \tau) x'$ as `lerp`, $x' + \tau (x - x')$:
# we check the targets bit for bit against `torch.lerp`, and how far the
# textbook formula lies.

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
tau = rl.tau
new = learner.critic.target + learner.greedy.target  # theta'_i, phi'_c after the step
old = critic_target_0 + actor_target_0  # ... and before it
online = [p.detach() for p in learner.critic.params + learner.greedy.params]
triples = list(zip(new, old, online, strict=True))
polyak_equal = all(torch.equal(t, torch.lerp(t0, p, tau)) for t, t0, p in triples)
textbook = max(
    (tau * p + (1 - tau) * t0 - t).abs().max().item() for t, t0, p in triples
)
actor_moved = not all(map(torch.equal, actor_0, learner.greedy.params))
assert actor_loss_equal, f"hand-made actor loss {actor_loss_hand} != {log_2}"
assert polyak_equal, "a target network is not tau * theta + (1 - tau) * theta'"
assert actor_moved, "step 2 did not update the greedy actor"
print(f"actor loss, Polyak by hand == step()'s: {actor_loss_equal}, {polyak_equal}")
print(f"|tau theta + (1 - tau) theta' - theta'_new| <= {textbook:.1e}")

# %% [markdown]
# **You should see** `True` twice (asserted) and the textbook formula within
# float32 rounding: with $\tau = 0.005$ each target network moves half a per
# cent of the way every $d$ steps, a slow copy that keeps $y$ steady.

# %% [markdown]
# ## A short training: $n_{crit}$ steps, and the greedy actor
#
# Algorithm 4 repeats those steps $n_{crit}$ = `rl.critic_steps` times on
# fresh minibatches (`Algorithm.train_critic(g)`; notebook 03 calls it); the
# two above were the first two. Plotted: the critic loss $L$, the batch's mean
# $Q_1(s, a)$ and the actor loss $-Q_1(s, \pi_{\phi_c}(s))$.

# %%
logs = [log, log_2] + [
    learner.step(buffer.sample(rl.critic_batch, rng))
    for _ in range(rl.critic_steps - 2)
]
fig, axes = plt.subplots(1, 3, figsize=(13, 3.2))
for ax, key in zip(axes, ("critic_loss", "mean_q", "actor_loss"), strict=True):
    steps = [i + 1 for i, entry in enumerate(logs) if key in entry]
    ax.plot(steps, [logs[i - 1][key] for i in steps])
    ax.set(xlabel="critic step", ylabel=key)
fig.tight_layout()
plt.show()
critic_loss = [logs[0]["critic_loss"], logs[-1]["critic_loss"]]
mean_q = logs[-1]["mean_q"]
actor_value = -[entry for entry in logs if "actor_loss" in entry][-1]["actor_loss"]
print(f"critic loss: step 1 {critic_loss[0]:.3f}, last {critic_loss[1]:.4f}")
print(f"mean Q1: the data's actions {mean_q:.2f}, the actor's {actor_value:.2f}")

# %% [markdown]
# **You should see** the critic loss fall to a small fraction of its first
# value (`tests/test_notebooks.py` asserts under half at the defaults) and
# the mean $Q_1$ rise to about the immediate reward, 1, far from the
# bootstrapped future (up to about 100 at $\gamma = 0.99$). A weak critic,
# and the greedy actor already values its actions above the data's
# (asserted at the defaults): keep that in mind.

# %% [markdown]
# ## Algorithm 3: the PG variation of one parent, by hand
#
# $$\hat\phi \leftarrow \phi; \quad \text{repeat } n_{grad} \text{ times:}
# \quad \nabla_\phi J(\phi) = \frac{1}{N} \sum \nabla_\phi \pi_\phi(s_t)\,
# \nabla_a Q_{\theta_1}(s_t, a)\big|_{a = \pi_\phi(s_t)}, \quad \hat\phi
# \leftarrow \hat\phi + \alpha \nabla_\phi J(\phi)$$
#
# with Adam of learning rate $\alpha$ = `rl.pg_lr` and $n_{grad}$ =
# `rl.pg_steps`; every PG offspring of generation $g$ sees the same minibatches
# of $N$ = `rl.pg_batch` states, from the stream `(seed, "torch", 4, g)`.

# %%
g = 1
parents = algorithm.select(8, seeding.generator(seed, "selection", g))
stream = seeding.generator(seed, "torch", 4, g)
states = buffer.sample_states(rl.pg_steps * rl.pg_batch, stream)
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
print(f"offspring 0 by hand == Algorithm.pg: {pg_equal} (max |d| = {gap:.1e})")

# %% [markdown]
# **You should see** `True` (asserted): `Algorithm.pg` steps a whole stack of
# parents at once, equal to the single loop up to float32 rounding (0 on some
# CPUs, a few $10^{-8}$ on others).
#
# What did the steps buy? The critic's value of each policy's actions, before
# and after:


# %%
def critic_value(genomes):
    """Mean Q1(s, pi(s)) over the first minibatch of PG states, per genome."""
    with torch.no_grad():
        policies = nets.from_genomes(genomes, algorithm.shape)
        actions = nets.forward(policies, states[0], tanh_output=True)
        return learner.critic.q1(states[0], actions).mean(dim=1).numpy()


parent_genomes = algorithm.archive.genomes[parents]
value_before, value_after = critic_value(parent_genomes), critic_value(offspring)
print("critic's value of the parents:  ", value_before.round(2))
print("critic's value of the offspring:", value_after.round(2))

# %% [markdown]
# **You should see** most offspring valued above their parent (the test
# asserts more than half at the defaults). Does the critic's preference hold
# in the environment? Evaluate both (the same reset seeds).

# %%
before = algorithm.evaluate(parent_genomes, g)
after = algorithm.evaluate(offspring, g)
print("fitness of the parents:  ", before.fitness.round(1))
print("fitness of the offspring:", after.fitness.round(1))
valued_higher = int((value_after > value_before).sum())
fitness_change = [float(before.fitness.mean()), float(after.fitness.mean())]

# %% [markdown]
# **You should see** it does not: the offspring's fitness falls far below
# their parents' (asserted at the defaults), towards 50, full thrust. The
# critic was fitted on the small actions of random policies; outside that
# data it extrapolates, and its gradient says "more thrust" where the reward
# says the opposite: *extrapolation error*. The PG operator is only as good
# as $Q_{\theta_1}$'s gradient.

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
# point-omni never terminates (0 terminal transitions; the walker's falls
# would be). An episode cut at the time limit has not ended for the agent,
# whose state carries no clock, so $y$ bootstraps from $s'$ (`not_done` = 1).

# %% [markdown]
# ## Watch the behaviours
#
# This run's archive holds only generation 0's random policies (the PG
# offspring above were evaluated, not added): the fittest elite of each of
# its two most distant regions.


# %%
plays = show_elites(algorithm, select_cells(algorithm.archive, 2))
algorithm.close()

# %% [markdown]
# **You should see** the fittest, which hardly moves, and one that drifts off
# to a distant cell; the PG offspring above would cross the box at full thrust.

# %%
summary = {
    "seconds": time.perf_counter() - start,
    "critic_loss": critic_loss, "mean_q": mean_q, "actor_value": actor_value,
    "valued_higher": valued_higher, "fitness_change": fitness_change,
    "td3_target_equal": td3_target_equal, "target_equal": target_equal,
    "loss_equal": loss_equal, "still_equal": still_equal, "pg_equal": pg_equal,
    "actor_loss_equal": actor_loss_equal, "polyak_equal": polyak_equal,
}  # fmt: skip
print("summary:", json.dumps(summary))
