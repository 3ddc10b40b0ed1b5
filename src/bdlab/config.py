"""Run configuration: frozen dataclasses, one docstring per field, budget presets.

Every value is checked when a config is built, before any compute, and a bad
one raises :class:`ConfigError` naming the value and what is allowed.

    >>> config = make_config("demo", task="walker", seed=3)
    >>> variant = dataclasses.replace(config, evaluations=500)  # derive a variant
    >>> variant.evaluations, variant.n_cells
    (500, 256)
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import os
import re
import textwrap
from dataclasses import dataclass, field

from bdlab import migrate


@dataclass(frozen=True)
class AlgorithmSpec:
    """What a named algorithm switches on in the one driver (:mod:`bdlab.algorithms`)."""

    critic: str | None
    """How the critic is trained: None (no critic), 'td3' (PGA-ME, Algorithm 4),
    'positives' (BD-aware, every sample its own goal) or 'contrastive'
    (Algorithm 6)."""
    descriptor_aware: bool
    """The critic, the PG variation and the greedy actors take a descriptor."""
    explore: bool = False
    """A share of PG offspring aim at the nearest empty cell instead of their own."""
    actor: str = "greedy"
    """The actor trained with the critic: 'greedy' (M greedy actors with fixed
    target descriptors, offered to the archive) or 'conditioned' (one
    descriptor-conditioned actor pi(s | d), DCG-ME and DCRL-ME)."""
    negatives: str = "synthetic"
    """Where a contrastive critic's negatives come from: 'synthetic' (thesis
    Algorithm 6: half the minibatch paired with other transitions' goals) or
    'intended' (DCRL-ME: each transition's goal is the descriptor its policy
    was meant to reach, its reward weighted by exp(-||achieved - intended|| / l))."""
    injection: bool = False
    """DCRL-ME: a share of the PG slots are actor-injection offspring, the
    conditioned actor folded into plain policies for descriptors of the archive."""
    actor_rollouts: bool = False
    """DCG-ME: the conditioned actor is also evaluated on targets from the
    archive every generation (counted in the budget, not added to the archive),
    so that the buffer holds transitions that missed their target."""


ALGORITHM_SPECS = {
    # MAP-Elites (thesis Algorithm 1): GA variation only.
    "me": AlgorithmSpec(critic=None, descriptor_aware=False),
    # PGA-MAP-Elites (Algorithms 2-4): TD3 critic, PG variation, 1 greedy actor.
    "pga-me": AlgorithmSpec(critic="td3", descriptor_aware=False),
    # The critic takes the descriptor, trained on positives only (thesis [8]).
    "bd-input": AlgorithmSpec(critic="positives", descriptor_aware=True),
    # BD-aware PGA-ME (Algorithms 5-6): contrastive loss + M greedy actors.
    "bd-pga": AlgorithmSpec(critic="contrastive", descriptor_aware=True),
    # The thesis's future work: some PG offspring aim at a nearby empty cell.
    "bd-pga-explore": AlgorithmSpec(
        critic="contrastive", descriptor_aware=True, explore=True
    ),
    # DCG-ME (Faldor et al., GECCO 2023): one descriptor-conditioned actor,
    # negatives from transitions that missed their intended descriptor, and
    # evaluated rollouts of the actor on archive targets.
    "dcg-me": AlgorithmSpec(
        critic="contrastive",
        descriptor_aware=True,
        actor="conditioned",
        negatives="intended",
        actor_rollouts=True,
    ),  # fmt: skip
    # DCRL-ME (Faldor et al., ACM TELO 2024): DCG-ME's critic and actor, with
    # actor-injection offspring instead of the actor's rollouts.
    "dcrl-me": AlgorithmSpec(
        critic="contrastive",
        descriptor_aware=True,
        actor="conditioned",
        negatives="intended",
        injection=True,
    ),  # fmt: skip
}
ALGORITHMS = tuple(ALGORITHM_SPECS)
"""Named algorithm configurations of the driver (:mod:`bdlab.algorithms`)."""

PG_SETTINGS = {"pga22": (50, 0.005), "gecco21": (10, 0.001)}
"""PG variation presets as (steps, learning rate): 'pga22' is the 2022 PGA-ME
re-analysis and the thesis's Fig. 4.3; 'gecco21' is the original PGA-ME paper."""

ARCHIVES = ("cvt", "grid")
GREEDY_SLOTS = ("shared", "extra")
"""How M greedy actors enter a generation's batch (:attr:`RunConfig.greedy_slots`)."""
GA_OPERATORS = ("iso_line_dd", "gaussian")
SCHEDULES = ("sync", "pipelined")
"""When the critic trains (:attr:`RunConfig.schedule`)."""
GREEDY_KINDS = ("greedy", "conditioned")
"""The actor trained with the critic (:attr:`RunConfig.greedy_kind`)."""
NEGATIVES = ("synthetic", "intended")
"""Where a contrastive critic's negatives come from (:attr:`RLConfig.negatives`)."""


class ConfigError(ValueError):
    """A configuration value that bdlab cannot use."""


def one_of(default, allowed, only_if=None):
    """A dataclass field whose value must be one of ``allowed``: a tuple, or
    a function returning one (for names another module defines, such as the
    tasks). Checked by :func:`check_choices`, read by :func:`allowed_values`.

    Args:
        default: the field's default (None: None is allowed too).
        allowed: the allowed values, or a function of no argument giving them.
        only_if: the algorithms that read the field, as :func:`only_if` takes
            them (None: every algorithm).

    Returns:
        A ``dataclasses.field`` with ``metadata["choices"] = allowed``.
    """
    return field(default=default, metadata={"choices": allowed, "only_if": only_if})


def only_if(spec, default=dataclasses.MISSING, default_factory=dataclasses.MISSING):
    """A dataclass field that only some algorithms read (:func:`reads`): those
    whose :class:`AlgorithmSpec` has ``spec``.

    Args:
        spec: an AlgorithmSpec attribute, read as true or false ('critic':
            the algorithms with a critic), or ``(attribute, value)``
            (``("critic", "contrastive")``).
        default: the field's default.
        default_factory: or what makes it (a nested config).

    Returns:
        A ``dataclasses.field`` with ``metadata["only_if"] = spec``.
    """
    return field(
        default=default, default_factory=default_factory, metadata={"only_if": spec}
    )


def _task_names() -> tuple[str, ...]:
    from bdlab.tasks import TASKS

    return tuple(sorted(TASKS))


def _simulators() -> tuple[str, ...]:
    from bdlab.tasks import SIMULATORS

    return tuple(SIMULATORS)


@dataclass(frozen=True)
class Budget:
    """A budget preset: evaluations plus the archive and batch sizes that fit them."""

    name: str
    evaluations: int
    """Total number of episodes (the budget unit)."""
    batch_size: int
    """Offspring evaluated per generation."""
    initial_population: int
    """Random genomes evaluated in generation 0."""
    n_cells: int
    """Archive cells."""
    cvt_samples: int
    """Uniform samples the CVT's k-means runs on."""
    critic_steps: int = 300
    """Critic training steps per generation (n_crit)."""
    pg_steps: int = 50
    """Gradient steps per PG offspring (n_grad)."""
    snapshots: tuple[float, ...] = (0.1, 0.5, 1.0)
    """Fractions of the budget at which the archive is saved (a report shows
    1/10, 1/2 and the end)."""


BUDGETS = {
    b.name: b
    for b in (
        # CI: seconds.
        Budget(
            "smoke",
            evaluations=60,
            batch_size=20,
            initial_population=20,
            n_cells=32,
            cvt_samples=5_000,
            critic_steps=20,
            pg_steps=5,
        ),
        # The teaching notebooks: each under 3 minutes on 2 cores on point-omni
        # (fewer critic and PG steps than PGA-ME's 300 and 50, and said so).
        Budget(
            "teach",
            evaluations=2_000,
            batch_size=100,
            initial_population=200,
            n_cells=256,
            cvt_samples=20_000,
            critic_steps=100,
            pg_steps=10,
        ),
        # The README's main command: about 10 minutes on 2 cores for ant-omni.
        Budget(
            "demo",
            evaluations=2_000,
            batch_size=100,
            initial_population=200,
            n_cells=256,
            cvt_samples=25_000,
        ),
        # Committed reports: about an hour on 2 cores for ant-omni.
        Budget(
            "small",
            evaluations=10_000,
            batch_size=100,
            initial_population=500,
            n_cells=1024,
            cvt_samples=50_000,
        ),
        # A tenth of the thesis: the evaluations at which it printed its
        # archives' sums (Fig. 5.2, 5.4), with its settings otherwise; the
        # archive is also saved at 2e4 and 5e4.
        Budget(
            "large",
            evaluations=100_000,
            batch_size=100,
            initial_population=500,
            n_cells=1024,
            cvt_samples=100_000,
            snapshots=(0.1, 0.2, 0.5, 1.0),
        ),
        # The thesis: 1e6 evaluations (a cluster).
        Budget(
            "paper",
            evaluations=1_000_000,
            batch_size=100,
            initial_population=500,
            n_cells=1024,
            cvt_samples=100_000,
        ),
    )
}


@dataclass(frozen=True)
class VariationConfig:
    """The GA operator and its settings."""

    operator: str = one_of("iso_line_dd", GA_OPERATORS)
    """GA operator: 'iso_line_dd' (Iso+LineDD) or 'gaussian'."""
    sigma_iso: float = 0.005
    """Iso+LineDD isotropic noise (PGA-ME 2022 re-analysis and thesis Fig. 4.3)."""
    sigma_line: float = 0.05
    """Iso+LineDD line noise (same source)."""
    line_per_tensor: bool = True
    """Draw the line coefficient once per parameter tensor (PGA-ME) rather than
    once per offspring (QDax)."""
    sigma_gauss: float = 0.02
    """Standard deviation of plain Gaussian mutation."""

    def __post_init__(self):
        check_choices(self, "variation.")
        for name in ("sigma_iso", "sigma_line", "sigma_gauss"):
            _nonnegative(self, "variation", name)
        _bool("variation.line_per_tensor", self.line_per_tensor)


@dataclass(frozen=True)
class RLConfig:
    """Critic, greedy actors and PG variation (PGA-ME's TD3 settings; see README)."""

    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of each of the twin critics."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critics."""
    greedy_lr: float = 3e-4
    """Adam learning rate of the greedy actors."""
    critic_batch: int = 256
    """Transitions per critic step (N; half positives, half negatives when contrastive)."""
    critic_steps: int = 300
    """Critic steps per generation (n_crit)."""
    gamma: float = 0.99
    """Discount."""
    tau: float = 0.005
    """Polyak rate of the target networks."""
    policy_noise: float = 0.2
    """Std of the target policy smoothing noise."""
    noise_clip: float = 0.5
    """Clip of the target policy smoothing noise."""
    policy_delay: int = 2
    """Greedy actors and target networks update every policy_delay-th critic step."""
    pg_steps: int = 50
    """Gradient steps per PG offspring (n_grad)."""
    pg_lr: float = 0.005
    """Adam learning rate of the PG variation."""
    pg_batch: int = 256
    """States per PG gradient step (shared by all PG offspring of a generation)."""
    pg_share: float = 0.5
    """Share of the non-greedy offspring made by PG variation (the rest by GA)."""
    length_scale: float = only_if(("critic", "contrastive"), 0.1)
    """Length scale l of the contrastive kernel exp(-||b_goal - b|| / l), with
    descriptors in [-1, 1] (DCRL-ME's value)."""
    reward_offset: float | None = None
    """Constant added to every reward stored for the critic, the same for every
    algorithm that trains one; None: the task's ``reward_offset`` (which makes
    rewards >= 0, as the contrastive kernel weighting needs)."""
    reward_clip: bool = True
    """Clip the offset rewards at 0 (DCRL-ME's ClipRewardWrapper): the walker's
    falling step (alive bonus -1) stays below the task's offset."""
    buffer_capacity: int = 1_000_000
    """Replay buffer capacity in transitions."""
    explore_share: float = only_if("explore", 0.5)
    """bd-pga-explore: share of PG offspring conditioned on a nearby empty cell."""
    negatives: str | None = one_of(None, NEGATIVES, only_if=("critic", "contrastive"))
    """Contrastive critics: 'synthetic' (thesis Algorithm 6) or 'intended'
    (DCRL-ME); None: the algorithm's (synthetic for bd-pga, intended for
    dcg-me and dcrl-me)."""
    injection_share: float = only_if("injection", 0.5)
    """dcrl-me: share of the PG slots that are actor-injection offspring
    (DCRL-ME: 64 of 128, so its 128 GA + 64 PG + 64 AI becomes 50 + 25 + 25)."""
    actor_rollouts: float = only_if("actor_rollouts", 0.25)
    """dcg-me: rollouts of the conditioned actor per generation, as a share of
    batch_size, on top of the batch (DCG-ME: 64 on top of 256)."""
    torch_threads: int = 1
    """Threads torch may use for training (fixed, so results never depend on the machine)."""
    device: str = "cpu"
    """Where the critic, greedy actors and PG variation compute: 'cpu', or
    'cuda' / 'cuda:N' for a GPU. Every random draw stays on the CPU, so a GPU
    run equals a CPU run up to float rounding (not bit for bit)."""

    def __post_init__(self):
        check_choices(self, "rl.")
        self._check_training()
        self._check_reward()
        if not _is_number(self.actor_rollouts) or not 0 <= self.actor_rollouts <= 10:
            raise ConfigError(
                f"rl.actor_rollouts = {self.actor_rollouts!r} must be a number in "
                "[0, 10] (rollouts per generation as a share of batch_size)"
            )
        _device("rl.device", self.device)

    def _check_training(self) -> None:
        """Widths, rates, shares, noises and step counts lie in their ranges."""
        _widths("rl.critic_hidden", self.critic_hidden)
        for name in ("critic_lr", "greedy_lr", "pg_lr", "length_scale"):
            _positive(f"rl.{name}", getattr(self, name))
        if not 1e-4 <= self.length_scale <= 1e4:  # float32 kernel: 0 or 1 outside
            raise ConfigError(
                f"rl.length_scale = {self.length_scale!r} must lie in [1e-4, 1e4] "
                "(descriptors lie in [-1, 1]; the thesis gives no value, the "
                "length_scale ablation tries 0.02 to 1)"
            )
        for name in ("gamma", "tau", "pg_share", "explore_share", "injection_share"):
            _fraction(f"rl.{name}", getattr(self, name))
        for name in ("policy_noise", "noise_clip"):
            _nonnegative(self, "rl", name)
        for name in ("critic_batch", "pg_batch", "policy_delay", "torch_threads"):
            _int(f"rl.{name}", getattr(self, name), minimum=1)
        for name in ("critic_steps", "pg_steps"):
            _int(f"rl.{name}", getattr(self, name), minimum=0)
        _int("rl.buffer_capacity", self.buffer_capacity, minimum=self.critic_batch)

    def _check_reward(self) -> None:
        """The reward offset is None or a moderate finite number; the clip a bool."""
        if self.reward_offset is not None and (
            not _is_number(self.reward_offset) or not math.isfinite(self.reward_offset)
        ):
            raise ConfigError(
                f"rl.reward_offset = {self.reward_offset!r} must be a number or None"
            )
        if self.reward_offset is not None and abs(self.reward_offset) > 1e6:
            raise ConfigError(
                f"rl.reward_offset = {self.reward_offset!r} must lie in [-1e6, 1e6] "
                "(the tasks' offsets are 0 to 3.24 per step)"
            )
        _bool("rl.reward_clip", self.reward_clip)


@dataclass(frozen=True)
class RunConfig:
    """One run: task, algorithm, budget, seed and every setting they need.

    Build it with :func:`make_config`, which fills the budget's numbers in.
    """

    task: str = one_of("ant-omni", _task_names)
    """Task name: one of bdlab.tasks.TASKS ('walker', 'ant', 'ant-omni',
    'halfcheetah', 'hopper', 'point-omni')."""
    algo: str = one_of("me", ALGORITHMS)
    """Algorithm: one of ALGORITHMS."""
    budget: str = one_of("demo", (*BUDGETS, "custom"))
    """Budget preset the numbers below came from ('smoke', 'teach', 'demo', 'small',
    'large', 'paper'); recorded, the numbers themselves are what counts."""
    seed: int = 0
    """Root of the run's seed tree (>= 0)."""
    evaluations: int = BUDGETS["demo"].evaluations
    """Total episodes to run, the initial population included."""
    batch_size: int = BUDGETS["demo"].batch_size
    """Offspring per generation."""
    initial_population: int = BUDGETS["demo"].initial_population
    """Random genomes evaluated in generation 0."""
    archive: str = one_of("cvt", ARCHIVES)
    """Archive kind: 'cvt' (Voronoi cells) or 'grid'."""
    n_cells: int = BUDGETS["demo"].n_cells
    """Number of archive cells (for 'grid': a perfect power, resolution^d)."""
    cvt_samples: int = BUDGETS["demo"].cvt_samples
    """Uniform samples for the CVT's k-means (>= n_cells)."""
    centroid_seed: int = 0
    """Seed of the CVT; shared by all run seeds so their archives compare."""
    descriptor_bounds: tuple[tuple[float, float], ...] | None = None
    """Raw (low, high) bounds per descriptor dimension; None keeps the task's."""
    simulator: str = one_of("fast", _simulators)
    """Locomotion tasks: 'fast' (bdlab's batched pybullet calls) or 'reference'
    (pybullet_envs_gymnasium). Bit-identical episodes, so never changes results."""
    policy_hidden: tuple[int, ...] = (128, 128)
    """Hidden layer widths of the MLP policies."""
    variation: VariationConfig = field(default_factory=VariationConfig)
    """The GA operator."""
    greedy_actors: int = only_if("critic", 1)
    """Greedy actors M, each offered to the archive every generation (algorithms
    with a critic; M > 1 needs a BD-aware one). Their target descriptors are the
    M centroids of a CVT of the descriptor space; M = 1 is its centre."""
    greedy_slots: str = one_of("shared", GREEDY_SLOTS, only_if="critic")
    """Where M greedy actors' evaluations come from: 'shared' takes them out of
    the batch (batch_size = M + GA + PG, so more actors mean fewer GA and PG
    offspring), 'extra' keeps the GA and PG counts of M = 1 and grows the
    batch by M - 1. Either way every evaluation counts against the budget."""
    greedy_kind: str | None = one_of(None, GREEDY_KINDS, only_if="critic")
    """The actor trained with the critic: 'greedy' (M greedy actors with target
    descriptors, the thesis) or 'conditioned' (one pi(s | d), DCG-ME's; BD-aware
    critics only); None: the algorithm's ('conditioned' for dcg-me and dcrl-me)."""
    schedule: str = one_of("sync", SCHEDULES, only_if="critic")
    """When the critic and greedy actors train (algorithms with a critic).
    'sync' (Algorithm 1 as the thesis writes it): before each generation's
    variation, on every transition so far. 'pipelined' (the original
    PGA-MAP-Elites implementation's overlap): the critic for generation g + 1
    trains while generation g is varied and evaluated, on the buffer before
    g's transitions, so each generation's offspring come from a critic one
    generation stale; the same seed gives the same run on any number of
    workers."""
    rl: RLConfig = only_if("critic", default_factory=RLConfig)
    """Critic, greedy actors and PG variation."""
    snapshots: tuple[float, ...] = (0.1, 0.5, 1.0)
    """Fractions of the budget at which the archive is saved as .npz."""
    workers: int = 0
    """Cores of the run: evaluation worker processes, and threads for the PG
    offspring of a generation (each thread varies its own share of them); 0
    means one per core. Never changes results."""
    checkpoint_every: int = 10
    """Write a checkpoint after generation 0 and then every this many
    generations (0: only when stopped by SIGINT/SIGTERM, or at a failure where
    the state is consistent). Never changes results."""
    keep_checkpoint: bool = False
    """Keep the last checkpoint when the run finishes (it holds the replay buffer)."""
    episode_timeout_s: float = 600.0
    """A pool that finishes no chunk of episodes for this long (the largest
    chunk of a batch is batch / (2 * workers) episodes, see
    ``evaluation.guided_chunks``) is taken as hung, replaced, and its batch
    re-run."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self):
        check_choices(self)
        self._check_counts()
        self._check_shapes()
        self._check_actor_kind()
        self._check_greedy_actors()
        self._check_negatives()
        self._check_task()
        self._check_resources()

    # ------------------------------------------------------------ checks
    def _check_counts(self) -> None:
        """Counts are integers in their ranges (:data:`LIMITS`), the other
        numbers and switches of their type; the initial population fits the
        budget."""
        _int("seed", self.seed, minimum=0)
        for name in ("evaluations", "batch_size", "initial_population", "n_cells"):
            _int(name, getattr(self, name), minimum=1)
        _int("cvt_samples", self.cvt_samples, minimum=self.n_cells)
        _int("centroid_seed", self.centroid_seed, minimum=0)
        _int("workers", self.workers, minimum=0)
        _int("checkpoint_every", self.checkpoint_every, minimum=0)
        _bool("keep_checkpoint", self.keep_checkpoint)
        _positive("episode_timeout_s", self.episode_timeout_s)
        _bool("progress", self.progress)
        if self.initial_population > self.evaluations:
            raise ConfigError(
                f"initial_population = {self.initial_population} exceeds the budget "
                f"of {self.evaluations} evaluations"
            )
        _int("greedy_actors", self.greedy_actors, minimum=1)

    def _check_shapes(self) -> None:
        """Widths, snapshot fractions and the nested configs have their form."""
        _widths("policy_hidden", self.policy_hidden)
        if (
            not isinstance(self.snapshots, tuple)
            or not self.snapshots
            or any(not _is_number(s) or not 0 < s <= 1 for s in self.snapshots)
        ):
            raise ConfigError(
                f"snapshots = {self.snapshots!r} must be fractions in (0, 1]"
            )
        if not isinstance(self.variation, VariationConfig):
            raise ConfigError("variation must be a VariationConfig")
        if not isinstance(self.rl, RLConfig):
            raise ConfigError("rl must be an RLConfig")

    def _check_actor_kind(self) -> None:
        """The conditioned actor needs a BD-aware critic and is one actor; an
        algorithm built on it cannot have greedy actors instead."""
        spec = self.spec
        if self.greedy_kind == "conditioned" and not spec.descriptor_aware:
            raise ConfigError(
                f"greedy_kind = 'conditioned' needs a BD-aware critic; algo "
                f"{self.algo!r} has {_critic_words(spec)}"
            )
        if self.greedy_kind == "greedy" and spec.actor == "conditioned":
            raise ConfigError(
                f"algo {self.algo!r} is built on the conditioned actor "
                "(greedy_kind = 'greedy' would leave it nothing to inject or "
                "roll out); use bd-pga for greedy actors"
            )
        if self.actor_kind() == "conditioned" and self.greedy_actors != 1:
            raise ConfigError(
                f"greedy_actors = {self.greedy_actors} has no effect with the "
                "conditioned actor (one pi(s | d) for every target); leave it at 1"
            )

    def _check_greedy_actors(self) -> None:
        """M > 1 greedy actors need a BD-aware critic, and M shared slots
        must leave room in the batch for GA and PG offspring."""
        spec = self.spec
        if self.greedy_actors > 1 and not spec.descriptor_aware:
            raise ConfigError(
                f"greedy_actors = {self.greedy_actors} needs a BD-aware critic; "
                f"algo {self.algo!r} has {_critic_words(spec)}"
                " (use bd-input, bd-pga or bd-pga-explore, or greedy_actors = 1)"
            )
        if (
            spec.critic is not None
            and self.greedy_slots == "shared"
            and self.greedy_actors >= self.batch_size
        ):
            raise ConfigError(
                f"greedy_actors = {self.greedy_actors} does not fit a batch of "
                f"{self.batch_size} offspring with greedy_slots = 'shared'; use at "
                f"most {self.batch_size - 1}, or greedy_slots = 'extra'"
            )

    def _check_negatives(self) -> None:
        """``rl.negatives`` is for contrastive critics only."""
        spec = self.spec
        if self.rl.negatives is not None and spec.critic != "contrastive":
            raise ConfigError(
                f"rl.negatives = {self.rl.negatives!r} applies to contrastive "
                f"critics only; algo {self.algo!r} has "
                f"{'no critic' if spec.critic is None else repr(spec.critic)}"
            )

    def _check_task(self) -> None:
        """The task accepts the descriptor bounds and simulator; a grid's cell
        count is a perfect power of the descriptor dimension."""
        from bdlab.tasks import TaskError, get_task

        try:
            task = get_task(self.task, self.descriptor_bounds, self.simulator)
        except TaskError as err:
            raise ConfigError(str(err)) from None
        for low, high, name in zip(
            task.descriptor_low, task.descriptor_high, task.descriptor_names,
            strict=True,
        ):  # fmt: skip
            if not math.isfinite(high - low):
                raise ConfigError(
                    f"descriptor_bounds ({low:g}, {high:g}) for {name!r}: the "
                    "width high - low overflows to infinity (every descriptor "
                    "would land in one cell); give bounds whose difference is "
                    "a finite number"
                )
        if self.archive == "grid":
            resolution = round(self.n_cells ** (1 / task.descriptor_dim))
            if resolution**task.descriptor_dim != self.n_cells:
                raise ConfigError(
                    f"n_cells = {self.n_cells} is not resolution^{task.descriptor_dim} "
                    f"for a {task.descriptor_dim}-D grid; try "
                    f"{resolution**task.descriptor_dim} or "
                    f"{(resolution + 1) ** task.descriptor_dim}"
                )

    def _check_resources(self) -> None:
        """The run fits :data:`MAX_ENV_STEPS`, :data:`MAX_GRADIENT_SAMPLES` and
        :data:`MAX_MEMORY_BYTES` (each setting may lie inside :data:`LIMITS`
        while their product does not)."""
        task = self.task_spec()
        steps = self.evaluations * task.episode_length
        if steps > MAX_ENV_STEPS:
            raise ConfigError(
                f"evaluations = {self.evaluations} on {self.task} is "
                f"{self.evaluations:,} x {task.episode_length} = {steps:,} env "
                f"steps, more than bdlab allows ({MAX_ENV_STEPS:,}, the thesis's "
                "paper budget on a locomotion task); such a run would never finish"
            )
        if self.spec.critic is not None:
            generations = 1 + -(-(self.evaluations - self.initial_population)
                                // self.batch_size)  # fmt: skip
            rl = self.rl
            for what, count in (
                ("rl.critic_steps x rl.critic_batch",
                 generations * rl.critic_steps * rl.critic_batch),
                ("batch_size x rl.pg_steps x rl.pg_batch",
                 generations * self.batch_size * rl.pg_steps * rl.pg_batch),
            ):  # fmt: skip
                if count > MAX_GRADIENT_SAMPLES:
                    raise ConfigError(
                        f"{what} over {generations:,} generations is {count:,} "
                        "samples of gradient steps, more than bdlab allows "
                        f"({MAX_GRADIENT_SAMPLES:,}); such a run would never finish"
                    )
        need = self.memory_estimate()
        largest = max(need, key=need.get)
        if sum(need.values()) > MAX_MEMORY_BYTES:
            raise ConfigError(
                f"this run would need about {sum(need.values()) / 2**30:,.0f} GiB "
                f"of memory, more than bdlab allows ({MAX_MEMORY_BYTES // 2**30} "
                f"GiB); the largest part, {largest}, is about "
                f"{need[largest] / 2**30:,.0f} GiB"
            )

    def memory_estimate(self) -> dict[str, int]:
        """The bytes of the run's largest arrays, by what sets them (a lower
        bound of what it needs: enough to refuse a run that cannot fit).

        Returns:
            ``{what (the settings that size it): bytes}``.
        """
        from bdlab.policy import PolicyShape

        task = self.task_spec()
        d = task.descriptor_dim
        genome = PolicyShape(task.obs_dim + d, task.action_dim, self.policy_hidden)
        genome_bytes = 4 * genome.n_params
        batch = max(self.batch_size, self.initial_population)
        need = {
            "the archive's genomes (n_cells x policy_hidden)": self.n_cells
            * genome_bytes,
            "a generation's genomes (batch_size or initial_population x "
            "policy_hidden)": 2 * batch * genome_bytes,
        }
        if self.archive == "cvt":
            need["the CVT's k-means (cvt_samples)"] = 8 * 4 * self.cvt_samples * d
        if self.spec.critic is not None:
            rl = self.rl
            rows = min(rl.buffer_capacity, self.evaluations * task.episode_length)
            row = 4 * (2 * task.obs_dim + task.action_dim + 2 * d + 3)
            need["the replay buffer (rl.buffer_capacity)"] = rows * row
            critic = PolicyShape(
                task.obs_dim + task.action_dim + d, 1, rl.critic_hidden
            )
            need["the networks (rl.critic_hidden, greedy_actors)"] = (
                4 * 8 * critic.n_params + 4 * self.greedy_actors * genome_bytes
            )
        return need

    # ------------------------------------------------------------ derived
    def task_spec(self):
        """The :class:`bdlab.tasks.Task` this config runs."""
        from bdlab.tasks import get_task

        return get_task(self.task, self.descriptor_bounds, self.simulator)

    @property
    def spec(self) -> AlgorithmSpec:
        """What :attr:`algo` switches on."""
        return ALGORITHM_SPECS[self.algo]

    def critic_reward_offset(self) -> float:
        """The constant added to every reward the critic is trained on: the
        same for every algorithm with a critic (``rl.reward_offset``, or the
        task's when that is None); 0.0 when there is no critic."""
        if self.spec.critic is None:
            return 0.0
        if self.rl.reward_offset is not None:
            return float(self.rl.reward_offset)
        return float(self.task_spec().reward_offset)

    def actor_kind(self) -> str:
        """'greedy' or 'conditioned' (:attr:`greedy_kind`, or the algorithm's)."""
        return self.greedy_kind or self.spec.actor

    def critic_negatives(self) -> str:
        """'synthetic' or 'intended' (:attr:`RLConfig.negatives`, or the algorithm's)."""
        return self.rl.negatives or self.spec.negatives

    def actor_rollouts(self) -> int:
        """dcg-me's evaluated rollouts of the conditioned actor per generation."""
        if not self.spec.actor_rollouts:
            return 0
        return round(self.rl.actor_rollouts * self.batch_size)

    def generation_size(self) -> int:
        """Evaluations per generation after generation 0: ``batch_size``, plus
        M - 1 extra greedy actors with ``greedy_slots = 'extra'``, plus dcg-me's
        rollouts of the conditioned actor."""
        size = self.batch_size + self.actor_rollouts()
        if self.spec.critic is not None and self.greedy_slots == "extra":
            size += self.greedy_actors - 1
        return size

    def n_workers(self) -> int:
        return self.workers or os.cpu_count() or 1

    # ------------------------------------------------------------ files
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> RunConfig:
        """The config of a ``config.json`` object, one an older bdlab wrote
        included (upgraded by :func:`bdlab.migrate.config`; fields added since
        get their defaults, as such runs ran).

        Args:
            data: the JSON object (lists where the config holds tuples).

        Returns:
            The config.

        Raises:
            ConfigError: an unknown key, or a value bdlab cannot use.
            TypeError: a value of the wrong type where no check names it.
        """
        data = dict(migrate.config(data))
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ConfigError(f"unknown config keys {sorted(unknown)}")
        if "variation" in data and isinstance(data["variation"], dict):
            data["variation"] = VariationConfig(**data["variation"])
        if "rl" in data and isinstance(data["rl"], dict):
            rl = dict(data["rl"])
            if isinstance(rl.get("critic_hidden"), list):
                rl["critic_hidden"] = tuple(rl["critic_hidden"])
            data["rl"] = RLConfig(**rl)
        for key in ("policy_hidden", "snapshots"):
            if key in data and isinstance(data[key], list):
                data[key] = tuple(data[key])
        if data.get("descriptor_bounds") is not None:
            data["descriptor_bounds"] = tuple(
                tuple(b) for b in data["descriptor_bounds"]
            )
        return cls(**data)


def make_config(budget: str = "demo", **overrides) -> RunConfig:
    """A :class:`RunConfig` with ``budget``'s numbers, then ``overrides`` on top.

    ``rl`` may be an :class:`RLConfig` or a dict of its fields to change.
    """
    _choice("budget", budget, BUDGETS)
    preset = BUDGETS[budget]
    rl = overrides.pop("rl", None)
    if not isinstance(rl, RLConfig):
        known_rl = {f.name for f in dataclasses.fields(RLConfig)}
        rl = {k: v for k, v in (rl or {}).items() if v is not None}
        if set(rl) - known_rl:
            raise ConfigError(
                f"unknown rl keys {sorted(set(rl) - known_rl)}; known: {sorted(known_rl)}"
            )
        rl = RLConfig(
            **{"critic_steps": preset.critic_steps, "pg_steps": preset.pg_steps, **rl}
        )
    values = {
        "rl": rl,
        "budget": budget,
        "evaluations": preset.evaluations,
        "batch_size": preset.batch_size,
        "initial_population": preset.initial_population,
        "n_cells": preset.n_cells,
        "cvt_samples": preset.cvt_samples,
        "snapshots": preset.snapshots,
    }
    values.update({k: v for k, v in overrides.items() if v is not None})
    known = {f.name for f in dataclasses.fields(RunConfig)}
    unknown = set(values) - known
    if unknown:
        raise ConfigError(
            f"unknown config keys {sorted(unknown)}; known: {sorted(known)}"
        )
    return RunConfig(**values)


EXECUTION_ONLY = (
    "workers",
    "progress",
    "checkpoint_every",
    "keep_checkpoint",
    "episode_timeout_s",
    "simulator",
    "snapshots",
    "rl.device",
    "rl.torch_threads",
)
"""Settings of where and how a run executes (its workers, device, threads,
reports and checkpoints): not science, so an ablation arm may not set them
(``snapshots`` too: a report needs them at 1/10, 1/2 and the end). Most never
change what a run computes; ``rl.device`` and ``rl.torch_threads`` above 2 can
change the last bits (docs/reproducibility.md), and config.json records both."""

RUN_AXES = ("task", "seed", "budget")
"""Settings an ablation file gives for all its runs (tasks, seeds, budget)."""


def setting_paths() -> dict[str, str]:
    """Every setting of a :class:`RunConfig` by name: the flat field name
    (``critic_steps``) and its dotted path (``rl.critic_steps``) both map to
    the dotted path. Derived from the dataclasses, so it never drifts."""
    paths = {}
    for f in dataclasses.fields(RunConfig):
        if f.name in ("rl", "variation"):
            continue
        paths[f.name] = f.name
    for section, cls in (("rl", RLConfig), ("variation", VariationConfig)):
        for f in dataclasses.fields(cls):
            paths[f"{section}.{f.name}"] = f"{section}.{f.name}"
            paths.setdefault(f.name, f"{section}.{f.name}")
    return paths


def _tupled(value):
    """TOML and JSON give lists where the config holds tuples."""
    if isinstance(value, list | tuple):
        return tuple(_tupled(v) for v in value)
    return value


def normalise_settings(settings: dict, where: str = "") -> dict:
    """``settings`` (flat names, dotted paths, or ``rl`` / ``variation``
    tables) as ``{dotted path: value}``. An unknown name is refused, naming
    the nearest known one."""
    import difflib

    paths = setting_paths()
    out = {}
    for key, value in settings.items():
        if key in ("rl", "variation") and isinstance(value, dict):
            out |= normalise_settings(
                {f"{key}.{k}": v for k, v in value.items()}, where
            )
            continue
        if not isinstance(key, str) or key not in paths:
            near = difflib.get_close_matches(str(key), list(paths), n=1, cutoff=0.6)
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise ConfigError(
                f"unknown setting {key!r}{where}{hint} (any field of RunConfig, RLConfig "
                "or VariationConfig, e.g. 'greedy_actors', 'critic_steps', "
                "'rl.reward_offset', 'variation.sigma_line')"
            )
        out[paths[key]] = _tupled(value)
    return out


def override(config: RunConfig, settings: dict) -> RunConfig:
    """``config`` with ``settings`` (see :func:`normalise_settings`) set, every
    value checked as when a config is built."""
    settings = normalise_settings(settings)
    data = config.to_dict()
    for path, value in settings.items():
        section, _, name = path.rpartition(".")
        (data[section] if section else data)[name] = value
    try:
        return RunConfig.from_dict(data)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        culprit = _first_failing(config, settings) or next(iter(settings))
        raise ConfigError(
            f"{culprit} = {settings[culprit]!r} has the wrong type ({err})"
        ) from None


def _first_failing(config: RunConfig, settings: dict) -> str | None:
    """The first of ``settings`` whose value cannot be set alone."""
    for path, value in settings.items():
        data = config.to_dict()
        section, _, name = path.rpartition(".")
        (data[section] if section else data)[name] = value
        try:
            RunConfig.from_dict(data)
        except (TypeError, ValueError):
            return path
    return None


def field_docs(cls) -> dict[str, str]:
    """The docstring written under each field of dataclass ``cls``."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


# ------------------------------------------------------------------ checks


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _device(name, value) -> None:
    if not isinstance(value, str) or not re.fullmatch(r"cpu|cuda(:\d+)?", value):
        raise ConfigError(
            f"{name} = {value!r} is not a device; choose 'cpu', 'cuda' or 'cuda:N'"
        )
    if value != "cpu":
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(
                f"{name} = {value!r} but torch sees no GPU (torch "
                f"{torch.__version__}, torch.cuda.is_available() is False); "
                "use 'cpu' or install a CUDA build of torch"
            )
        index = int(value.partition(":")[2] or 0)
        if index >= torch.cuda.device_count():
            raise ConfigError(
                f"{name} = {value!r} but torch sees {torch.cuda.device_count()} GPU(s)"
            )


def _widths(name, value) -> None:
    """Hidden layer widths: a non-empty tuple of positive integers, at most
    :data:`MAX_WIDTH` each and :data:`MAX_LAYERS` of them."""
    if (
        not isinstance(value, tuple)
        or not value
        or any(not isinstance(h, int) or isinstance(h, bool) or h < 1 for h in value)
    ):
        raise ConfigError(f"{name} = {value!r} must be positive integers")
    if len(value) > MAX_LAYERS or max(value) > MAX_WIDTH:
        raise ConfigError(
            f"{name} = {value!r} is more than bdlab allows: at most {MAX_LAYERS} "
            f"hidden layers of at most {MAX_WIDTH:,} units (the thesis's are "
            "128 and 256 wide)"
        )


def _critic_words(spec: AlgorithmSpec) -> str:
    """'no critic' or 'a plain one' (a critic that takes no descriptor)."""
    return "no critic" if spec.critic is None else "a plain one"


def _allowed(f: dataclasses.Field) -> tuple | None:
    """The values field ``f`` allows (:func:`one_of`), None where any."""
    allowed = f.metadata.get("choices")
    if callable(allowed):
        allowed = allowed()
    return None if allowed is None else tuple(allowed)


def check_choices(config, prefix: str = "") -> None:
    """Check every :func:`one_of` field of dataclass ``config`` (a field
    whose default is None also allows None).

    Args:
        config: a RunConfig, RLConfig or VariationConfig.
        prefix: its dotted path for the message ('rl.', 'variation.', '').

    Raises:
        ConfigError: naming the field, the value and the allowed values.
    """
    for f in dataclasses.fields(config):
        allowed = _allowed(f)
        value = getattr(config, f.name)
        if allowed is None or (value is None and f.default is None):
            continue
        _choice(prefix + f.name, value, allowed)


def allowed_values() -> dict[str, tuple]:
    """The allowed values of every setting that has a fixed set of them, by
    its dotted path, as the fields declare them (:func:`one_of`): what the
    CLI offers as choices and the docs' tables list.

    >>> allowed_values()["rl.negatives"]
    ('synthetic', 'intended')

    Returns:
        dotted path ('algo', 'rl.negatives', 'variation.operator') -> values.
        'budget' holds the presets and 'custom' (recorded only, for configs
        built without a preset).
    """
    found = {}
    for section, cls in (("", RunConfig), ("rl", RLConfig),
                         ("variation", VariationConfig)):  # fmt: skip
        for f in dataclasses.fields(cls):
            allowed = _allowed(f)
            if allowed is not None:
                found[f"{section}.{f.name}" if section else f.name] = allowed
    return found


def reads(algo: str, path: str) -> bool:
    """Whether algorithm ``algo`` reads the setting ``path``: the
    :func:`only_if` of its field and of the section it lies in (``rl``: the
    algorithms with a critic) hold for the algorithm's :class:`AlgorithmSpec`.

    >>> reads("me", "rl.critic_lr"), reads("pga-me", "rl.critic_lr")
    (False, True)
    >>> reads("bd-pga", "rl.explore_share"), reads("bd-pga", "seed")
    (False, True)

    Args:
        algo: one of :data:`ALGORITHMS`.
        path: a dotted setting ('seed', 'rl.critic_lr', 'variation.sigma_iso').

    Returns:
        True where the algorithm reads it.
    """
    spec, cls = ALGORITHM_SPECS[algo], RunConfig
    for name in path.split("."):
        f = next(f for f in dataclasses.fields(cls) if f.name == name)
        if not _has(spec, f.metadata.get("only_if")):
            return False
        cls = f.default_factory  # a section's dataclass (rl, variation)
    return True


def _has(spec: AlgorithmSpec, condition) -> bool:
    """Whether ``spec`` meets an :func:`only_if` condition (None: always)."""
    if condition is None:
        return True
    if isinstance(condition, tuple):
        attribute, value = condition
        return getattr(spec, attribute) == value
    return bool(getattr(spec, condition))


def _choice(name, value, allowed) -> None:
    if value not in allowed:
        raise ConfigError(
            f"{name} = {value!r} is not known; choose one of {list(allowed)}"
        )


LIMITS = {
    "evaluations": 10**9, "batch_size": 10**6, "initial_population": 10**7,
    "n_cells": 10**7, "cvt_samples": 10**7, "greedy_actors": 10**4,
    "workers": 4096, "checkpoint_every": 10**9, "rl.critic_batch": 10**6,
    "rl.pg_batch": 10**6, "rl.policy_delay": 10**6, "rl.torch_threads": 1024,
    "rl.critic_steps": 10**6, "rl.pg_steps": 10**6, "rl.buffer_capacity": 10**9,
    "seed": 2**32 - 1, "centroid_seed": 2**32 - 1,
}  # fmt: skip
"""Upper bounds of integer settings: past them a run would never finish (or
never fit in memory), so a larger value is a typo, refused before any compute.
The thesis's own run (1e6 evaluations, 300 critic steps) is far inside.
Products of settings are bounded too (:meth:`RunConfig._check_resources`)."""

LIMIT_WORDS = {
    "seed": "a seed is an integer from 0 to 4,294,967,295 (2**32 - 1)",
    "centroid_seed": "a seed is an integer from 0 to 4,294,967,295 (2**32 - 1)",
    "workers": "a run uses at most 4,096 cores",
    "rl.torch_threads": "torch trains on at most 1,024 threads",
}
"""What a limit of :data:`LIMITS` allows, where "such a run would never finish"
would not be why."""

MAX_ENV_STEPS = 10**9
"""The most env steps (evaluations x episode length) a run may take: the
thesis's paper budget (1e6 evaluations) on a locomotion task (1 000 steps)."""
MAX_GRADIENT_SAMPLES = 10**11
"""The most minibatch samples a run may train on, for the critic
(generations x critic_steps x critic_batch) and for PG variation (generations
x batch_size x pg_steps x pg_batch): about 100 times the thesis's paper run."""
MAX_MEMORY_BYTES = 64 * 2**30
"""The most memory a run's arrays may need (:meth:`RunConfig.memory_estimate`)."""
MAX_WIDTH = 8192
"""The widest hidden layer of a policy or critic."""
MAX_LAYERS = 16
"""The most hidden layers of a policy or critic."""


def _int(name, value, minimum) -> None:
    if not isinstance(value, int) or isinstance(value, bool):
        raise ConfigError(f"{name} = {value!r} must be an integer >= {minimum}")
    if value < minimum:
        raise ConfigError(f"{name} = {value} must be >= {minimum}")
    if name in LIMITS and value > LIMITS[name]:
        why = LIMIT_WORDS.get(
            name, f"at most {LIMITS[name]:,}; such a run would never finish"
        )
        raise ConfigError(f"{name} = {value} is more than bdlab allows: {why}")


def _positive(name, value) -> None:
    if not _is_number(value) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{name} = {value!r} must be a finite number > 0")


def _nonnegative(section, prefix: str, name: str) -> None:
    """Check that ``section.name`` is a finite number >= 0, and store -0.0 as 0.0.

    -0.0 compares equal to 0 but numpy's samplers refuse it as a scale
    ("scale < 0"), so it is normalised here rather than failing mid-run.
    """
    value = getattr(section, name)
    if not _is_number(value) or not math.isfinite(value) or value < 0:
        raise ConfigError(f"{prefix}.{name} = {value!r} must be a finite number >= 0")
    if value == 0:
        object.__setattr__(section, name, type(value)(0))


def _fraction(name, value) -> None:
    if not _is_number(value) or not 0 <= value <= 1:
        raise ConfigError(f"{name} = {value!r} must be a number in [0, 1]")


def _bool(name, value) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{name} = {value!r} must be true or false")
