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
# # 03 · PGA-MAP-Elites, one generation at a time, against MAP-Elites
#
# **What you will learn.** One generation of PGA-MAP-Elites, each line one
# call into `bdlab.algorithms.Algorithm`, checked against `step()`; then
# PGA-ME against MAP-Elites on the same budget, and what each operator (GA,
# PG, the greedy actor) contributed (thesis Fig. 4.3).
#
# | PGA-ME generation | call |
# | --- | --- |
# | Algorithm 4: $n_{crit}$ TD3 steps of critic and greedy actor | `train_critic(g)` |
# | the greedy actor $\pi_{\phi_c}$ joins the offspring | `greedy(trained, 1)` |
# | Algorithm 1, lines 6-8: selection, Iso+LineDD | `select`, `select`, `ga` |
# | selection, Algorithm 3: PG variation | `select`, `pg` |
# | Algorithm 1, lines 9-17: evaluate, add | `evaluate`, `add` |
#
# Notebook 01 walked Algorithm 1, notebook 02 the critic step and the PG
# variation: here they come together.

# %%
import time

start = time.perf_counter()  # the notebook's clock (summary["seconds"])

# %% tags=["parameters"]
task: str = "point-omni"  # 'point-omni' (1-2 min at 'teach'), 'walker' (about 3 min), 'ant-omni' (slow: 4 300 episodes of 1 000 steps, about 12 min on 2 idle cores, an hour on busy ones)
budget: str = "teach"  # budget preset: 'teach' (2000 evaluations, 100 critic steps, 10 PG steps), 'demo' (the reports' 300 critic and 50 PG steps, several times slower) or 'smoke' (CI)
seed: int = 0  # root of the seed tree

# %%
import json

import matplotlib.pyplot as plt
import numpy as np

from bdlab import seeding
from bdlab.algorithms import Algorithm, offspring_split
from bdlab.config import make_config
from bdlab.metrics import operator_counts
from bdlab.plotting import plot_archive, plot_curves
from bdlab.render import select_cells, show_elites
from bdlab.runner import generations

algos = ("me", "pga-me")
configs = {a: make_config(budget, task=task, algo=a, seed=seed) for a in algos}
config = configs["pga-me"]
rl = config.rl
split = offspring_split(config, config.generation_size())
n_greedy, n_ga, n_pg = split[:3]  # greedy actors, GA and PG offspring
print(f"a generation: {n_greedy} greedy + {n_ga} GA + {n_pg} PG offspring")
print(f"n_crit = {rl.critic_steps}, n_grad = {rl.pg_steps}")
assert n_greedy + n_ga + n_pg == config.generation_size() and n_greedy == 1
if task != "point-omni":
    print(f"note: 'You should see' is written for point-omni; {task!r} differs")

# %% [markdown]
# **You should see** 1 + 49 + 50 offspring (asserted) and $n_{crit} = 100$,
# $n_{grad} = 10$, a third and a fifth of the thesis's 300 and 50. Two runs
# from the same config: `hand`, stepped by hand, and `api`, by `step()`.

# %%
hand, api = Algorithm(config), Algorithm(config)
hand.step()
api.step()
g = 1

# %% [markdown]
# ## Algorithm 4: train the critic and the greedy actor
#
# $n_{crit}$ times: sample $N$ transitions, then
#
# $$y \leftarrow r + \gamma \min_{i=1,2} Q_{\theta'_i}(s', \pi_{\phi'_c}(s') +
# \epsilon), \qquad \theta_i \leftarrow \arg\min_{\theta_i} \frac{1}{N}
# \sum_n (y_n - Q_{\theta_i}(s_n, a_n))^2$$
#
# and every $d$-th step the greedy actor's and the target networks' steps
# (02 did them by hand). `train_critic(g)` returns the critic, the greedy
# actor as a genome and the training's mean diagnostics.

# %%
trained = hand.train_critic(g)
print({k: round(v, 4) for k, v in trained.learning.items()})

# %% [markdown]
# **You should see** a mean critic loss below 02's first step's (near 2) and
# a mean $Q_1$ of the order of the immediate reward, 1.

# %% [markdown]
# ## The greedy actor joins the offspring
#
# $\pi_{\phi_c}$, trained to maximise $Q_{\theta_1}(s, \pi_{\phi_c}(s))$, is
# offered to the archive like any offspring.

# %%
greedy = hand.greedy(trained, n_greedy)
assert greedy.shape == (n_greedy, hand.shape.n_params)

# %% [markdown]
# ## Selection and Iso+LineDD (Algorithm 1, lines 6-8)
#
# $$\phi_i, \phi_j \sim \mathcal{U}(\mathcal{X}), \qquad \hat\phi = \phi_i +
# \sigma_1 \mathcal{N}(\mathbf{0}, I) + \sigma_2 (\phi_j - \phi_i)
# \mathcal{N}(0, 1)$$
#
# in the order `ask()` draws them: GA parents, second parents, PG parents.

# %%
select = seeding.generator(seed, "selection", g)
mutate = seeding.generator(seed, "variation", g)
ga_parents = hand.select(n_ga, select)
others = hand.select(n_ga, select)
ga = hand.ga(ga_parents, others, mutate)
assert ga.shape == (n_ga, hand.shape.n_params)  # the GA half of the generation

# %% [markdown]
# ## Selection and PG variation (Algorithm 3)
#
# $$\hat\phi \leftarrow \phi; \quad n_{grad} \text{ times: } \hat\phi \leftarrow
# \hat\phi + \alpha \frac{1}{N} \sum \nabla_{\hat\phi} \pi_{\hat\phi}(s)\,
# \nabla_a Q_{\theta_1}(s, a)\big|_{a = \pi_{\hat\phi}(s)}$$
#
# `pg_goals`, the descriptors a BD-aware critic is conditioned on (04), is
# None: PGA-ME's critic knows no descriptor.

# %%
pg_parents = hand.select(n_pg, select)
goals = hand.pg_goals(pg_parents)
pg = hand.pg(pg_parents, goals, trained.critic, g)
assert goals is None and pg.shape == (n_pg, hand.shape.n_params)

# %% [markdown]
# ## Evaluate and add (Algorithm 1, lines 9-17)

# %%
genomes = np.concatenate([greedy, ga, pg])
operators = np.array(["greedy"] * n_greedy + ["ga"] * n_ga + ["pg"] * n_pg)
results = hand.evaluate(genomes, g)
status = hand.add(genomes, results)
counts = operator_counts(status, operators)
generation_1_fitness = {
    op: float(results.fitness[operators == op].mean()) for op in ("greedy", "ga", "pg")
}
print(counts)
print({op: round(f, 1) for op, f in generation_1_fitness.items()}, "(mean fitness)")

# %% [markdown]
# **You should see** the PG offspring's mean fitness far below the GA's
# (asserted at the defaults), near 50: the young critic sends them to full
# thrust, as in 02, far out, where they still fill a few new cells.

# %% [markdown]
# ## Check: the hand-made generation equals `step()`'s
#
# `api.step()`, once, must give the same archive, replay buffer and counts.

# %%
row = api.step()
generation_equal = bool(
    np.array_equal(api.archive.genomes, hand.archive.genomes)
    and np.array_equal(api.archive.fitness, hand.archive.fitness)
    and len(api.buffer) == len(hand.buffer)
)
counts_equal = all(row[k] == v for k, v in counts.items())
assert generation_equal, "the hand-made generation's archive differs from step()'s"
assert counts_equal, "the hand-made operator counts differ from step()'s metrics row"
print("generation 1 by hand == step():", generation_equal, "; counts:", counts_equal)
hand.close()

# %% [markdown]
# ## PGA-ME against MAP-Elites
#
# On point-omni the project's reports find PGA-ME *losing* to MAP-Elites
# with the thesis's critic: PG offspring cost episodes like any other, the GA
# alone fills this 2-D space fast, and a BD-unaware critic pulls every PG
# offspring towards the fittest behaviour, standing still, where the cells
# are full
# ([docs/results.md](../docs/results.md#contrastive_only-on-point-omni-demo-make-demo)).
# At `teach` the critic starts weak: watch what that does. `api` continues
# through `ask` / `evaluate` / `tell`, keeping each operator's offspring;
# MAP-Elites runs the same budget from the same seed.

# %%
landed = {}  # per operator, one (evaluations, fitness, descriptors) per generation
for op in ("ga", "pg", "greedy"):
    mine = operators == op  # generation 1, made by hand above
    landed[op] = [(api.evaluations, results.fitness[mine], results.descriptors[mine])]
for _ in generations(api):
    offspring = api.ask()
    results = api.evaluate(offspring.genomes, offspring.generation)
    api.tell(offspring, results)
    for op in landed:
        mine = offspring.operators == op
        landed[op].append(
            (api.evaluations, results.fitness[mine], results.descriptors[mine])
        )
me = Algorithm(configs["me"])
for _ in generations(me):
    me.step()
runs = {"me": me, "pga-me": api}
for run in runs.values():
    run.close()
parts = ("time_evaluation_s", "time_critic_s", "time_variation_s")
seconds = {
    algo: sum(r[p] for r in run.rows for p in parts) for algo, run in runs.items()
}
qd_score = {algo: run.rows[-1]["qd_score"] for algo, run in runs.items()}
coverage = {algo: run.rows[-1]["coverage_frac"] for algo, run in runs.items()}
print({algo: round(q) for algo, q in qd_score.items()}, "(QD-score)")
print({algo: round(t, 1) for algo, t in seconds.items()}, "(seconds)")
fig, axes = plt.subplots(1, 3, figsize=(14, 3.4))
curves = ("qd_score", "coverage_frac", "median_fitness")
plot_curves({algo: run.rows for algo, run in runs.items()}, axes, keys=curves)
fig.tight_layout()
plt.show()

# %% [markdown]
# **You should see** not the reports' loss: at this budget PGA-ME ends
# slightly *ahead* in QD-score (a few per cent, which moves between CPU
# models; the test asserts the order at the defaults), as on seeds 1 and 2,
# in many times MAP-Elites' seconds (critic training and PG steps). Below:
# where the lead comes from, the weak critic's mistake.

# %% [markdown]
# ## What each operator contributed (thesis Fig. 4.3)
#
# New cells and improvements of PGA-ME's offspring per operator, summed over
# the run; and what MAP-Elites' GA made.

# %%
rows = api.rows[1:]
evals = [r["evaluations"] for r in rows]
fig, axes = plt.subplots(1, 2, figsize=(11, 3.4))
for ax, kind in zip(axes, ("new_cells", "improvements"), strict=True):
    for op in ("ga", "pg", "greedy"):
        ax.plot(evals, np.cumsum([r[f"{op}_{kind}"] for r in rows]), label=op)
    ax.set(xlabel="evaluations", ylabel=f"cumulative {kind.replace('_', ' ')}")
axes[0].legend()
fig.tight_layout()
plt.show()
contributed = {}  # (algo, op) -> candidates, new cells, improvements over the run
for algo, run in runs.items():
    for op in ("ga", "pg", "greedy") if algo == "pga-me" else ("ga",):
        made = {k: sum(r[f"{op}_{k}"] for r in run.rows[1:]) for k in ("candidates", "new_cells", "improvements")}  # fmt: skip
        contributed[f"{algo} {op}"] = made
print(contributed)

# %% [markdown]
# **You should see** PGA-ME's GA make more new cells and improvements than PG
# (asserted at the defaults) from about as many offspring; PG's new cells
# all come early: as the thesis (section 3.1.1) reports, PG adds to the
# archive at the beginning, the GA all along.
#
# ## Where the PG offspring land
#
# The mean fitness of each operator's offspring, generation by generation:

# %%
for op, entries in landed.items():
    plt.plot([e for e, _, _ in entries], [f.mean() for _, f, _ in entries], label=op)
plt.gca().set(xlabel="evaluations", ylabel="mean fitness of the offspring")
plt.legend()
plt.show()
later_fitness = {  # mean offspring fitness from generation 2 on, per operator
    op: float(np.mean([f.mean() for _, f, _ in entries[1:]]))
    for op, entries in landed.items()
}

# %% [markdown]
# **You should see** the PG offspring's fitness near 50 in generation 1
# only, then *above* the GA's (asserted at the defaults): the critic has
# learned that thrust costs fitness and pulls every PG offspring towards the
# centre, where the cells are full, so PG's new cells stop.
#
# Finally the two archives on one colour scale, with the greedy actor's final
# positions, the "greedy path" of the thesis's section 3.1.1:

# %%
spec = api.task  # the descriptor's names, units and raw bounds
named = zip(spec.descriptor_names, spec.descriptor_units, strict=False)
labels = tuple(f"{n} ({u})" if u else n for n, u in named)[:2]
bounds = tuple(zip(spec.descriptor_low, spec.descriptor_high, strict=True))
elites = np.concatenate([run.archive.fitness[run.archive.filled] for run in runs.values()])  # fmt: skip
style = {"labels": labels, "bounds": bounds, "vmin": elites.min(), "vmax": elites.max()}
fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.3))
plot_archive(me.archive, ax=axes[0], title="MAP-Elites", **style)
plot_archive(api.archive, ax=axes[1], title="PGA-ME + greedy path", **style)
path = np.concatenate([d for _, _, d in landed["greedy"]])
axes[1].plot(*path.T, "r.-", lw=0.8, ms=4)
fig.tight_layout()
plt.show()

# %% [markdown]
# **You should see** MAP-Elites' archive as a blob around the centre and
# PGA-ME's as a similar blob plus isolated, unfit cells at the edges of the
# box: generation 1's full-thrust offspring and their GA children, PGA-ME's
# lead at this budget. The greedy path starts at the edge and ends, from
# generation 3 on, at the centre.

# %% [markdown]
# ## Exercise
#
# From `api.rows`, compute for the GA and for PG the new cells and the
# improvements *per offspring* over the run. Is a PG offspring worth more or
# less than a GA offspring for coverage? For the QD-score?

# %% jupyter={"source_hidden": true}
# Answer
for op in ("ga", "pg"):
    made = sum(r[f"{op}_candidates"] for r in api.rows)
    new = sum(r[f"{op}_new_cells"] for r in api.rows) / made
    better = sum(r[f"{op}_improvements"] for r in api.rows) / made
    print(f"{op}: {new:.3f} new cells and {better:.3f} improvements per offspring")

# %% [markdown] jupyter={"source_hidden": true}
# **Answer.** A GA offspring fills about 0.03 new cells and makes about 0.19
# improvements, a PG offspring about 0.01 and 0.05, at many times its
# seconds: fitter after generation 1, but where the archive is full.

# %% [markdown]
# ## Watch the behaviours
#
# PGA-ME's fittest elite, and the one whose cell lies farthest from it.

# %%
best = select_cells(api.archive, "best")[0]
filled = np.flatnonzero(api.archive.filled)
gaps = np.linalg.norm(api.archive.centroids[filled] - api.archive.centroids[best], axis=1)  # fmt: skip
plays = show_elites(api, [best, int(filled[gaps.argmax()])])

# %% [markdown]
# **You should see** the fittest elite sit still near the centre, and the
# farthest fly out to a corner or an edge, far less fit: most likely a
# descendant of generation 1's full-thrust PG offspring.

# %%
summary = {
    "seconds": time.perf_counter() - start,
    "qd_score": qd_score, "coverage": coverage, "run_seconds": seconds,
    "generation_1_fitness": generation_1_fitness, "later_fitness": later_fitness,
    "contributed": contributed,
    "generation_equal": generation_equal, "counts_equal": counts_equal,
}  # fmt: skip
print("summary:", json.dumps(summary))
