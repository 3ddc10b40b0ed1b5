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
# call into `bdlab.algorithms.Algorithm`, checked against `step()`; then the
# same budget run by PGA-ME and MAP-Elites, what each operator (GA, PG, the
# greedy actor) contributed (thesis Fig. 4.3), what the PG half costs, why on
# point-omni PGA-ME loses to plain MAP-Elites in the project's reports, and
# why at this notebook's small budget it does not.
#
# | PGA-ME generation | call |
# | --- | --- |
# | Algorithm 4: $n_{crit}$ TD3 steps of critic and greedy actor | `train_critic(g)` |
# | the greedy actor $\pi_{\phi_c}$ joins the offspring | `greedy(trained, 1)` |
# | Algorithm 1, lines 6-8: selection, Iso+LineDD | `select`, `select`, `ga` |
# | selection, Algorithm 3: PG variation | `select`, `pg` |
# | Algorithm 1, lines 9-17: evaluate, add | `evaluate`, `add` |
#
# Notebook 01 walked Algorithm 1 and notebook 02 the critic step and the PG
# variation; here they come together.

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
from bdlab.plotting import plot_archive
from bdlab.render import select_cells, show_elites
from bdlab.runner import generations

configs = {
    algo: make_config(budget, task=task, algo=algo, seed=seed)
    for algo in ("me", "pga-me")
}
config = configs["pga-me"]
rl = config.rl
split = offspring_split(config, config.generation_size())
n_greedy, n_ga, n_pg = split[:3]  # greedy actors, GA and PG offspring
print(
    f"budget {budget!r}: {config.evaluations} evaluations; a generation = {n_greedy} greedy + "
    f"{n_ga} GA + {n_pg} PG offspring; n_crit = {rl.critic_steps}, n_grad = {rl.pg_steps}"
)
assert n_greedy + n_ga + n_pg == config.generation_size() and n_greedy == 1
if task != "point-omni":
    print(
        f"note: the 'You should see' lines below are written for point-omni; on "
        f"{task!r} the numbers and pictures differ"
    )

# %% [markdown]
# **You should see** 1 + 49 + 50 offspring per generation at `teach`
# (PGA-ME's split: the greedy actor, then half of the rest by GA, half by
# PG; the cell asserts that the three make a generation) and
# $n_{crit} = 100$, $n_{grad} = 10$: a third and a fifth of the thesis's 300 and
# 50, so that this notebook runs in minutes (`budget` = 'teach').
#
# Two runs from the same config: `hand`, which we step by hand, and `api`,
# which `step()` runs. Generation 0 is the random initial population (01).

# %%
hand, api = Algorithm(config), Algorithm(config)
hand.step()
api.step()
g = 1
print(
    f"after generation 0: {hand.archive.filled_cells} cells, {len(hand.buffer)} transitions"
)

# %% [markdown]
# ## Algorithm 4: train the critic and the greedy actor
#
# $n_{crit}$ times: sample $N$ transitions, then
#
# $$y \leftarrow r + \gamma \min_{i=1,2} Q_{\theta'_i}(s', \pi_{\phi'_c}(s') +
# \epsilon), \qquad \theta_i \leftarrow \arg\min_{\theta_i} \frac{1}{N}
# \sum_n (y_n - Q_{\theta_i}(s_n, a_n))^2$$
#
# and every $d$-th step a gradient step of the greedy actor up
# $Q_{\theta_1}(s, \pi_{\phi_c}(s))$ and of the target networks (02 did one
# step by hand). `train_critic(g)` returns the critic, the greedy actor as a
# genome and the training's mean diagnostics.

# %%
trained = hand.train_critic(g)
print({k: round(v, 4) for k, v in trained.learning.items()})

# %% [markdown]
# **You should see** a mean critic loss well below the first step's (02
# plotted it step by step: it starts near 2 and falls fast) and a mean
# $Q_1$ of the order of the immediate reward, 1.

# %% [markdown]
# ## The greedy actor joins the offspring
#
# $\pi_{\phi_c}$, the actor TD3 trains to maximise $Q_{\theta_1}(s,
# \pi_{\phi_c}(s))$, is evaluated and offered to the archive like any offspring.

# %%
greedy = hand.greedy(trained, n_greedy)
print(greedy.shape)
assert greedy.shape == (n_greedy, hand.shape.n_params)

# %% [markdown]
# **You should see** `(1, 17410)` (asserted): one policy of the archive's
# architecture.

# %% [markdown]
# ## Selection and Iso+LineDD (Algorithm 1, lines 6-8)
#
# $$\phi_i, \phi_j \sim \mathcal{U}(\mathcal{X}), \qquad \hat\phi = \phi_i +
# \sigma_1 \mathcal{N}(\mathbf{0}, I) + \sigma_2 (\phi_j - \phi_i)
# \mathcal{N}(0, 1)$$
#
# from the streams `(seed, "selection", g)` and `(seed, "variation", g)`, in
# the order `ask()` draws them: GA parents, second parents, then PG parents.

# %%
select = seeding.generator(seed, "selection", g)
mutate = seeding.generator(seed, "variation", g)
ga_parents = hand.select(n_ga, select)
others = hand.select(n_ga, select)
ga = hand.ga(ga_parents, others, mutate)
print(ga.shape)
assert ga.shape == (n_ga, hand.shape.n_params)

# %% [markdown]
# **You should see** `(49, 17410)` at `teach` (asserted): the GA half of
# the generation.

# %% [markdown]
# ## Selection and PG variation (Algorithm 3)
#
# $$\hat\phi \leftarrow \phi; \quad n_{grad} \text{ times: } \hat\phi \leftarrow
# \hat\phi + \alpha \frac{1}{N} \sum \nabla_{\hat\phi} \pi_{\hat\phi}(s)\,
# \nabla_a Q_{\theta_1}(s, a)\big|_{a = \pi_{\hat\phi}(s)}$$
#
# `pg_goals` gives the descriptor each PG offspring's critic is conditioned on
# (Algorithm 5, notebook 04): None here, PGA-ME's critic knows no descriptor.

# %%
pg_parents = hand.select(n_pg, select)
goals = hand.pg_goals(pg_parents)
pg = hand.pg(pg_parents, goals, trained.critic, g)
print("goals:", goals, "; PG offspring:", pg.shape)
assert goals is None and pg.shape == (n_pg, hand.shape.n_params)

# %% [markdown]
# **You should see** `goals: None ; PG offspring: (50, 17410)` at `teach`
# (asserted).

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
for op in ("greedy", "ga", "pg"):
    mine = operators == op
    print(
        f"{op:6s}: {counts[op + '_new_cells']:2d} new cells, {counts[op + '_improvements']:2d} "
        f"improvements of {mine.sum():2d}; mean fitness {results.fitness[mine].mean():5.1f}"
    )

# %% [markdown]
# **You should see** the PG offspring's mean fitness far below the GA
# offspring's (the test asserts it at the defaults), near 50 against the
# high 90s: this young critic sends them to full thrust, as in 02. They end
# far out, where the archive is empty, so they still fill a few new cells
# but improve fewer elites than the GA half; the greedy actor does the same
# (a low fitness, far out).

# %% [markdown]
# ## Check: the hand-made generation equals `step()`'s
#
# `api.step()` is `ask()` (the lines above), `evaluate`, `tell` (which calls
# `add` and writes the metrics row). The other run, stepped once, must hold the
# same archive and replay buffer and count the same per operator.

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
# **You should see** `True` twice (the cell stops with an `AssertionError`
# otherwise).

# %% [markdown]
# ## Before the race: why PGA-ME loses to MAP-Elites on point-omni
#
# PGA-ME was made for high-dimensional neuro-evolution (locomotion with
# thousands of parameters to tune, where random mutations rarely help). On
# point-omni, a 2-D point mass, the project's committed reports
# (`reports/index.md`, `docs/results.md`) find it *losing* to MAP-Elites:
# median final QD-score of 5 seeds, 9 270 against PGA-ME's 8 737 at 2 000
# evaluations (`budget = 'demo'`: the thesis's 300 critic and 50 PG steps), and
# 71 611 against 63 435 at 10 000. Three reasons:
#
# 1. **PG offspring cost evaluations like any other.** The budget counts
#    episodes: every PG offspring (and the greedy actor) is an episode that a
#    GA offspring did not get.
# 2. **The GA alone fills this simple 2-D space fast** (01): small mutations
#    of a point-mass policy move its final position a little, so Iso+LineDD
#    walks outwards from the centre cell by cell.
# 3. **A BD-unaware critic pulls towards one region.** PGA-ME's critic values
#    fitness whatever the descriptor, so a good critic pulls every PG offspring
#    towards the high-fitness centre (no thrust), where the cells are full.
#
# PG offspring also cost time: $n_{crit}$ critic steps per generation and
# $n_{grad}$ gradient steps per offspring, where a GA offspring is one line of
# numpy. And a fourth point changes the race at *this* budget: **with `teach`'s
# $n_{crit} = 100$ and $n_{grad} = 10$ the critic starts weak**; in generation 1
# above (and in 02) it sent its PG offspring to full thrust, the least fit
# policies there are, far from the centre. Watch what that does.
#
# `api` continues to the budget, through `ask` / `evaluate` / `tell` (what
# `step()` does) so that we can see how each operator's offspring fare;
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
for algo in runs:
    print(
        f"{algo:7s} QD-score {qd_score[algo]:7.0f}  coverage {coverage[algo]:.3f}  {seconds[algo]:5.1f} s"
    )

# %%
fig, axes = plt.subplots(1, 3, figsize=(14, 3.4))
for algo, run in runs.items():
    evals = [r["evaluations"] for r in run.rows]
    for ax, key, label in zip(
        axes,
        ("qd_score", "coverage_frac", "median_fitness"),
        ("QD-score (sum of elite fitness)", "coverage (filled fraction)", "median elite fitness"),
        strict=True,
    ):  # fmt: skip
        ax.plot(evals, [r[key] for r in run.rows], label=algo)
        ax.set(xlabel="evaluations", ylabel=label)
axes[0].legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# **You should see** not the loss of the reports: at this budget PGA-ME ends
# slightly *ahead* in QD-score (by a few per cent, an amount that moves from
# one CPU model to another; the test asserts only the order, at the
# defaults), with a slightly higher coverage and a slightly lower median
# fitness. It is no accident of seed 0: seeds 1 and 2 also put PGA-ME ahead
# when this notebook was written. With the thesis's critic the order flips:
# the committed `demo` report (300 critic and 50 PG steps, the same 2 000
# evaluations) has MAP-Elites ahead. On the walker (`task = 'walker'`, about
# 3 minutes) MAP-Elites wins even at `teach`. The plots below show where
# the point-omni `teach` lead comes from: the weak critic's mistake, not its
# gradient.

# %% [markdown]
# ## What each operator contributed (thesis Fig. 4.3)
#
# New cells and improvements of PGA-ME's offspring, per operator, summed
# over the run; and, beside them, what MAP-Elites' GA made.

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
        print(
            f"{algo:6s} {op:6s}: {made['new_cells']:3d} new cells and "
            f"{made['improvements']:3d} improvements from {made['candidates']} offspring"
        )

# %% [markdown]
# **You should see** PGA-ME's GA make more of its new cells and more of its
# improvements than PG (the test asserts both at the defaults; the
# improvements by a factor of several), from about as many offspring. PG's
# new cells all come early; then its curve goes flat: what the thesis
# (section 3.1.1) reports of PGA-ME, PG adds to the archive only at the
# beginning, the GA all along. And PGA-ME's GA, with half the offspring,
# finds most of the new cells that MAP-Elites' whole GA finds: its parents
# include the far cells that PG's first, full-thrust offspring opened.

# %% [markdown]
# ## Where the PG offspring land, and what PG costs
#
# Left: the mean fitness of each operator's offspring per generation. Right:
# the seconds each run spent per part, summed over the run.

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
for op, entries in landed.items():
    axes[0].plot(
        [e for e, _, _ in entries], [f.mean() for _, f, _ in entries], label=op
    )
axes[0].set(xlabel="evaluations", ylabel="mean fitness of the offspring")
later_fitness = {  # mean offspring fitness from generation 2 on, per operator
    op: float(np.mean([f.mean() for _, f, _ in entries[1:]]))
    for op, entries in landed.items()
}
axes[0].legend()
bottom = np.zeros(len(runs))
for part in parts:
    value = np.array([sum(r[part] for r in run.rows) for run in runs.values()])
    axes[1].bar(list(runs), value, bottom=bottom, label=part.split("_")[1])
    bottom += value
axes[1].set(ylabel="seconds over the run")
axes[1].legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# **You should see** the PG offspring's mean fitness near 50 in
# generation 1 only; from generation 2 on it is *above* the GA's (the test
# asserts it, averaged over those generations, at the defaults), and the
# greedy actor's follows a generation or so later. With 100 more steps per
# generation the critic has learned that thrust costs fitness, and now it pulls
# every PG offspring towards no thrust, the centre, where the cells are full:
# reason 3 at work, and why PG's new cells stop. On the right, PGA-ME's run
# takes many times MAP-Elites' seconds (over ten times in our runs on 2
# cores), nearly all of them critic training and PG variation, while the
# evaluations cost both about the same: in PGA-ME's seconds MAP-Elites could
# have run many times the evaluations.
#
# Finally the two archives, with the greedy actor's final positions, the
# "greedy path" of the thesis's section 3.1.1:

# %%
spec = api.task  # the descriptor's names, units and raw bounds
labels = tuple(
    f"{n} ({u})" if u else n
    for n, u in zip(spec.descriptor_names, spec.descriptor_units, strict=False)
)[:2]
bounds = tuple(zip(spec.descriptor_low, spec.descriptor_high, strict=True))
elites = np.concatenate(
    [run.archive.fitness[run.archive.filled] for run in runs.values()]
)
scale = {"vmin": elites.min(), "vmax": elites.max()}  # one colour scale for both
fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.3))
plot_archive(
    me.archive, ax=axes[0], title="MAP-Elites", labels=labels, bounds=bounds, **scale
)
plot_archive(
    api.archive,
    ax=axes[1],
    title="PGA-MAP-Elites + greedy path",
    labels=labels,
    bounds=bounds,
    **scale,
)
path = np.concatenate([d for _, _, d in landed["greedy"]])
axes[1].plot(*path.T, "r.-", lw=0.8, ms=4)
fig.tight_layout()
plt.show()

# %% [markdown]
# **You should see** (one colour scale for both) MAP-Elites' archive as a
# blob around the centre and PGA-ME's as a similar blob plus isolated cells
# at the edges and corners of the box, of low fitness: generation 1's full-thrust PG and greedy offspring,
# and GA offspring of them. That is PGA-ME's lead at this budget, a weak
# critic's mistake rather than its gradient. The greedy path starts at the
# edge and ends, from generation 3 on, at the high-fitness centre.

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
# improvements; a PG offspring about 0.01 and 0.05: a third of a GA offspring's
# worth for coverage and a quarter for improvements, at many times its
# seconds. After generation 1 PG offspring are fitter than GA offspring, but
# fitter where the archive is already full. With the thesis's critic
# (`budget = 'demo'`), the report's PG offspring fill only 2-8 new cells per
# run. The BD-aware critic of notebook 04 conditions each PG offspring on its
# own parent's descriptor instead.

# %% [markdown]
# ## Watch the behaviours
#
# Two elites of PGA-ME's final archive, replayed with `bdlab.render`: the
# fittest, and the one whose cell lies farthest from it.


# %%

best = select_cells(api.archive, "best")[0]
filled = np.flatnonzero(api.archive.filled)
gaps = np.linalg.norm(
    api.archive.centroids[filled] - api.archive.centroids[best], axis=1
)
plays = show_elites(api, [best, int(filled[gaps.argmax()])])

# %% [markdown]
# **You should see** on point-omni the fittest elite sit still near the
# centre, and the farthest one fly out across the box to a corner or an
# edge, at a much lower fitness: most likely a descendant of generation 1's
# full-thrust PG offspring, the cells that gave PGA-ME its lead here.

# %%
summary = {
    "seconds": time.perf_counter() - start,
    "qd_score": qd_score,
    "generation_1_fitness": generation_1_fitness,
    "later_fitness": later_fitness,
    "contributed": contributed,
    "coverage": coverage,
    "run_seconds": seconds,
    "generation_equal": generation_equal,
    "counts_equal": counts_equal,
}
print("summary:", json.dumps(summary))
