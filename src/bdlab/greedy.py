"""Greedy actors: policies trained with the critic and offered to the archive.

PGA-MAP-Elites trains one greedy actor with TD3 (Algorithm 4). The thesis
trains M of them (section 3.2.1), each with a *target descriptor* spread
uniformly over the descriptor space (:func:`target_descriptors`), maximising
Q(s, pi_m(s), b_target_m); in the critic's TD target the goal's *closest*
greedy actor gives the next action (:meth:`GreedyActors.closest`). The M
actors are one stack (:mod:`bdlab.nets`), updated together in one pass.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from bdlab import nets
from bdlab.archive import cvt_centroids


def target_descriptors(m: int, descriptor_dim: int, seed: int = 0) -> np.ndarray:
    """M target descriptors in [0, 1]^d: the centroids of an M-cell CVT of the
    descriptor space; M = 1 gives its centre."""
    if m < 1:
        raise ValueError(f"m = {m} greedy actors; need at least 1")
    if m == 1:
        return np.full((1, descriptor_dim), 0.5)
    return cvt_centroids(m, descriptor_dim, n_samples=20_000, seed=seed)


class GreedyActors:
    """M greedy actors (policies of the archive's architecture) with targets.

    ``targets (M, d)`` in [0, 1], or None for PGA-ME's single BD-unaware actor.
    """

    def __init__(
        self, genomes: np.ndarray, shape, lr: float, tau: float, targets=None,
        device="cpu",
    ):  # fmt: skip
        self.shape = shape
        self.params = nets.from_genomes(genomes, shape, device)
        self.target = nets.clone(self.params)
        self.optimiser = torch.optim.Adam(self.params, lr=lr)
        self.tau = tau
        self.targets = (
            None
            if targets is None
            else torch.as_tensor(targets, dtype=torch.float32, device=device)
        )
        if self.targets is not None and len(self.targets) != self.m:
            raise ValueError(
                f"{self.m} actors but {len(self.targets)} target descriptors"
            )

    @property
    def m(self) -> int:
        return self.params[0].shape[0]

    def closest(self, goal: torch.Tensor) -> torch.Tensor:
        """Index ``(N,)`` of the actor whose target descriptor is closest to each goal."""
        if self.targets is None or self.m == 1:
            return torch.zeros(len(goal), dtype=torch.long, device=goal.device)
        return torch.cdist(goal.float(), self.targets).argmin(dim=1)

    def act(
        self, obs: torch.Tensor, which=None, target: bool = False, goal=None
    ) -> torch.Tensor:
        """Actions ``(N, a)``: row n from actor ``which[n]`` (all from actor 0
        if None); ``goal`` is read by a :class:`ConditionedActor` only."""
        params = self.target if target else self.params
        if which is None or self.m == 1:
            return nets.forward(nets.select(params, 0), obs, tanh_output=True)[0]
        every = nets.forward(params, obs, tanh_output=True)  # (M, N, a)
        return every[which, torch.arange(len(obs), device=obs.device)]

    def losses(self, critic, obs: torch.Tensor, goal=None) -> torch.Tensor:
        """Each actor's loss ``(M,)``: -mean_s Q1(s, pi_m(s)[, b_target_m]).
        ``goal``: the minibatch's goals, read by a :class:`ConditionedActor`
        only (these actors have fixed targets)."""
        actions = nets.forward(self.params, obs, tanh_output=True)  # (M, N, a)
        goal = None if self.targets is None else self.targets[:, None, :]
        return -critic.q1(obs, actions, goal).mean(dim=1)

    def update(self, critic, obs: torch.Tensor, goal=None) -> float:
        """One Adam step of every actor, then Polyak on their targets; mean loss."""
        losses = self.losses(critic, obs, goal)
        self.optimiser.zero_grad(set_to_none=True)
        losses.sum().backward()
        self.optimiser.step()
        nets.soft_update(self.target, self.params, self.tau)
        return losses.mean().item()

    def genomes(self) -> np.ndarray:
        """The actors as genomes ``(M, n_params)``, to evaluate and archive."""
        return nets.to_genomes(self.params)


class ConditionedActor(GreedyActors):
    """One descriptor-conditioned actor pi(s | d) (DCG-ME, DCRL-ME): the
    limit of many greedy actors, one policy for any target descriptor instead
    of M policies with fixed targets.

    Its network is an archive policy's (``shape``) with the descriptor, on the
    critic's [-1, 1] scale, concatenated to the observation: input
    ``obs_dim + descriptor_dim``. It trains on -mean Q1(s, pi(s | d), d) over
    a minibatch's goals d, with the delayed updates and target network of the
    greedy actors (it is a stack of one). :meth:`inject` turns it into plain
    archive policies for given targets (DCRL-ME's actor injection).
    """

    def __init__(
        self, genome: np.ndarray, shape, descriptor_dim: int, lr: float, tau: float,
        device="cpu",
    ):  # fmt: skip
        self.archive_shape = shape
        self.descriptor_dim = descriptor_dim
        wide = self.widened(shape, descriptor_dim)
        super().__init__(np.asarray(genome)[None], wide, lr, tau, None, device)

    @staticmethod
    def widened(shape, descriptor_dim: int):
        """The policy shape of a conditioned actor of archive policies ``shape``."""
        from bdlab.policy import PolicyShape

        return PolicyShape(
            shape.obs_dim + descriptor_dim, shape.action_dim, shape.hidden
        )

    def _input(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        from bdlab.critic import critic_descriptor

        if goal is None:
            raise ValueError("a conditioned actor needs the goal descriptor")
        goal = critic_descriptor(goal.to(obs.dtype))
        lead = torch.broadcast_shapes(obs.shape[:-1], goal.shape[:-1])
        return torch.cat([obs.expand(*lead, -1), goal.expand(*lead, -1)], dim=-1)

    def act(self, obs, which=None, target: bool = False, goal=None) -> torch.Tensor:
        """Actions ``(N, a)`` of pi(obs | goal) (``goal (N, d)`` or ``(d,)`` in [0, 1])."""
        params = self.target if target else self.params
        return nets.forward(params, self._input(obs, goal), tanh_output=True)[0]

    def losses(self, critic, obs: torch.Tensor, goal=None) -> torch.Tensor:
        """Its loss ``(1,)``: -mean_s Q1(s, pi(s | d_s), d_s) over the goals."""
        actions = self.act(obs, goal=goal)
        return -critic.q1(obs, actions, goal).mean()[None]

    def frozen(self) -> ConditionedActor:
        """A copy of its parameters as they are now, without target network or
        optimiser: what injection reads while the pipelined schedule trains on."""
        frozen = copy.copy(self)
        frozen.params = [p.detach().clone() for p in self.params]
        frozen.target = frozen.optimiser = None
        return frozen

    def inject(self, descriptors: np.ndarray) -> np.ndarray:
        """Archive genomes ``(K, n_params)``: pi(. | d_k) as plain policies of
        ``shape`` (DCRL-ME's actor injection). The descriptor part of the first
        layer folds into its bias: W_eq = W[:, :obs_dim] and
        b_eq = b + W[:, obs_dim:] d_hat, with d_hat on the critic's [-1, 1]
        scale; every later layer is copied."""
        from bdlab.critic import critic_descriptor

        d = np.asarray(descriptors, dtype=np.float32).reshape(-1, self.descriptor_dim)
        d_hat = critic_descriptor(d)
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

    def genomes(self) -> np.ndarray:
        raise TypeError(
            "a conditioned actor is no archive policy (its input holds the "
            "descriptor); use inject(descriptors) for the policies it makes"
        )
