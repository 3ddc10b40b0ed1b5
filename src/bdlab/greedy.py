"""Greedy actors: policies trained with the critic and offered to the archive.

PGA-MAP-Elites trains one greedy actor with TD3 (Algorithm 4). The thesis
trains M of them (section 3.2.1), each with a *target descriptor* spread
uniformly over the descriptor space (:func:`target_descriptors`), maximising
Q(s, pi_m(s), b_target_m); in the critic's TD target the goal's *closest*
greedy actor gives the next action (:meth:`GreedyActors.closest`). The M
actors are one stack (:mod:`bdlab.nets`), updated together in one pass.
"""

from __future__ import annotations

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

    def act(self, obs: torch.Tensor, which=None, target: bool = False) -> torch.Tensor:
        """Actions ``(N, a)``: row n from actor ``which[n]`` (all from actor 0 if None)."""
        params = self.target if target else self.params
        if which is None or self.m == 1:
            return nets.forward(nets.select(params, 0), obs, tanh_output=True)[0]
        every = nets.forward(params, obs, tanh_output=True)  # (M, N, a)
        return every[which, torch.arange(len(obs), device=obs.device)]

    def losses(self, critic, obs: torch.Tensor) -> torch.Tensor:
        """Each actor's loss ``(M,)``: -mean_s Q1(s, pi_m(s)[, b_target_m])."""
        actions = nets.forward(self.params, obs, tanh_output=True)  # (M, N, a)
        goal = None if self.targets is None else self.targets[:, None, :]
        return -critic.q1(obs, actions, goal).mean(dim=1)

    def update(self, critic, obs: torch.Tensor) -> float:
        """One Adam step of every actor, then Polyak on their targets; mean loss."""
        losses = self.losses(critic, obs)
        self.optimiser.zero_grad(set_to_none=True)
        losses.sum().backward()
        self.optimiser.step()
        nets.soft_update(self.target, self.params, self.tau)
        return losses.mean().item()

    def genomes(self) -> np.ndarray:
        """The actors as genomes ``(M, n_params)``, to evaluate and archive."""
        return nets.to_genomes(self.params)
