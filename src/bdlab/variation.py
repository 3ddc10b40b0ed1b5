"""Variation operators on flat genomes: GA (Iso+LineDD, Gaussian) and PG.

``iso_line_dd`` is the Iso+LineDD operator of Vassiliades & Mouret (2018), the
GA operator of PGA-MAP-Elites (thesis section 2.1.1):

    z = x + sigma_iso * N(0, I) + sigma_line * N(0, 1) * (y - x)

with x the parent and y a second parent drawn from the archive. The line
coefficient is drawn once per parameter tensor when ``tensor_sizes`` is given
(as PGA-MAP-Elites does, each weight matrix and bias its own draw), otherwise
once per offspring (as QDax does).

``pg_variation`` is PGA-MAP-Elites' PG operator (thesis Algorithm 3) and, given
descriptors, its BD-aware form (Algorithm 5): each offspring is its parent
after ``n_grad`` Adam steps of ascent on Q1(s, pi(s)[, b]). All offspring of a
generation are one stack of networks (:mod:`bdlab.nets`) and take their steps
together; ``pg_variation_loop`` is the plain per-offspring loop it equals.
"""

from __future__ import annotations

from concurrent.futures import Executor
from typing import TYPE_CHECKING

import numpy as np
import torch

from bdlab import nets
from bdlab.policy import PolicyShape

if TYPE_CHECKING:
    from bdlab.critic import Critic


def iso_line_dd(
    parents: np.ndarray,
    others: np.ndarray,
    rng: np.random.Generator,
    sigma_iso: float = 0.005,
    sigma_line: float = 0.05,
    tensor_sizes: list[int] | None = None,
) -> np.ndarray:
    """Iso+LineDD offspring of ``parents`` towards ``others``.

    Args:
        parents: ``(n, genome_dim)`` the first parents x.
        others: ``(n, genome_dim)`` the second parents y.
        rng: the random stream (isotropic noise first, then the line's).
        sigma_iso: the isotropic noise's standard deviation.
        sigma_line: the line coefficient's standard deviation.
        tensor_sizes: entries of each parameter tensor in genome order (one
            line coefficient each, PGA-ME's), or None (one per offspring, QDax's).

    Returns:
        ``(n, genome_dim)`` float32 offspring.

    Raises:
        ValueError: the parents' shapes differ, or ``tensor_sizes`` does not
            sum to ``genome_dim``.
    """
    parents = np.asarray(parents, dtype=np.float32)
    others = np.asarray(others, dtype=np.float32)
    if parents.shape != others.shape:
        raise ValueError(f"parents {parents.shape} and others {others.shape} differ")
    n, dim = parents.shape
    iso = rng.normal(0.0, sigma_iso, size=(n, dim))
    if tensor_sizes is None:  # SWITCH(variation.line_per_tensor): QDax's
        line = rng.normal(0.0, sigma_line, size=(n, 1))
    else:
        if sum(tensor_sizes) != dim:
            raise ValueError(
                f"tensor sizes sum to {sum(tensor_sizes)}, genome has {dim}"
            )
        per_tensor = rng.normal(0.0, sigma_line, size=(n, len(tensor_sizes)))
        line = np.repeat(per_tensor, tensor_sizes, axis=1)
    return (parents + iso + line * (others - parents)).astype(np.float32)


def gaussian(
    parents: np.ndarray, rng: np.random.Generator, sigma: float = 0.02
) -> np.ndarray:
    """Plain Gaussian mutation: ``x + sigma * N(0, I)``.

    Args:
        parents: ``(n, genome_dim)``.
        rng: the noise's random stream.
        sigma: its standard deviation.

    Returns:
        ``(n, genome_dim)`` float32 offspring.
    """
    parents = np.asarray(parents, dtype=np.float32)
    return (parents + rng.normal(0.0, sigma, size=parents.shape)).astype(np.float32)


def pg_variation(
    parents: np.ndarray,
    shape: PolicyShape,
    critic: Critic,
    states: torch.Tensor,
    lr: float,
    descriptors: np.ndarray | None = None,
    pool: Executor | None = None,
    threads: int = 1,
) -> np.ndarray:
    """PG offspring of ``parents`` (Algorithms 3, 5): each parent after
    ``n_grad`` Adam steps of ascent on mean Q1(s, pi(s)[, b]).

    Every offspring sees the same minibatch of states per step (as in
    PGA-ME). Each offspring gets a fresh Adam: one Adam over the stack is
    exactly that, since Adam is element-wise and each offspring's loss only
    touches its own parameters.

    With ``pool``, the parents are split into ``threads`` contiguous shares
    (one call each, of at least two parents). Each offspring's computation is
    its own, so the split changes no number (``tests/test_variation.py``);
    torch releases the GIL inside its operations, so the shares run on
    separate cores. A share is never a single parent: a stack of one takes
    another of torch's matrix kernels, which on some CPUs (measured: AMD
    EPYC, AVX2) rounds the last bit differently from a stack of two or more.

    Args:
        parents: ``(P, n_params)`` parent genomes.
        shape: their policy shape.
        critic: the :class:`bdlab.critic.Critic` to climb (its ``q1``).
        states: ``(n_grad, N, obs_dim)`` one minibatch of states per step.
        lr: Adam's learning rate.
        descriptors: ``(P, d)`` in [0, 1], the goal each offspring's critic
            values are conditioned on (its parent's descriptor in
            Algorithm 5); None for a plain critic.
        pool: a thread pool to split the parents over, or None.
        threads: how many shares at most.

    Returns:
        ``(P, n_params)`` float32 offspring.
    """
    if pool is not None and threads > 1 and len(parents) >= 4:
        return _pg_variation_in_shares(
            pool, threads, parents, shape, critic, states, lr, descriptors
        )
    params = nets.from_genomes(parents, shape, states.device)
    optimiser = torch.optim.Adam(params, lr=lr)
    goal = None
    if descriptors is not None:  # SWITCH(descriptor_aware): Algorithm 5
        goal = torch.as_tensor(
            np.asarray(descriptors), dtype=torch.float32, device=states.device
        )[:, None, :]
    _ascend_q1(params, optimiser, critic, states, goal)
    return nets.to_genomes(params)


def _pg_variation_in_shares(
    pool: Executor,
    threads: int,
    parents: np.ndarray,
    shape: PolicyShape,
    critic: Critic,
    states: torch.Tensor,
    lr: float,
    descriptors: np.ndarray | None,
) -> np.ndarray:
    """:func:`pg_variation` of ``min(threads, P // 2)`` contiguous shares of
    the ``(P, n_params)`` parents, one call on ``pool`` each, concatenated
    back in the parents' order: ``(P, n_params)`` float32 offspring."""
    n_shares = min(threads, len(parents) // 2)
    shares = np.array_split(np.arange(len(parents)), n_shares)
    futures = [
        pool.submit(
            pg_variation,
            parents[share],
            shape,
            critic,
            states,
            lr,
            None if descriptors is None else np.asarray(descriptors)[share],
        )  # fmt: skip
        for share in shares
    ]
    return np.concatenate([f.result() for f in futures])


def _ascend_q1(
    params: nets.Params,
    optimiser: torch.optim.Optimizer,
    critic: Critic,
    states: torch.Tensor,
    goal: torch.Tensor | None,
) -> None:
    """One ``optimiser`` step per minibatch of ``states`` (``(n_grad, N,
    obs_dim)``), in place on the stack ``params`` of P networks: ascent on the
    sum over networks of each one's mean Q1(s, pi(s)[, goal]), ``goal`` being
    ``(P, 1, d)`` or None."""
    for batch in states:
        actions = nets.forward(params, batch, tanh_output=True)  # (P, N, a)
        loss = -critic.q1(batch, actions, goal).mean(dim=1).sum()
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()


def pg_variation_loop(
    parents: np.ndarray,
    shape: PolicyShape,
    critic: Critic,
    states: torch.Tensor,
    lr: float,
    descriptors: np.ndarray | None = None,
) -> np.ndarray:
    """The same as :func:`pg_variation`, one offspring at a time with its own
    ``nn.Module`` and Adam (the reference that tests and benchmarks compare to).

    Args:
        parents: ``(P, n_params)`` parent genomes.
        shape: their policy shape.
        critic: the critic to climb.
        states: ``(n_grad, N, obs_dim)``.
        lr: Adam's learning rate.
        descriptors: ``(P, d)`` goals in [0, 1], or None.

    Returns:
        ``(P, n_params)`` float32 offspring.
    """
    offspring = []
    for p, genome in enumerate(np.asarray(parents)):
        net = shape.to_torch(genome).to(states.device)
        optimiser = torch.optim.Adam(net.parameters(), lr=lr)
        goal = None
        if descriptors is not None:
            goal = torch.as_tensor(
                np.asarray(descriptors[p]), dtype=torch.float32, device=states.device
            )[None]
        for batch in states:
            loss = -critic.q1(batch, net(batch), goal).mean()
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
        offspring.append(shape.from_torch(net.cpu()))
    return np.stack(offspring)
