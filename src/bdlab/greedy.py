"""The actors trained with the critic: greedy actors and the conditioned actor.

PGA-MAP-Elites trains one greedy actor with TD3 (Algorithm 4). The thesis
trains M of them (section 3.2.1), each with a fixed *target descriptor*
spread uniformly over the descriptor space (:func:`target_descriptors`),
maximising Q(s, pi_m(s), b_target_m); in the critic's TD target the goal's
*closest* greedy actor gives the next action (:meth:`GreedyActors.closest`).
The M actors are one stack (:mod:`bdlab.nets`), updated together in one pass.
DCG-ME and DCRL-ME train one descriptor-conditioned actor pi(s | d) instead
(:class:`ConditionedActor`). Both are an :class:`Actor`: what the critic
bootstraps with and trains (``greedy_kind`` picks one).
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod

import numpy as np
import torch

from bdlab import nets
from bdlab.archive import cvt_centroids
from bdlab.policy import PolicyShape


def target_descriptors(m: int, descriptor_dim: int, seed: int = 0) -> np.ndarray:
    """The greedy actors' target descriptors.

    Args:
        m: the number of greedy actors M (>= 1).
        descriptor_dim: d.
        seed: the CVT's seed (the run's ``centroid_seed``).

    Returns:
        ``(M, d)`` in [0, 1]: the centroids of an M-cell CVT of the
        descriptor space (20 000 samples); M = 1 gives its centre.

    Raises:
        ValueError: ``m < 1``.
    """
    if m < 1:
        raise ValueError(f"m = {m} greedy actors; need at least 1")
    if m == 1:
        return np.full((1, descriptor_dim), 0.5)
    return cvt_centroids(m, descriptor_dim, n_samples=20_000, seed=seed)


class Actor(ABC):
    """What both actors trained with the critic do (:class:`GreedyActors`,
    :class:`ConditionedActor`): a stack of policy networks with their target
    networks and one Adam, bootstrapped from and trained by the critic.

    Args:
        params: the stack of networks (:mod:`bdlab.nets`), leaf tensors.
        lr: Adam's learning rate.
        tau: the Polyak rate of the target networks.

    Attributes:
        params: the networks being trained.
        target: their target networks (Polyak averages of ``params``).
        optimiser: the Adam over ``params``.
    """

    def __init__(self, params: nets.Params, lr: float, tau: float):
        self.params = params
        self.target = nets.clone(self.params)
        self.optimiser = torch.optim.Adam(self.params, lr=lr)
        self.tau = tau

    @abstractmethod
    def next_actions(
        self, obs: torch.Tensor, goal: torch.Tensor | None
    ) -> torch.Tensor:
        """The target networks' actions pi'(s'[ | b]) of the TD target.

        Args:
            obs: ``(N, obs_dim)`` next observations s'.
            goal: ``(N, d)`` the minibatch's goals in [0, 1], or None (a
                plain critic).

        Returns:
            ``(N, action_dim)`` actions in [-1, 1] (before smoothing).
        """

    @abstractmethod
    def losses(
        self, critic, obs: torch.Tensor, goal: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The loss of each network of the stack.

        Args:
            critic: the :class:`bdlab.critic.Critic` to climb (its ``q1``).
            obs: ``(N, obs_dim)`` the minibatch's observations.
            goal: ``(N, d)`` its goals, or None.

        Returns:
            ``(K,)`` one loss per network, with its graph (to backpropagate).
        """

    def update(
        self, critic, obs: torch.Tensor, goal: torch.Tensor | None = None
    ) -> float:
        """One Adam step of every network on the sum of :meth:`losses`, then
        Polyak averaging of their target networks.

        Args:
            critic: the critic to climb.
            obs: ``(N, obs_dim)`` observations.
            goal: ``(N, d)`` goals in [0, 1], or None.

        Returns:
            The mean loss before the step.
        """
        losses = self.losses(critic, obs, goal)
        self.optimiser.zero_grad(set_to_none=True)
        losses.sum().backward()
        self.optimiser.step()
        nets.soft_update(self.target, self.params, self.tau)
        return losses.mean().item()


class GreedyActors(Actor):
    """M greedy actors (policies of the archive's architecture), each with a
    fixed target descriptor, offered to the archive every generation.

    Args:
        genomes: ``(M, n_params)`` their initial policies.
        shape: the archive policies' shape.
        lr: Adam's learning rate.
        tau: the Polyak rate of their target networks.
        target_descriptors: ``(M, d)`` in [0, 1], or None for PGA-ME's single
            BD-unaware actor.
        device: where they compute.

    Raises:
        ValueError: ``target_descriptors`` has another number of rows than M.
    """

    def __init__(
        self, genomes: np.ndarray, shape: PolicyShape, lr: float, tau: float,
        target_descriptors: np.ndarray | None = None, device: str = "cpu",
    ):  # fmt: skip
        self.shape = shape
        super().__init__(nets.from_genomes(genomes, shape, device), lr, tau)
        self.target_descriptors = None
        if target_descriptors is not None:
            self.target_descriptors = torch.as_tensor(
                target_descriptors, dtype=torch.float32, device=device
            )
            if len(self.target_descriptors) != self.m:
                raise ValueError(
                    f"{self.m} actors but {len(target_descriptors)} target descriptors"
                )

    @property
    def m(self) -> int:
        """The number of actors M."""
        return self.params[0].shape[0]

    def closest(self, goal: torch.Tensor) -> torch.Tensor:
        """The actor whose target descriptor is closest to each goal.

        Args:
            goal: ``(N, d)`` goals in [0, 1].

        Returns:
            ``(N,)`` int64 actor indices (all 0 for one actor or none with a
            target descriptor).
        """
        # SWITCH(descriptor_aware): PGA-ME's actor has no target descriptor
        if self.target_descriptors is None or self.m == 1:
            return torch.zeros(len(goal), dtype=torch.long, device=goal.device)
        return torch.cdist(goal.float(), self.target_descriptors).argmin(dim=1)

    def act(
        self, obs: torch.Tensor, which: torch.Tensor | None = None, target: bool = False
    ) -> torch.Tensor:
        """Actions of the actors (``target``: of their target networks).

        Args:
            obs: ``(N, obs_dim)`` observations.
            which: ``(N,)`` the actor of each row; None: actor 0 for all.
            target: use the target networks.

        Returns:
            ``(N, action_dim)`` actions in [-1, 1]: row n from actor ``which[n]``.
        """
        params = self.target if target else self.params
        if which is None or self.m == 1:
            return nets.forward(nets.select(params, 0), obs, tanh_output=True)[0]
        every = nets.forward(params, obs, tanh_output=True)  # (M, N, a)
        return every[which, torch.arange(len(obs), device=obs.device)]

    def next_actions(
        self, obs: torch.Tensor, goal: torch.Tensor | None
    ) -> torch.Tensor:
        """pi'_m(s') of each goal's closest actor m (actor 0 without goals).

        Args:
            obs: ``(N, obs_dim)`` next observations s'.
            goal: ``(N, d)`` goals in [0, 1], or None (a plain critic).

        Returns:
            ``(N, action_dim)`` the target networks' actions in [-1, 1].
        """
        which = None if goal is None else self.closest(goal)
        return self.act(obs, which, target=True)

    def losses(
        self, critic, obs: torch.Tensor, goal: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Each actor's loss -mean_s Q1(s, pi_m(s)[, b_target_m]).

        Args:
            critic: the :class:`bdlab.critic.Critic` to climb (its ``q1``).
            obs: ``(N, obs_dim)`` the minibatch's observations.
            goal: unused: each actor trains at its own target descriptor.

        Returns:
            ``(M,)`` the actors' losses, with their graph.
        """
        actions = nets.forward(self.params, obs, tanh_output=True)  # (M, N, a)
        goals = None  # SWITCH(descriptor_aware): PGA-ME's Q1(s, pi(s))
        if self.target_descriptors is not None:
            goals = self.target_descriptors[:, None, :]
        return -critic.q1(obs, actions, goals).mean(dim=1)

    def genomes(self) -> np.ndarray:
        """The actors as genomes, to evaluate and archive.

        Returns:
            ``(M, n_params)`` float32, in :class:`PolicyShape` layout.
        """
        return nets.to_genomes(self.params)


class ConditionedActor(Actor):
    """One descriptor-conditioned actor pi(s | d) (DCG-ME, DCRL-ME): the
    limit of many greedy actors, one policy for any goal instead of M
    policies with fixed target descriptors.

    Its network is an archive policy's (``shape``) with the goal, on the
    critic's [-1, 1] scale, concatenated to the observation: input
    ``obs_dim + descriptor_dim``. It trains on -mean Q1(s, pi(s | d), d) over
    a minibatch's goals d, with the greedy actors' delayed updates and target
    network. It is no archive policy: :meth:`inject` folds it into plain
    archive policies for given goals (DCRL-ME's actor injection).

    Args:
        genome: ``(n_params_wide,)`` its initial network, of the shape
            :meth:`widened` gives.
        shape: the archive policies' shape.
        descriptor_dim: d.
        lr: Adam's learning rate.
        tau: the Polyak rate of its target network.
        device: where it computes.
    """

    def __init__(
        self, genome: np.ndarray, shape: PolicyShape, descriptor_dim: int, lr: float,
        tau: float, device: str = "cpu",
    ):  # fmt: skip
        self.archive_shape = shape
        self.descriptor_dim = descriptor_dim
        self.shape = self.widened(shape, descriptor_dim)
        params = nets.from_genomes(np.asarray(genome)[None], self.shape, device)
        super().__init__(params, lr, tau)

    @staticmethod
    def widened(shape: PolicyShape, descriptor_dim: int) -> PolicyShape:
        """The policy shape of a conditioned actor of archive policies ``shape``.

        Args:
            shape: the archive policies' shape.
            descriptor_dim: d.

        Returns:
            ``shape`` with ``obs_dim + descriptor_dim`` inputs (the same hidden
            layers and actions).
        """
        return PolicyShape(
            shape.obs_dim + descriptor_dim, shape.action_dim, shape.hidden
        )

    def _input(self, obs: torch.Tensor, goal: torch.Tensor | None) -> torch.Tensor:
        if goal is None:
            raise ValueError("a conditioned actor needs the goal descriptor")
        goal = nets.critic_descriptor(goal.to(obs.dtype))
        lead = torch.broadcast_shapes(obs.shape[:-1], goal.shape[:-1])
        return torch.cat([obs.expand(*lead, -1), goal.expand(*lead, -1)], dim=-1)

    def act(
        self, obs: torch.Tensor, goal: torch.Tensor | None = None, target: bool = False
    ) -> torch.Tensor:
        """Actions of pi(obs | goal) (``target``: of its target network).

        Args:
            obs: ``(N, obs_dim)`` observations.
            goal: ``(N, d)`` or ``(d,)`` goals in [0, 1].
            target: use the target network.

        Returns:
            ``(N, action_dim)`` actions in [-1, 1].

        Raises:
            ValueError: no goal.
        """
        params = self.target if target else self.params
        return nets.forward(params, self._input(obs, goal), tanh_output=True)[0]

    def next_actions(
        self, obs: torch.Tensor, goal: torch.Tensor | None
    ) -> torch.Tensor:
        """pi'(s' | b) at each row's goal.

        Args:
            obs: ``(N, obs_dim)`` next observations s'.
            goal: ``(N, d)`` goals in [0, 1].

        Returns:
            ``(N, action_dim)`` the target network's actions in [-1, 1].

        Raises:
            ValueError: no goal.
        """
        return self.act(obs, goal, target=True)

    def losses(
        self, critic, obs: torch.Tensor, goal: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Its loss -mean_s Q1(s, pi(s | d_s), d_s) over the minibatch's goals.

        Args:
            critic: the BD-aware :class:`bdlab.critic.Critic` to climb.
            obs: ``(N, obs_dim)`` the minibatch's observations.
            goal: ``(N, d)`` their goals d_s in [0, 1].

        Returns:
            ``(1,)`` the loss, with its graph.

        Raises:
            ValueError: no goal.
        """
        actions = self.act(obs, goal=goal)
        return -critic.q1(obs, actions, goal).mean()[None]

    def frozen(self) -> ConditionedActor:
        """A copy of its parameters as they are now, without target network or
        optimiser: what injection reads while the pipelined schedule trains on.

        Returns:
            A :class:`ConditionedActor` whose ``params`` are detached clones
            (``target`` and ``optimiser`` None: it can :meth:`act` and
            :meth:`inject`, not train).
        """
        frozen = copy.copy(self)
        frozen.params = [p.detach().clone() for p in self.params]
        frozen.target = frozen.optimiser = None
        return frozen

    def inject(self, descriptors: np.ndarray) -> np.ndarray:
        """pi(. | d_k) as plain archive policies (DCRL-ME's actor injection).

        The descriptor part of the first layer folds into its bias:
        W_eq = W[:, :obs_dim] and b_eq = b + W[:, obs_dim:] d_hat, with d_hat
        on the critic's [-1, 1] scale; every later layer is copied.

        Args:
            descriptors: ``(K, d)`` (or ``(d,)``) goals in [0, 1].

        Returns:
            ``(K, n_params)`` float32 genomes of the archive's ``shape``.
        """
        d = np.asarray(descriptors, dtype=np.float32).reshape(-1, self.descriptor_dim)
        d_hat = nets.critic_descriptor(d)
        layers = [
            (w.detach().cpu().numpy()[0], b.detach().cpu().numpy()[0])
            for w, b in zip(self.params[0::2], self.params[1::2], strict=True)
        ]
        obs_dim = self.archive_shape.obs_dim
        w0, b0 = layers[0]
        k = len(d_hat)
        parts = [
            np.broadcast_to(w0[:, :obs_dim].reshape(-1), (k, w0[:, :obs_dim].size)),
            b0[None, :] + d_hat @ w0[:, obs_dim:].T,
        ]
        for w, b in layers[1:]:
            parts += [
                np.broadcast_to(w.reshape(-1), (k, w.size)),
                np.broadcast_to(b, (k, b.size)),
            ]
        return np.concatenate(parts, axis=1).astype(np.float32)
