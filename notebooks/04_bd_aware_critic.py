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
# **What you will learn.** The thesis's main idea (chapter 3): the critic
# takes a behaviour descriptor $b$ as a *goal*,
# $Q_\theta(s, a, b) = \mathbb{E}[R_t \mid s_t, a_t, b]$, trained with a
# contrastive loss (Algorithm 6) so that a state-action pair is worth more
# for the goal it led to than for a distant one; the PG variation climbs $Q$
# at the parent's own descriptor (Algorithm 5).
#
# We run BD-aware PGA-ME (`bd-pga`), then take **one contrastive critic step
# by hand**, each line one call into `bdlab`:
#
# | Algorithm 6 | call |
# | --- | --- |
# | sample $N$ transitions $(s, a, r, s', b)$ | `buffer.sample(N, rng)` |
# | $N/2$ positives, $N/2$ negatives | `batch.rows(...)` |
# | $\delta = \exp(-\lVert b_{goal} - b_n \rVert / l)$ | `kernel(goal, b_n, l)` |
# | $\phi_{greedy} = select\_closest\_greedy\_actor(b_{goal})$ | `greedy.closest(goal)` |
# | $\pi_{\phi'_{greedy}}(s') + \epsilon$ | `greedy.act(..., target=True)`, `smoothed_actions` |
# | $y_p$, $y_n$ | `critic.q(..., target=True)`, `td3_target` |
# | update the critics | `learner.step(batch)` |
#
# Then **one goal-conditioned PG offspring by hand** (Algorithm 5), and
# `bd-pga` against PGA-ME. The run has **one greedy actor** ($M$ = 1), as
# when the thesis isolates the contrastive loss: only the critic and its loss
# differ from PGA-ME. Notebook 05 adds actors.
#
# > **Where bdlab differs from the thesis's text.**
# > (1) Algorithm 6 calls the kernel's length scale `factor`; bdlab calls it
# > $l$ (`rl.length_scale`), on descriptors rescaled to $[-1, 1]$.
# > (2) Its default, $l = 0.1$, is DCRL-ME's value (`RLConfig.length_scale`).
# > (3) The thesis's text computes $y_p$ with the *online* greedy actor
# > $\pi_{\phi_{greedy}}(s')$, its Algorithm 6 with the *target* actor
# > $\pi_{\phi'_{greedy}}(s')$; bdlab follows Algorithm 6 (and TD3).
# > (4) As in notebook 02, $y$ clips the smoothed next action to $[-1, 1]$
# > and multiplies $\gamma$ by `not_done`, which the thesis's formulas leave
# > out.
# > (5) The reports' $n_{crit}$ = 300 critic steps a generation is PGA-ME's
# > value; `teach` takes 100.

# %%
import time

start = time.perf_counter()  # the notebook's clock (summary["seconds"])

# %% tags=["parameters"]
task: str = "point-omni"  # 'point-omni' (about 2 min at 'teach') or 'ant-omni' (about 25 min: two runs of 2000 episodes of 1000 steps)
budget: str = "teach"  # budget preset: 'teach' (2000 evaluations, 256 cells) or 'smoke' (CI: 60 evaluations)
seed: int = 0  # root of the seed tree
greedy_actors: int = 1  # M, the greedy actors of bd-pga: 1 isolates the contrastive loss (notebook 05 compares 1 and 16)
length_scale: float = 0.1  # l of the kernel exp(-distance / l), descriptors in [-1, 1]

# %%
import json

import matplotlib.pyplot as plt
import numpy as np
import torch

from bdlab import nets, seeding
from bdlab.algorithms import Algorithm, offspring_split
from bdlab.config import make_config
from bdlab.critic import contrastive_goals, kernel, smoothed_actions, td3_target
from bdlab.nets import critic_descriptor
from bdlab.plotting import plot_curves
from bdlab.render import select_cells, show_elites
from bdlab.runner import generations
from bdlab.tasks import get_task

settings = {"algo": "bd-pga", "seed": seed, "greedy_actors": greedy_actors}
config = make_config(budget, task=task, **settings, rl={"length_scale": length_scale})
rl = config.rl
print(f"n_crit = {rl.critic_steps} critic steps of N = {rl.critic_batch} a generation")
if task != "point-omni":
    print(f"note: 'You should see' is written for point-omni; {task!r} differs")

# %% [markdown]
# ## A `bd-pga` run
#
# `Algorithm.step()` is one generation: $n_{crit}$ steps of Algorithm 6 for
# the critic and the greedy actors, then GA and PG offspring, evaluated and
# added. We let it spend the budget, then dissect its critic and buffer.

# %%
algorithm = Algorithm(config)
for _ in generations(algorithm):
    algorithm.step()
bd_rows = algorithm.rows
learner, buffer = algorithm.learner, algorithm.buffer
critic, greedy = learner.critic, learner.greedy
print(f"{len(buffer)} transitions in the buffer, {learner.updates} critic steps")
assert learner.updates == (len(bd_rows) - 1) * rl.critic_steps  # none in generation 0
if task == "point-omni":  # every episode runs to the time limit
    assert len(buffer) == algorithm.evaluations * algorithm.task.episode_length

# %% [markdown]
# **You should see** 200 000 transitions and 1800 critic steps (asserted).
#
# ## The reward constant (thesis section 4.1)
#
# Algorithm 6 weights a negative's reward by $\delta \in [0, 1]$, a
# *penalty* only if $r \ge 0$: a negative reward times $\delta \approx 0$
# would come out *higher*. So the thesis adds a constant $C$ per task to the
# critic's rewards: bdlab stores $\max(r + C, 0)$ in the replay buffer
# (DCRL-ME's offset and clip; fitness is never shifted), with QDax's
# constants for every algorithm with a critic
# ([docs/tasks.md](../docs/tasks.md#reward-offsets)).

# %%
print(f"this run: C = {config.critic_reward_offset()} on {task!r}")
for name in ("point-omni", "walker", "ant-omni"):
    print(f"  {name:10s} reward_offset = {get_task(name).reward_offset}")
stored = buffer.reward[: len(buffer)]
print(f"stored rewards: {stored.min():.3f} .. {stored.max():.3f}")
assert stored.min() >= 0, "the critic's rewards must be non-negative"

# %% [markdown]
# **You should see** $C = 0$ on point-omni, whose reward already lies in
# $[0.5, 1]$, $+1.413$ on the walker and $+3$ on ant-omni (their rewards can
# be negative), and stored rewards $\ge 0$ (asserted).

# %% [markdown]
# ## Lines 1-3: a minibatch, positives and negatives
#
# $N$ transitions $(s, a, r, s', b)$, $b$ the final descriptor of each one's
# episode. The first $N/2$, the **positives**, have their own $b$ as goal
# $b_{goal}$; **negative** $j$ (of the other $N/2$) is judged against
# positive $j$'s goal, a behaviour it (usually) did *not* produce.

# %%
N, half = rl.critic_batch, rl.critic_batch // 2
batch = buffer.sample(N, np.random.default_rng(seed))
positives, negatives = batch.rows(slice(0, half)), batch.rows(slice(half, N))
b_goal = positives.descriptor  # (N/2, d): the goals
b_n = negatives.descriptor  # (N/2, d): what the negatives really did
print(f"{len(positives)} positives, {len(negatives)} negatives")

# %% [markdown]
# ## Line 4: the kernel weights
#
# $$\delta(b_{goal}, b_n) = \exp\left(-\lVert b_{goal} - b_n \rVert / l\right)$$
#
# on the critic's $[-1, 1]$ scale ($\hat b = 2b - 1$): a negative that ended
# at the goal keeps its whole reward, one far away almost none. By hand,
# against `kernel` and `contrastive_goals` (which pairs the rows as above):

# %%
b_hat_goal, b_hat_n = critic_descriptor(b_goal), critic_descriptor(b_n)  # 2b - 1
distance = torch.linalg.vector_norm(b_hat_goal - b_hat_n, dim=-1)
delta = torch.exp(-distance / length_scale)
goal, delta_api = contrastive_goals(batch.descriptor, length_scale)
delta_equal = bool(
    torch.equal(delta, kernel(b_goal, b_n, length_scale))
    and torch.equal(delta, delta_api[half:])
    and torch.equal(delta_api[:half], torch.ones(half))
)
goal_equal = bool(torch.equal(goal, torch.cat([b_goal, b_goal])))
assert delta_equal, "the hand-made delta differs from kernel()/contrastive_goals()"
assert goal_equal, "contrastive_goals() pairs the rows differently"
print(f"delta of the negatives: median {delta.median():.3f}, max {delta.max():.3f}")

# %% [markdown]
# **You should see** `delta` near 0 for almost every negative (at $l = 0.1$
# the median prints as 0.000; the test asserts under 0.01): two random
# transitions usually come from episodes that ended far apart.

# %% [markdown]
# ## Line 5: the closest greedy actor of each goal
#
# $$\phi_{greedy} = select\_closest\_greedy\_actor(b_{goal}), \qquad
# g(b) = \arg\min_m \lVert b - b_{target_m} \rVert$$
#
# Each greedy actor has a fixed target descriptor $b_{target_m}$ (notebook
# 05); every row's goal picks the actor whose target is nearest, which gives
# the next action in the TD target.

# %%
targets = greedy.target_descriptors  # (M, d)
which = torch.linalg.vector_norm(goal[:, None, :] - targets[None], dim=-1).argmin(dim=1)
closest_equal = bool(torch.equal(which, greedy.closest(goal)))
assert closest_equal, "the hand-made closest actors differ from GreedyActors.closest"
print(f"rows per actor: {torch.bincount(which, minlength=greedy.m).tolist()}")

# %% [markdown]
# **You should see** all 256 rows go to actor 0 with $M = 1$.

# %% [markdown]
# ## Line 6: the targets $y_p$ and $y_n$
#
# With target-policy smoothing noise
# $\epsilon \sim \text{clip}(\mathcal{N}(0, \hat\sigma), -c, c)$:
#
# $$y_p = r_p + \gamma \min_{i=1,2} Q_{\theta'_i}(s'_p,
# \pi_{\phi'_{greedy}}(s'_p) + \epsilon, b_{goal})$$
#
# $$y_n = \delta \, r_n + \gamma \min_{i=1,2} Q_{\theta'_i}(s'_n,
# \pi_{\phi'_{greedy}}(s'_n) + \epsilon, b_{goal})$$
#
# The negatives' pseudo-reward $\delta r_n$ is the thesis's contrast: a
# transition is rewarded for a goal only as much as its episode ended near
# it. As in 02, $\epsilon$ comes from a copy of the learner's noise stream.

# %%
saved = learner.generator.get_state()
noise = torch.Generator().set_state(saved)  # a copy of the learner's noise stream
with torch.no_grad():
    next_action = greedy.act(batch.next_obs, which, target=True)  # pi_phi'_g(s')
    smoothed = smoothed_actions(next_action, rl.policy_noise, rl.noise_clip, noise)
    next_q = critic.q(batch.next_obs, smoothed, goal, target=True)  # (2, N)
y_p = td3_target(positives.reward, positives.not_done, next_q[:, :half], rl.gamma)
r_n = delta * negatives.reward  # the negatives' pseudo-rewards
y_n = td3_target(r_n, negatives.not_done, next_q[:, half:], rl.gamma)
y = torch.cat([y_p, y_n])

goal_api, y_api = learner.td_targets(batch)
targets_equal = bool(torch.equal(y, y_api) and torch.equal(goal, goal_api))
assert targets_equal, f"hand-made y differs by {(y - y_api).abs().max()}"
y_means = {"y_p": float(y_p.mean()), "y_n": float(y_n.mean())}
print(f"y_p: mean {y_p.mean():.1f}; y_n: mean {y_n.mean():.1f}")

# %% [markdown]
# **You should see** the targets equal `td_targets` bit for bit (asserted) and
# $y_n$ well below $y_p$ (asserted at the defaults): the negatives' rewards
# $\delta r_n$ are nearly 0, the positives keep $r_p$, near 1.

# %% [markdown]
# ## Line 7: the critic update
#
# $$\theta_i \leftarrow \arg\min_{\theta_i} \frac{1}{N} \sum \left[
# \left(y_p - Q_{\theta_i}(s_p, a_p, b_{goal})\right)^2 +
# \left(y_n - Q_{\theta_i}(s_n, a_n, b_{goal})\right)^2 \right]$$
#
# one Adam step, summed over the twin critics: the loss by hand, then
# `learner.step(batch)` with the noise stream rewound (an odd step: no actor
# or target update).

# %%
with torch.no_grad():
    q = critic.q(batch.obs, batch.action, goal)  # (2, N): Q_1 and Q_2
loss = (
    ((y_p - q[:, :half]) ** 2).sum(dim=1) + ((y_n - q[:, half:]) ** 2).sum(dim=1)
).sum() / N
learner.generator.set_state(saved)
log = learner.step(batch)
loss_equal = bool(abs(log["critic_loss"] - loss.item()) <= 1e-5 * abs(loss.item()))
assert loss_equal, f"hand-made critic loss {loss.item()} != {log['critic_loss']}"
print(f"critic loss by hand {loss.item():.4f}, learner.step: {log['critic_loss']:.4f}")

# %% [markdown]
# ## Algorithm 5: one goal-conditioned PG offspring by hand
#
# A PG offspring, $\hat\phi \leftarrow \phi$, takes $n_{grad}$ Adam steps up
# the critic's value **for its parent's own descriptor** $b$:
#
# $$\nabla_{\hat\phi} J(\hat\phi) = \frac{1}{N} \sum \nabla_{\hat\phi}
# \pi_{\hat\phi}(s) \nabla_a Q_{\theta_1}(s, a, b) \Big|_{a=\pi_{\hat\phi}(s)},
# \qquad \hat\phi \leftarrow \hat\phi + \alpha \nabla_{\hat\phi} J(\hat\phi)$$
#
# (Algorithm 3 without $b$.) As in 02: the same minibatches of states, the
# first parent's offspring as a plain torch network, against `Algorithm.pg`.

# %%
g = algorithm.generation + 1  # the next generation's streams
n_pg = offspring_split(config, config.batch_size)[2]  # (greedy, GA, PG): the PG share
parents = algorithm.select(n_pg, seeding.generator(seed, "selection", g))
goals = algorithm.pg_goals(parents)  # Algorithm 5's b: each parent's descriptor
api_offspring = algorithm.pg(parents, goals, critic, g)

stream = seeding.generator(seed, "torch", 4, g)
states = buffer.sample_states(rl.pg_steps * rl.pg_batch, stream)
states = states.reshape(rl.pg_steps, rl.pg_batch, algorithm.task.obs_dim)
b = torch.as_tensor(goals[0], dtype=torch.float32)[None]  # the first parent's goal
policy = algorithm.shape.to_torch(algorithm.archive.genomes[parents[0]])  # phi_hat
adam = torch.optim.Adam(policy.parameters(), lr=rl.pg_lr)  # alpha = pg_lr
for s in states:  # n_grad steps, N = pg_batch states each
    J = critic.q1(s, policy(s), b).mean()
    adam.zero_grad()
    (-J).backward()  # Adam descends, so it ascends J on -J
    adam.step()
hand_offspring = algorithm.shape.from_torch(policy)
gap = np.abs(hand_offspring - api_offspring[0]).max()
pg_equal = bool(gap <= 1e-5)  # float32 rounding, as in 02
assert pg_equal, f"hand-made PG offspring differs from Algorithm.pg's by {gap}"
print(f"goal b = {goals[0].round(3)}; max |hand - Algorithm.pg| = {gap:.2e}")

# %% [markdown]
# ## The critic prefers different actions for different goals
#
# $Q_1(s_0, a, b)$ over the thrust $a$ from the start state $s_0$, for a goal
# on the left ($b_x = 0.2$) and one on the right ($b_x = 0.8$).

# %%
grid = torch.linspace(-1, 1, 41)
actions = torch.zeros(41 * 41, algorithm.task.action_dim)
actions[:, :2] = torch.cartesian_prod(grid, grid)
s0 = torch.from_numpy(buffer.obs[:1])  # every point-omni episode starts here
best = {}
fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
for ax, (name, b_x) in zip(axes, (("left", 0.2), ("right", 0.8)), strict=True):
    b_side = torch.full((1, algorithm.task.descriptor_dim), 0.5)
    b_side[0, 0] = b_x
    with torch.no_grad():
        q_grid = critic.q(s0, actions, b_side)[0]
    ax.imshow(q_grid.reshape(41, 41).T, origin="lower", extent=(-1, 1, -1, 1))
    best[name] = actions[q_grid.argmax(), :2].numpy()
    ax.plot(*best[name], "r*", ms=14)
    ax.set_title(f"goal {name}: best action {best[name].round(2)}")
plt.setp(axes, xlabel="action 1 (thrust x)", ylabel="action 2 (thrust y)")
plt.show()

# %% [markdown]
# **You should see** the best action for the left goal thrust left (negative
# $x$) and for the right goal right (asserted at the defaults): from the
# same state, the advice depends on the behaviour sought.

# %% [markdown]
# ## `bd-pga` against PGA-ME
#
# The same budget and seed with a BD-blind TD3 critic (`pga-me`).

# %%
baseline = Algorithm(make_config(budget, task=task, algo="pga-me", seed=seed))
for _ in generations(baseline):
    baseline.step()
pga_rows = baseline.rows
baseline.close()
algorithm.close()

fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
plot_curves({"pga-me": pga_rows, "bd-pga": bd_rows}, axes)
fig.tight_layout()
plt.show()
qd_score = {"pga-me": pga_rows[-1]["qd_score"], "bd-pga": bd_rows[-1]["qd_score"]}
print({name: round(v) for name, v in qd_score.items()})

# %% [markdown]
# **You should see** `bd-pga` end with about twice PGA-ME's QD-score (the
# test asserts more than 1.5 times at the defaults), through coverage:
# PGA-ME's PG offspring all climb towards the fittest behaviour, `bd-pga`'s
# towards their own parent's. (One seed: the ablation reports say how much
# such a gap means.)

# %% [markdown]
# ## Every $d$-th step: the greedy actor and the target critic
#
# Every `policy_delay`-th step also takes one Adam step of each greedy actor
# up $Q_{\theta_1}(s, \pi_{\phi_m}(s), b_{target_m})$, at its own target
# (the centre for $M = 1$), and the Polyak steps
#
# $$\theta'_i \leftarrow \tau \theta_i + (1 - \tau) \theta'_i, \qquad
# \phi'_m \leftarrow \tau \phi_m + (1 - \tau) \phi'_m$$
#
# We take that step now, so that nothing above changes, and check it as in 02.

# %%
batch_2 = buffer.sample(N, np.random.default_rng(seed + 1))
actors_0 = nets.clone(greedy.params)  # phi_m before their step
critic_target_0 = nets.clone(critic.target)  # theta'_1, theta'_2
actor_target_0 = nets.clone(greedy.target)  # phi'_m
log_2 = learner.step(batch_2)
assert learner.updates % rl.policy_delay == 0 and "actor_loss" in log_2
with torch.no_grad():
    pi_s = nets.forward(actors_0, batch_2.obs, tanh_output=True)  # (M, N, a)
    b_target = greedy.target_descriptors[:, None, :]  # each actor's own goal
    by_hand = -critic.q1(batch_2.obs, pi_s, b_target).mean(dim=1)  # (M,)
actor_loss_equal = by_hand.mean().item() == log_2["actor_loss"]
new = critic.target + greedy.target  # theta'_i, phi'_m after the step
old = critic_target_0 + actor_target_0  # ... and before it
online = [p.detach() for p in critic.params + greedy.params]
triples = zip(new, old, online, strict=True)
polyak_equal = all(torch.equal(t, torch.lerp(t0, p, rl.tau)) for t, t0, p in triples)
assert actor_loss_equal, f"hand-made actor loss {by_hand} != step()'s {log_2}"
assert polyak_equal, "a target network is not tau * theta + (1 - tau) * theta'"
print(f"actor loss, Polyak by hand == step()'s: {actor_loss_equal}, {polyak_equal}")

# %% [markdown]
# **You should see** `True` twice (asserted): the BD-aware target networks
# follow their networks exactly as TD3's do.

# %% [markdown]
# ## Exercise
#
# The length scale $l$ sets how far a negative may end from a goal and still
# count. Recompute $\delta$ and $y_n$ for the same minibatch with $l = 1$ and
# with $l = 0.01$ (reuse `next_q`). What does the contrastive critic become in
# each limit?

# %% jupyter={"source_hidden": true}
# Answer
median_delta = {}
for ls in sorted({0.01, length_scale, 1.0}):
    delta_l = kernel(b_goal, b_n, ls)
    r_n_l = delta_l * negatives.reward
    y_n_l = td3_target(r_n_l, negatives.not_done, next_q[:, half:], rl.gamma)
    median_delta[str(ls)] = float(delta_l.median())
    print(f"l = {ls}: median delta {delta_l.median():.3f}, mean y_n {y_n_l.mean():.1f}")

# %% [markdown] jupyter={"source_hidden": true}
# **Answer.** At $l = 0.1$ the median $\delta$ is already 0 (asserted under
# 0.01): half the negatives ended about 1 or more from their goal, and
# $e^{-10} \approx 5 \cdot 10^{-5}$. With $l = 1$ it is about $e^{-1}
# \approx 0.37$ (asserted between 0.2 and 0.8 at the defaults): negatives
# keep much of their reward for goals they never reached; as $l \to \infty$
# the critic turns BD-blind. With $l = 0.01$ every $\delta$ is 0 unless a
# negative ended within a few hundredths of its goal.

# %% [markdown]
# ## Watch the behaviours
#
# Three elites of `bd-pga`'s final archive from three distant regions.

# %%
plays = show_elites(algorithm, select_cells(algorithm.archive, 3))

# %% [markdown]
# **You should see** three policies that steer to three places of the box
# and stop there: the behaviours the goal-conditioned PG offspring climb
# towards, less fit the farther out.

# %%
summary = {
    "seconds": time.perf_counter() - start,
    "qd_score": qd_score, "y_means": y_means, "median_delta": median_delta,
    "coverage": {"pga-me": pga_rows[-1]["coverage_frac"], "bd-pga": bd_rows[-1]["coverage_frac"]},
    "best_action_x": {"left": float(best["left"][0]), "right": float(best["right"][0])},
    "delta_equal": delta_equal, "goal_equal": goal_equal, "closest_equal": closest_equal,
    "targets_equal": targets_equal, "loss_equal": loss_equal, "pg_equal": pg_equal,
    "actor_loss_equal": actor_loss_equal, "polyak_equal": polyak_equal,
}  # fmt: skip
print("summary:", json.dumps(summary))
