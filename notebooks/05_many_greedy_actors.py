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
# PGA-ME trains one greedy actor with its critic, and that actor drives the
# critic's TD targets towards the single fittest behaviour. BD-aware PGA-ME
# trains $M$ of them, each with its own **target descriptor**
# $b_{target_m}$ spread over the behaviour space, each maximising
# $Q(s, \pi_{\phi_m}(s), b_{target_m})$; in the critic's TD target, the
# actor whose target is **closest** to a goal gives the next action, a
# "regional expert".
#
# | Algorithm 6 | call |
# | --- | --- |
# | $b_{target_1}, \dots, b_{target_M}$ (fixed at the start) | `target_descriptors(M, d, seed)` |
# | $\phi_{greedy} = select\_closest\_greedy\_actor(b_{goal})$ | `greedy.closest(goal)` |
# | the loop over $m$: $\nabla_{\phi_m} J$, $\phi_m$, $\phi'_m$ | `greedy.update(critic, s)` |
#
# We compute the closest actor by hand and check it against
# `GreedyActors.closest`, run BD-aware PGA-ME with $M = 1$ and $M = 16$ on the
# same budget, then take the greedy actors' update of the $M = 16$ run apart.
# The $M = 1$ run is notebook 04's `bd-pga` run (the same config and seed,
# so the same numbers): the contrastive loss alone; $M = 16$ adds the
# regional experts.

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
from bdlab.critic import contrastive_goals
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
print(
    f"budget {budget!r}: {config.evaluations} evaluations, {config.batch_size} "
    f"offspring per generation, n_crit = {rl.critic_steps}, a {d}-D descriptor"
)
if task != "point-omni":
    print(
        f"note: the 'You should see' lines below are written for point-omni; on "
        f"{task!r} the numbers and pictures differ"
    )

# %% [markdown]
# ## The target descriptors
#
# The $M$ targets are the centroids of an $M$-cell CVT of the descriptor
# space $[0, 1]^d$ (the same k-means as the archive's cells, with the run's
# `centroid_seed`); $M = 1$ is the centre. They never move during a run.
# `make_actor_critic` builds a run's critic, greedy actors and replay buffer;
# its greedy actors' targets are exactly `target_descriptors`.

# %%
shape = policy_shape_for(config.task_spec(), config.policy_hidden)
actors = {}
for m in (1, 4, 16):
    learner, _ = make_actor_critic(bd_pga(m), shape)
    actors[m] = learner.greedy
targets_equal = all(
    np.array_equal(
        g.target_descriptors.numpy(),
        target_descriptors(m, d, config.centroid_seed).astype(np.float32),
    )
    for m, g in actors.items()
)
assert targets_equal, (
    "the greedy actors' targets are not target_descriptors(M, d, centroid_seed)"
)
print(
    {
        m: g.target_descriptors.double().numpy().round(2).tolist()[:2]
        for m, g in actors.items()
    },
    "...",
)

# %% [markdown]
# **You should see** `[[0.5, 0.5]]` for $M = 1$ and targets spread over the
# square for $M = 4$ and $16$ (the first two of each printed).

# %% [markdown]
# ## The closest actor of a goal
#
# $$\phi_{greedy}(b_{goal}) = \phi_{g}, \qquad
# g = \arg\min_m \lVert b_{goal} - b_{target_m} \rVert$$
#
# By hand for a grid of goals over the space, then with
# `GreedyActors.closest`: each actor's region is the Voronoi cell of its
# target.

# %%
axis = torch.linspace(0, 1, 101)
probe = torch.cartesian_prod(axis, axis)  # (10 201, 2) goals
if d > 2:  # other dimensions at the centre
    probe = torch.cat([probe, torch.full((len(probe), d - 2), 0.5)], dim=1)
closest_equal = True
goal_names = config.task_spec().descriptor_names[:2]
fig, axes = plt.subplots(1, 3, figsize=(13, 4))
for ax, (m, g) in zip(axes, actors.items(), strict=True):
    by_hand = torch.linalg.vector_norm(
        probe[:, None, :] - g.target_descriptors[None], dim=-1
    ).argmin(dim=1)
    closest = g.closest(probe)
    closest_equal &= bool(torch.equal(by_hand, closest))
    ax.imshow(
        closest.reshape(101, 101).T, origin="lower", extent=(0, 1, 0, 1), cmap="tab20"
    )
    ax.scatter(
        *g.target_descriptors.T[:2], c="k", marker="x", label="target descriptors"
    )
    ax.set(title=f"M = {m}: region of each actor", xlabel=f"goal: {goal_names[0]}, normalised",
           ylabel=f"goal: {goal_names[-1]}, normalised")  # fmt: skip
axes[0].legend(fontsize=8, loc="lower left")
fig.tight_layout()
plt.show()
assert closest_equal, "the hand-made closest actor differs from GreedyActors.closest"
print("closest by hand == GreedyActors.closest:", closest_equal)

# %% [markdown]
# **You should see** one region for $M = 1$, four quadrant-like regions for
# $M = 4$ and sixteen cells for $M = 16$, each around its cross, and the
# hand-made argmin equal to `closest` everywhere.

# %% [markdown]
# ## BD-aware PGA-ME with $M = 1$ and $M = 16$
#
# The same budget, seed and algorithm (`bd-pga`: contrastive critic,
# goal-conditioned PG); only $M$ changes. The $M$ greedy actors take $M$ of
# each generation's 100 offspring slots (`greedy_slots = 'shared'`), so
# $M = 16$ leaves 84 for GA and PG instead of 99. After each run we evaluate
# its final greedy actors once, to see where they end.

# %%
runs, reached, found = {}, {}, {}
for m in actor_counts:
    algorithm = Algorithm(bd_pga(m))
    for _ in generations(algorithm):
        algorithm.step()
    runs[m] = algorithm
    final = algorithm.evaluate(
        algorithm.learner.greedy.genomes(), algorithm.generation + 1
    )
    reached[m] = final.descriptors
    last = algorithm.rows[-1]
    by_greedy = sum(
        r["greedy_new_cells"] + r["greedy_improvements"] for r in algorithm.rows
    )
    found[f"M={m}"] = by_greedy
    print(
        f"M = {m:2d}: QD-score {last['qd_score']:8.1f}, coverage "
        f"{last['coverage_frac']:.3f}, cells found or improved by greedy actors {by_greedy}"
    )
qd_score = {f"M={m}": runs[m].rows[-1]["qd_score"] for m in actor_counts}

fig, axes = plt.subplots(1, 3, figsize=(15, 3.6))
plot_curves({f"M = {m}": algorithm.rows for m, algorithm in runs.items()}, axes[:2])
for m, algorithm in runs.items():
    rows = algorithm.rows
    by_greedy = np.cumsum(
        [r["greedy_new_cells"] + r["greedy_improvements"] for r in rows]
    )
    axes[2].plot([r["evaluations"] for r in rows], by_greedy, label=f"M = {m}")
axes[2].set(xlabel="evaluations", ylabel="cells found or improved by greedy actors")
fig.tight_layout()
plt.show()

# %% [markdown]
# **You should see** $M = 16$ end with a QD-score and a coverage close to
# $M = 1$'s (a little higher on the CPUs we tried, by between 1 and 5 per
# cent: on one seed, too close to call), and its greedy actors find or
# improve many more cells than the single one (tens against a few; the test
# asserts more at the defaults): sixteen regional experts sit in sixteen
# places. This budget
# shows only the early phase of a run. In the thesis (Fig. 5.3, ant-omni,
# $10^6$ evaluations), 16 and 4 actors also covered the space fastest at
# first, but their coverage then plateaued, and 1 and 3 actors ended with
# the higher QD-scores; one seed here, three there.

# %% [markdown]
# ## Where the greedy actors end
#
# Each actor's final descriptor (one episode) against its target.

# %%
spec = config.task_spec()
names = [  # the descriptor's names and units
    f"{n} ({u})" if u else n
    for n, u in zip(spec.descriptor_names, spec.descriptor_units, strict=False)
]
fig, axes = plt.subplots(1, len(actor_counts), figsize=(4.6 * len(actor_counts), 4.2))
miss = {}
for ax, m in zip(np.atleast_1d(axes), actor_counts, strict=True):
    targets = runs[m].learner.greedy.target_descriptors.numpy()
    ax.scatter(*targets.T[:2], marker="x", c="k", label="target descriptors")
    ax.scatter(*reached[m].T[:2], c="r", s=14, label="where they end")
    for t, r in zip(targets, reached[m], strict=True):
        ax.plot([t[0], r[0]], [t[1], r[1]], "r-", lw=0.5)
    miss[m] = float(np.linalg.norm(reached[m] - targets, axis=1).mean())
    ax.set(xlim=(0, 1), ylim=(0, 1), aspect="equal", title=f"M = {m}",
           xlabel=f"{names[0]}, normalised", ylabel=f"{names[-1]}, normalised")  # fmt: skip
np.atleast_1d(axes)[0].legend(fontsize=8, loc="lower left")
fig.tight_layout()
plt.show()
spread = {m: float(reached[m].std(axis=0).mean()) for m in actor_counts}
print("mean distance to target:", {m: round(v, 3) for m, v in miss.items()})
print(
    "spread of the final descriptors (std):",
    {m: round(v, 3) for m, v in spread.items()},
)

# %% [markdown]
# **You should see** on point-omni each of the sixteen actors end on its own
# target (a mean distance of a small fraction of a cell; the test asserts
# under 0.05 at the defaults, and a spread of the sixteen above 0.1), and
# the single actor of $M = 1$ on the centre, its target. The targets turn the
# greedy actors into experts of sixteen behaviours, at sixteen places of the
# critic's goal space; with one actor, every TD target's next action comes
# from an actor that stays at the centre, the fittest behaviour.

# %% [markdown]
# ## In the critic's TD target
#
# A contrastive minibatch of the $M = 16$ run: each row's goal (the
# positives' descriptors, borrowed by the negatives) picks its closest actor
# for the next action $\pi_{\phi'_{greedy}}(s')$ (notebook 04 walks the whole
# target).

# %%
m_big = max(actor_counts)
algorithm = runs[m_big]
learner, buffer = algorithm.learner, algorithm.buffer
critic, greedy = learner.critic, learner.greedy
batch = buffer.sample(rl.critic_batch, np.random.default_rng(seed))
goal, _ = contrastive_goals(batch.descriptor, rl.length_scale)
which = greedy.closest(goal)
served = torch.bincount(which, minlength=greedy.m)
plt.bar(range(greedy.m), served.numpy())
plt.xlabel("greedy actor m")
plt.ylabel(f"rows of the minibatch (of {rl.critic_batch})")
plt.title("which actor gives the next action")
plt.show()
print(f"actors used: {int((served > 0).sum())} of {greedy.m}")

# %% [markdown]
# **You should see** most or all of the 16 actors used, some several times
# more than others: goals are drawn from the buffer, so the regions where many
# episodes end send more rows to their actor.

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
# `GreedyActors.update(critic, s)` is that loop for all $M$ actors at once
# (one stack of networks, one Adam). Its loss for actor $m$ is
# $-J(\phi_m) = -\frac{1}{N} \sum_s Q_1(s, \pi_{\phi_m}(s), b_{target_m})$:
# we compute it by hand, one actor at a time, and check it against
# `GreedyActors.losses`; then take the update and check the Polyak step of
# the target actors.

# %%
s = batch.obs
with torch.no_grad():
    by_hand = torch.stack(
        [
            -critic.q1(
                s, greedy.act(s, torch.full((len(s),), m)), greedy.target_descriptors[m]
            ).mean()
            for m in range(greedy.m)
        ]
    )
    before = greedy.losses(critic, s)
losses_equal = bool(torch.allclose(by_hand, before, rtol=1e-5, atol=1e-6))
assert losses_equal, (
    f"hand-made actor losses differ from losses(): {by_hand} vs {before}"
)

target_before = [p.clone() for p in greedy.target]
mean_loss = greedy.update(critic, s)  # Algorithm 6's actor loop: one call
polyak_equal = all(  # tau * phi + (1 - tau) * phi', computed as torch's lerp (02)
    torch.equal(t, torch.lerp(t0, p.detach(), rl.tau))
    for t, p, t0 in zip(greedy.target, greedy.params, target_before, strict=True)
)
assert polyak_equal, "the target actors are not tau * phi + (1 - tau) * phi'"
with torch.no_grad():
    after = greedy.losses(critic, s)
print(f"update's mean loss {mean_loss:.4f} (hand: {by_hand.mean():.4f})")
print(
    f"actors whose loss fell on this batch: {int((after < before).sum())} of {greedy.m}"
)

# %% [markdown]
# **You should see** the hand-made losses equal `losses()`, the target
# actors moved by exactly $\tau$ = `rl.tau` towards the actors (bit for bit,
# as `torch.lerp`; both asserted), and the loss fall for some of the 16
# actors on the batch they were updated on and rise for others (how many
# of each changes from one CPU model to another): one small Adam step
# follows its momentum,
# which carries the earlier batches, not this one's gradient alone.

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
for m in count.argsort(descending=True)[:3].tolist():
    print(
        f"actor {m}: {int(count[m])} transitions, target {greedy.target_descriptors[m].numpy().round(2)}"
    )
print("correlation of count with the target's distance to the centre:",
      round(float(np.corrcoef(count.numpy(), centre.numpy())[0, 1]), 2))  # fmt: skip

# %% [markdown] jupyter={"source_hidden": true}
# **Answer.** The actors whose targets lie nearest the centre serve the most
# goals (the correlation with the distance to the centre is negative): the
# random initial population and most offspring end near the centre, where
# standing still is fittest, so most transitions carry a central descriptor.
# The outer actors are the regional experts of few goals, but the ones that
# matter for the empty cells at the edge.

# %% [markdown]
# ## Watch the behaviours
#
# Three elites of the $M = 16$ run's final archive from three distant
# regions (`select_cells(archive, 3)`), replayed with `bdlab.render`.


# %%
plays = show_elites(runs[m_big], select_cells(runs[m_big].archive, 3))

# %% [markdown]
# **You should see** on point-omni three policies heading for three
# different places of the box and stopping there, the farther from the
# centre the less fit: the regions the sixteen regional experts were set to.

# %%
for algorithm in runs.values():
    algorithm.close()
summary = {
    "seconds": time.perf_counter() - start,
    "qd_score": qd_score,
    "found_by_greedy": found,
    "greedy_miss": {f"M={m}": miss[m] for m in actor_counts},
    "coverage": {f"M={m}": runs[m].rows[-1]["coverage_frac"] for m in actor_counts},
    "greedy_spread": {f"M={m}": spread[m] for m in actor_counts},
    "targets_equal": targets_equal,
    "closest_equal": closest_equal,
    "losses_equal": losses_equal,
    "polyak_equal": polyak_equal,
}
print("summary:", json.dumps(summary))
