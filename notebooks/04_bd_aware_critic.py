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
#
# $$Q_\theta(s, a, b) = \mathbb{E}[R_t \mid s_t, a_t, b],$$
#
# and is trained with a contrastive loss (Algorithm 6) so that the same
# state-action pair is worth more for the goal it actually led to than for a
# distant one. The PG variation then climbs $Q$ conditioned on the parent's own
# descriptor (Algorithm 5).
#
# We run BD-aware PGA-ME (`bd-pga`) for the notebook budget, then take **one contrastive
# critic step by hand**, line by line, each line one call into `bdlab`:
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
# and check each against `ActorCritic.td_targets(batch)` and
# `ActorCritic.step(batch)`. Then **one goal-conditioned PG offspring by hand**
# (Algorithm 5), checked against `Algorithm.pg`. Last, `bd-pga` against
# PGA-ME on the same budget.
#
# The run has **one greedy actor** ($M$ = `greedy_actors` = 1), as the
# thesis has when it isolates the contrastive loss: what differs from
# PGA-ME is then the critic and its loss alone. Notebook 05 adds actors.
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

config = make_config(
    budget,
    task=task,
    algo="bd-pga",
    seed=seed,
    greedy_actors=greedy_actors,
    rl={"length_scale": length_scale},
)
rl = config.rl
print(
    f"budget {budget!r}: {config.evaluations} evaluations, {config.batch_size} "
    f"offspring per generation, n_crit = {rl.critic_steps} critic steps of "
    f"N = {rl.critic_batch} transitions, n_grad = {rl.pg_steps} PG steps"
)
if task != "point-omni":
    print(
        f"note: the 'You should see' lines below are written for point-omni; on "
        f"{task!r} the numbers and pictures differ"
    )

# %% [markdown]
# ## A `bd-pga` run
#
# `Algorithm.step()` is one generation of BD-aware PGA-ME: train the critic
# and the $M$ greedy actors (`n_crit` steps of Algorithm 6), select parents,
# make GA and PG offspring, evaluate them and add them to the archive and the
# replay buffer. We let it spend the budget; its critic, greedy actors and
# buffer are what we dissect below.

# %%
algorithm = Algorithm(config)
for _ in generations(algorithm):
    algorithm.step()
bd_rows = algorithm.rows
learner, buffer = algorithm.learner, algorithm.buffer
critic, greedy = learner.critic, learner.greedy
print(
    f"bd-pga: coverage {bd_rows[-1]['coverage_frac']:.3f}, QD-score "
    f"{bd_rows[-1]['qd_score']:.0f}, {len(buffer)} transitions in the buffer, "
    f"{learner.updates} critic steps taken"
)
assert learner.updates == (len(bd_rows) - 1) * rl.critic_steps  # none in generation 0
if task == "point-omni":  # every episode runs to the time limit
    assert len(buffer) == algorithm.evaluations * algorithm.task.episode_length

# %% [markdown]
# **You should see** on point-omni at `teach` a coverage and a QD-score about
# twice those of notebook 03's runs (the last section compares them),
# 200 000 transitions (2000 episodes of 100 steps) and 1800 critic steps (18
# generations after the random one, 100 steps each; the cell asserts both
# counts).
#
# ## The reward constant (thesis section 4.1)
#
# Algorithm 6 weights a negative's reward by $\delta \in [0, 1]$: "you are
# worth $\delta r$ for a goal you did not reach". That is a *penalty* only if
# $r \ge 0$: a negative reward times $\delta \approx 0$ would come out
# *higher*, and the critic would learn that missing a goal pays. So the
# thesis adds a constant to every reward the critic is trained on, one per
# task, large enough to make the rewards non-negative; bdlab stores
# $\max(r + C, 0)$ in the replay buffer (`ReplayBuffer`, DCRL-ME's offset
# and clip; the archive's fitness is the env's own, unshifted). The
# constants are QDax's, declared with each task as `Task.reward_offset`
# (`src/bdlab/tasks/point.py`, `src/bdlab/tasks/locomotion.py`) and read by
# `RunConfig.critic_reward_offset()` in `src/bdlab/config.py`, which
# `rl.reward_offset` overrides; every algorithm with a critic gets the same,
# so PGA-ME and `bd-pga` see the same rewards.

# %%
print(f"this run: C = {config.critic_reward_offset()} on {task!r}")
for name in ("point-omni", "walker", "ant-omni"):
    print(f"  {name:10s} reward_offset = {get_task(name).reward_offset}")
stored = buffer.reward[: len(buffer)]
print(f"stored rewards: {stored.min():.3f} .. {stored.max():.3f}")
assert stored.min() >= 0, "the critic's rewards must be non-negative"

# %% [markdown]
# **You should see** $C = 0$ on point-omni, whose reward
# $1 - 0.25\lVert a \rVert^2$ already lies in $[0.5, 1]$, $+1.413$ on the
# walker (its alive bonus of 1 plus the rest of a step's reward can be
# negative) and $+3$ on ant-omni, and stored rewards $\ge 0$ (asserted).

# %% [markdown]
# ## Lines 1-3: a minibatch, positives and negatives
#
# Sample $N$ transitions $(s, a, r, s', b)$ from the buffer; $b$ is the final
# descriptor of the episode each transition came from. The first $N/2$ are
# the **positives** $(s_p, a_p, r_p, s'_p, b_{goal})$: their own descriptor is
# their goal. The other $N/2$ are the **negatives**
# $(s_n, a_n, r_n, s'_n, b_n)$: negative $j$ is judged against the goal of
# positive $j$, a behaviour it (usually) did *not* produce.

# %%
N = rl.critic_batch
half = N // 2
batch = buffer.sample(N, np.random.default_rng(seed))
positives, negatives = batch.rows(slice(0, half)), batch.rows(slice(half, N))
b_goal = positives.descriptor  # (N/2, d): the goals
b_n = negatives.descriptor  # (N/2, d): what the negatives really did
print(
    f"{len(positives)} positives, {len(negatives)} negatives, goals {tuple(b_goal.shape)}"
)

# %% [markdown]
# **You should see** 128 positives and 128 negatives, and goals of shape
# `(128, 2)` on point-omni (its descriptor is the final $(x, y)$).

# %% [markdown]
# ## Line 4: the kernel weights
#
# $$\delta(b_{goal}, b_n) = \exp\left(-\lVert b_{goal} - b_n \rVert / l\right)$$
#
# with distances on the critic's $[-1, 1]$ descriptor scale
# ($\hat b = 2b - 1$). A negative that ended where the goal is keeps its whole
# reward; one that ended far away keeps almost none. We compute it by hand and
# check it against `bdlab.critic.kernel` and `contrastive_goals` (which pairs
# the rows as above).

# %%
distance = torch.linalg.vector_norm(
    critic_descriptor(b_goal) - critic_descriptor(b_n), dim=-1
)
delta = torch.exp(-distance / length_scale)
goal, delta_api = contrastive_goals(batch.descriptor, length_scale)
delta_equal = bool(
    torch.equal(delta, kernel(b_goal, b_n, length_scale))
    and torch.equal(delta, delta_api[half:])
    and torch.equal(delta_api[:half], torch.ones(half))
)
goal_equal = bool(torch.equal(goal, torch.cat([b_goal, b_goal])))
assert delta_equal, (
    "the hand-made kernel weights differ from kernel()/contrastive_goals()"
)
assert goal_equal, "contrastive_goals() pairs the rows differently"
print(f"delta of the negatives: median {delta.median():.3f}, max {delta.max():.3f}")

x_name, y_name = algorithm.task.descriptor_names[:2]  # point-omni: x, y (m)
fig, axes = plt.subplots(1, 3, figsize=(15, 3.8))
d = torch.linspace(0, 1, 200)
for ls in (0.05, 0.1, 0.3, 1.0):
    axes[0].plot(d, torch.exp(-d / ls), label=f"l = {ls}")
axes[0].set(xlabel="distance on the [-1, 1] scale", ylabel="delta", title="the kernel")
axes[0].legend()
axes[1].scatter(*b_n.T[:2], s=6, label="negatives' own descriptors")
axes[1].scatter(*b_goal.T[:2], s=6, label="their goals")
axes[1].set(xlim=(0, 1), ylim=(0, 1), xlabel=f"{x_name}, normalised", ylabel=f"{y_name}, normalised",
            title="the minibatch's descriptors")  # fmt: skip
axes[1].legend(fontsize=8)
axes[2].hist(delta.numpy(), bins=30)
axes[2].set(
    xlabel="delta",
    ylabel="negatives",
    title=f"delta of the negatives, l = {length_scale}",
)
fig.tight_layout()
plt.show()

# %% [markdown]
# **You should see** `delta` near 0 for almost every negative (at the
# default $l = 0.1$ the median prints as 0.000; the test asserts it under
# 0.01) and larger for a few: two random transitions of the buffer usually
# come from episodes that ended far apart, so most negatives' rewards vanish.

# %% [markdown]
# ## Line 5: the closest greedy actor of each goal
#
# $$\phi_{greedy} = select\_closest\_greedy\_actor(b_{goal}), \qquad
# g(b) = \arg\min_m \lVert b - b_{target_m} \rVert$$
#
# Each of the $M$ greedy actors has a fixed target descriptor
# $b_{target_m}$ (notebook 05). Every row's goal (a positive's own, a
# negative's borrowed) picks the actor whose target is nearest: that
# "regional expert" gives the next action in the TD target.

# %%
targets = greedy.target_descriptors  # (M, d)
which = torch.linalg.vector_norm(goal[:, None, :] - targets[None], dim=-1).argmin(dim=1)
closest_equal = bool(torch.equal(which, greedy.closest(goal)))
assert closest_equal, "the hand-made closest actors differ from GreedyActors.closest"
print(
    f"M = {greedy.m}; rows per actor: {torch.bincount(which, minlength=greedy.m).tolist()}"
)

# %% [markdown]
# **You should see** all 256 rows go to actor 0 with $M = 1$ (with
# `greedy_actors = 4` they would be shared among 4 regional actors:
# notebook 05).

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
# The primes are the target networks. The negatives' pseudo-reward
# $\delta r_n$ is the thesis's contrast: a transition is rewarded for a goal
# only as much as its episode ended near that goal. (bdlab multiplies
# $\gamma$ by `not_done`, 0 only for a terminated episode; point-omni never
# terminates.)
#
# $\epsilon$ is drawn from the learner's own noise stream
# (`learner.generator`): we draw from a copy of it, so that
# `learner.td_targets(batch)` afterwards draws the very same $\epsilon$.

# %%
saved = learner.generator.get_state()
noise = torch.Generator().set_state(saved)  # a copy of the learner's noise stream
with torch.no_grad():
    next_action = greedy.act(batch.next_obs, which, target=True)  # pi_phi'_g(s')
    smoothed = smoothed_actions(next_action, rl.policy_noise, rl.noise_clip, noise)
    next_q = critic.q(batch.next_obs, smoothed, goal, target=True)  # (2, N)
y_p = td3_target(positives.reward, positives.not_done, next_q[:, :half], rl.gamma)
y_n = td3_target(
    delta * negatives.reward, negatives.not_done, next_q[:, half:], rl.gamma
)
y = torch.cat([y_p, y_n])

goal_api, y_api = learner.td_targets(batch)
targets_equal = bool(torch.equal(y, y_api) and torch.equal(goal, goal_api))
assert targets_equal, (
    f"hand-made targets differ from ActorCritic.td_targets: max |dy| = {(y - y_api).abs().max()}"
)
y_means = {"y_p": float(y_p.mean()), "y_n": float(y_n.mean())}
print(f"y_p: mean {y_p.mean():.1f}; y_n: mean {y_n.mean():.1f}")
print(
    f"rewards: r_p mean {positives.reward.mean():.2f}, delta * r_n mean {(delta * negatives.reward).mean():.2f}"
)

# %% [markdown]
# **You should see** the hand-made targets equal `ActorCritic.td_targets(batch)`
# bit for bit (asserted), and $y_n$ well below $y_p$ on average (the test
# asserts it at the defaults): the negatives' rewards
# $\delta r_n$ are nearly 0, while the positives keep $r_p$, near 1.
# (Both are small against the value they would converge to, about
# $0.9 / (1 - \gamma) = 90$, as a time-limit end still bootstraps: a critic
# trained for 1800 steps (at `teach`) is far from converged, but its *differences*
# between actions and goals are what the PG steps use.)

# %% [markdown]
# ## Line 7: the critic update
#
# $$\theta_i \leftarrow \arg\min_{\theta_i} \frac{1}{N} \sum \left[
# \left(y_p - Q_{\theta_i}(s_p, a_p, b_{goal})\right)^2 +
# \left(y_n - Q_{\theta_i}(s_n, a_n, b_{goal})\right)^2 \right]$$
#
# one Adam step on this loss, summed over the twin critics $i = 1, 2$. We
# compute the loss by hand, rewind the learner's noise stream so that its
# `step` draws the same $\epsilon$, and let `learner.step(batch)` take the
# step. (Every `policy_delay`-th step also updates the greedy actors and the
# target networks; the run stopped after an even number of steps, so this
# one does not.)

# %%
with torch.no_grad():
    q = critic.q(batch.obs, batch.action, goal)  # (2, N): Q_1 and Q_2
loss = (
    ((y_p - q[:, :half]) ** 2).sum(dim=1) + ((y_n - q[:, half:]) ** 2).sum(dim=1)
).sum() / N
learner.generator.set_state(saved)
log = learner.step(batch)
loss_equal = bool(abs(log["critic_loss"] - loss.item()) <= 1e-5 * abs(loss.item()))
assert loss_equal, (
    f"hand-made critic loss {loss.item()} != step()'s {log['critic_loss']}"
)
print(f"critic loss by hand {loss.item():.4f}, learner.step: {log['critic_loss']:.4f}")
print("greedy actors updated in this step:", "actor_loss" in log)

# %% [markdown]
# **You should see** the two losses agree (to float32 rounding: the sums run
# in another order) and `False` for the greedy actors.

# %% [markdown]
# ## Algorithm 5: one goal-conditioned PG offspring by hand
#
# A PG offspring starts as a copy of its parent, $\hat\phi \leftarrow \phi$,
# and takes $n_{grad}$ Adam steps up the critic's value **for the parent's
# own descriptor** $b$:
#
# $$\nabla_{\hat\phi} J(\hat\phi) = \frac{1}{N} \sum \nabla_{\hat\phi}
# \pi_{\hat\phi}(s) \nabla_a Q_{\theta_1}(s, a, b) \Big|_{a=\pi_{\hat\phi}(s)},
# \qquad \hat\phi \leftarrow \hat\phi + \alpha \nabla_{\hat\phi} J(\hat\phi)$$
#
# (PGA-ME's Algorithm 3 is the same without $b$.) `Algorithm.pg` draws the
# $n_{grad}$ minibatches of states from the seed tree's stream
# `(seed, "torch", 4, g)`, the same for every offspring of generation $g$. We
# draw them the same way, train the first parent's offspring as a plain
# `torch.nn.Sequential` with its own Adam, and compare it with row 0 of
# `Algorithm.pg` for the generation's PG parents.

# %%
g = algorithm.generation + 1  # the next generation's streams
n_pg = offspring_split(config, config.batch_size)[2]  # (greedy, GA, PG): the PG share
parents = algorithm.select(n_pg, seeding.generator(seed, "selection", g))
goals = algorithm.pg_goals(parents)  # Algorithm 5's b: each parent's descriptor
api_offspring = algorithm.pg(parents, goals, critic, g)

states = buffer.sample_states(
    rl.pg_steps * rl.pg_batch, seeding.generator(seed, "torch", 4, g)
)
states = states.reshape(rl.pg_steps, rl.pg_batch, algorithm.task.obs_dim)
b = torch.as_tensor(goals[0], dtype=torch.float32)[None]  # the first parent's goal
policy = algorithm.shape.to_torch(
    algorithm.archive.genomes[parents[0]]
)  # phi_hat <- phi
adam = torch.optim.Adam(policy.parameters(), lr=rl.pg_lr)  # alpha = pg_lr
for s in states:  # n_grad steps, N = pg_batch states each
    J = critic.q1(s, policy(s), b).mean()
    adam.zero_grad()
    (-J).backward()  # Adam descends, so it ascends J on -J
    adam.step()
hand_offspring = algorithm.shape.from_torch(policy)
pg_equal = bool(np.allclose(hand_offspring, api_offspring[0], rtol=0, atol=1e-5))
assert pg_equal, (
    "hand-made PG offspring differs from Algorithm.pg's: max |d| = "
    f"{np.abs(hand_offspring - api_offspring[0]).max()}"
)


def value(genome):
    """The critic's mean Q_1(s, pi(s), b) over the PG states, for goal b."""
    net = algorithm.shape.to_torch(genome)
    with torch.no_grad():
        flat = states.reshape(-1, algorithm.task.obs_dim)
        return critic.q1(flat, net(flat), b).mean().item()


parent = algorithm.archive.genomes[parents[0]]
print(f"{n_pg} PG parents; goal b = {goals[0].round(3)}")
print(
    f"max |hand - Algorithm.pg| = {np.abs(hand_offspring - api_offspring[0]).max():.2e}"
)
values = [value(parent), value(hand_offspring)]
print(f"Q_1 for b: parent {values[0]:.2f} -> offspring {values[1]:.2f}")

# %% [markdown]
# **You should see** the hand-made offspring equal `Algorithm.pg`'s (0 or
# a difference in the last float32 bits; the check allows $10^{-5}$, since
# a stack of networks and a single network may round differently on other
# machines), and the critic's value for the goal $b$ before and after the
# steps, close to each other. The $n_{grad}$ Adam steps climb it, each on
# its own minibatch; but the parent is an elite that the critic already
# rates well, and ten steps of $\alpha$ = `rl.pg_lr` can overshoot, so on
# some CPUs and seeds the offspring comes out a little *below* its parent:
# a gradient step promises a better value only for a small enough step.

# %% [markdown]
# ## The critic prefers different actions for different goals
#
# $Q(s_0, a, b)$ over the actions from one state $s_0$ (the first state of
# the first episode: every point-omni episode starts there), for a goal on
# the left of the space and one on the right. On point-omni the two action
# components are the thrust along $x$ and $y$; on other tasks the picture
# shows the first two action components, the others at 0.

# %%
grid = torch.linspace(-1, 1, 41)
actions = torch.zeros(41 * 41, algorithm.task.action_dim)
actions[:, :2] = torch.cartesian_prod(grid, grid)
s0 = torch.from_numpy(buffer.obs[:1])
left = torch.full((1, algorithm.task.descriptor_dim), 0.5)
left[0, 0] = 0.2
right = left.clone()
right[0, 0] = 0.8
best = {}
fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
for ax, (name, b_side) in zip(axes, (("left", left), ("right", right)), strict=True):
    with torch.no_grad():
        q_grid = critic.q(s0, actions, b_side)[0]
    image = ax.imshow(q_grid.reshape(41, 41).T, origin="lower", extent=(-1, 1, -1, 1))
    best[name] = actions[q_grid.argmax(), :2].numpy()
    ax.plot(*best[name], "r*", ms=14)
    ax.set(title=f"goal {name}, b = {b_side[0].numpy().round(2)}\nbest action {best[name].round(2)}",
           xlabel="action component 1 (thrust x)", ylabel="action component 2 (thrust y)")  # fmt: skip
    plt.colorbar(image, ax=ax, label="Q_1(s0, a, b)")
fig.tight_layout()
plt.show()

# %% [markdown]
# **You should see** on point-omni the best action for the left goal thrust to
# the left (negative $x$) and for the right goal to the right (positive
# $x$): from the same state, the critic's advice depends on the behaviour
# sought. A BD-blind critic would give one answer for both.

# %% [markdown]
# ## `bd-pga` against PGA-ME
#
# The same budget, seed and settings with a BD-blind TD3 critic and one
# greedy actor (`pga-me`, Algorithms 3 and 4).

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
# **You should see** `bd-pga` end with about twice PGA-ME's QD-score on
# point-omni (the test asserts more than 1.5 times at the defaults), through
# coverage (much higher too): PGA-ME's
# PG offspring all climb one BD-blind critic towards the fittest behaviour
# (staying still), while `bd-pga`'s climb towards their own parent's
# behaviour. (One seed and a small budget: notebook 03 and the ablation
# reports say how much such a gap means.)

# %% [markdown]
# ## Every $d$-th step: the greedy actor and the target critic
#
# The critic step above was an odd one. On every `policy_delay`-th step
# Algorithm 6 also takes one Adam step of each greedy actor up
# $Q_{\theta_1}(s, \pi_{\phi_m}(s), b_{target_m})$, at its own target
# descriptor (the centre for $M = 1$), and moves the target networks by
# Polyak averaging, as in notebook 02:
#
# $$\theta'_i \leftarrow \tau \theta_i + (1 - \tau) \theta'_i, \qquad
# \phi'_m \leftarrow \tau \phi_m + (1 - \tau) \phi'_m$$
#
# We take that step now, at the end, so that nothing above changes: the
# actor's loss by hand from a copy of the actors, the BD-aware target
# critics by hand from a copy of the target networks (torch's `lerp`, which
# is $\tau x + (1 - \tau) x'$ up to rounding; notebook 02).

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
pairs = [
    (critic.target, critic_target_0, critic.params),
    (greedy.target, actor_target_0, greedy.params),
]
polyak_equal = all(
    torch.equal(t, torch.lerp(t0, p.detach(), rl.tau))
    for target, target_0, online in pairs
    for t, t0, p in zip(target, target_0, online, strict=True)
)
assert actor_loss_equal, f"hand-made actor loss {by_hand} != step()'s {log_2}"
assert polyak_equal, "a target network is not tau * theta + (1 - tau) * theta'"
print(
    f"critic step {learner.updates}: actor loss by hand == step()'s: "
    f"{actor_loss_equal}; targets == lerp(theta', theta, tau): {polyak_equal}"
)

# %% [markdown]
# **You should see** `True` twice (asserted): the BD-aware critic's target
# networks follow it exactly as TD3's do; only their input has a goal more.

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
    y_n_l = td3_target(
        delta_l * negatives.reward, negatives.not_done, next_q[:, half:], rl.gamma
    )
    median_delta[str(ls)] = float(delta_l.median())
    print(f"l = {ls}: median delta {delta_l.median():.3f}, mean y_n {y_n_l.mean():.1f}")

# %% [markdown] jupyter={"source_hidden": true}
# **Answer.** At the default $l = 0.1$ the median $\delta$ is already 0 (to
# three decimals; the test asserts it under 0.01): half the negatives ended
# about 1 or more away from their goal on the $[-1, 1]$ scale, where
# $e^{-1 / 0.1} = e^{-10} \approx 5 \cdot 10^{-5}$. With $l = 1$ the median
# $\delta$ is a few tenths, $e^{-1} \approx 0.37$ for that median distance
# (the test asserts it between 0.2 and 0.8 at the defaults; it was 0.38 with
# this notebook's $M = 1$, and 0.43-0.49 on different CPUs with $M = 4$,
# whose buffer ends less spread out): the negatives keep a good part of
# their reward for goals they never reached, and the critic learns less
# about which behaviour an action leads to (as $l \to \infty$,
# $\delta \to 1$ and it is a BD-blind critic with an extra input). With
# $l = 0.01$ every $\delta$ is 0 unless a negative ended within a few
# hundredths of its goal: every negative teaches "this action is worth
# nothing for that goal", even when its episode ended next to the goal.

# %% [markdown]
# ## Watch the behaviours
#
# Three elites of `bd-pga`'s final archive from three distant regions
# (`select_cells(archive, 3)`), replayed with `bdlab.render`.


# %%
plays = show_elites(algorithm, select_cells(algorithm.archive, 3))

# %% [markdown]
# **You should see** on point-omni three policies that steer to three
# different places of the box, each stopping in its own cell: what the
# goal-conditioned PG offspring climb towards, their parent's behaviour.
# The farther from the centre, the more thrust, and the lower the fitness.

# %%
summary = {
    "seconds": time.perf_counter() - start,
    "qd_score": qd_score,
    "y_means": y_means,
    "median_delta": median_delta,
    "coverage": {
        "pga-me": pga_rows[-1]["coverage_frac"],
        "bd-pga": bd_rows[-1]["coverage_frac"],
    },
    "delta_equal": delta_equal,
    "goal_equal": goal_equal,
    "closest_equal": closest_equal,
    "targets_equal": targets_equal,
    "loss_equal": loss_equal,
    "pg_equal": pg_equal,
    "actor_loss_equal": actor_loss_equal,
    "polyak_equal": polyak_equal,
    "best_action_x": {"left": float(best["left"][0]), "right": float(best["right"][0])},
}
print("summary:", json.dumps(summary))
