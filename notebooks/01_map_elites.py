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
# checks and plots. The "You should see" lines are written for point-omni
# at `teach`; with another `task` the cells print a note, and the numbers
# and pictures differ.
#
# > **Where bdlab differs from the thesis's text.**
# > (1) The first generation is `initial_population` random genomes, more
# > than the $K$ = `batch_size` of later generations (as PGA-ME's code).
# > (2) Iso+LineDD's line coefficient $\mathcal{N}(0, 1)$ is drawn once per
# > weight matrix and bias of each offspring (PGA-ME's code,
# > `variation.line_per_tensor`), where the formula draws one per offspring
# > (QDax's). (3) $\sigma_1$ and $\sigma_2$ are standard deviations.

# %%
import time

start = time.perf_counter()  # the notebook's clock (summary["seconds"])

# %% tags=["parameters"]
task: str = "point-omni"  # 'point-omni' (about 15 s at 'teach'), 'walker' (about 1.5 min), 'ant-omni' (slow: 2 300 episodes of 1 000 steps, about 6 min on 2 idle cores, 30 on busy ones)
budget: str = "teach"  # budget preset: 'teach' (2000 evaluations, 256 cells) or 'smoke' (CI: 60 evaluations)
seed: int = 0  # root of the seed tree
watch_x: float = 0.9  # the end: replay the elite nearest this point of the archive plot (first descriptor, in [0, 1])
watch_y: float = 0.5  # ... and second descriptor, in [0, 1]

# %%
import copy
import json

import matplotlib.pyplot as plt
import numpy as np

from bdlab import seeding
from bdlab.algorithms import Algorithm
from bdlab.archive import IMPROVED, NEW, REJECTED, STATUS_NAMES
from bdlab.config import make_config
from bdlab.plotting import plot_archive
from bdlab.render import select_cells, show_elites
from bdlab.runner import generations

config = make_config(budget, task=task, algo="me", seed=seed)
K = config.batch_size  # the generation size of Algorithm 1
print(
    f"budget {budget!r}: {config.evaluations} evaluations, initial population "
    f"{config.initial_population}, K = {K} offspring per generation, "
    f"{config.n_cells} cells"
)
if task != "point-omni":
    print(
        f"note: the 'You should see' lines below are written for point-omni; on "
        f"{task!r} the shapes, numbers and pictures differ"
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
assert (hand.archive.n_cells, hand.archive.filled_cells) == (config.n_cells, 0)
spec = hand.task  # the descriptor's names, units and raw bounds, for the plots
bounds = tuple(zip(spec.descriptor_low, spec.descriptor_high, strict=True))
names = [
    f"{n} ({u})" if u else n
    for n, u in zip(
        spec.descriptor_names,
        spec.descriptor_units or [""] * spec.descriptor_dim,
        strict=True,
    )
]
labels = (names[0], names[1] if len(names) > 1 else "fitness")

# %% [markdown]
# **You should see** an archive of `n_cells` cells (256 at `teach`) with 0
# filled (the cell asserts both), and a policy of 17 410 parameters (an MLP
# 4-128-128-2 on point-omni: $4 \cdot 128 + 128 + 128 \cdot 128 + 128 + 128
# \cdot 2 + 2$): that vector is the genome $\phi$ that MAP-Elites mutates.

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
assert offspring.genomes.shape == (config.initial_population, hand.shape.n_params)

# %% [markdown]
# **You should see** `(200, 17410)` on point-omni at `teach`
# (`initial_population` genomes, one row each; the cell asserts the shape),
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
# **You should see** fitness close to the maximum of 100 and descriptors
# well inside $[0, 1]$: random policies thrust little, in random
# directions, and end near the centre (0.5, 0.5); the further out, the more
# thrust it took and the lower the fitness (left plot below).
#
# **cell(b) by hand.** The nearest centroid of each descriptor, by brute
# force, against the archive's `index_of` (a k-d tree):

# %% [markdown]
# %%
centroids = hand.archive.centroids  # (n_cells, d)
squared = ((results.descriptors[:, None, :] - centroids[None, :, :]) ** 2).sum(axis=2)
cells = squared.argmin(axis=1)  # cell(b) = argmin_j ||b - c_j||
cell_equal = bool(np.array_equal(cells, hand.archive.index_of(results.descriptors)))
assert cell_equal, "the hand-made cell(b) differs from Archive.index_of"
print(
    f"cell(b) by hand == index_of: {cell_equal}; {len(np.unique(cells))} distinct cells"
)

# %% [markdown]
# ## Lines 10-17: add to the archive
#
# For each candidate, with $c = \text{cell}(b_i)$:
#
# $$\mathcal{X}[c] \leftarrow \hat\phi_i \quad \text{if } \mathcal{X}[c]
# \text{ is empty or } f_i > f_{in\_archive}$$
#
# otherwise the candidate is dropped. `add` returns each candidate's status.
# We first apply the rule by hand, candidate after candidate, to a copy of
# the archive's fitness table, and check that `add` gives the same statuses
# and the same elites' fitness.


# %%
def add_by_hand(filled, best, cells, fitness):
    """Lines 10-17 on copies of the archive's (filled, fitness) arrays: the
    status of each candidate, in order."""
    filled, best, status = filled.copy(), best.copy(), []
    for c, f in zip(cells, fitness, strict=True):
        if not filled[c] or f > best[c]:
            status.append(IMPROVED if filled[c] else NEW)
            filled[c], best[c] = True, f
        else:
            status.append(REJECTED)
    return np.array(status), best


expected, best = add_by_hand(
    hand.archive.filled, hand.archive.fitness, cells, results.fitness
)
status = hand.add(offspring.genomes, results)
add_equal = bool(
    np.array_equal(status, expected) and np.array_equal(hand.archive.fitness, best)
)
assert add_equal, "the hand-made add rule differs from Archive.add"
print({name: int((status == code).sum()) for code, name in STATUS_NAMES.items()})
print(f"filled cells: {hand.archive.filled_cells} of {hand.archive.n_cells}")
generation_0 = hand.archive.genomes.copy()

fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.2))
points = axes[0].scatter(*results.descriptors.T, c=results.fitness, s=8)
axes[0].set(
    xlim=(0, 1), ylim=(0, 1), xlabel=f"{labels[0]}, normalised", ylabel=f"{labels[1]}, normalised",
    title="where the random policies end",
)  # fmt: skip
fig.colorbar(points, ax=axes[0], label="fitness")
plot_archive(
    hand.archive,
    ax=axes[1],
    title="archive after generation 0",
    labels=labels,
    bounds=bounds,
)
fig.tight_layout()
plt.show()

# %% [markdown]
# **You should see** the hand-made rule agree with `add` (the cell asserts
# it), and far fewer new cells than candidates, with many rejections: many
# random policies end in the same central cells, where only the fittest
# survives (local competition), so 200 policies fill only a small part of the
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
# **You should see** $K$ parents (100 at `teach`) drawn from fewer distinct
# cells than are filled: with replacement, some cells are drawn several
# times and some not at all.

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
by_hand = copy.deepcopy(mutate)  # the same stream, for the hand-made offspring
children = hand.ga(parents, others, mutate)
v = config.variation
# one offspring by hand: the isotropic noise of all K is drawn first, then
# one line coefficient per weight matrix and bias of each offspring
n_params = hand.shape.n_params
sizes = hand.shape.tensor_sizes if v.line_per_tensor else [n_params]
iso = by_hand.normal(0.0, v.sigma_iso, size=(K, n_params))
line = np.repeat(by_hand.normal(0.0, v.sigma_line, size=(K, len(sizes))), sizes, axis=1)
phi_i, phi_j = hand.archive.genomes[parents[0]], hand.archive.genomes[others[0]]
child = (phi_i + iso[0] + line[0] * (phi_j - phi_i)).astype(np.float32)
ga_equal = bool(np.array_equal(child, children[0]))
assert ga_equal, "the hand-made Iso+LineDD offspring differs from Algorithm.ga's"
print(f"offspring 0 by hand == ga(): {ga_equal}")
print(f"sigma_1 = {v.sigma_iso}, sigma_2 = {v.sigma_line}")
step = np.linalg.norm(children - hand.archive.genomes[parents], axis=1)
gap = np.linalg.norm(
    hand.archive.genomes[others] - hand.archive.genomes[parents], axis=1
)
print(
    f"|phi_hat - phi_i|: median {np.median(step):.2f} (|phi_j - phi_i|: median {np.median(gap):.2f})"
)

# %% [markdown]
# **You should see** the hand-made offspring equal `ga()`'s (the cell
# asserts it), and a median step of about one against a median distance
# between the two parents more than ten times larger: the isotropic term has
# length about $\sigma_1 \sqrt{17\,410} \approx 0.66$, the line term moves
# the offspring a few per cent of the way towards $\phi_j$. Both are small:
# an offspring is a close copy of its parent.

# %% [markdown]
# ## Lines 9-17: evaluate and add the offspring

# %%
results_1 = hand.evaluate(children, g)
status_1 = hand.add(children, results_1)
counts = {name: int((status_1 == code).sum()) for code, name in STATUS_NAMES.items()}
print(counts)
print(f"filled cells: {hand.archive.filled_cells}")

# %% [markdown]
# **You should see** mostly rejections, a few new cells and some
# improvements: close copies of central policies mostly land in cells that
# are already full.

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
for _ in generations(api):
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
plot_archive(
    api.archive,
    title=f"final archive, {evals[-1]} evaluations",
    labels=labels,
    bounds=bounds,
)
plt.show()
print(
    f"coverage {rows[0]['coverage_frac']:.3f} -> {rows[-1]['coverage_frac']:.3f}, "
    f"QD-score {rows[0]['qd_score']:.0f} -> {rows[-1]['qd_score']:.0f}"
)

# %% [markdown]
# **You should see** coverage and QD-score rise (`tests/test_notebooks.py`
# asserts that both do at the defaults), fast at first and then
# slower, while the median elite fitness drifts down a little: the new cells
# lie further from the centre, where reaching them takes thrust, and thrust
# costs fitness. The final archive is a blob around the centre; the edges of
# the box ($x, y = \pm 4$ m) stay empty at 2 000 evaluations.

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
# **You should see** a handful of new cells per generation at most, and
# improvements falling over the run: most GA offspring are rejected, and
# ever more of them as the archive fills.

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

# %% [markdown]
# ## Watch the behaviours
#
# An archive cell is a coloured dot; its elite is a policy.
# `bdlab.render.rollout(run, cell)` replays the elite's episode with
# rendering on (point-omni is deterministic: the replay is the very episode
# that earned the cell, and the cell asserts that its fitness and descriptor
# are the archive's). `select_cells(archive, 3)` splits the filled cells into
# three distant regions and takes the fittest elite of each.


# %%
plays = show_elites(api, select_cells(api.archive, 3))
replay_equal = (
    all(
        p.fitness == p.recorded_fitness
        and np.array_equal(p.descriptor, p.recorded_descriptor)
        for p in plays
    )
    or spec.stochastic
)  # a stochastic task's replay is a fresh draw (bdlab.render)
assert replay_equal, (
    "a replayed elite's fitness or descriptor differs from the archive's"
)

# %% [markdown]
# **You should see** on point-omni one elite that barely moves from the
# centre (the fittest: hardly any thrust, fitness near 100) and others that
# drift away from the start (the cross) to their own cell, a little less fit
# for the thrust it took: one archive, different behaviours, each the best
# found for its place.
#
# **Explore.** Pick a point of the final archive plot above, set `watch_x`
# and `watch_y` (normalised: 0 is the plot's left or bottom edge, 1 its right
# or top; the parameters cell, or `papermill -p watch_x 0.2`) and rerun this
# cell: it replays the elite of the filled cell nearest that point.

# %%
filled = np.flatnonzero(api.archive.filled)
point = np.array([watch_x, watch_y])[: spec.descriptor_dim]
near = filled[
    np.argmin(
        np.linalg.norm(api.archive.centroids[filled, : len(point)] - point, axis=1)
    )
]
where = "the first two descriptors"  # of a descriptor of more than two
if len(point) == spec.descriptor_dim:
    where = spec.describe_descriptor(point)  # in the task's units
print(f"the filled cell nearest {point.tolist()} ({where}): cell {near}")
watched = show_elites(api, [int(near)], frames=3)

# %%
summary = {
    "seconds": time.perf_counter() - start,
    "coverage": [rows[0]["coverage_frac"], rows[-1]["coverage_frac"]],
    "qd_score": [rows[0]["qd_score"], rows[-1]["qd_score"]],
    "cell_equal": cell_equal,
    "add_equal": add_equal,
    "ga_equal": ga_equal,
    "replay_equal": replay_equal,
    "generation_0_equal": generation_0_equal,
    "archive_equal": archive_equal,
    "status_equal": status_equal,
}
print("summary:", json.dumps(summary))
