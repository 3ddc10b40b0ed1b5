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
# # 01 · MAP-Elites, one line at a time
#
# **What you will learn.** The QD loop of the thesis's Algorithm 1 (CVT
# MAP-Elites), each line one call into `bdlab.algorithms.Algorithm`:
#
# | Algorithm 1 | call |
# | --- | --- |
# | $\mathcal{X} \leftarrow create\_empty\_cvt\_archive(\mathcal{B})$ | `Algorithm(config)` |
# | $\phi_1, \dots, \phi_K \leftarrow random\_solutions(\Phi, K)$ | `initial_population()` |
# | $f_i, b_i \leftarrow evaluate(\hat\phi_i, F, \xi)$ | `evaluate(genomes, g)` |
# | $\mathcal{X} \leftarrow add\_to\_archive(\dots)$ (lines 10-17) | `add(genomes, results)` |
# | $\phi_1, \dots, \phi_K \leftarrow selection(\mathcal{X})$ | `select(K, rng)` |
# | $\hat\phi_i \leftarrow variation(\phi_i, \mathcal{X})$ | `select(K, rng)` again, then `ga(parents, others, rng)` |
#
# We make generation 0 and generation 1 by hand, check that they equal what
# `Algorithm.step()` makes from the same seed, then let `step()` run to the
# budget and watch coverage and QD-score grow.
#
# Every computation is a call into `bdlab`; this notebook only orchestrates,
# checks and plots.

# %%
import time

start = time.perf_counter()  # the notebook's clock (summary["seconds"])

# %% tags=["parameters"]
task: str = "point-omni"  # 'point-omni' (about 15 s at 'teach'), 'walker' (about 1.5 min), 'ant-omni' (slow: 2 300 episodes of 1 000 steps, about 6 min on 2 idle cores, 30 on busy ones)
budget: str = "teach"  # budget preset: 'teach' (2000 evaluations, 256 cells) or 'smoke' (CI: 60 evaluations)
seed: int = 0  # root of the seed tree

# %%
import json

import matplotlib.pyplot as plt
import numpy as np

from bdlab import seeding
from bdlab.algorithms import Algorithm
from bdlab.archive import STATUS_NAMES
from bdlab.config import make_config
from bdlab.plotting import plot_archive

config = make_config(budget, task=task, algo="me", seed=seed)
K = config.batch_size  # the generation size of Algorithm 1
print(
    f"budget {budget!r}: {config.evaluations} evaluations, initial population "
    f"{config.initial_population}, K = {K} offspring per generation, "
    f"{config.n_cells} cells"
)

# %% [markdown]
# ## Line 1: an empty CVT archive
#
# The behaviour space $\mathcal{B} = [0, 1]^2$ (the task's descriptor, rescaled)
# is cut into `n_cells` Voronoi cells around centroids $c_1, \dots, c_k$ spread
# by k-means; a descriptor $b$ belongs to the cell of its nearest centroid,
# $\text{cell}(b) = \arg\min_j \lVert b - c_j \rVert$.

# %%
hand = Algorithm(config)  # the run we make by hand, line by line
print(hand.task.description)
print(f"policy: {hand.shape.layer_sizes}, {hand.shape.n_params} parameters")
print(f"archive: {hand.archive.n_cells} cells, {hand.archive.filled_cells} filled")

# %% [markdown]
# **You should see** an archive of 256 cells with 0 filled, and a policy of
# about 17 000 parameters (an MLP 4-128-128-2 on point-omni): that vector is
# the genome $\phi$ that MAP-Elites mutates.

# %% [markdown]
# ## Line 2: random solutions
#
# $$\phi_1, \dots, \phi_{K_0} \leftarrow random\_solutions(\Phi, K_0)$$
#
# (bdlab's first generation is `initial_population` genomes, more than the
# $K$ of later generations.)

# %%
offspring = hand.initial_population()
print(offspring.genomes.shape, set(offspring.operators))

# %% [markdown]
# **You should see** `(200, 17410)` on point-omni: 200 genomes, one row each,
# all made by the operator `'random'`.

# %% [markdown]
# ## Evaluate: fitness and descriptor
#
# $$f_i, b_i \leftarrow evaluate(\phi_i, F, \xi)$$
#
# One episode per genome. On point-omni the fitness is
# $F(\phi) = \sum_{t=0}^{T-1} \left(1 - 0.25\,\lVert a_t \rVert^2\right)$ (at
# most $T = 100$: thrust costs fitness) and the descriptor
# $\xi(\phi) = p_T$ is the final position, rescaled to $[0, 1]^2$. Episode $i$
# of generation $g$ starts from reset seed `seeding.episode_seeds(seed, g,
# n)[i]`, whichever worker runs it.

# %%
results = hand.evaluate(offspring.genomes, 0)
print(
    f"fitness {results.fitness.min():.1f} .. {results.fitness.max():.1f}, "
    f"descriptors {results.descriptors.min():.3f} .. {results.descriptors.max():.3f}"
)

# %% [markdown]
# **You should see** fitness between about 90 and 100 and descriptors
# between about 0.15 and 0.85: random policies thrust little, in random
# directions, and end near the centre (0.5, 0.5); the further out, the more
# thrust it took and the lower the fitness (left plot below).

# %% [markdown]
# ## Lines 10-17: add to the archive
#
# For each candidate, with $c = \text{cell}(b_i)$:
#
# $$\mathcal{X}[c] \leftarrow \hat\phi_i \quad \text{if } \mathcal{X}[c]
# \text{ is empty or } f_i > f_{in\_archive}$$
#
# otherwise the candidate is dropped. `add` returns each candidate's status.

# %%
status = hand.add(offspring.genomes, results)
print({name: int((status == code).sum()) for code, name in STATUS_NAMES.items()})
print(f"filled cells: {hand.archive.filled_cells} of {hand.archive.n_cells}")
generation_0 = hand.archive.genomes.copy()

fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.2))
points = axes[0].scatter(*results.descriptors.T, c=results.fitness, s=8)
axes[0].set(
    xlim=(0, 1), ylim=(0, 1), xlabel="descriptor 1", ylabel="descriptor 2",
    title="where the random policies end",
)  # fmt: skip
fig.colorbar(points, ax=axes[0], label="fitness")
plot_archive(hand.archive, ax=axes[1], title="archive after generation 0")
fig.tight_layout()
plt.show()

# %% [markdown]
# **You should see** 63 new cells, 30 improvements and 107 rejections: many
# random policies end in the same central cells, where only the fittest
# survives (local competition), so 200 policies fill only a quarter of the
# archive.

# %% [markdown]
# ## Generation 1, line 6: selection
#
# $$\phi_1, \dots, \phi_K \leftarrow selection(\mathcal{X}), \qquad
# \phi_i \sim \mathcal{U}(\{\text{filled cells}\})$$
#
# Uniform, with replacement. The random draws of generation $g$ come from two
# streams of the run's seed tree, `(seed, "selection", g)` and
# `(seed, "variation", g)`: the same numbers whatever ran before.

# %%
g = 1
select = seeding.generator(seed, "selection", g)
mutate = seeding.generator(seed, "variation", g)
parents = hand.select(K, select)
print(f"{K} parents from {len(np.unique(parents))} distinct cells")

# %% [markdown]
# **You should see** 100 parents drawn from about 50 of the 63 filled cells:
# with replacement, some cells are drawn several times and some not at all.

# %% [markdown]
# ## Line 8: variation (Iso+LineDD)
#
# A second parent $\phi_j$ per offspring, drawn the same way, then
#
# $$\hat\phi = \phi_i + \sigma_1 \mathcal{N}(\mathbf{0}, I) + \sigma_2 (\phi_j
# - \phi_i) \mathcal{N}(0, 1)$$
#
# with $\sigma_1$ = `variation.sigma_iso` = 0.005 and $\sigma_2$ =
# `variation.sigma_line` = 0.05 (bdlab draws the line coefficient once per
# weight matrix and bias, as PGA-ME does).

# %%
others = hand.select(K, select)
children = hand.ga(parents, others, mutate)
v = config.variation
print(f"sigma_1 = {v.sigma_iso}, sigma_2 = {v.sigma_line}")
step = np.linalg.norm(children - hand.archive.genomes[parents], axis=1)
gap = np.linalg.norm(
    hand.archive.genomes[others] - hand.archive.genomes[parents], axis=1
)
print(
    f"|phi_hat - phi_i|: median {np.median(step):.2f} (|phi_j - phi_i|: median {np.median(gap):.2f})"
)

# %% [markdown]
# **You should see** a median step of about 0.9 against a median distance
# of about 17 between the two parents: the isotropic term has length about
# $\sigma_1 \sqrt{17\,410} \approx 0.66$, the line term moves the offspring
# a few per cent of the way towards $\phi_j$. Both are small: an offspring is
# a close copy of its parent.

# %% [markdown]
# ## Lines 9-17: evaluate and add the offspring

# %%
results_1 = hand.evaluate(children, g)
status_1 = hand.add(children, results_1)
counts = {name: int((status_1 == code).sum()) for code, name in STATUS_NAMES.items()}
print(counts)
print(f"filled cells: {hand.archive.filled_cells}")

# %% [markdown]
# **You should see** 10 new cells, 27 improvements and 63 rejections: close
# copies of central policies mostly land in cells that are already full.

# %% [markdown]
# ## Check: the hand-made generations equal `step()`'s
#
# `Algorithm.step()` is `ask()` (the lines above), `evaluate`, `tell` (which
# calls `add` and writes the metrics row). A second `Algorithm` from the same
# config, stepped twice, must hold the very same archive.

# %%
api = Algorithm(config)
api.step()  # generation 0
generation_0_equal = bool(np.array_equal(api.archive.genomes, generation_0))
row = api.step()  # generation 1
archive_equal = bool(
    np.array_equal(api.archive.genomes, hand.archive.genomes)
    and np.array_equal(api.archive.fitness, hand.archive.fitness)
)
status_equal = (row["ga_new_cells"], row["ga_improvements"]) == (
    counts["new"],
    counts["improved"],
)
assert generation_0_equal, "generation 0 by hand differs from step()'s"
assert archive_equal, "generation 1 by hand differs from step()'s"
assert status_equal, f"the hand counts {counts} differ from step()'s row {row}"
print("generation 0 and 1 by hand == step():", generation_0_equal, archive_equal)
hand.close()

# %% [markdown]
# **You should see** `True True` (the cell stops with an `AssertionError`
# otherwise): `step()` is nothing but these lines.

# %% [markdown]
# ## The rest of the budget
#
# `step()` repeats generation 1's lines until `evaluations` episodes are spent.
# Two numbers summarise an archive: its **coverage**, the filled fraction of
# the cells, and its **QD-score**, the summed fitness of its elites,
# $\text{QD} = \sum_{c \text{ filled}} f_c$.

# %%
while not api.finished:
    api.step()
rows = api.rows
api.close()
evals = [r["evaluations"] for r in rows]
fig, axes = plt.subplots(1, 3, figsize=(14, 3.5))
for ax, key, label in zip(
    axes,
    ["coverage_frac", "qd_score", "median_fitness"],
    ["coverage (filled fraction)", "QD-score (sum of elite fitness)", "median elite fitness"],
    strict=True,
):  # fmt: skip
    ax.plot(evals, [r[key] for r in rows])
    ax.set(xlabel="evaluations", ylabel=label)
fig.tight_layout()
plt.show()
plot_archive(api.archive, title=f"final archive, {evals[-1]} evaluations")
plt.show()
print(
    f"coverage {rows[0]['coverage_frac']:.3f} -> {rows[-1]['coverage_frac']:.3f}, "
    f"QD-score {rows[0]['qd_score']:.0f} -> {rows[-1]['qd_score']:.0f}"
)

# %% [markdown]
# **You should see** coverage grow from 0.25 to 0.38 and the QD-score from
# about 6 100 to about 9 100, fast at first and then slower, while the median
# elite fitness drifts down (by less than 1): the new cells lie further from
# the centre, where reaching them takes thrust, and thrust costs fitness. The
# final archive is a blob around the centre; the edges of the box stay empty
# at 2 000 evaluations.

# %% [markdown]
# ## Who made the elites?
# New cells and improvements per generation (all from the GA operator here).

# %%
plt.plot(evals[1:], [r["ga_new_cells"] for r in rows[1:]], label="new cells")
plt.plot(evals[1:], [r["ga_improvements"] for r in rows[1:]], label="improvements")
plt.xlabel("evaluations")
plt.ylabel(f"GA offspring (of {K} per generation)")
plt.legend()
plt.show()

# %% [markdown]
# **You should see** about 10 new cells in the first GA generation and 0-3
# per generation after it, and improvements falling from about 25 to about 5
# per generation: most GA offspring are rejected, and ever more of them as the
# archive fills.

# %% [markdown]
# ## Exercise
#
# Check from `rows` that the coverage never decreases from one generation to
# the next, and that the QD-score never decreases either. Which lines of
# Algorithm 1 guarantee each? Would the QD-score still never decrease if
# fitness could be negative?

# %% jupyter={"source_hidden": true}
# Answer
coverage_monotone = bool(np.all(np.diff([r["coverage_frac"] for r in rows]) >= 0))
qd_monotone = bool(np.all(np.diff([r["qd_score"] for r in rows]) >= 0))
offset_monotone = bool(np.all(np.diff([r["qd_score_offset"] for r in rows]) >= 0))
print(coverage_monotone, qd_monotone, offset_monotone)

# %% [markdown] jupyter={"source_hidden": true}
# **Answer.** A cell, once filled, is never emptied (lines 10-17 only fill
# or replace), so coverage never decreases. A replacement needs
# $f_i > f_{in\_archive}$, so a filled cell's fitness only rises; but a *new*
# cell adds its fitness to the sum, and a negative one lowers the QD-score.
# That is why QDax adds a per-task offset that makes every fitness positive
# (`qd_score_offset`, which never decreases). On point-omni the fitness lies
# in [50, 100], so all three print `True`.

# %%
summary = {
    "seconds": time.perf_counter() - start,
    "coverage": [rows[0]["coverage_frac"], rows[-1]["coverage_frac"]],
    "qd_score": [rows[0]["qd_score"], rows[-1]["qd_score"]],
    "generation_0_equal": generation_0_equal,
    "archive_equal": archive_equal,
    "status_equal": status_equal,
}
print("summary:", json.dumps(summary))
