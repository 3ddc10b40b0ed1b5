"""The generation object: one run's state, and the lines of the thesis's algorithms.

:class:`Algorithm` holds everything that changes during a run (archive, critic,
greedy actors, replay buffer, counters) and nothing of files: the run folder,
checkpoints, signals and progress bar belong to :class:`bdlab.runner.Runner`.
Its methods are the lines of Algorithms 1-6 of the thesis, one call each:

=================================  ==========================================
``initial_population()``           Alg. 1, line 2: K random solutions
``train_critic(g)``                Alg. 4 (TD3 critic, one greedy actor), or
                                   Alg. 6 (contrastive BD-aware critic, M
                                   greedy actors): ``n_crit`` steps
``greedy(trained, n)``             the greedy actors join the offspring
``select(n, rng)``                 Alg. 1, line 6: uniform selection
``ga(parents, others, rng)``       Alg. 1, line 8: Iso+LineDD (or Gaussian)
``pg_goals(parents)``              Alg. 5's input b: the parents' descriptors
``pg(parents, goals, critic, g)``  Alg. 3 (or Alg. 5 with goals)
``inject(trained, cells)``         DCRL-ME's actor injection: pi(. | d) of the
                                   conditioned actor as plain policies
``vary(g, split, trained)``        lines 6-8 for every operator, in order
``evaluate(genomes, g)``           Alg. 1, line 9: fitness, descriptor,
                                   transitions (the seed path of each episode)
``add(genomes, results)``          Alg. 1, lines 10-17 (archive) and the
                                   replay buffer (every (s, a, r, s', b))
=================================  ==========================================

:meth:`Algorithm.ask` is those lines up to the offspring, :meth:`~Algorithm.tell`
adds their evaluations, :meth:`~Algorithm.step` is ask, evaluate, tell. Each
ask() needs its tell() before the next ask() (each ask() trains the critic, so
a second one would train it again) and a tell() needs its ask(): both refuse
otherwise, as pyribs' do. What passes from ask to tell is in the open: the
:class:`Offspring` (:attr:`Algorithm.pending` until told) and, with the
pipelined schedule, the :class:`Pipeline` (:attr:`Algorithm.pipeline`).

The algorithms (``me``, ``pga-me``, ``bd-pga``, ...) are named configurations
(:data:`bdlab.config.ALGORITHM_SPECS`); every place where they differ is marked
``# SWITCH(<setting>)``, one name per switch (``tests/test_switches.py``
derives the switches from the specs and finds each marker): grep for it.

    >>> from bdlab.config import make_config
    >>> algorithm = Algorithm(make_config("smoke", task="point-omni", algo="bd-pga"))
    >>> row = algorithm.step()  # generation 0: the random initial population
    >>> offspring = algorithm.ask()  # generation 1: critic, selection, variation
    >>> offspring.operators.tolist().count("pg")
    10
    >>> results = algorithm.evaluate(offspring.genomes, offspring.generation)
    >>> algorithm.tell(offspring, results)["generation"]
    1
    >>> algorithm.close()
"""

from __future__ import annotations

import json
import time
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch

from bdlab import checkpoint, seeding
from bdlab.archive import REJECTED, Archive, CVTArchive, GridArchive, cvt_centroids
from bdlab.config import RunConfig
from bdlab.critic import ActorCritic, Critic, NonFiniteError
from bdlab.evaluation import EvaluationError, Evaluations, Evaluator
from bdlab.greedy import ConditionedActor, GreedyActors, target_descriptors
from bdlab.metrics import (
    CONDITIONED_OPERATORS,
    archive_metrics,
    descriptor_errors,
    learning_columns,
    operator_counts,
)
from bdlab.policy import PolicyShape, policy_shape_for
from bdlab.replay import ReplayBuffer
from bdlab.variation import gaussian, iso_line_dd, pg_variation


def make_archive(config: RunConfig, genome_dim: int) -> Archive:
    """The empty archive a config asks for.

    Args:
        config: the run's config (``archive``, ``n_cells``, ``cvt_samples``,
            ``centroid_seed`` and the task's descriptor dimension d).
        genome_dim: parameters of one policy (``PolicyShape.n_params``).

    Returns:
        A :class:`~bdlab.archive.GridArchive` of ``n_cells ** (1 / d)`` cells
        a side, or a :class:`~bdlab.archive.CVTArchive` of ``n_cells`` cells.
    """
    d = config.task_spec().descriptor_dim
    if config.archive == "grid":
        return GridArchive(round(config.n_cells ** (1 / d)), d, genome_dim)
    centroids = cvt_centroids(
        config.n_cells, d, config.cvt_samples, config.centroid_seed
    )
    return CVTArchive(centroids, genome_dim)


def make_actor_critic(
    config: RunConfig, shape: PolicyShape
) -> tuple[ActorCritic | None, ReplayBuffer | None]:
    """The critic, greedy actors and replay buffer a config asks for.

    Every initial value comes from the run's seed tree (stream 'torch').

    Args:
        config: the run's config.
        shape: the archive policies' shape (greedy actors share it; the
            conditioned actor widens its input by the descriptor).

    Returns:
        ``(learner, buffer)``: an :class:`~bdlab.critic.ActorCritic` and a
        :class:`~bdlab.replay.ReplayBuffer`, or ``(None, None)`` for an
        algorithm without a critic (``me``).
    """
    spec, rl, task = config.spec, config.rl, config.task_spec()
    if spec.critic is None:  # SWITCH(critic): me learns nothing
        return None, None
    torch.set_num_threads(rl.torch_threads)
    d = task.descriptor_dim
    init = torch.Generator().manual_seed(seeding.torch_seed(config.seed, 0))
    critic = Critic(
        task.obs_dim,
        task.action_dim,
        d if spec.descriptor_aware else 0,  # SWITCH(descriptor_aware): Q(s, a, b)
        rl.critic_hidden,
        init,
        rl.device,
    )
    actor_init = seeding.generator(config.seed, "torch", 1)
    if config.actor_kind() == "conditioned":  # SWITCH(greedy_kind)
        wide = ConditionedActor.widened(shape, d)
        greedy = ConditionedActor(
            wide.init(1, actor_init)[0], shape, d, rl.greedy_lr, rl.tau, rl.device
        )
    else:
        goals = None  # PGA-ME's one actor has no target descriptor
        if spec.descriptor_aware:  # SWITCH(descriptor_aware)
            goals = target_descriptors(config.greedy_actors, d, config.centroid_seed)
        genomes = shape.init(config.greedy_actors, actor_init)
        greedy = GreedyActors(genomes, shape, rl.greedy_lr, rl.tau, goals, rl.device)
    noise = torch.Generator().manual_seed(seeding.torch_seed(config.seed, 2))
    mode = spec.critic  # SWITCH(critic): 'td3', 'positives' or 'contrastive'
    negatives = config.critic_negatives()  # SWITCH(rl.negatives)
    learner = ActorCritic(critic, greedy, mode, rl, noise, negatives)
    offset = config.critic_reward_offset()
    buffer = ReplayBuffer(
        rl.buffer_capacity, task.obs_dim, task.action_dim, d, offset, rl.reward_clip
    )
    return learner, buffer


class Split(NamedTuple):
    """Offspring of one generation per operator (:func:`offspring_split`)."""

    greedy: int
    ga: int
    pg: int
    ai: int = 0  # dcrl-me: actor-injection offspring
    dc: int = 0  # dcg-me: rollouts of the conditioned actor (never archived)


def offspring_split(config: RunConfig, n: int) -> Split:
    """How ``n`` evaluations divide among the operators: the greedy actors
    first (none with the conditioned actor), then dcg-me's rollouts (those a
    full generation has beyond the batch, so a short last one has none), then
    the GA share int(rest * (1 - pg_share)) and PG the rest, of which dcrl-me
    gives int(PG * injection_share) to actor injection (PGA-ME: 100 = 1 + 49
    + 50; dcrl-me: 50 GA + 25 PG + 25 AI). A full generation has
    ``config.generation_size()`` evaluations, so with ``greedy_slots =
    'extra'`` the GA and PG counts are those of M = 1 (115 = 16 + 49 + 50)
    and dcg-me's 125 are 25 rollouts + 50 + 50.

    Args:
        config: the run's config.
        n: the generation's evaluations (a full one's, or what is left of
            the budget).

    Returns:
        The :class:`Split`; its counts sum to ``n``.
    """
    if config.spec.critic is None:  # SWITCH(critic): me's offspring are all GA
        return Split(0, n, 0)
    greedy = min(config.greedy_actors, n)
    if config.actor_kind() == "conditioned":  # SWITCH(greedy_kind): never archived
        greedy = 0
    # the last, short generation cuts dcg-me's rollouts first
    rollouts = config.actor_rollouts()  # SWITCH(actor_rollouts): 0 but for dcg-me
    dc = max(0, min(rollouts, n - (config.generation_size() - rollouts)))
    rest = n - greedy - dc
    ga = int(rest * (1 - config.rl.pg_share))
    pg = rest - ga
    ai = 0
    if config.spec.injection:  # SWITCH(injection): dcrl-me's share of the PG slots
        ai = int(pg * config.rl.injection_share)
    return Split(greedy, ga, pg - ai, ai, dc)


def nearest_empty_cells(archive: Archive, descriptors: np.ndarray) -> np.ndarray:
    """The goal of bd-pga-explore's exploring PG offspring.

    Args:
        archive: the archive whose empty cells are aimed at.
        descriptors: ``(n, d)`` in [0, 1], the offspring's parents'.

    Returns:
        ``(n, d)``: for each descriptor, the centroid of the nearest empty
        cell; the descriptors themselves (as float64) if none is empty.
    """
    empty = archive.centroids[~archive.filled]
    if len(empty) == 0:
        return np.asarray(descriptors, dtype=np.float64)
    distance = np.linalg.norm(descriptors[:, None, :] - empty[None, :, :], axis=-1)
    return empty[distance.argmin(axis=1)]


def check_finite(generation: int, results: Evaluations) -> None:
    """Refuse evaluation results holding NaN or infinity, naming what and where.

    Args:
        generation: the generation the results are of (named in the message).
        results: its evaluations (fitness, descriptors and, if kept,
            transitions).

    Raises:
        NonFiniteError: a value is NaN or infinite; the message names the
            component, the value and its index.
    """
    parts = {"fitness": results.fitness, "descriptors": results.descriptors}
    t = results.transitions
    if t is not None:
        parts |= {
            "observations": t.obs,
            "rewards": t.reward,
            "next observations": t.next_obs,
        }
    for component, values in parts.items():
        bad = ~np.isfinite(values)
        if bad.any():
            where = np.argwhere(bad)[0]
            raise NonFiniteError(
                f"generation {generation}: the evaluation's {component} hold a "
                f"non-finite value ({values[tuple(where)]}) at index {tuple(where.tolist())}"
            )


@dataclass
class Offspring:
    """One generation's offspring, from :meth:`Algorithm.ask` to :meth:`Algorithm.tell`."""

    generation: int
    genomes: np.ndarray
    """``(n, n_params)`` float32: the policies to evaluate."""
    operators: np.ndarray
    """``(n,)`` str: the operator that made each (``'random'``, ``'greedy'``,
    ``'ga'``, ``'pg'``, ``'ai'``, ``'dc'``; counted by :mod:`bdlab.metrics`)."""
    learning: dict = field(default_factory=learning_columns)
    """Diagnostics of the critic training these offspring came from."""
    timings: dict = field(default_factory=dict)
    """Seconds of critic training and of variation (``time_critic_s``, ``time_variation_s``)."""
    intended: np.ndarray | None = None
    """``(n, d)``: the descriptor each offspring was meant to reach (a PG
    offspring's goal, a greedy actor's target descriptor, the conditioned
    actor's goal), NaN where none; None: none had one."""


@dataclass
class Trained:
    """What :meth:`Algorithm.train_critic` gives the generation's variation."""

    critic: Critic
    """The critic the PG offspring climb (a frozen copy with ``schedule =
    'pipelined'``)."""
    greedy: np.ndarray
    """``(M, n_params)``: the greedy actors, as genomes (M = 0 for the
    conditioned actor, which is no archive policy)."""
    learning: dict
    """The training's diagnostics (``critic_loss``, ``mean_q``, ``actor_loss``)."""
    target_descriptors: np.ndarray | None = None
    """``(M, d)`` float64: the greedy actors' target descriptors (None:
    PGA-ME's one actor has none)."""
    actor: ConditionedActor | None = None
    """The conditioned actor, a frozen copy (None for greedy actors)."""


@dataclass
class Pipeline:
    """The pipelined schedule's state (``schedule = 'pipelined'``; unused by
    'sync'): the critic for generation g + 1 trains on a thread while
    generation g is varied and evaluated.

    :meth:`Algorithm.train_critic` for g starts that training
    (:attr:`training`); :meth:`Algorithm.tell` of g waits for it and records
    it (:attr:`trained_for` = g + 1, :attr:`learning`). A checkpoint keeps
    :attr:`trained_for` and :attr:`learning` (its ``pipeline`` entry); it is
    written between generations, when nothing is in flight.
    """

    trained_for: int = 0
    """The generation the critic's last finished training is for (0: none
    yet); :meth:`Algorithm.train_critic` trains now for any other."""
    learning: dict = field(default_factory=learning_columns)
    """That training's diagnostics."""
    training: Future | None = None
    """The training in flight, for generation ``trained_for + 1``: started
    by train_critic, awaited by tell; None between generations."""


class Algorithm:
    """State and lines of one run of one of bdlab's algorithms (module docstring).

    Args:
        config: the run's config (task, algorithm, budget, seed, settings).
        executor: a ``concurrent.futures.Executor`` for evaluations instead
            of a local pool of ``config.workers`` processes.

    Attributes:
        config: the run's config.
        archive: the :class:`~bdlab.archive.Archive` (cells, elites).
        learner: the :class:`~bdlab.critic.ActorCritic` (None for ``me``).
        buffer: the :class:`~bdlab.replay.ReplayBuffer` (None for ``me``).
        generation: the last generation told (-1 before the first).
        evaluations: episodes evaluated so far, rollouts included.
        env_steps: environment steps so far.
        rows: one metrics row (a ``metrics.csv`` line) per generation told.
        pending: the offspring of the last :meth:`ask`, until :meth:`tell`
            takes them (None between generations).
        pipeline: the pipelined schedule's :class:`Pipeline`.

    :meth:`close` stops the evaluation workers and learning threads.
    """

    def __init__(self, config: RunConfig, executor: Executor | None = None):
        self.config = config
        self.task = config.task_spec()
        self.shape = policy_shape_for(self.task, config.policy_hidden)
        self.archive = make_archive(config, self.shape.n_params)
        self.learner, self.buffer = make_actor_critic(config, self.shape)
        self.evaluator = Evaluator(
            self.task,
            self.shape,
            config.n_workers(),
            executor,
            config.episode_timeout_s,
        )
        self.generation = -1  # the last generation told
        self.evaluations = 0
        self.env_steps = 0
        self.rows: list[dict] = []  # one metrics row per generation
        self.pending: Offspring | None = None
        self.pipeline = Pipeline()
        self._start = time.perf_counter()
        # learning threads: the PG offspring's shares, and (pipelined) the
        # critic's training for the next generation; made when first needed
        self._pg_threads: ThreadPoolExecutor | None = None
        self._critic_thread: ThreadPoolExecutor | None = None

    @property
    def finished(self) -> bool:
        """True once the budget (``config.evaluations``) is spent."""
        return self.evaluations >= self.config.evaluations

    @property
    def elapsed_s(self) -> float:
        """Wall-clock seconds of this run so far, those before a resume
        included (a checkpoint's ``elapsed_s``)."""
        return time.perf_counter() - self._start

    # ------------------------------------------------------------ the lines
    def initial_population(self) -> Offspring:
        """Algorithm 1, line 2: K random solutions (K = ``initial_population``).

        Returns:
            Generation 0's offspring: ``min(initial_population,
            evaluations)`` random genomes (stream 'init'), operator 'random'.
        """
        n = min(self.config.initial_population, self.config.evaluations)
        genomes = self.shape.init(n, seeding.generator(self.config.seed, "init"))
        return Offspring(
            0,
            genomes,
            np.array(["random"] * n),
            timings={"time_critic_s": 0.0, "time_variation_s": 0.0},
        )

    def train_critic(self, g: int, last: bool = False) -> Trained:
        """The critic and greedy actors generation ``g``'s offspring come from.

        ``n_crit`` steps of Algorithm 4 (PGA-ME: TD3 on minibatches of N
        transitions, y = r + gamma min_i Q'_i(s', pi'(s') + eps)) or, with a
        contrastive BD-aware critic, of Algorithm 6 (half positives, half
        negatives weighted by delta = exp(-||b_goal - b_n|| / l), each goal's
        closest greedy actor for the next action); see
        :meth:`bdlab.critic.ActorCritic.train`.

        # SWITCH(schedule): 'sync' trains now, on every transition so far.
        'pipelined' uses the training done while g - 1 was varied and
        evaluated, on the buffer before g - 1's transitions (generation 1
        trains now: nothing could overlap), and starts g + 1's on a thread
        (:attr:`pipeline`), while g's offspring are made (from a frozen copy
        of this critic) and evaluated; :meth:`tell` waits for it before
        adding g's transitions.

        Args:
            g: the generation (>= 1) whose offspring the critic makes.
            last: g is the run's last generation (the pipelined schedule
                trains no successor).

        Returns:
            The :class:`Trained` critic and actors.

        Raises:
            RuntimeError: pipelined, a training is still in flight (tell()
                the last offspring first).
            NonFiniteError: a critic loss is not finite.
        """
        learner = self.learner
        if self.config.schedule == "sync":  # SWITCH(schedule)
            learning = self._train(g)
            return self._trained(learner.critic, learning)
        pipeline = self.pipeline
        if pipeline.training is not None:
            raise RuntimeError(
                "train_critic() again before tell(): with schedule = 'pipelined' "
                "the next critic is training on; tell() the last offspring first"
            )
        if pipeline.trained_for != g:
            pipeline.learning = self._train(g)
            pipeline.trained_for = g
        trained = self._trained(learner.critic.frozen(), pipeline.learning)
        if not last:  # the last generation's successor is never used
            if self._critic_thread is None:
                self._critic_thread = ThreadPoolExecutor(1, "bdlab-critic")
            pipeline.training = self._critic_thread.submit(self._train, g + 1)
        return trained

    def _trained(self, critic: Critic, learning: dict) -> Trained:
        """The greedy actors (as genomes, with their target descriptors) or a
        frozen copy of the conditioned actor, beside ``critic``."""
        actor = self.learner.greedy
        if self.config.actor_kind() == "conditioned":  # SWITCH(greedy_kind)
            empty = np.empty((0, self.shape.n_params), np.float32)
            return Trained(critic, empty, learning, actor=actor.frozen())
        goals = None
        if actor.target_descriptors is not None:
            goals = actor.target_descriptors.cpu().numpy().astype(np.float64)
        return Trained(critic, actor.genomes(), learning, goals)

    def greedy(self, trained: Trained, n: int) -> np.ndarray:
        """The first ``n`` greedy actors (Algorithms 4 and 6 train them), as
        offspring: evaluated and offered to the archive like any other.

        M = 1 for PGA-ME; M target descriptors spread over the space for the
        BD-aware variants (``greedy_actors``, :mod:`bdlab.greedy`).

        Args:
            trained: this generation's :meth:`train_critic`.
            n: how many (``Split.greedy``).

        Returns:
            ``(n, n_params)`` genomes.
        """
        return trained.greedy[:n]

    def select(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Algorithm 1, line 6: uniform selection.

        Args:
            n: how many cells.
            rng: the generation's 'selection' stream.

        Returns:
            ``(n,)`` indices of filled archive cells, drawn uniformly with
            replacement.

        Raises:
            ValueError: the archive is empty.
        """
        return self.archive.sample(n, rng)

    def ga(
        self, parents: np.ndarray, others: np.ndarray | None, rng: np.random.Generator
    ) -> np.ndarray:
        """Algorithm 1, line 8: the GA offspring of the cells ``parents``.

        Iso+LineDD: phi' = phi_i + sigma_1 N(0, I) + sigma_2 (phi_j - phi_i) N(0, 1),
        with phi_j from the cells ``others``; 'gaussian' is
        phi' = phi_i + sigma N(0, I) (``others`` unused).

        Args:
            parents: ``(n,)`` cell indices of the parents.
            others: ``(n,)`` cell indices of the second parents (Iso+LineDD),
                or None (Gaussian).
            rng: the generation's 'variation' stream.

        Returns:
            ``(n, n_params)`` float32 offspring genomes.
        """
        v, genomes = self.config.variation, self.archive.genomes
        if v.operator == "iso_line_dd":  # SWITCH(variation.operator)
            sizes = None
            if v.line_per_tensor:  # SWITCH(variation.line_per_tensor): PGA-ME's
                sizes = self.shape.tensor_sizes
            return iso_line_dd(
                genomes[parents], genomes[others], rng, v.sigma_iso, v.sigma_line, sizes
            )
        return gaussian(genomes[parents], rng, v.sigma_gauss)

    def pg_goals(self, parents: np.ndarray) -> np.ndarray | None:
        """Algorithm 5's input b: the descriptor each PG offspring's critic is
        conditioned on, its parent's; bd-pga-explore's first
        ``explore_share`` of the offspring aim at the nearest empty cell
        instead.

        Args:
            parents: ``(n,)`` cell indices of the PG parents.

        Returns:
            ``(n, d)`` goals in [0, 1], or None for a plain critic
            (Algorithm 3: pga-me).
        """
        spec = self.config.spec
        if not spec.descriptor_aware:  # SWITCH(descriptor_aware): none for pga-me
            return None
        goals = self.archive.descriptors[parents].copy()
        if spec.explore:  # SWITCH(explore): bd-pga-explore
            k = round(self.config.rl.explore_share * len(parents))
            goals[:k] = nearest_empty_cells(self.archive, goals[:k])
        return goals

    def pg(
        self, parents: np.ndarray, goals: np.ndarray | None, critic: Critic, g: int
    ) -> np.ndarray:
        """Algorithm 3 (or 5 with ``goals``): each parent ``n_grad`` Adam steps
        up grad_phi (1/N) sum Q1(s, pi_phi(s)[, b]) on minibatches of N replay
        states (the same states for every offspring of generation ``g``).
        The offspring are split into min(``workers``, P // 2) shares on as
        many threads (none below 4 offspring); each offspring's computation is
        its own, so the split changes nothing (see :func:`pg_variation`).

        Args:
            parents: ``(P,)`` cell indices of the parents.
            goals: ``(P, d)`` in [0, 1] (:meth:`pg_goals`), or None.
            critic: the critic to climb (``Trained.critic``).
            g: the generation (names the states' random stream).

        Returns:
            ``(P, n_params)`` float32 offspring genomes.
        """
        rl, threads = self.config.rl, self.config.n_workers()
        if threads > 1 and self._pg_threads is None:
            self._pg_threads = ThreadPoolExecutor(threads, "bdlab-pg")
        rng = seeding.generator(self.config.seed, "torch", 4, g)
        states = self.buffer.sample_states(rl.pg_steps * rl.pg_batch, rng)
        states = states.reshape(rl.pg_steps, rl.pg_batch, self.task.obs_dim)
        return pg_variation(
            self.archive.genomes[parents],
            self.shape,
            critic,
            states.to(rl.device),
            rl.pg_lr,
            goals,
            self._pg_threads,
            threads,
        )

    def inject(self, trained: Trained, cells: np.ndarray) -> np.ndarray:
        """The conditioned actor pi(. | d) for the descriptors d of archive
        ``cells``, as plain archive policies (DCRL-ME's actor injection): the
        descriptor's part of the first layer folds into its bias,
        W_eq = W[:, :obs_dim], b_eq = b + W[:, obs_dim:] d_hat
        (:meth:`bdlab.greedy.ConditionedActor.inject`). dcrl-me's 'ai'
        offspring enter the archive; dcg-me's 'dc' rollouts are only
        evaluated.

        Args:
            trained: this generation's :meth:`train_critic` (its ``actor``).
            cells: ``(K,)`` indices of filled archive cells.

        Returns:
            ``(K, n_params)`` float32 genomes.
        """
        return trained.actor.inject(self.archive.descriptors[cells])

    def evaluate(self, genomes: np.ndarray, g: int) -> Evaluations:
        """Algorithm 1, line 9: one episode of each genome of generation ``g``,
        episode i from reset seed ``seeding.episode_seeds(seed, g, n)[i]``
        (whichever worker runs it).

        Args:
            genomes: ``(n, n_params)`` policies.
            g: their generation.

        Returns:
            Their :class:`~bdlab.evaluation.Evaluations`: fitness ``(n,)``,
            descriptors ``(n, d)`` in [0, 1] and, when a critic learns
            (``buffer`` is not None), every transition.

        Raises:
            EvaluationError: an episode failed or the workers hung.
        """
        seeds = seeding.episode_seeds(self.config.seed, g, len(genomes))
        return self.evaluator(genomes, seeds, collect=self.buffer is not None)

    def add(
        self,
        genomes: np.ndarray,
        results: Evaluations,
        operators: np.ndarray | None = None,
        intended: np.ndarray | None = None,
    ) -> np.ndarray:
        """Algorithm 1, lines 10-17: each genome goes to its cell if the cell is
        empty or it is fitter than the cell's elite (dcg-me's rollouts, operator
        'dc', do not); every transition goes to the replay buffer with its
        episode's final descriptor and the one it was meant to reach
        (``intended``; a greedy actor's, a GA or random genome's: the
        achieved one).

        Args:
            genomes: ``(n, n_params)`` the evaluated policies.
            results: their evaluations (:meth:`evaluate`).
            operators: ``(n,)`` the operator of each (None: all archived).
            intended: ``(n, d)`` the descriptor each was meant to reach, NaN
                where none (None: none had one).

        Returns:
            ``(n,)`` int8 status of each genome
            (:meth:`bdlab.archive.Archive.add`; 'rejected' for a rollout).
        """
        keep = slice(None)
        if operators is not None:  # SWITCH(actor_rollouts): 'dc' is never archived
            keep = operators != "dc"
        status = np.full(len(genomes), REJECTED, dtype=np.int8)
        status[keep] = self.archive.add(
            genomes=genomes[keep],
            descriptors=results.descriptors[keep],
            fitness=results.fitness[keep],
        )
        if self.buffer is not None and results.transitions is not None:
            stored = None
            if intended is not None:
                stored = np.array(intended, dtype=np.float64)
                if operators is not None:
                    stored[operators == "greedy"] = np.nan
            self.buffer.add(results.transitions, results.descriptors, stored)
        return status

    # ------------------------------------------------------------ ask / tell
    def ask(self) -> Offspring:
        """The next generation's offspring: with a critic, M greedy actors + GA
        share + PG share (PGA-ME: 100 = 1 + 49 + 50; :func:`offspring_split`),
        from a critic trained first, so that they use the freshest one.
        Generation 0 is :meth:`initial_population`.

        Returns:
            The :class:`Offspring`, also kept as :attr:`pending` until
            :meth:`tell` takes them.

        Raises:
            RuntimeError: the last ask()'s offspring are not told yet (a
                second ask() would train the critic again).
            NonFiniteError: a critic loss is not finite.
        """
        if self.pending is not None:
            raise RuntimeError(
                f"ask() was called twice without tell(): generation "
                f"{self.pending.generation}'s offspring are pending; tell() them "
                "first (a second ask() would train the critic again)"
            )
        g = self.generation + 1
        if g == 0:
            self.pending = self.initial_population()
            return self.pending
        config = self.config
        left = config.evaluations - self.evaluations
        n = min(config.generation_size(), left)
        split = offspring_split(config, n)
        t0 = time.perf_counter()
        trained = None
        if self.learner is not None:  # SWITCH(critic): none for me
            trained = self.train_critic(g, last=n == left)
        t1 = time.perf_counter()
        genomes, operators, intended = self.vary(g, split, trained)
        self.pending = Offspring(
            g,
            genomes,
            operators,
            trained.learning if trained is not None else learning_columns(),
            {"time_critic_s": t1 - t0, "time_variation_s": time.perf_counter() - t1},
            intended,
        )
        return self.pending

    def vary(
        self, g: int, split: Split, trained: Trained | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Algorithm 1, lines 6-8 for every operator: generation ``g``'s
        offspring in the order greedy, dc, GA, PG, AI, the parents of each
        drawn in that order from the generation's 'selection' stream.

        Args:
            g: the generation (>= 1).
            split: how many of each operator (:func:`offspring_split`).
            trained: this generation's :meth:`train_critic` (None for me).

        Returns:
            ``(genomes (n, n_params), operators (n,), intended (n, d))``, as
            the :class:`Offspring` fields of those names.
        """
        config = self.config
        select = seeding.generator(config.seed, "selection", g)
        mutate = seeding.generator(config.seed, "variation", g)
        d = self.task.descriptor_dim
        parts, operators, intended = [], [], []

        def offspring(name, genomes, goals=None):
            parts.append(genomes)
            operators.extend([name] * len(genomes))
            none = np.full((len(genomes), d), np.nan)
            intended.append(none if goals is None else goals)

        if split.greedy:
            goals = trained.target_descriptors
            offspring("greedy", self.greedy(trained, split.greedy),
                      None if goals is None else goals[: split.greedy])  # fmt: skip
        if split.dc:  # SWITCH(actor_rollouts): dcg-me
            cells = self.select(split.dc, select)
            offspring(
                "dc", self.inject(trained, cells), self.archive.descriptors[cells]
            )
        if split.ga:
            parents = self.select(split.ga, select)
            others = None
            if config.variation.operator == "iso_line_dd":  # SWITCH(variation.operator)
                others = self.select(split.ga, select)  # Iso+LineDD's second parents
            offspring("ga", self.ga(parents, others, mutate))
        if split.pg:
            parents = self.select(split.pg, select)
            goals = self.pg_goals(parents)
            offspring("pg", self.pg(parents, goals, trained.critic, g), goals)
        if split.ai:  # SWITCH(injection): dcrl-me
            cells = self.select(split.ai, select)
            offspring(
                "ai", self.inject(trained, cells), self.archive.descriptors[cells]
            )
        return np.concatenate(parts), np.array(operators), np.concatenate(intended)

    def tell(self, offspring: Offspring, results: Evaluations) -> dict:
        """Add the evaluated offspring of the last :meth:`ask` (:meth:`add`).

        With ``schedule = 'pipelined'`` it first waits for the next critic's
        training (:attr:`pipeline`), which must not see these transitions.

        Args:
            offspring: the last ask()'s (:attr:`pending`).
            results: their evaluations (:meth:`evaluate`).

        Returns:
            The generation's metrics row (also appended to :attr:`rows`).

        Raises:
            RuntimeError: no ask() is waiting for its tell().
            ValueError: ``offspring`` are not the last ask()'s.
            NonFiniteError: the results (or the pipelined training) hold a
                non-finite value; nothing is added and the offspring stay
                pending.
        """
        self._check_pending(offspring)
        waited = self._catch_up()  # pipelined: the next critic's training
        check_finite(offspring.generation, results)
        status = self.add(
            offspring.genomes, results, offspring.operators, offspring.intended
        )
        self.pending = None
        self.generation = offspring.generation
        self.evaluations += len(offspring.genomes)
        self.env_steps += results.env_steps
        timings = dict(offspring.timings)
        timings["time_critic_s"] = timings.get("time_critic_s", 0.0) + waited
        row = {
            "generation": self.generation,
            "evaluations": self.evaluations,
            "env_steps": self.env_steps,
            "wall_time_s": self.elapsed_s,
            "time_evaluation_s": results.wall_s,
            "time_critic_s": timings["time_critic_s"],
            "time_variation_s": timings.get("time_variation_s", 0.0),
            **archive_metrics(self.archive, self.task.qd_offset),
            **operator_counts(status, offspring.operators),
            **offspring.learning,
            **operator_counts(status, offspring.operators, CONDITIONED_OPERATORS),
            **descriptor_errors(
                offspring.operators, self._intended(offspring), results.descriptors
            ),
        }
        self.rows.append(row)
        return row

    def _check_pending(self, offspring: Offspring) -> None:
        """Refuse a tell() without ask(), or of offspring not the last ask()'s."""
        if self.pending is None:
            raise RuntimeError(
                "tell() was called without ask(): ask() for the offspring, "
                "evaluate them, then tell() them (Algorithm.step does all three)"
            )
        if offspring is not self.pending:
            raise ValueError(
                f"these offspring (generation {offspring.generation}) are not the "
                f"last ask()'s (generation {self.pending.generation}): tell() those"
            )

    def step(self) -> dict:
        """One generation (generation 0 is the random initial population): ask,
        evaluate, tell. After a failed evaluation the offspring stay
        :attr:`pending`: evaluate and tell them to go on (a new ask() would
        train the critic again, so it is refused).

        Returns:
            Its metrics row.

        Raises:
            RuntimeError: the budget is spent, or an ask() is pending.
            NonFiniteError, EvaluationError: as ask, evaluate and tell raise
                them, the message starting with the generation.
        """
        if self.finished:
            raise RuntimeError("the budget is spent; the run is finished")
        try:
            offspring = self.ask()
            results = self.evaluate(offspring.genomes, offspring.generation)
            return self.tell(offspring, results)
        except (NonFiniteError, EvaluationError) as err:
            self._settle()
            message = str(err)
            if not message.startswith("generation"):
                message = f"generation {self.generation + 1}: {message}"
            raise type(err)(message) from None
        except BaseException:
            self._settle()
            raise

    def _intended(self, offspring: Offspring) -> np.ndarray:
        if offspring.intended is not None:
            return offspring.intended
        return np.full((len(offspring.genomes), self.task.descriptor_dim), np.nan)

    # ------------------------------------------------------------ pipelining
    def _train(self, g: int) -> dict:
        """Train the critic and greedy actors for generation ``g`` on the replay
        buffer as it is; the training's diagnostics."""
        rng = seeding.generator(self.config.seed, "torch", 3, g)
        return self.learner.train(self.buffer, self.config.rl.critic_steps, rng)

    def _catch_up(self) -> float:
        """Wait for the pipelined training in flight (if any); seconds waited.
        Its errors (a non-finite loss) are raised here."""
        pipeline = self.pipeline
        if pipeline.training is None:
            return 0.0
        t0 = time.perf_counter()
        try:
            pipeline.learning = pipeline.training.result()
            pipeline.trained_for = self.generation + 2  # tell's generation + 1
        finally:
            pipeline.training = None
        return time.perf_counter() - t0

    def _settle(self) -> None:
        """After a failure: let a pipelined training in flight end (its error,
        if any, is not the one to report) before anything reads the state."""
        pipeline = self.pipeline
        if pipeline.training is not None:
            try:
                pipeline.training.exception()
            finally:
                pipeline.training = None

    def close(self) -> None:
        """Stop the evaluation workers and the learning threads."""
        self.evaluator.close()
        self._settle()
        for name in ("_pg_threads", "_critic_thread"):
            pool = getattr(self, name)
            if pool is not None:
                pool.shutdown()
                setattr(self, name, None)

    # ------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """Everything needed to continue this run exactly (see :mod:`bdlab.checkpoint`).

        Returns:
            A dict of plain values, arrays and tensors: counters, metrics
            rows, archive, buffer, learner and the pipeline's state.
        """
        a = self.archive
        return {
            "schema": checkpoint.SCHEMA,
            "config": json.dumps(self.config.to_dict(), sort_keys=True),
            "generation": self.generation,
            "evaluations": self.evaluations,
            "env_steps": self.env_steps,
            "elapsed_s": self.elapsed_s,
            "rows": list(self.rows),
            "archive": {
                "fitness": a.fitness,
                "descriptors": a.descriptors,
                "genomes": a.genomes,
                "filled": a.filled,
            },
            "buffer": {} if self.buffer is None else self.buffer.state_dict(),
            "learner": {} if self.learner is None else self.learner.state_dict(),
            "pipeline": {
                "trained_for": self.pipeline.trained_for,
                "learning": dict(self.pipeline.learning),
            },
        }

    def load_state_dict(self, state: dict) -> None:
        """Continue from a :meth:`state_dict` of the same config.

        Args:
            state: a state dict in today's format (:func:`bdlab.checkpoint.load`
                upgrades an old checkpoint's through :mod:`bdlab.migrate`).

        Raises:
            CheckpointError: the checkpoint's archive has another shape.
        """
        a, saved = self.archive, state["archive"]
        if saved["genomes"].shape != a.genomes.shape:
            raise checkpoint.CheckpointError(
                "the checkpoint's archive has another shape"
            )
        a.fitness[:] = saved["fitness"]
        a.descriptors[:] = saved["descriptors"]
        a.genomes[:] = saved["genomes"]
        a.filled[:] = saved["filled"]
        self.generation = int(state["generation"])
        self.evaluations = int(state["evaluations"])
        self.env_steps = int(state["env_steps"])
        self.rows = [dict(row) for row in state["rows"]]
        self._start = time.perf_counter() - float(state["elapsed_s"])
        if self.buffer is not None:
            self.buffer.load_state_dict(state["buffer"])
        if self.learner is not None:
            self.learner.load_state_dict(state["learner"])
        pipeline = state["pipeline"]
        self.pending = None
        self.pipeline = Pipeline(
            int(pipeline["trained_for"]), dict(pipeline["learning"])
        )
