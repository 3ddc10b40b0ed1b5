"""Metrics of an archive and counts per operator, one ``metrics.csv`` row per generation.

Columns (every one documented here, in row order):

=====================  =====================================================
generation             0 is the random initial population
evaluations            episodes run so far (the budget unit)
env_steps              env steps run so far
wall_time_s            seconds since the run started
time_evaluation_s      seconds spent evaluating in this generation
time_critic_s          seconds spent training the critic and greedy actors
time_variation_s       seconds spent creating offspring (GA and PG)
filled_cells           number of filled cells
coverage_frac          filled_cells / n_cells
qd_score               sum of elite fitness (raw, as in PGA-MAP-Elites' files)
qd_score_offset        sum of (fitness + task.qd_offset) over elites (QDax)
max_fitness            best elite fitness
mean_fitness           mean elite fitness
median_fitness         median elite fitness
<op>_candidates        offspring of operator <op> evaluated this generation
<op>_new_cells         of those, how many filled an empty cell
<op>_improvements      of those, how many replaced a worse elite
critic_loss            mean of MSE(Q1, y) + MSE(Q2, y) over this generation's
                       critic steps (NaN without a critic)
mean_q                 mean Q1(s, a[, b]) over those minibatches
actor_loss             mean greedy-actor loss -Q1(s, pi(s)[, b_target])
ai_candidates, ...     the three counts of ``ai`` and of ``dc`` (below)
<op>_descriptor_error  mean ||target - achieved descriptor|| (in [0, 1]
                       descriptor units) of this generation's ``pg``,
                       ``greedy``, ``ai`` and ``dc`` offspring that had a
                       target (NaN where none had)
=====================  =====================================================

Operators: ``random`` (initial population), ``ga``, ``pg``, ``greedy``, and
the conditioned actor's ``ai`` (DCRL-ME's actor-injection offspring) and
``dc`` (DCG-ME's evaluated rollouts, which never enter the archive). Their
columns come last, so that rows written before they existed extend
(:func:`bdlab.migrate.metrics_row`). The critic columns describe the training *before* the
generation's offspring were made (the critic that made its PG offspring).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bdlab.archive import IMPROVED, NEW, Archive


@dataclass(frozen=True)
class Operator:
    """One operator that makes evaluated offspring, as the metrics count it."""

    name: str
    conditioned: bool
    """The conditioned actor's (its columns come after the critic's)."""
    grows: bool
    """Its offspring can enter the archive after the initial population."""
    target: str | None
    """What its offspring aim at (a target descriptor), in words; None: no
    target."""


REGISTRY = (
    Operator("random", conditioned=False, grows=False, target=None),
    Operator("ga", conditioned=False, grows=True, target=None),
    Operator(
        "pg",
        conditioned=False,
        grows=True,
        target="PG offspring (target: their goal, the parent's descriptor or, in "
        "bd-pga-explore, an empty cell's)",
    ),
    Operator(
        "greedy",
        conditioned=False,
        grows=True,
        target="greedy actors (target: their own)",
    ),
    Operator(
        "ai",
        conditioned=True,
        grows=True,
        target="injected actors (target: the injected descriptor)",
    ),
    Operator(
        "dc",
        conditioned=True,
        grows=False,
        target="conditioned-actor rollouts (target: a filled cell's descriptor)",
    ),
)
"""Every operator, in the order of metrics.csv's columns: the one source of
the lists below (and of the report's)."""
OPERATORS = tuple(op.name for op in REGISTRY if not op.conditioned)
"""The operators counted with every algorithm (random, ga, pg, greedy)."""
CONDITIONED_OPERATORS = tuple(op.name for op in REGISTRY if op.conditioned)
"""The conditioned actor's operators (ai, dc: their columns come after the
critic's)."""
TARGETED = tuple(op.name for op in REGISTRY if op.target is not None)
"""Operators whose offspring can have a target descriptor (pg, greedy, ai, dc)."""
GROWING = tuple(op.name for op in REGISTRY if op.grows)
"""Operators whose offspring enter the archive after the initial population
(ga, pg, greedy, ai; ``dc`` rollouts never enter it)."""
TARGETS = {op.name: op.target for op in REGISTRY if op.target is not None}
"""What each targeted operator's offspring aim at, in words."""


def archive_metrics(archive: Archive, qd_offset: float) -> dict[str, float]:
    """Coverage, QD-score and fitness statistics of ``archive`` (pure function)."""
    fitness = archive.elite_fitness()
    empty = len(fitness) == 0
    return {
        "filled_cells": archive.filled_cells,
        "coverage_frac": archive.coverage,
        "qd_score": float(fitness.sum()),
        "qd_score_offset": float((fitness + qd_offset).sum()),
        "max_fitness": float("nan") if empty else float(fitness.max()),
        "mean_fitness": float("nan") if empty else float(fitness.mean()),
        "median_fitness": float("nan") if empty else float(np.median(fitness)),
    }


def operator_counts(
    status: np.ndarray, operators: np.ndarray, names=OPERATORS
) -> dict[str, int]:
    """Candidates, new cells and improvements of each operator in one generation.

    ``status (n,)`` from :meth:`Archive.add`, ``operators (n,)`` the name of the
    operator that made each candidate; ``names``: the operators to count.
    """
    counts = {}
    for op in names:
        mine = operators == op
        counts[f"{op}_candidates"] = int(mine.sum())
        counts[f"{op}_new_cells"] = int((mine & (status == NEW)).sum())
        counts[f"{op}_improvements"] = int((mine & (status == IMPROVED)).sum())
    return counts


def learning_columns() -> dict[str, float]:
    """The critic diagnostics of a generation without critic training (NaN)."""
    return {
        "critic_loss": float("nan"),
        "mean_q": float("nan"),
        "actor_loss": float("nan"),
    }


def descriptor_errors(
    operators: np.ndarray, targets: np.ndarray, achieved: np.ndarray
) -> dict[str, float]:
    """Mean ||target - achieved|| of each targeted operator's offspring that had
    a target (``targets`` rows of NaN had none); NaN where none had."""
    error = np.linalg.norm(np.asarray(targets) - np.asarray(achieved), axis=1)
    out = {}
    for op in TARGETED:
        mine = (operators == op) & np.isfinite(error)
        out[f"{op}_descriptor_error"] = (
            float(error[mine].mean()) if mine.any() else float("nan")
        )
    return out
