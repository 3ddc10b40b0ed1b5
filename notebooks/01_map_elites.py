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
# We make generations 0 and 1 by hand, check them against `Algorithm.step()`
# from the same seed, then let `step()` spend the budget. Every computation is
# a call into `bdlab`; the notebook orchestrates, checks and plots. In all six
# notebooks the "You should see" lines are for point-omni at `teach`.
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
from bdlab.plotting import plot_archive, plot_curves
from bdlab.render import select_cells, show_elites
from bdlab.runner import generations

config = make_config(budget, task=task, algo="me", seed=seed)
K = config.batch_size  # the generation size of Algorithm 1
print(f"{config.evaluations} evaluations, {config.initial_population} initial, K = {K}")
if task != "point-omni":
    print(f"note: 'You should see' is written for point-omni; {task!r} differs")

# %% [markdown]
# ## Line 1: an empty CVT archive
#
# The behaviour space $\mathcal{B} = [0, 1]^2$ (the task's descriptor, rescaled)
# is cut into `n_cells` Voronoi cells around centroids $c_1, \dots, c_k$ spread
# by k-means: $\text{cell}(b) = \arg\min_j \lVert b - c_j \rVert$.

# %%
hand = Algorithm(config)  # the run we make by hand, line by line
print(f"policy: {hand.shape.layer_sizes}, {hand.shape.n_params} parameters")
print(f"archive: {hand.archive.n_cells} cells, {hand.archive.filled_cells} filled")
assert (hand.archive.n_cells, hand.archive.filled_cells) == (config.n_cells, 0)
spec = hand.task  # the descriptor's names, units and raw bounds, for the plots
bounds = tuple(zip(spec.descriptor_low, spec.descriptor_high, strict=True))
units = spec.descriptor_units or ("",) * spec.descriptor_dim
named = zip(spec.descriptor_names, units, strict=True)
labels = (*[f"{n} ({u})" if u else n for n, u in named], "fitness")[:2]  # 1-D: fitness

# %% [markdown]
# **You should see** 256 cells, 0 filled (asserted), and an MLP 4-128-128-2
# of 17 410 parameters: that vector is the genome $\phi$ MAP-Elites mutates.

# %% [markdown]
# ## Line 2: random solutions
#
# $$\phi_1, \dots, \phi_{K_0} \leftarrow random\_solutions(\Phi, K_0)$$

# %%
offspring = hand.initial_population()
print(offspring.genomes.shape, set(offspring.operators))
assert offspring.genomes.shape == (config.initial_population, hand.shape.n_params)

# %% [markdown]
# **You should see** `(200, 17410)` (asserted), all from the operator `'random'`.

# %% [markdown]
# ## Evaluate: fitness and descriptor
#
# $$f_i, b_i \leftarrow evaluate(\phi_i, F, \xi)$$
#
# One episode per genome. On point-omni the fitness is
# $F(\phi) = \sum_{t=0}^{T-1} \left(1 - 0.25\,\lVert a_t \rVert^2\right)$ (at
# most $T = 100$: thrust costs fitness) and the descriptor
# $\xi(\phi) = p_T$ is the final position, rescaled to $[0, 1]^2$.

# %%
results = hand.evaluate(offspring.genomes, 0)
print(f"fitness {results.fitness.min():.1f} .. {results.fitness.max():.1f}")

# %% [markdown]
# **You should see** fitness close to the maximum of 100: random policies
# thrust little and end near the centre.
#
# **cell(b) by hand**, by brute force, against the archive's `index_of`:

# %%
centroids = hand.archive.centroids  # (n_cells, d)
squared = ((results.descriptors[:, None, :] - centroids[None, :, :]) ** 2).sum(axis=2)
cells = squared.argmin(axis=1)  # cell(b) = argmin_j ||b - c_j||
cell_equal = bool(np.array_equal(cells, hand.archive.index_of(results.descriptors)))
assert cell_equal, "the hand-made cell(b) differs from Archive.index_of"
print(f"cell(b) by hand == index_of: {cell_equal}")

# %% [markdown]
# ## Lines 10-17: add to the archive
#
# For each candidate, with $c = \text{cell}(b_i)$:
#
# $$\mathcal{X}[c] \leftarrow \hat\phi_i \quad \text{if } \mathcal{X}[c]
# \text{ is empty or } f_i > f_{in\_archive}$$
#
# otherwise the candidate is dropped. We apply the rule by hand, candidate
# after candidate, to a copy of the archive, and check `add`'s statuses.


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


archive = hand.archive  # empty: generation 0 is added now
expected, best = add_by_hand(archive.filled, archive.fitness, cells, results.fitness)
status = hand.add(offspring.genomes, results)
same_status = np.array_equal(status, expected)
add_equal = bool(same_status and np.array_equal(archive.fitness, best))
assert add_equal, "the hand-made add rule differs from Archive.add"
print({name: int((status == code).sum()) for code, name in STATUS_NAMES.items()})
generation_0 = hand.archive.genomes.copy()
plot_archive(hand.archive, title="generation 0", labels=labels, bounds=bounds)
plt.show()

# %% [markdown]
# **You should see** far fewer new cells than candidates: random policies
# crowd the central cells, where only the fittest survives (local competition).

# %% [markdown]
# ## Generation 1, line 6: selection
#
# $$\phi_1, \dots, \phi_K \leftarrow selection(\mathcal{X}), \qquad
# \phi_i \sim \mathcal{U}(\{\text{filled cells}\})$$
#
# Uniform, with replacement, from the seed tree's stream
# `(seed, "selection", g)`; variation draws from `(seed, "variation", g)`.

# %%
g = 1
select = seeding.generator(seed, "selection", g)
mutate = seeding.generator(seed, "variation", g)
parents = hand.select(K, select)

# %% [markdown]
# ## Line 8: variation (Iso+LineDD)
#
# A second parent $\phi_j$ per offspring, drawn the same way, then
#
# $$\hat\phi = \phi_i + \sigma_1 \mathcal{N}(\mathbf{0}, I) + \sigma_2 (\phi_j
# - \phi_i) \mathcal{N}(0, 1)$$
#
# with $\sigma_1$ = `variation.sigma_iso` = 0.005 and $\sigma_2$ =
# `variation.sigma_line` = 0.05.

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
phi = hand.archive.genomes[parents]  # (K, n_params): every phi_i
step = np.linalg.norm(children - phi, axis=1)  # |phi_hat - phi_i|
gap = np.linalg.norm(hand.archive.genomes[others] - phi, axis=1)  # |phi_j - phi_i|
print(f"median step {np.median(step):.2f}, parents' distance {np.median(gap):.2f}")

# %% [markdown]
# **You should see** the step far shorter than the distance between the
# parents: the isotropic term has length about $\sigma_1 \sqrt{17\,410}
# \approx 0.66$, the line term a few per cent of $\phi_j - \phi_i$. An
# offspring is a close copy of its parent.

# %% [markdown]
# ## Lines 9-17: evaluate and add the offspring

# %%
results_1 = hand.evaluate(children, g)
status_1 = hand.add(children, results_1)
counts = {name: int((status_1 == code).sum()) for code, name in STATUS_NAMES.items()}
print(counts)

# %% [markdown]
# **You should see** mostly rejections: close copies of central policies land
# in cells that are already full.

# %% [markdown]
# ## Check: the hand-made generations equal `step()`'s
#
# `Algorithm.step()` is `ask()` (the lines above), `evaluate`, `tell` (`add`
# and the metrics row). A second `Algorithm`, stepped twice, must agree.

# %%
api = Algorithm(config)
api.step()  # generation 0
generation_0_equal = bool(np.array_equal(api.archive.genomes, generation_0))
row = api.step()  # generation 1
archive_equal = bool(
    np.array_equal(api.archive.genomes, hand.archive.genomes)
    and np.array_equal(api.archive.fitness, hand.archive.fitness)
)
made = (row["ga_new_cells"], row["ga_improvements"])  # step()'s metrics row
status_equal = made == (counts["new"], counts["improved"])
assert generation_0_equal, "generation 0 by hand differs from step()'s"
assert archive_equal, "generation 1 by hand differs from step()'s"
assert status_equal, f"the hand counts {counts} differ from step()'s row {row}"
print("generation 0 and 1 by hand == step():", generation_0_equal, archive_equal)
hand.close()

# %% [markdown]
# **You should see** `True True` (asserted): `step()` is nothing but these lines.

# %% [markdown]
# ## The rest of the budget
#
# `step()` repeats generation 1's lines until the budget is spent. Two numbers
# summarise an archive: its **coverage**, the filled fraction of the cells,
# and its **QD-score**, $\text{QD} = \sum_{c \text{ filled}} f_c$.

# %%
for _ in generations(api):
    api.step()
rows = api.rows
api.close()
fig, axes = plt.subplots(1, 3, figsize=(14, 3.5))
plot_curves({"me": rows}, axes, keys=("coverage_frac", "qd_score", "median_fitness"))
fig.tight_layout()
plot_archive(api.archive, title="final archive", labels=labels, bounds=bounds)
plt.show()
print(f"QD-score {rows[0]['qd_score']:.0f} -> {rows[-1]['qd_score']:.0f}")

# %% [markdown]
# **You should see** coverage and QD-score rise (`tests/test_notebooks.py`
# asserts both at the defaults), fast at first, while the median elite
# fitness drifts down: the new cells lie further out, and reaching them
# takes thrust. The edges of the box ($\pm 4$ m) stay empty at 2 000
# evaluations.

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
# **Answer.** Lines 10-17 only fill or replace, so coverage never decreases;
# a replacement needs $f_i > f_{in\_archive}$, so a cell's fitness only
# rises; but a *new* cell with a negative fitness lowers the QD-score. Hence
# QDax's per-task offset that makes every fitness positive
# (`qd_score_offset`). On point-omni the fitness lies in [50, 100]: all three
# print `True`.

# %% [markdown]
# ## Watch the behaviours
#
# An archive cell is a coloured dot; its elite is a policy.
# `bdlab.render.rollout(run, cell)` replays its episode (on point-omni the
# very one that earned the cell: asserted), here for the fittest elite of
# three distant regions (`select_cells(archive, 3)`).


# %%
plays = show_elites(api, select_cells(api.archive, 3))
replay_equal = spec.stochastic or all(  # a stochastic task's replay is a fresh draw
    p.fitness == p.recorded_fitness
    and np.array_equal(p.descriptor, p.recorded_descriptor)
    for p in plays
)
assert replay_equal, "a replayed elite's fitness or descriptor is not the archive's"

# %% [markdown]
# **You should see** the fittest elite barely move from the centre, the
# others drift from the start (the cross) to their own cell, less fit for the
# thrust: one archive, different behaviours, each the best for its place.
#
# **Explore.** Set `watch_x` and `watch_y` to a point of the final archive
# plot (0 is its left or bottom edge, 1 its right or top) and rerun this
# cell: it replays the elite of the filled cell nearest that point.

# %%
filled = np.flatnonzero(api.archive.filled)
point = np.array([watch_x, watch_y])[: spec.descriptor_dim]
gaps = np.linalg.norm(api.archive.centroids[filled, : len(point)] - point, axis=1)
near = filled[np.argmin(gaps)]
print(f"the filled cell nearest {point.tolist()}: cell {near}")
watched = show_elites(api, [int(near)], frames=3)

# %%
summary = {
    "seconds": time.perf_counter() - start,
    "coverage": [rows[0]["coverage_frac"], rows[-1]["coverage_frac"]],
    "qd_score": [rows[0]["qd_score"], rows[-1]["qd_score"]],
    "cell_equal": cell_equal, "add_equal": add_equal, "ga_equal": ga_equal,
    "generation_0_equal": generation_0_equal, "archive_equal": archive_equal,
    "status_equal": status_equal, "replay_equal": replay_equal,
}  # fmt: skip
print("summary:", json.dumps(summary))
