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
# **What you will learn.** The thesis's second mechanism (section 3.2.1).
# PGA-ME's one greedy actor drives the critic's TD targets towards the
# single fittest behaviour. BD-aware PGA-ME trains $M$, each maximising
# $Q(s, \pi_{\phi_m}(s), b_{target_m})$ at its own **target descriptor**;
# in the TD target, the actor whose target is **closest** to the goal gives
# the next action, a "regional expert".
#
# | Algorithm 6 | call |
# | --- | --- |
# | $b_{target_1}, \dots, b_{target_M}$ (fixed at the start) | `target_descriptors(M, d, seed)` |
# | $\phi_{greedy} = select\_closest\_greedy\_actor(b_{goal})$ | `greedy.closest(goal)` |
# | the loop over $m$: $\nabla_{\phi_m} J$, $\phi_m$, $\phi'_m$ | `greedy.update(critic, s)` |
#
# We check the closest actor by hand, run BD-aware PGA-ME with $M = 1$
# (notebook 04's run: the contrastive loss alone) and $M = 16$ on the same
# budget, then take the $M = 16$ actors' update apart.

# %%
import time

start = time.perf_counter()  # the notebook's clock (summary["seconds"])

# %% tags=["parameters"]
task: str = "point-omni"  # 'point-omni' (about 3 min at 'teach') or 'ant-omni' (about 25 min: two runs of 2000 episodes of 1000 steps)
budget: str = "teach"  # budget preset: 'teach' (2000 evaluations, 256 cells) or 'smoke' (CI: 60 evaluations)
seed: int = 0  # root of the seed tree
actor_counts: list = [1, 16]  # the M (greedy actors) compared, one bd-pga run each

# %%
import json

import matplotlib.pyplot as plt
import numpy as np
import torch

from bdlab.algorithms import Algorithm, make_actor_critic
from bdlab.config import make_config
from bdlab.greedy import target_descriptors
from bdlab.plotting import plot_curves
from bdlab.policy import policy_shape_for
from bdlab.render import select_cells, show_elites
from bdlab.runner import generations


def bd_pga(m: int):
    """The config of BD-aware PGA-ME with m greedy actors."""
    return make_config(budget, task=task, algo="bd-pga", seed=seed, greedy_actors=m)


config = bd_pga(max(actor_counts))
rl, d = config.rl, config.task_spec().descriptor_dim
if task != "point-omni":
    print(f"note: 'You should see' is written for point-omni; {task!r} differs")

# %% [markdown]
# ## The target descriptors
#
# The $M$ targets are the centroids of an $M$-cell CVT of the descriptor
# space $[0, 1]^d$ (the archive's k-means, with the run's `centroid_seed`);
# $M = 1$ is the centre. They never move during a run. The greedy actors that
# `make_actor_critic` builds must have exactly these targets.

# %%
shape = policy_shape_for(config.task_spec(), config.policy_hidden)
actors = {m: make_actor_critic(bd_pga(m), shape)[0].greedy for m in (1, 4, 16)}
fixed = {m: target_descriptors(m, d, config.centroid_seed) for m in actors}
targets_equal = all(
    np.array_equal(g.target_descriptors.numpy(), fixed[m].astype(np.float32))
    for m, g in actors.items()
)
assert targets_equal, "the greedy actors' targets are not target_descriptors(...)"
print({m: t[:2].round(2).tolist() for m, t in fixed.items()}, "...")

# %% [markdown]
# **You should see** `[[0.5, 0.5]]` for $M = 1$ and targets spread over the
# square for $M = 4$ and $16$ (the first two of each printed).

# %% [markdown]
# ## The closest actor of a goal
#
# $$\phi_{greedy}(b_{goal}) = \phi_{g}, \qquad
# g = \arg\min_m \lVert b_{goal} - b_{target_m} \rVert$$
#
# By hand for a grid of goals, against `GreedyActors.closest`: each actor's
# region is the Voronoi cell of its target (the crosses).

# %%
axis = torch.linspace(0, 1, 101)
probe = torch.cartesian_prod(axis, axis)  # (10 201, 2) goals
if d > 2:  # other dimensions at the centre
    probe = torch.cat([probe, torch.full((len(probe), d - 2), 0.5)], dim=1)
closest_equal = True
fig, axes = plt.subplots(1, 3, figsize=(13, 4))
for ax, (m, g) in zip(axes, actors.items(), strict=True):
    gaps = torch.linalg.vector_norm(
        probe[:, None, :] - g.target_descriptors[None], dim=-1
    )
    closest = g.closest(probe)
    closest_equal &= bool(torch.equal(gaps.argmin(dim=1), closest))
    regions = closest.reshape(101, 101).T
    ax.imshow(regions, origin="lower", extent=(0, 1, 0, 1), cmap="tab20")
    ax.scatter(*g.target_descriptors.T[:2], c="k", marker="x")
    ax.set_title(f"M = {m}: region of each actor")
plt.show()
assert closest_equal, "the hand-made closest actor differs from GreedyActors.closest"

# %% [markdown]
# **You should see** one region for $M = 1$, four for $M = 4$ and sixteen for
# $M = 16$, each around its cross; the hand-made argmin equals `closest`
# everywhere (asserted).

# %% [markdown]
# ## BD-aware PGA-ME with $M = 1$ and $M = 16$
#
# Only $M$ changes. The $M$ greedy actors take $M$ of each generation's 100
# offspring slots, so $M = 16$ leaves 84 for GA and PG instead of 99. After
# each run we evaluate its final greedy actors once, to see where they end.

# %%
runs, reached, found = {}, {}, {}
for m in actor_counts:
    algorithm = Algorithm(bd_pga(m))
    for _ in generations(algorithm):
        algorithm.step()
    runs[m] = algorithm
    genomes = algorithm.learner.greedy.genomes()  # the final greedy actors
    reached[m] = algorithm.evaluate(genomes, algorithm.generation + 1).descriptors
    gains = [r["greedy_new_cells"] + r["greedy_improvements"] for r in algorithm.rows]
    found[f"M={m}"] = sum(gains)
qd_score = {f"M={m}": runs[m].rows[-1]["qd_score"] for m in actor_counts}
print("QD-score:", qd_score, "; found or improved by greedy actors:", found)
fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
plot_curves({f"M = {m}": algorithm.rows for m, algorithm in runs.items()}, axes)
plt.show()

# %% [markdown]
# **You should see** $M = 16$ end close to $M = 1$ (too close to call on one
# seed), its greedy actors finding or improving many more cells (asserted at
# the defaults). This is a run's early phase: in the thesis (Fig. 5.3,
# $10^6$ evaluations) 16 and 4 actors covered fastest at first, then
# plateaued, and 1 and 3 ended with the higher QD-scores.

# %% [markdown]
# ## Where the greedy actors end
#
# Each actor's final descriptor (one episode) against its target.

# %%
fig, axes = plt.subplots(1, len(actor_counts), figsize=(9, 4.2), squeeze=False)
miss = {}
for ax, m in zip(axes[0], actor_counts, strict=True):
    targets = runs[m].learner.greedy.target_descriptors.numpy()
    ax.scatter(*targets.T[:2], marker="x", c="k")  # the targets
    for t, r in zip(targets, reached[m], strict=True):  # to where each ends
        ax.plot([t[0], r[0]], [t[1], r[1]], "r.-", lw=0.5)
    miss[m] = float(np.linalg.norm(reached[m] - targets, axis=1).mean())
    ax.set(xlim=(0, 1), ylim=(0, 1), aspect="equal", title=f"M = {m}")
plt.show()
spread = {m: float(reached[m].std(axis=0).mean()) for m in actor_counts}
print("mean distance to target:", {m: round(v, 3) for m, v in miss.items()})
print("spread of the final descriptors:", {m: round(v, 3) for m, v in spread.items()})

# %% [markdown]
# **You should see** each of the sixteen actors end on its own target (the
# red dot on its cross: the test asserts a mean distance under 0.05 and a
# spread above 0.1 at the defaults), and the single actor on the centre,
# where every TD target's next action then comes from.

# %% [markdown]
# ## The greedy actors' update, one call
#
# Every `policy_delay`-th critic step, Algorithm 6 updates every actor:
#
# $$\nabla_{\phi_m} J(\phi_m) = \frac{1}{N} \sum \nabla_{\phi_m}
# \pi_{\phi_m}(s) \nabla_a Q_{\theta_1}(s, a, b_{target_m})
# \Big|_{a=\pi_{\phi_m}(s)}, \qquad
# \phi_m \leftarrow \phi_m + \alpha \nabla_{\phi_m} J(\phi_m), \qquad
# \phi'_m \leftarrow \tau \phi_m + (1 - \tau) \phi'_m$$
#
# `GreedyActors.update(critic, s)` is that loop for all $M$ actors at once.
# We compute each actor's loss $-J(\phi_m)$ by hand against
# `GreedyActors.losses`, on a minibatch of the $M = 16$ run, then check the
# Polyak step.

# %%
m_big = max(actor_counts)
learner, buffer = runs[m_big].learner, runs[m_big].buffer
critic, greedy = learner.critic, learner.greedy
s = buffer.sample(rl.critic_batch, np.random.default_rng(seed)).obs
with torch.no_grad():
    by_hand = torch.stack(
        [  # -J(phi_m) = -mean_s Q_1(s, pi_m(s), b_target_m)
            -critic.q1(s, greedy.act(s, torch.full((len(s),), m)), b_m).mean()
            for m, b_m in enumerate(greedy.target_descriptors)
        ]
    )
    before = greedy.losses(critic, s)
losses_equal = bool(torch.allclose(by_hand, before, rtol=1e-5, atol=1e-6))
assert losses_equal, f"hand-made actor losses {by_hand} != losses() {before}"

target_before = [p.clone() for p in greedy.target]
mean_loss = greedy.update(critic, s)  # Algorithm 6's actor loop: one call
polyak_equal = all(  # tau * phi + (1 - tau) * phi', computed as torch's lerp (02)
    torch.equal(t, torch.lerp(t0, p.detach(), rl.tau))
    for t, p, t0 in zip(greedy.target, greedy.params, target_before, strict=True)
)
assert polyak_equal, "the target actors are not tau * phi + (1 - tau) * phi'"
with torch.no_grad():
    after = greedy.losses(critic, s)
print(
    f"actors whose loss fell on this batch: {int((after < before).sum())} of {greedy.m}"
)

# %% [markdown]
# **You should see** both checks hold (asserted), and the loss fall for some
# actors and rise for others: one small Adam step follows its momentum, the
# earlier batches', not this one's gradient alone.

# %% [markdown]
# ## Exercise
#
# Goals come from the replay buffer. Using `greedy.closest`, count how many of
# the $M = 16$ run's stored transitions (by their final descriptor,
# `buffer.descriptor[:len(buffer)]`) fall in each actor's region. Which actors
# serve the most goals, and why?

# %% jupyter={"source_hidden": true}
# Answer
stored = torch.from_numpy(buffer.descriptor[: len(buffer)])
count = torch.bincount(greedy.closest(stored), minlength=greedy.m)
centre = torch.linalg.vector_norm(greedy.target_descriptors - 0.5, dim=1)
print("transitions per actor:", count.tolist())
print("correlation with the target's distance to the centre:",
      round(float(np.corrcoef(count.numpy(), centre.numpy())[0, 1]), 2))  # fmt: skip

# %% [markdown] jupyter={"source_hidden": true}
# **Answer.** The actors whose targets lie nearest the centre (a negative
# correlation): most policies end near the centre, where standing still is
# fittest. The outer actors serve few goals, but the ones that matter for
# the empty cells at the edge.

# %% [markdown]
# ## Watch the behaviours
#
# Three elites of the $M = 16$ run's final archive from three distant regions.

# %%
plays = show_elites(runs[m_big], select_cells(runs[m_big].archive, 3))

# %% [markdown]
# **You should see** three policies heading for three places of the box and
# stopping there, less fit the farther out.

# %%
for algorithm in runs.values():
    algorithm.close()
summary = {
    "seconds": time.perf_counter() - start,
    "qd_score": qd_score, "found_by_greedy": found,
    "greedy_miss": {f"M={m}": miss[m] for m in actor_counts},
    "coverage": {f"M={m}": runs[m].rows[-1]["coverage_frac"] for m in actor_counts},
    "greedy_spread": {f"M={m}": spread[m] for m in actor_counts},
    "targets_equal": targets_equal, "closest_equal": closest_equal,
    "losses_equal": losses_equal, "polyak_equal": polyak_equal,
}  # fmt: skip
print("summary:", json.dumps(summary))
