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
# GECCO 2023) and DCRL-ME (ACM TELO 2024), keep its BD-aware critic and
# change **the actor**, one $\pi_\phi(s \mid d)$ conditioned on any target
# descriptor instead of $M$ greedy actors (05), and **the negatives**: each
# transition carries the descriptor $d'$ its policy was *meant* to reach
# beside the $d$ it reached, instead of Algorithm 6's pairs (04). DCRL-ME
# also **injects** the actor into the archive. We run `dcrl-me`, then take
# apart, line by line:
#
# | step | equation | call |
# | --- | --- | --- |
# | critic target, intended negatives | $y = S\,r + \gamma (1 - done) \min_i Q'_i(s', \pi_{\phi'}(s' \mid d') + \epsilon, d')$ | `learner.td_targets(batch)` |
# | DC-actor update | $\mathcal{L}(\phi) = -\frac{1}{N}\sum Q_1(s, \pi_\phi(s \mid d'), d')$ | `actor.losses`, `actor.update` |
# | actor injection | $W_{eq} = W_{:, :n_s}$, $b_{eq} = b + W_{:, n_s:} \hat d$ | `actor.inject(d)` |
# | descriptor error | $\frac{1}{K}\sum_k \lVert d_k - d_k^{achieved} \rVert$ | `metrics.descriptor_errors` |
#
# each checked against `bdlab`; then one generation of DCG-ME, whose actor is
# evaluated in rollouts instead of injected, and `dcrl-me` against `bd-pga`.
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
print(f"a generation: {split.ga} GA + {split.pg} PG + {split.ai} actor-injection (AI)")
assert split.ga + split.pg + split.ai == config.batch_size and split.greedy == 0
if task != "point-omni":
    print(f"note: 'You should see' is written for point-omni; {task!r} differs")

# %% [markdown]
# **You should see** 50 GA, 25 PG and 25 AI offspring, and no greedy actor
# (asserted).

# %% [markdown]
# ## A `dcrl-me` run
#
# We spell `step()` out as `ask()`, `evaluate()` and `tell()` to keep the
# last generation's offspring for the descriptor error below.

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
print(f"the actor's input: {actor.shape.obs_dim} = {obs_dim} + {d_dim} (descriptor)")
assert actor.shape.obs_dim == obs_dim + d_dim == actor.archive_shape.obs_dim + d_dim
assert learner.updates == (len(dc_rows) - 1) * rl.critic_steps  # none in generation 0

# %% [markdown]
# **You should see** an actor whose input is the 4 observations plus the 2
# descriptor coordinates (asserted).

# %% [markdown]
# ## 1 · One critic target with intended negatives
#
# A minibatch of transitions $(s, a, r, s', d, d')$: $d$ the achieved final
# descriptor of its episode, $d'$ the intended one (a PG offspring's parent's,
# an AI offspring's target; $d' = d$ for GA and random policies). On the
# critic's $[-1, 1]$ scale, $\hat d = 2d - 1$:
#
# $$S = \exp\left(-\lVert \hat d - \hat d' \rVert / l\right), \qquad
# y = S\,r + \gamma\,(1 - done) \min_{i=1,2} Q_{\theta'_i}\left(s',
# \text{clip}(\pi_{\phi'}(s' \mid d') + \epsilon, -1, 1), d'\right)$$
#
# with $\epsilon \sim \text{clip}(\mathcal{N}(0, \sigma^2), -c, c)$ (from a
# copy of the learner's noise stream, as in 02). A transition that missed
# its target $d'$ is a negative for it (small $S$), one that hit it a
# positive ($S \approx 1$).

# %%
N, ls, gamma = rl.critic_batch, rl.length_scale, rl.gamma
batch = buffer.sample(N, np.random.default_rng(seed))
d, d_prime = batch.descriptor, batch.intended  # achieved, intended (N, d)
d_hat, d_hat_prime = 2 * d - 1, 2 * d_prime - 1  # the critic's scale
S = torch.exp(-torch.linalg.vector_norm(d_hat_prime - d_hat, dim=-1) / ls)

noise = torch.Generator().set_state(learner.generator.get_state())  # a copy
with torch.no_grad():
    a_next = actor.act(batch.next_obs, target=True, goal=d_prime)  # pi_phi'(s'|d')
    eps = torch.randn(a_next.shape, generator=noise) * rl.policy_noise  # N(0, sigma^2)
    eps = eps.clamp(-rl.noise_clip, rl.noise_clip)
    a_tilde = (a_next + eps).clamp(-1, 1)
    q_next = critic.q(batch.next_obs, a_tilde, d_prime, target=True)  # (2, N)
y = S * batch.reward + gamma * batch.not_done * q_next.min(dim=0).values

goal_api, y_api = learner.td_targets(batch)
kernel_equal = bool(torch.equal(S, kernel(d_prime, d, ls)))
targets_equal = bool(torch.equal(y, y_api) and torch.equal(goal_api, d_prime))
assert kernel_equal, "the hand-made S differs from bdlab.critic.kernel"
assert targets_equal, f"hand-made y differs by {(y - y_api).abs().max()}"
missed = (d_prime != d).any(dim=1)
plt.hist(S[missed].numpy(), bins=30)
plt.title(f"S of the {int(missed.sum())} of {N} transitions with d' != d")
plt.show()

# %% [markdown]
# **You should see** $S$ and $y$ equal `kernel` and `td_targets` bit for bit
# (asserted), and under half of the minibatch aimed elsewhere than it ended,
# their $S$ peaking at both ends: near 1 the hits (mostly AI offspring),
# near 0 the misses (mostly PG offspring).

# %% [markdown]
# ## 2 · One DC-actor update
#
# Every `policy_delay`-th critic step, one Adam step on
#
# $$\mathcal{L}(\phi) = -\frac{1}{N} \sum_{(s, d')} Q_{\theta_1}\left(s,
# \pi_\phi(s \mid d'), d'\right), \qquad
# \pi_\phi(s \mid d') = \tanh\left(W_3\, \text{relu}(W_2\, \text{relu}(W_1
# [s; \hat d'] + b_1) + b_2) + b_3\right)$$
#
# at the minibatch's intended descriptors, then
# $\phi' \leftarrow \tau \phi + (1 - \tau) \phi'$: 05's update with the
# goal an input. The network by hand from `actor.params` ($W_1, b_1, \dots$,
# each with a stack axis of 1) against `ConditionedActor.losses`:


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
    pi_s = conditioned_forward(actor.params, s, d_prime)  # pi_phi(s | d')
    loss_hand = -critic.q1(s, pi_s, d_prime).mean()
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
print(f"mean Q1(s, pi(s|d'), d') over 20 updates: {np.round(q_trace, 4)}")
print(f"mean Q1 of the stored actions: {q_buffer:.4f}")

# %% [markdown]
# **You should see** both checks hold (asserted) and the actor's value barely
# move over 20 updates on one minibatch (Adam follows its momentum): the
# actor sits near a maximum of the critic, its actions worth more than the
# stored ones (asserted at the defaults).

# %% [markdown]
# ## 3 · One actor injection: the bias folding
#
# For a fixed target $d$, the first layer splits into an observation part
# and a constant:
#
# $$W [s; \hat d] + b = W_{:, :n_s}\, s + \left(b + W_{:, n_s:}\, \hat d\right)
# = W_{eq}\, s + b_{eq}$$
#
# so $\pi(\cdot \mid d)$ is a plain archive policy with first layer
# $(W_{eq}, b_{eq})$. We fold it by hand for $K$ archive cells' descriptors,
# as a genome (weight then bias, layer by layer), against
# `ConditionedActor.inject(d)`, and compare the actions on random states.

# %%
K = 16
stream = seeding.generator(seed, "selection", algorithm.generation + 1)
cells = algorithm.select(K, stream)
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
assert inject_equal, f"hand-folded genomes != inject(): {np.abs(hand - injected).max()}"

rng = np.random.default_rng(seed)
states = rng.normal(size=(K, 256, obs_dim)).astype(np.float32)  # random states
a_injected = algorithm.shape.act_batch(injected, states)  # plain policies (K, 256, a)
with torch.no_grad():
    a_actor = np.stack([actor.act(torch.from_numpy(st), goal=torch.from_numpy(t)).numpy()
                        for st, t in zip(states, targets, strict=True)])  # fmt: skip
actions_equal = bool(np.allclose(a_injected, a_actor, rtol=0, atol=2e-6))
assert actions_equal, f"injected actions differ: {np.abs(a_injected - a_actor).max()}"
print(f"genome: {injected.shape[1]} parameters = {algorithm.shape.n_params}")

# %% [markdown]
# **You should see** the hand-folded genomes equal `inject()`, of an archive
# policy's size, acting as the actor does at their descriptor (both
# asserted): one folding of the bias, no training.
#
# The same start state, many targets: $\pi(s_0 \mid d)$ (the thrust) over a
# grid of targets $d$ (the final $x$ and $y$).

# %%
axis = np.linspace(0.05, 0.95, 10, dtype=np.float32)
grid = np.stack(np.meshgrid(axis, axis, indexing="ij"), -1).reshape(-1, 2)
grid = np.concatenate([grid, np.full((len(grid), d_dim - 2), 0.5, np.float32)], axis=1)
s0 = buffer.obs[:1]  # the first state of the first episode
a0 = algorithm.shape.act_batch(actor.inject(grid), np.repeat(s0, len(grid), axis=0))
plt.figure(figsize=(5, 5))
plt.quiver(grid[:, 0], grid[:, 1], a0[:, 0], a0[:, 1], angles="xy")
plt.title("first action of pi(s0 | d), at each target d")
plt.show()
thrust = np.linalg.norm(a0[:, :2], axis=1)
far_corr = float(np.corrcoef(thrust, np.linalg.norm(grid[:, :2] - 0.5, axis=1))[0, 1])
outward = float(np.mean(np.sum(a0[:, :2] * (grid[:, :2] - 0.5), axis=1) > 0))
print(f"pointing outwards: {outward:.2f}; thrust-distance correlation {far_corr:.2f}")

# %% [markdown]
# **You should see** arrows pointing from the centre towards their target
# (the test asserts at least 90 of the 100 at the defaults), harder for
# farther targets (a correlation above 0.8, asserted): one network,
# conditioned on where to go, thrusts that way.

# %% [markdown]
# ## 4 · The descriptor error
#
# DCG-ME and DCRL-ME report how well the actor reaches what it is asked for:
#
# $$e = \frac{1}{K} \sum_{k=1}^{K} \lVert d_k - d_k^{achieved} \rVert$$
#
# in $[0, 1]$ units; `metrics.csv`'s `ai_descriptor_error` is this over each
# generation's AI offspring. We evaluate the $K$ injected policies above
# (outside the budget), compute $e$ by hand against `descriptor_errors`, and
# recompute the run's last `ai_descriptor_error`.

# %%
evaluated = algorithm.evaluate(injected, algorithm.generation + 1)
achieved = evaluated.descriptors
error_hand = float(np.linalg.norm(targets - achieved, axis=1).mean())
error_api = descriptor_errors(np.array(["ai"] * K), targets, achieved)["ai_descriptor_error"]  # fmt: skip
error_equal = bool(np.isclose(error_hand, error_api, rtol=1e-12, atol=0))
ai = offspring.operators == "ai"  # the run's last generation
row_hand = float(np.linalg.norm(offspring.intended[ai] - results.descriptors[ai], axis=1).mean())  # fmt: skip
row_error = last_row["ai_descriptor_error"]
row_error_equal = bool(np.isclose(row_hand, row_error, rtol=1e-12, atol=0))
assert error_equal, f"hand-made error {error_hand} != descriptor_errors {error_api}"
assert row_error_equal, f"{row_hand} != the run's ai_descriptor_error {last_row}"
print(f"error of the {K} injected policies: {error_hand:.4f}")
print(f"last generation's: AI {row_hand:.4f}, PG {last_row['pg_descriptor_error']:.4f}")
plt.scatter(*archive.descriptors[archive.filled].T[:2], s=4, c="0.8")  # the archive
plt.scatter(*targets.T[:2], marker="x", c="k")  # the targets d_k
for t, a in zip(targets, achieved, strict=True):  # to where each ends
    plt.plot([t[0], a[0]], [t[1], a[1]], "r.-", lw=0.7)
plt.gca().set(xlim=(0, 1), ylim=(0, 1), aspect="equal", title="target -> achieved")
plt.show()

# %% [markdown]
# **You should see** both checks hold (asserted) and the injected policies
# land on their targets (the red dots on the crosses; the test asserts an
# error under 0.03 at the defaults). The PG offspring miss theirs by far
# more (asserted: over twice the AI error): a PG step does not know where
# the policy will end; the actor was trained for it.

# %% [markdown]
# ## DCG-ME: the actor's rollouts
#
# DCG-ME, the conference paper, has no injection offspring: every generation
# it *evaluates the actor* at descriptors $d$ of filled cells,
# `rl.actor_rollouts` $\times$ `batch_size` extra episodes (operator `dc`, 25
# on top of the 100). Their transitions go to the replay buffer with their
# intended $d$; they never enter the archive. One generation, checked by hand:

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
missed_by = dc_offspring.intended[is_dc] - dc_results.descriptors[is_dc]
dc_error = float(np.linalg.norm(missed_by, axis=1).mean())
n_dc = round(rl.actor_rollouts * config.batch_size)  # 25 at teach
dc_equal = bool(
    dc_row["dc_candidates"] == is_dc.sum() == n_dc
    and dc_row["dc_new_cells"] == dc_row["dc_improvements"] == 0  # never archived
    and len(dcg.buffer) - stored_before == dc_results.steps.sum()  # all stored
    and np.isclose(dc_error, dc_row["dc_descriptor_error"], rtol=1e-12, atol=0)
)
assert dc_equal, f"the dc rollouts by hand differ from dcg-me's metrics row: {dc_row}"

# %% [markdown]
# **You should see** the `dc` rollouts first, then the GA and PG offspring;
# none of the rollouts archived, all their steps stored, and their
# descriptor error the row's `dc_descriptor_error` (all asserted). DCRL-ME
# turned these rollouts into injection offspring, archived when good.

# %% [markdown]
# ## `dcrl-me` against `bd-pga`
#
# The same budget and seed with the thesis's method (`bd-pga`, $M = 1$:
# notebook 04's run; PGA-ME ends at about half its QD-score there).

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
print({name: round(v) for name, v in qd_score.items()})
for kind in ("new_cells", "improvements"):
    print(kind, {op: sum(r[f"{op}_{kind}"] for r in dc_rows) for op in ("ga", "pg", "ai")})  # fmt: skip

# %% [markdown]
# **You should see** `dcrl-me` end *below* `bd-pga` at this budget (asserted
# at the defaults), its AI offspring finding few new cells but improving
# many elites: they aim at filled cells. The papers' gains come at $10^6$
# evaluations with 3000 critic steps a generation; here the actor has had
# 900 updates.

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
print(f"descriptor error {error_empty:.3f} (at filled cells: {error_hand:.3f})")
filling = int((~archive.filled[landed]).sum())
print(f"would fill an empty cell: {filling} of {len(empty)}")

# %% [markdown] jupyter={"source_hidden": true}
# **Answer.** At the defaults the error is a few times that at filled cells,
# still a fraction of a cell's width, and all 16 land in their empty cell:
# on point-omni the actor generalises to behaviours no policy was asked for,
# the empty cells lying beside filled ones (far from the data, expect it to
# stop short). Aiming AI offspring at empty cells would be an exploration
# variant, in the spirit of `bd-pga-explore`, that bdlab does not run.

# %% [markdown]
# ## Watch the behaviours
#
# Three elites of `dcrl-me`'s final archive from three distant regions.

# %%
plays = show_elites(algorithm, select_cells(archive, 3))

# %% [markdown]
# **You should see** three policies that steer to three places of the box and
# stop there; an injected elite behaves like any other, where it goes set by
# $d$ in its first layer's bias.

# %%
algorithm.close()
summary = {
    "seconds": time.perf_counter() - start,
    "qd_score": qd_score,
    "coverage": {"dcrl-me": dc_rows[-1]["coverage_frac"], "bd-pga": bd_rows[-1]["coverage_frac"]},
    "ai_descriptor_error": error_hand,
    "last_errors": {"ai": last_row["ai_descriptor_error"], "pg": last_row["pg_descriptor_error"]},
    "outward": outward, "far_corr": far_corr, "q_buffer": q_buffer,
    "actor_q": {"before": q_trace[0], "after_1": q_trace[1], "after_20": q_trace[-1]},
    "kernel_equal": kernel_equal, "targets_equal": targets_equal,
    "actor_loss_equal": actor_loss_equal, "polyak_equal": polyak_equal,
    "inject_equal": inject_equal, "actions_equal": actions_equal,
    "error_equal": error_equal, "row_error_equal": row_error_equal, "dc_equal": dc_equal,
}  # fmt: skip
print("summary:", json.dumps(summary))
