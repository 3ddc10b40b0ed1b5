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
# # 06 · The descriptor-conditioned actor (DCG-ME, DCRL-ME)
#
# **What you will learn.** The thesis's successors, DCG-ME (Faldor et al.,
# GECCO 2023) and DCRL-ME (ACM TELO 2024), keep its BD-aware critic
# $Q(s, a, d)$ and change two things:
#
# - **the actor**: instead of $M$ greedy actors with fixed target
#   descriptors (notebook 05), one actor $\pi_\phi(s \mid d)$ conditioned on
#   *any* target descriptor: the limit of "many greedy actors";
# - **the negatives**: instead of Algorithm 6's synthetic pairs (notebook
#   04), every transition carries the descriptor $d'$ its policy was *meant*
#   to reach beside the one $d$ it reached, and its reward counts for $d'$
#   only as much as it hit: $S = \exp(-\lVert \hat d - \hat d' \rVert / l)$.
#
# DCRL-ME also turns the actor into plain archive policies, **actor
# injection**: $\pi(\cdot \mid d)$ for a fixed $d$ is an ordinary MLP once $d$
# is folded into the first layer's bias.
#
# We run `dcrl-me` for the notebook budget, then take apart, line by line:
#
# | step | equation | call |
# | --- | --- | --- |
# | critic target, intended negatives | $y = S\,r + \gamma (1 - done) \min_i Q'_i(s', \pi_{\phi'}(s' \mid d') + \epsilon, d')$ | `learner.td_targets(batch)` |
# | DC-actor update | $\mathcal{L}(\phi) = -\frac{1}{N}\sum Q_1(s, \pi_\phi(s \mid d'), d')$ | `actor.losses`, `actor.update` |
# | actor injection | $W_{eq} = W_{:, :n_s}$, $b_{eq} = b + W_{:, n_s:} \hat d$ | `actor.inject(d)` |
# | descriptor error | $\frac{1}{K}\sum_k \lVert d_k - d_k^{achieved} \rVert$ | `metrics.descriptor_errors` |
#
# each checked against `bdlab`. Then one generation of DCG-ME, whose actor
# is evaluated in rollouts instead of injected, and last `dcrl-me` against
# `bd-pga` on the same budget.
#
# > **Where bdlab differs from the papers' and the thesis's text.**
# > (1) $l = 0.1$ (`rl.length_scale`) is DCRL-ME's value, on descriptors
# > rescaled to $[-1, 1]$; the thesis's Algorithm 6 calls the length scale
# > `factor`. (2) $\mathcal{N}(0, \sigma^2)$ below is written with the
# > variance; `rl.policy_noise` = 0.2 is the standard deviation $\sigma$
# > (notebook 02 writes $\mathcal{N}(0, \tilde\sigma)$ for the same noise).
# > (3) As everywhere in bdlab, $y$ clips the smoothed action to $[-1, 1]$
# > and multiplies $\gamma$ by `not_done`. (4) The papers' batch of
# > 128 GA + 64 PG + 64 AI offspring is scaled to bdlab's 100, and their
# > 3000 critic steps a generation to `teach`'s 100.

# %%
import time

start = time.perf_counter()  # the notebook's clock (summary["seconds"])

# %% tags=["parameters"]
task: str = "point-omni"  # 'point-omni' (about 2 min at 'teach' on 2 busy cores), or 'walker', 'ant', 'ant-omni' (each roughly 25 min, as notebook 04 on ant-omni: two runs of 2000 episodes of up to 1000 steps)
budget: str = "teach"  # budget preset: 'teach' (2000 evaluations, 256 cells) or 'smoke' (CI: 60 evaluations)
seed: int = 0  # root of the seed tree

# %%
import json

import matplotlib.pyplot as plt
import numpy as np
import torch

from bdlab import seeding
from bdlab.algorithms import Algorithm, offspring_split
from bdlab.config import make_config
from bdlab.critic import kernel
from bdlab.metrics import descriptor_errors
from bdlab.plotting import plot_curves
from bdlab.render import select_cells, show_elites
from bdlab.runner import generations

config = make_config(budget, task=task, algo="dcrl-me", seed=seed)
rl = config.rl
split = offspring_split(config, config.batch_size)
print(
    f"budget {budget!r}: {config.evaluations} evaluations, {config.batch_size} "
    f"offspring per generation = {split.ga} GA + {split.pg} PG + {split.ai} "
    f"actor-injection (AI), n_crit = {rl.critic_steps} critic steps of N = "
    f"{rl.critic_batch}, l = {rl.length_scale}"
)
assert split.ga + split.pg + split.ai == config.batch_size and split.greedy == 0
if task != "point-omni":
    print(
        f"note: the 'You should see' lines below are written for point-omni; on "
        f"{task!r} the numbers and pictures differ"
    )

# %% [markdown]
# **You should see** at 'teach' 100 offspring per generation: 50 GA, 25 PG
# and 25 AI (DCRL-ME's 128/64/64 scaled to bdlab's batch; the cell asserts
# that they make the batch, with no greedy actor), 100 critic steps of 256
# transitions, $l = 0.1$.

# %% [markdown]
# ## A `dcrl-me` run
#
# `Algorithm.step()` is `ask()` (train the critic and the conditioned actor,
# select, make GA, PG and AI offspring), `evaluate()` and `tell()` (archive,
# replay buffer, metrics row). We spell the three out so that we keep the
# last generation's offspring and their evaluations for the descriptor
# error below.

# %%
algorithm = Algorithm(config)
for _ in generations(algorithm):
    offspring = algorithm.ask()  # = algorithm.step(), in three lines
    results = algorithm.evaluate(offspring.genomes, offspring.generation)
    last_row = algorithm.tell(offspring, results)
dc_rows = algorithm.rows
learner, buffer, archive = algorithm.learner, algorithm.buffer, algorithm.archive
critic, actor = learner.critic, learner.greedy  # actor: a ConditionedActor
obs_dim, d_dim = algorithm.task.obs_dim, algorithm.task.descriptor_dim
print(
    f"dcrl-me: coverage {last_row['coverage_frac']:.3f}, QD-score "
    f"{last_row['qd_score']:.0f}, {len(buffer)} transitions, "
    f"{learner.updates} critic steps"
)
print(
    f"the actor's input: {actor.shape.obs_dim} = {obs_dim} (observation) + "
    f"{d_dim} (descriptor); the archive's policies take {actor.archive_shape.obs_dim}"
)
assert actor.shape.obs_dim == obs_dim + d_dim == actor.archive_shape.obs_dim + d_dim
assert learner.updates == (len(dc_rows) - 1) * rl.critic_steps  # none in generation 0

# %% [markdown]
# **You should see** on point-omni a coverage and a QD-score close to
# notebook 04's `bd-pga` run but lower (the last section compares them),
# 200 000 transitions and 1800 critic steps at `teach` (asserted), and an
# actor whose input is the 4 observations plus the 2 descriptor coordinates
# (asserted).

# %% [markdown]
# ## 1 · One critic target with intended negatives
#
# A minibatch of $N$ transitions $(s, a, r, s', d, d')$: $d$ the achieved
# final descriptor of its episode, $d'$ the intended one (a PG offspring's
# parent's descriptor, an AI offspring's target; $d' = d$ for GA and random
# policies). On the critic's $[-1, 1]$ scale, $\hat d = 2d - 1$:
#
# $$S = \exp\left(-\lVert \hat d - \hat d' \rVert / l\right)$$
#
# and, with the target actor at the **intended** descriptor and TD3's
# smoothing noise $\epsilon \sim \text{clip}(\mathcal{N}(0, \sigma^2), -c, c)$:
#
# $$y = S\,r + \gamma\,(1 - done) \min_{i=1,2} Q_{\theta'_i}\left(s',
# \text{clip}(\pi_{\phi'}(s' \mid d') + \epsilon, -1, 1), d'\right)$$
#
# Every row is its own goal $d'$: a transition that missed its target is a
# negative for that target (small $S$), one that hit it a positive
# ($S \approx 1$). We draw $\epsilon$ from a copy of the learner's noise
# stream so that `learner.td_targets(batch)` draws the same.

# %%
N, ls, gamma = rl.critic_batch, rl.length_scale, rl.gamma
batch = buffer.sample(N, np.random.default_rng(seed))
d, d_prime = batch.descriptor, batch.intended  # achieved, intended (N, d)
S = torch.exp(
    -torch.linalg.vector_norm((2 * d_prime - 1) - (2 * d - 1), dim=-1) / ls
)  # S = exp(-||d_hat' - d_hat|| / l)

noise = torch.Generator().set_state(learner.generator.get_state())  # a copy
with torch.no_grad():
    a_next = actor.act(batch.next_obs, target=True, goal=d_prime)  # pi_phi'(s'|d')
    eps = (torch.randn(a_next.shape, generator=noise) * rl.policy_noise).clamp(
        -rl.noise_clip, rl.noise_clip
    )  # eps ~ clip(N(0, sigma^2), -c, c)
    a_tilde = (a_next + eps).clamp(-1, 1)
    q_next = critic.q(batch.next_obs, a_tilde, d_prime, target=True)  # (2, N)
y = S * batch.reward + gamma * batch.not_done * q_next.min(dim=0).values

goal_api, y_api = learner.td_targets(batch)
kernel_equal = bool(torch.equal(S, kernel(d_prime, d, ls)))
targets_equal = bool(torch.equal(y, y_api) and torch.equal(goal_api, d_prime))
assert kernel_equal, "the hand-made S differs from bdlab.critic.kernel"
assert targets_equal, (
    f"hand-made targets differ from ActorCritic.td_targets: max |dy| = {(y - y_api).abs().max()}"
)
missed = (d_prime != d).any(dim=1)
print(
    f"{int(missed.sum())} of {N} transitions aimed elsewhere than they ended "
    f"(PG and AI offspring); S among them: median {S[missed].median():.3f}"
)
print(f"y: mean {y.mean():.1f}; r: mean {batch.reward.mean():.2f}")

fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
axes[0].hist(S[missed].numpy(), bins=30)
axes[0].set(xlabel="S = exp(-||d_hat - d_hat'|| / l)", ylabel="transitions",
            title="S of the transitions with d' != d")  # fmt: skip
axes[1].scatter(S.numpy(), y.numpy(), s=6)
axes[1].set(xlabel="S", ylabel="TD target y", title="the minibatch's targets")
fig.tight_layout()
plt.show()

# %% [markdown]
# **You should see** the hand-made $S$ and $y$ equal `kernel` and
# `ActorCritic.td_targets(batch)` bit for bit (asserted), and somewhat under
# half of the minibatch aimed elsewhere than it ended (PG and AI offspring
# are half of every generation after the first). Their $S$ spreads over
# $[0, 1]$, with peaks at both ends: near 1 the hits (mostly AI
# offspring, which land on their target), whose rewards count in full, and
# near 0 the misses (mostly PG offspring), whose rewards hardly count for
# the target they missed.

# %% [markdown]
# ## 2 · One DC-actor update
#
# Every `policy_delay`-th critic step the actor takes one Adam step on
#
# $$\mathcal{L}(\phi) = -\frac{1}{N} \sum_{(s, d')} Q_{\theta_1}\left(s,
# \pi_\phi(s \mid d'), d'\right), \qquad
# \pi_\phi(s \mid d') = \tanh\left(W_3\, \text{relu}(W_2\, \text{relu}(W_1
# [s; \hat d'] + b_1) + b_2) + b_3\right)$$
#
# at the minibatch's intended descriptors, then its target network moves by
# Polyak, $\phi' \leftarrow \tau \phi + (1 - \tau) \phi'$: the greedy
# actors' update of notebook 05, with the goal an input instead of a fixed
# target per actor. We run the network by hand from its parameters
# (`actor.params`: $W_1, b_1, W_2, b_2, W_3, b_3$, each with a leading
# stack axis of 1), compare the loss with `ConditionedActor.losses`, then
# take the update as one call.


# %%
def conditioned_forward(params, s, goal):
    """pi_phi(s | d) by hand: [s; 2d - 1] through the MLP."""
    x = torch.cat([s, 2 * goal - 1], dim=-1)
    layers = list(zip(params[0::2], params[1::2], strict=True))
    for i, (W, b) in enumerate(layers):
        x = x @ W[0].T + b[0]
        x = torch.tanh(x) if i == len(layers) - 1 else torch.relu(x)
    return x


s = batch.obs
with torch.no_grad():
    loss_hand = -critic.q1(
        s, conditioned_forward(actor.params, s, d_prime), d_prime
    ).mean()
    loss_before = actor.losses(critic, s, d_prime)[0]
actor_loss_equal = bool(torch.allclose(loss_hand, loss_before, rtol=1e-5, atol=1e-6))
assert actor_loss_equal, f"hand-made actor loss {loss_hand} != losses() {loss_before}"

target_before = [p.clone() for p in actor.target]
mean_loss = actor.update(critic, s, d_prime)  # one Adam step + Polyak: one call
polyak_equal = all(  # tau * phi + (1 - tau) * phi', computed as torch's lerp (02)
    torch.equal(t, torch.lerp(t0, p.detach(), rl.tau))
    for t, p, t0 in zip(actor.target, actor.params, target_before, strict=True)
)
assert polyak_equal, "the target actor is not tau * phi + (1 - tau) * phi'"
with torch.no_grad():
    q_trace = [-loss_before.item(), -actor.losses(critic, s, d_prime)[0].item()]
for _ in range(19):  # 19 more calls on the same minibatch
    actor.update(critic, s, d_prime)
    with torch.no_grad():
        q_trace.append(-actor.losses(critic, s, d_prime)[0].item())
with torch.no_grad():
    q_buffer = critic.q1(s, batch.action, d_prime).mean().item()  # the stored a
print(
    f"loss by hand {loss_hand:.5f}, losses() {loss_before:.5f}, update() {mean_loss:.5f}"
)
print(
    f"mean Q1(s, pi(s|d'), d'): {q_trace[0]:.5f} before, {q_trace[1]:.5f} after "
    f"one update, {q_trace[-1]:.5f} after 20; the stored actions: {q_buffer:.5f}"
)
plt.plot(range(len(q_trace)), q_trace, "o-")
plt.xlabel("update() calls on this minibatch")
plt.ylabel("mean Q1(s, pi(s | d'), d')")
plt.title("the actor climbs the critic")
plt.show()

# %% [markdown]
# **You should see** the three losses agree (to float32 rounding) and the
# target network moved by exactly $\tau$ (bit for bit, as `torch.lerp`;
# asserted). One update hardly moves the actor's value
# $\frac{1}{N}\sum Q_1(s, \pi(s \mid d'), d')$, in the third decimal and in
# either direction (it fell on one CPU and rose on another): Adam's step
# follows its momentum, the average gradient of the 900 earlier minibatches,
# not this one's alone. Over 20 calls on the same minibatch it zigzags by
# thousandths. The actor sits near a maximum of the critic already: its
# actions are worth more than the actions stored in the buffer (the test
# asserts it at the defaults; the policies that made them were not trained
# for $d'$).

# %% [markdown]
# ## 3 · One actor injection: the bias folding
#
# For a fixed target $d$, the first layer of $\pi(s \mid d)$ splits into an
# observation part and a constant:
#
# $$W [s; \hat d] + b = W_{:, :n_s}\, s + \left(b + W_{:, n_s:}\, \hat d\right)
# = W_{eq}\, s + b_{eq}$$
#
# so $\pi(\cdot \mid d)$ is a plain archive policy with first layer
# $(W_{eq}, b_{eq})$ and the actor's other layers. We fold it by hand for $K$
# descriptors of archive cells (how `Algorithm.inject` picks AI targets),
# lay it out as a genome (weight then bias, layer by layer) and compare with
# `ConditionedActor.inject(d)`; then compare the injected policies' actions
# with the actor's on random states.

# %%
K = 16
cells = algorithm.select(
    K, seeding.generator(seed, "selection", algorithm.generation + 1)
)
targets = archive.descriptors[cells].astype(np.float32)  # d_k in [0, 1]
d_hat = 2 * targets - 1  # the critic's scale
W = actor.params[0][0].detach().numpy()  # (hidden, n_s + n_d)
b = actor.params[1][0].detach().numpy()  # (hidden,)
W_eq = W[:, :obs_dim]  # W_eq = W[:, :n_s]
b_eq = b + d_hat @ W[:, obs_dim:].T  # b_eq = b + W[:, n_s:] d_hat, (K, hidden)
rest = np.concatenate([p[0].detach().numpy().ravel() for p in actor.params[2:]])
hand = np.stack([np.concatenate([W_eq.ravel(), b_eq[k], rest]) for k in range(K)])
injected = actor.inject(targets)
inject_equal = bool(np.array_equal(hand, injected))
assert inject_equal, (
    f"hand-folded genomes differ from inject(): {np.abs(hand - injected).max()}"
)

rng = np.random.default_rng(seed)
states = rng.normal(size=(K, 256, obs_dim)).astype(np.float32)  # random states
a_injected = algorithm.shape.act_batch(injected, states)  # plain policies (K, 256, a)
with torch.no_grad():
    a_actor = np.stack([actor.act(torch.from_numpy(st), goal=torch.from_numpy(t)).numpy()
                        for st, t in zip(states, targets, strict=True)])  # fmt: skip
actions_equal = bool(np.allclose(a_injected, a_actor, rtol=0, atol=2e-6))
assert actions_equal, f"injected actions differ: {np.abs(a_injected - a_actor).max()}"
print(
    f"genome: {injected.shape[1]} parameters = the archive policy's "
    f"{algorithm.shape.n_params}; the actor has {sum(p.numel() for p in actor.params)}"
)
print(f"max |injected - actor| over {states.size // obs_dim} states: "
      f"{np.abs(a_injected - a_actor).max():.1e}")  # fmt: skip

# %% [markdown]
# **You should see** the hand-folded genomes equal `inject()` exactly, the
# injected genomes the size of an archive policy (the actor's first layer
# has $n_d \times 128$ weights more), and the injected policies' actions
# equal the actor's at their descriptor to float32 rounding (asserted to
# $2 \cdot 10^{-6}$): one folding of the bias, no training.
#
# The same start state, many targets: $\pi(s_0 \mid d)$ over a grid of $d$
# (the first two action components; on point-omni the thrust along $x$ and
# $y$, and the first two descriptor coordinates, the final $x$ and $y$).

# %%
axis = np.linspace(0.05, 0.95, 10, dtype=np.float32)
grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
grid = np.concatenate([grid, np.full((len(grid), d_dim - 2), 0.5, np.float32)], axis=1)
s0 = buffer.obs[:1]  # the first state of the first episode
a0 = algorithm.shape.act_batch(actor.inject(grid), np.repeat(s0, len(grid), axis=0))
plt.figure(figsize=(5, 5))
plt.quiver(grid[:, 0], grid[:, 1], a0[:, 0], a0[:, 1], angles="xy")
plt.xlabel(f"target d: {algorithm.task.descriptor_names[0]}, normalised")
plt.ylabel(f"target d: {algorithm.task.descriptor_names[1]}, normalised")
plt.title("first action of the injected policy pi(s0 | d)")
plt.show()
thrust = np.linalg.norm(a0[:, :2], axis=1)
far_corr = float(np.corrcoef(thrust, np.linalg.norm(grid[:, :2] - 0.5, axis=1))[0, 1])
outward = float(np.mean(np.sum(a0[:, :2] * (grid[:, :2] - 0.5), axis=1) > 0))
print(
    f"share of targets whose first action points away from the centre towards them: {outward:.2f}"
)
print(
    f"correlation of the thrust with the target's distance from the centre: {far_corr:.2f}"
)

# %% [markdown]
# **You should see** on point-omni arrows that point from the centre
# towards their target (all or nearly all of the 100; the test asserts at
# least 90 at the defaults): one network, conditioned on where to go,
# thrusts that way, and harder for farther targets (a strong correlation
# between thrust and distance; the test asserts above 0.8).

# %% [markdown]
# ## 4 · The descriptor error
#
# DCG-ME and DCRL-ME report how well the actor reaches what it is asked for:
#
# $$e = \frac{1}{K} \sum_{k=1}^{K} \lVert d_k - d_k^{achieved} \rVert$$
#
# in $[0, 1]$ descriptor units. `metrics.csv`'s `ai_descriptor_error` is this
# over each generation's AI offspring (`metrics.descriptor_errors`, on the
# offspring the run evaluates anyway, no extra episodes). We evaluate the
# $K$ injected policies above (`algorithm.evaluate`, $K$ episodes outside
# the budget), compute $e$ by hand and with `descriptor_errors`, and
# recompute the run's last `ai_descriptor_error` from its last generation.

# %%
evaluated = algorithm.evaluate(injected, algorithm.generation + 1)
achieved = evaluated.descriptors
error_hand = float(np.linalg.norm(targets - achieved, axis=1).mean())
error_api = descriptor_errors(np.array(["ai"] * K), targets, achieved)[
    "ai_descriptor_error"
]
error_equal = bool(np.isclose(error_hand, error_api, rtol=1e-12, atol=0))
ai = offspring.operators == "ai"  # the run's last generation
row_hand = float(
    np.linalg.norm(offspring.intended[ai] - results.descriptors[ai], axis=1).mean()
)
row_error_equal = bool(
    np.isclose(row_hand, last_row["ai_descriptor_error"], rtol=1e-12, atol=0)
)
assert error_equal, f"hand-made error {error_hand} != descriptor_errors {error_api}"
assert row_error_equal, (
    f"{row_hand} != the run's ai_descriptor_error {last_row['ai_descriptor_error']}"
)
print(
    f"descriptor error of the {K} injected policies: {error_hand:.4f} (API {error_api:.4f})"
)
print(f"the run's last ai_descriptor_error: {last_row['ai_descriptor_error']:.4f} "
      f"(by hand {row_hand:.4f}); pg_descriptor_error {last_row['pg_descriptor_error']:.4f}")  # fmt: skip

spec = algorithm.task
names = [  # the descriptor's names and units
    f"{n} ({u})" if u else n
    for n, u in zip(spec.descriptor_names, spec.descriptor_units, strict=False)
]
fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
axes[0].scatter(
    *archive.descriptors[archive.filled].T[:2], s=4, c="0.8", label="archive"
)
axes[0].scatter(*targets.T[:2], marker="x", c="k", label="targets d_k")
axes[0].scatter(*achieved.T[:2], s=14, c="r", label="achieved")
for t, a in zip(targets, achieved, strict=True):
    axes[0].plot([t[0], a[0]], [t[1], a[1]], "r-", lw=0.7)
axes[0].set(xlim=(0, 1), ylim=(0, 1), aspect="equal", xlabel=f"{names[0]}, normalised",
            ylabel=f"{names[-1]}, normalised", title="injected policies: target vs achieved")  # fmt: skip
axes[0].legend(fontsize=8, loc="lower left")
evals = [r["evaluations"] for r in dc_rows]
for op in ("ai", "pg"):
    axes[1].plot(evals, [r[f"{op}_descriptor_error"] for r in dc_rows], label=op)
axes[1].set(xlabel="evaluations", ylabel="descriptor error (mean ||d - d_achieved||)",
            yscale="log", title="per generation (metrics.csv)")  # fmt: skip
axes[1].legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# **You should see** the hand-made error equal `descriptor_errors` and the
# run's last `ai_descriptor_error` (asserted), and the injected policies
# land on their targets (an error of a small fraction of a cell's width,
# about 0.06 at 256 cells; the test asserts under 0.03 at the defaults):
# the crosses hidden under the red dots. The PG offspring, which climb the
# critic from their parent, miss theirs by far more (several times more;
# the test asserts more than twice the AI error of the last generation): a PG step
# changes a policy without knowing where it will end; the actor was trained
# for it.

# %% [markdown]
# ## DCG-ME: the actor's rollouts
#
# DCG-ME, the conference paper, has the same critic and actor but no
# injection offspring: every generation it also *evaluates the actor*,
# `rl.actor_rollouts` $\times$ `batch_size` extra episodes (operator `dc`,
# here 25 on top of the 100) of $\pi(\cdot \mid d)$ at descriptors $d$ of
# filled cells. Their transitions go to the replay buffer with their
# intended $d$, the actor's own experience for the critic; they never enter
# the archive. One generation of `dcg-me` after its random one, as
# `ask` / `evaluate` / `tell`, checked by hand:

# %%
dcg = Algorithm(make_config(budget, task=task, algo="dcg-me", seed=seed))
dcg.step()  # generation 0: the random initial population
dc_offspring = dcg.ask()  # train, then dc rollouts, GA and PG offspring
dc_results = dcg.evaluate(dc_offspring.genomes, dc_offspring.generation)
stored_before = len(dcg.buffer)
dc_row = dcg.tell(dc_offspring, dc_results)
dcg.close()
is_dc = dc_offspring.operators == "dc"
ops = dc_offspring.operators
print({op: int((ops == op).sum()) for op in dict.fromkeys(ops.tolist())})
dc_error = float(
    np.linalg.norm(
        dc_offspring.intended[is_dc] - dc_results.descriptors[is_dc], axis=1
    ).mean()
)
dc_equal = bool(
    dc_row["dc_candidates"]
    == is_dc.sum()
    == round(rl.actor_rollouts * config.batch_size)
    and dc_row["dc_new_cells"] == dc_row["dc_improvements"] == 0  # never archived
    and len(dcg.buffer) - stored_before == dc_results.steps.sum()  # all stored
    and np.isclose(dc_error, dc_row["dc_descriptor_error"], rtol=1e-12, atol=0)
)
assert dc_equal, f"the dc rollouts by hand differ from dcg-me's metrics row: {dc_row}"
print(
    f"{int(is_dc.sum())} dc rollouts: none archived, all {int(dc_results.steps[is_dc].sum())} "
    f"of their steps stored; descriptor error {dc_error:.4f}"
)

# %% [markdown]
# **You should see** the `dc` rollouts first in the generation, then the GA
# and PG offspring; none of the rollouts archived (`dc_new_cells` and
# `dc_improvements` are 0), every step of every episode stored, and their
# descriptor error equal to the row's `dc_descriptor_error` (all
# asserted). DCRL-ME's journal version turned these rollouts into
# injection offspring: the same policies, but archived when they are good.

# %% [markdown]
# ## `dcrl-me` against `bd-pga`
#
# The same budget and seed with the thesis's method: Algorithm 6's
# synthetic negatives and one greedy actor (`bd-pga` at its default $M = 1$:
# notebook 04's run, and notebook 05's $M = 1$). (PGA-ME, which notebook 04
# runs on the same budget, ends at about half of `bd-pga`'s QD-score on
# point-omni; a third run would not fit this notebook's minutes.)

# %%
baseline = Algorithm(make_config(budget, task=task, algo="bd-pga", seed=seed))
for _ in generations(baseline):
    baseline.step()
bd_rows = baseline.rows
baseline.close()

fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
plot_curves({"bd-pga": bd_rows, "dcrl-me": dc_rows}, axes)
fig.tight_layout()
plt.show()
qd_score = {"dcrl-me": dc_rows[-1]["qd_score"], "bd-pga": bd_rows[-1]["qd_score"]}
found = {op: sum(r[f"{op}_new_cells"] for r in dc_rows) for op in ("ga", "pg", "ai")}
improved = {
    op: sum(r[f"{op}_improvements"] for r in dc_rows) for op in ("ga", "pg", "ai")
}
print({name: round(v) for name, v in qd_score.items()})
print("dcrl-me's new cells per operator:", found, "improvements:", improved)

# %% [markdown]
# **You should see** `dcrl-me` end *below* `bd-pga` at this budget on
# point-omni (the test asserts the order at the defaults), with a lower
# coverage, and its AI
# offspring find few new cells but improve many elites:
# they aim at filled cells, and land there. The papers' gains over PGA-ME
# come at $10^6$ evaluations with 3000 critic steps a generation; here the
# actor has had 900 updates. One seed and a small budget: the `successors`
# ablation says how much such a gap means.

# %% [markdown]
# ## Exercise
#
# The AI offspring aim at *filled* cells. Inject the actor at the centroids
# of $K$ **empty** cells (`archive.centroids[~archive.filled]`), evaluate
# them, and compute their descriptor error. How many would fill an empty
# cell (`archive.index_of(...)` gives a descriptor's cell)? What does that say
# about the actor away from the targets it was trained on?

# %% jupyter={"source_hidden": true}
# Answer
empty = archive.centroids[~archive.filled][:K].astype(np.float32)
far = algorithm.evaluate(actor.inject(empty), algorithm.generation + 2)
error_empty = float(np.linalg.norm(empty - far.descriptors, axis=1).mean())
landed = archive.index_of(far.descriptors)
print(f"{len(empty)} empty-cell targets: descriptor error {error_empty:.3f} "
      f"(filled-cell targets: {error_hand:.3f})")  # fmt: skip
print(
    f"would fill an empty cell: {int((~archive.filled[landed]).sum())} of {len(empty)}"
)

# %% [markdown] jupyter={"source_hidden": true}
# **Answer.** At the defaults the error is a few times that at filled
# cells, still a fraction of a cell's width, and all 16
# policies land in the empty cell's region: on point-omni the actor
# generalises to behaviours no policy was asked for, as the empty cells lie
# beside filled ones, at the edge of what the buffer shows. (On a harder task,
# or far from the data, expect it to stop short.) DCRL-ME injects only at
# filled cells, so its AI offspring improve elites; aiming them at empty
# cells would be an exploration variant, in the spirit of `bd-pga-explore`,
# that bdlab does not run.

# %% [markdown]
# ## Watch the behaviours
#
# Three elites of `dcrl-me`'s final archive from three distant regions
# (`select_cells(archive, 3)`), replayed with `bdlab.render`.


# %%
plays = show_elites(algorithm, select_cells(archive, 3))

# %% [markdown]
# **You should see** on point-omni three policies that steer to three
# different places of the box and stop there; an elite made by actor
# injection is $\pi(\cdot \mid d)$ of one network, and it behaves like any
# other: where it goes is set by $d$ in its first layer's bias.

# %%
algorithm.close()
summary = {
    "seconds": time.perf_counter() - start,
    "qd_score": qd_score,
    "coverage": {
        "dcrl-me": dc_rows[-1]["coverage_frac"],
        "bd-pga": bd_rows[-1]["coverage_frac"],
    },
    "ai_descriptor_error": error_hand,
    "last_errors": {
        "ai": last_row["ai_descriptor_error"],
        "pg": last_row["pg_descriptor_error"],
    },
    "outward": outward,
    "far_corr": far_corr,
    "q_buffer": q_buffer,
    "dc_equal": dc_equal,
    "actor_q": {"before": q_trace[0], "after_1": q_trace[1], "after_20": q_trace[-1]},
    "kernel_equal": kernel_equal,
    "targets_equal": targets_equal,
    "actor_loss_equal": actor_loss_equal,
    "polyak_equal": polyak_equal,
    "inject_equal": inject_equal,
    "actions_equal": actions_equal,
    "error_equal": error_equal,
    "row_error_equal": row_error_equal,
}
print("summary:", json.dumps(summary))
