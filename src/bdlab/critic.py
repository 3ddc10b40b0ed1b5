"""The critic: TD3's twin Q-networks, optionally BD-aware, and how they are trained.

One class serves PGA-MAP-Elites and the thesis's BD-aware variant: with
``descriptor_dim > 0`` the critic's input is ``[obs, action, b]`` and it
approximates Q(s, a, b), a value function over behaviour goals (thesis section
3.1.2); with 0 it is TD3's Q(s, a). Descriptors enter the network rescaled from
the archive's [0, 1] to [-1, 1] (:func:`bdlab.nets.critic_descriptor`, as
DCRL-ME does).

Training (:class:`ActorCritic`) is Algorithm 4 (PGA-ME, ``mode='td3'``) or
Algorithm 6 (contrastive, ``mode='contrastive'``), or the earlier BD-input
proposal where every sample is its own goal (``mode='positives'``); ``mode``
is the algorithm's ``critic`` setting. The pieces are small functions so that
a test or a notebook can check each one: :func:`smoothed_actions`,
:func:`td3_target`, :func:`kernel`, :func:`contrastive_goals`.

Words: *target networks* are the Polyak copies (``Critic.target``,
``target=True``); the *TD target* is y (:meth:`ActorCritic.td_targets`); a
*goal* is the descriptor b a value or an action is conditioned on; the
*intended* descriptor d' is the goal of the policy a transition came from.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING

import numpy as np
import torch

from bdlab import nets
from bdlab.greedy import Actor
from bdlab.replay import Batch, ReplayBuffer

if TYPE_CHECKING:
    from bdlab.config import RLConfig

MODES = ("td3", "positives", "contrastive")


class NonFiniteError(RuntimeError):
    """A NaN or infinity where training needs finite numbers."""


class Critic:
    """Twin critics Q1, Q2 (two stacked MLPs) and their target networks.

    Args:
        obs_dim: observation size.
        action_dim: action size.
        descriptor_dim: d for a BD-aware critic Q(s, a, b); 0 for TD3's Q(s, a).
        hidden: hidden layer widths of each critic.
        generator: the initial weights' random stream (drawn on the CPU).
        device: where the critic computes.

    Attributes:
        params: the twin critics, one stack of 2 (:mod:`bdlab.nets`).
        target: their target networks (Polyak averages; None in a
            :meth:`frozen` copy).
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        descriptor_dim: int = 0,
        hidden: tuple[int, ...] = (256, 256),
        generator: torch.Generator | None = None,
        device: str | torch.device = "cpu",
    ):
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.descriptor_dim = descriptor_dim
        dims = [obs_dim + action_dim + descriptor_dim, *hidden, 1]
        sizes = list(zip(dims[:-1], dims[1:], strict=True))
        # drawn on the CPU whatever the device, so every device starts alike
        params = nets.init_linear(2, sizes, generator or torch.Generator())
        self.params = nets.to_device(params, device)
        self.target = nets.clone(self.params)

    @property
    def device(self) -> torch.device:
        """Where the critic computes."""
        return self.params[0].device

    def _input(
        self, obs: torch.Tensor, action: torch.Tensor, goal: torch.Tensor | None
    ) -> torch.Tensor:
        parts = [obs, action]
        if self.descriptor_dim:  # SWITCH(descriptor_aware): Q(s, a, b)
            if goal is None:
                raise ValueError("this critic is BD-aware: give it a descriptor")
            parts.append(nets.critic_descriptor(goal))
        lead = torch.broadcast_shapes(*(p.shape[:-1] for p in parts))
        return torch.cat([p.expand(*lead, p.shape[-1]) for p in parts], dim=-1)

    def q(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        goal: torch.Tensor | None = None,
        target: bool = False,
    ) -> torch.Tensor:
        """Q1 and Q2 of (s, a[, b]).

        Args:
            obs: ``(..., obs_dim)``.
            action: ``(..., action_dim)``.
            goal: ``(..., d)`` goals b in [0, 1] (a BD-aware critic only);
                the leading shapes of the three broadcast.
            target: use the target networks.

        Returns:
            ``(2, ...)``: Q1 and Q2 over the broadcast leading shape.

        Raises:
            ValueError: a BD-aware critic without a goal.
        """
        x = self._input(obs, action, goal)
        params = self.target if target else self.params
        out = nets.forward(params, x.reshape(-1, x.shape[-1]), tanh_output=False)
        return out.reshape(2, *x.shape[:-1])

    def frozen(self) -> Critic:
        """A copy of this critic's parameters as they are now, without target
        networks: what PG variation reads while the pipelined schedule trains
        the critic itself on.

        Returns:
            A :class:`Critic` whose ``params`` are detached clones and whose
            ``target`` is None (it computes :meth:`q1`, not target values).
        """
        frozen = copy.copy(self)
        frozen.params = [p.detach().clone() for p in self.params]
        frozen.target = None
        return frozen

    def q1(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        goal: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Q1 of (s, a[, b]) with the critic's own parameters frozen: the
        gradient flows to the action only (PG variation, greedy actors).

        Args:
            obs: ``(..., obs_dim)``.
            action: ``(..., action_dim)``.
            goal: ``(..., d)`` goals in [0, 1], or None (plain critic).

        Returns:
            ``(...)``: Q1 over the broadcast leading shape.
        """
        x = self._input(obs, action, goal)
        params = [p.detach() for p in nets.select(self.params, 0)]
        out = nets.forward(params, x.reshape(-1, x.shape[-1]), tanh_output=False)
        return out.reshape(x.shape[:-1])


# ---------------------------------------------------------------- TD targets


def smoothed_actions(
    actions: torch.Tensor, noise: float, clip: float, generator: torch.Generator
) -> torch.Tensor:
    """Target policy smoothing (TD3): a + clip(N(0, noise^2), -clip, clip), in [-1, 1].

    Args:
        actions: ``(N, action_dim)`` the actors' target networks' actions.
        noise: the noise's standard deviation.
        clip: its clip.
        generator: the noise's random stream (drawn on the CPU).

    Returns:
        ``(N, action_dim)`` smoothed actions on the actions' device.
    """
    eps = torch.randn(actions.shape, generator=generator).to(actions.device) * noise
    return (actions + eps.clamp(-clip, clip)).clamp(-1.0, 1.0)


def td3_target(
    reward: torch.Tensor, not_done: torch.Tensor, next_q: torch.Tensor, gamma: float
) -> torch.Tensor:
    """Clipped double-Q TD target y = r + gamma * not_done * min_i Q'_i(s', a~)
    (Algorithms 2 and 4).

    Args:
        reward: ``(N,)`` rewards (weighted, for a contrastive critic).
        not_done: ``(N,)`` 0 only for a terminated transition, so a
            time-limit truncation still bootstraps.
        next_q: ``(2, N)`` the target networks' Q'_1, Q'_2 at (s', a~).
        gamma: the discount.

    Returns:
        ``(N,)`` TD targets y.
    """
    return reward + gamma * not_done * next_q.min(dim=0).values


def kernel(
    goal: torch.Tensor, descriptor: torch.Tensor, length_scale: float
) -> torch.Tensor:
    """The contrastive weight delta = exp(-||b_goal - b|| / l) (thesis section
    3.2.2), with distances on the critic's [-1, 1] scale.

    Args:
        goal: ``(N, d)`` goals in [0, 1].
        descriptor: ``(N, d)`` achieved descriptors in [0, 1].
        length_scale: l.

    Returns:
        ``(N,)`` weights in (0, 1].
    """
    distance = torch.linalg.vector_norm(
        nets.critic_descriptor(goal) - nets.critic_descriptor(descriptor), dim=-1
    )
    return torch.exp(-distance / length_scale)


def contrastive_goals(
    descriptor: torch.Tensor, length_scale: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Goals and reward weights of a contrastive minibatch (Algorithm 6).

    The first half of the rows are positives: their goal is their own
    descriptor, weight 1. The rest are negatives: row ``half + j`` is
    contrasted against the goal of positive ``(j mod half)``, weight
    ``kernel(goal, own descriptor)``.

    Args:
        descriptor: ``(N, d)`` the minibatch's achieved descriptors.
        length_scale: l of the kernel.

    Returns:
        ``(goal (N, d), delta (N,))``.

    Raises:
        ValueError: fewer than 2 rows.
    """
    n = len(descriptor)
    half = n // 2
    if half == 0:
        raise ValueError("a contrastive minibatch needs at least 2 transitions")
    positives = descriptor[:half]
    pairs = torch.arange(n - half, device=descriptor.device) % half
    goal = torch.cat([positives, positives[pairs]])
    delta = torch.cat(
        [
            torch.ones(half, device=descriptor.device),
            kernel(goal[half:], descriptor[half:], length_scale),
        ]
    )
    return goal, delta


# ---------------------------------------------------------------- training


def _cpu(tree):
    """An optimiser's state_dict with its tensors on the CPU (checkpoints load
    anywhere; ``Optimizer.load_state_dict`` moves them to the parameters' device)."""
    if isinstance(tree, torch.Tensor):
        return tree.cpu()
    if isinstance(tree, dict):
        return {k: _cpu(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_cpu(v) for v in tree]
    return tree


class ActorCritic:
    """The critic, the actor(s) trained with it and their optimisers:
    Algorithm 4 or 6.

    Args:
        critic: the :class:`Critic`.
        greedy: the :class:`~bdlab.greedy.Actor` trained with it:
            :class:`~bdlab.greedy.GreedyActors` or a
            :class:`~bdlab.greedy.ConditionedActor` (``greedy_kind``).
        mode: 'td3' (plain critic, reward as is), 'positives' (BD-aware, each
            sample's goal is its own descriptor) or 'contrastive'
            (Algorithm 6): the algorithm's ``critic``.
        settings: a :class:`bdlab.config.RLConfig`.
        generator: the target policy smoothing noise's random stream.
        negatives: contrastive only, ``rl.negatives``: 'synthetic'
            (Algorithm 6's pairs) or 'intended' (DCRL-ME: each sample's goal
            is its intended descriptor).

    Raises:
        ValueError: an unknown ``mode`` or ``negatives``, or a ``mode`` that
            does not fit the critic (BD-aware for 'positives' and
            'contrastive' only).
    """

    def __init__(
        self,
        critic: Critic,
        greedy: Actor,
        mode: str,
        settings: RLConfig,
        generator: torch.Generator,
        negatives: str = "synthetic",
    ):
        if mode not in MODES:
            raise ValueError(f"mode = {mode!r}; choose one of {MODES}")
        if (mode != "td3") != bool(critic.descriptor_dim):
            raise ValueError(f"mode {mode!r} does not fit this critic")
        if negatives not in ("synthetic", "intended"):
            raise ValueError(f"negatives = {negatives!r}; 'synthetic' or 'intended'")
        self.negatives = negatives
        self.critic, self.greedy, self.mode, self.settings = (
            critic,
            greedy,
            mode,
            settings,
        )
        self.generator = generator
        self.optimiser = torch.optim.Adam(critic.params, lr=settings.critic_lr)
        self.updates = 0  # critic steps ever taken

    def td_targets(self, batch: Batch) -> tuple[torch.Tensor | None, torch.Tensor]:
        """The goals and TD targets y of a minibatch (no gradient).

        The thesis's switch: 'td3' has no goal and the reward as is;
        'positives' each row's own descriptor; 'contrastive' with
        'synthetic' negatives Algorithm 6's pairs, the reward weighted by
        delta; with 'intended' negatives each row's intended descriptor d',
        the reward weighted by S = exp(-||d - d'|| / l). The next action is
        the actor's target network's at each goal, smoothed (one draw of
        the learner's generator).

        Args:
            batch: N transitions on the critic's device.

        Returns:
            ``(goal, y)``: goals ``(N, d)`` in [0, 1] (None for 'td3') and
            TD targets ``(N,)``.
        """
        s = self.settings
        goal, reward = None, batch.reward  # SWITCH(critic): 'td3', PGA-ME
        if self.mode == "positives":  # SWITCH(critic): bd-input
            goal = batch.descriptor
        elif self.mode == "contrastive" and self.negatives == "synthetic":
            # SWITCH(critic) x SWITCH(rl.negatives): the thesis's Algorithm 6
            goal, delta = contrastive_goals(batch.descriptor, s.length_scale)
            reward = delta * batch.reward
        elif self.mode == "contrastive":  # SWITCH(critic) x SWITCH(rl.negatives)
            goal = batch.intended  # 'intended' negatives: DCRL-ME
            reward = kernel(goal, batch.descriptor, s.length_scale) * batch.reward
        with torch.no_grad():
            next_action = smoothed_actions(
                self.greedy.next_actions(batch.next_obs, goal),
                s.policy_noise,
                s.noise_clip,
                self.generator,
            )
            next_q = self.critic.q(batch.next_obs, next_action, goal, target=True)
            y = td3_target(reward, batch.not_done, next_q, s.gamma)
        return goal, y

    def step(self, batch: Batch) -> dict:
        """One critic step on MSE(Q1, y) + MSE(Q2, y); every
        ``policy_delay``-th also updates the actor(s) and all target networks.

        Args:
            batch: N transitions on the critic's device.

        Returns:
            ``critic_loss`` and ``mean_q`` (Q1's mean), and ``actor_loss``
            on the steps that update the actor(s).

        Raises:
            NonFiniteError: the loss is not finite (nothing is updated).
        """
        goal, y = self.td_targets(batch)
        q = self.critic.q(batch.obs, batch.action, goal)
        loss = ((q - y) ** 2).mean(dim=1).sum()  # MSE(Q1, y) + MSE(Q2, y)
        if not torch.isfinite(loss):
            raise NonFiniteError(
                f"the critic loss is {loss.item()} at critic step {self.updates + 1} "
                "(before the update; the critic's parameters are unchanged)"
            )
        self.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        self.optimiser.step()
        self.updates += 1
        out = {"critic_loss": loss.item(), "mean_q": q[0].mean().item()}
        if self.updates % self.settings.policy_delay == 0:
            out["actor_loss"] = self.greedy.update(self.critic, batch.obs, goal)
            nets.soft_update(self.critic.target, self.critic.params, self.settings.tau)
        return out

    def train(self, buffer: ReplayBuffer, steps: int, rng: np.random.Generator) -> dict:
        """``steps`` critic steps on minibatches of ``critic_batch`` from ``buffer``.

        Args:
            buffer: the replay buffer (not empty).
            steps: n_crit.
            rng: the minibatches' random stream.

        Returns:
            The mean ``critic_loss``, ``mean_q`` and ``actor_loss`` (NaN
            where no step gave one).

        Raises:
            NonFiniteError: a loss is not finite.
        """
        batch, device = self.settings.critic_batch, self.critic.device
        logs = [self.step(buffer.sample(batch, rng).to(device)) for _ in range(steps)]
        means = {}
        for key in ("critic_loss", "mean_q", "actor_loss"):
            values = [log[key] for log in logs if key in log]
            means[key] = float(np.mean(values)) if values else float("nan")
        return means

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Every tensor and counter of the critic and actor(s), optimisers
        included, on the CPU.

        Returns:
            ``critic``, ``critic_target``, ``greedy``, ``greedy_target`` (lists
            of the stacks' tensors), ``critic_optimiser``,
            ``greedy_optimiser`` (Adam state dicts), ``updates`` and
            ``generator`` (the smoothing noise's state): the checkpoints'
            schema.
        """
        c, g = self.critic, self.greedy
        return {
            "critic": [p.detach().cpu().clone() for p in c.params],
            "critic_target": [p.cpu().clone() for p in c.target],
            "critic_optimiser": _cpu(self.optimiser.state_dict()),
            "greedy": [p.detach().cpu().clone() for p in g.params],
            "greedy_target": [p.cpu().clone() for p in g.target],
            "greedy_optimiser": _cpu(g.optimiser.state_dict()),
            "updates": self.updates,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Continue from a :meth:`state_dict`.

        Args:
            state: what :meth:`state_dict` returned (tensors on any device).

        Raises:
            ValueError: the checkpoint's networks have other shapes.
        """
        c, g = self.critic, self.greedy
        with torch.no_grad():
            for name, params in (
                ("critic", c.params),
                ("critic_target", c.target),
                ("greedy", g.params),
                ("greedy_target", g.target),
            ):
                saved = state[name]
                if [tuple(p.shape) for p in saved] != [tuple(p.shape) for p in params]:
                    raise ValueError(f"checkpoint's {name} networks have other shapes")
                for p, v in zip(params, saved, strict=True):
                    p.copy_(v)
        self.optimiser.load_state_dict(state["critic_optimiser"])
        g.optimiser.load_state_dict(state["greedy_optimiser"])
        self.updates = int(state["updates"])
        self.generator.set_state(state["generator"])
