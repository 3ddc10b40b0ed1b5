"""Stacked MLPs: K networks of one shape held as batched tensors.

The twin critics (K = 2), the M greedy actors and the PG offspring of a
generation are each one stack: layer ``i`` is a weight ``(K, out, in)`` and a
bias ``(K, out)``, and one forward pass runs all K networks with batched matrix
products. Because Adam is element-wise, one Adam over a stack whose loss is
the sum of the K networks' own losses updates each network exactly as its own
Adam would, so training K networks at once needs no special optimiser.

The weight layout is ``nn.Linear``'s, so a stack of policies converts to and
from genomes (:mod:`bdlab.policy`) by reshaping. A descriptor enters a network
(the BD-aware critic, the conditioned actor) on the scale [-1, 1]
(:func:`critic_descriptor`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from bdlab.policy import PolicyShape

Params = list[torch.Tensor]
"""A stack of K networks: per layer, a weight ``(K, out, in)`` then a bias ``(K, out)``."""


def critic_descriptor(
    descriptor: torch.Tensor | np.ndarray,
) -> torch.Tensor | np.ndarray:
    """Archive descriptors in [0, 1] -> the networks' input scale [-1, 1]
    (as DCRL-ME does), for the critic's goal and the conditioned actor's.

    Args:
        descriptor: ``(..., d)`` in [0, 1], a tensor or an array.

    Returns:
        ``2 * descriptor - 1``, of the same type and shape.
    """
    return 2.0 * descriptor - 1.0


def init_linear(
    k: int, layer_sizes: list[tuple[int, int]], generator: torch.Generator
) -> Params:
    """K freshly initialised MLPs, as torch's ``nn.Linear`` default does it:
    weights and biases U(-1/sqrt(fan_in), 1/sqrt(fan_in)) (the critic's init in
    TD3 and PGA-ME).

    Args:
        k: how many networks K.
        layer_sizes: ``(fan_in, fan_out)`` of each layer, input first.
        generator: the random stream (one uniform draw per tensor, weight
            then bias, layer by layer; on the CPU).

    Returns:
        The stack: per layer a weight ``(K, fan_out, fan_in)`` and a bias
        ``(K, fan_out)``, float32 leaf tensors that require grad.
    """
    params = []
    for fan_in, fan_out in layer_sizes:
        bound = 1.0 / math.sqrt(fan_in)
        for size in ((k, fan_out, fan_in), (k, fan_out)):
            u = torch.rand(size, generator=generator, dtype=torch.float32)
            params.append((u * 2 * bound - bound).requires_grad_(True))
    return params


def forward(params: Params, x: torch.Tensor, tanh_output: bool) -> torch.Tensor:
    """Run the K networks of ``params`` on ``x``. Hidden layers are ReLU; the
    output is tanh (policies) or linear (critics).

    Args:
        params: the stack of K networks.
        x: ``(N, in)``, fed to every network, or ``(K, N, in)``, each its own
            batch.
        tanh_output: tanh on the output layer (policies) or not (critics).

    Returns:
        ``(K, N, out)``.
    """
    n_layers = len(params) // 2
    for i in range(n_layers):
        w, b = params[2 * i], params[2 * i + 1]
        x = _product(x, w.transpose(-1, -2)) + b.unsqueeze(-2)
        if i < n_layers - 1:
            x = torch.relu(x)
    return torch.tanh(x) if tanh_output else x


def _product(x: torch.Tensor, wt: torch.Tensor) -> torch.Tensor:
    """``torch.matmul(x, wt)`` for ``wt`` ``(K, in, out)``: where matmul would
    broadcast to one ``bmm`` (x ``(K, N, in)``, or ``(N, in)`` without a
    gradient), that same ``bmm`` on the same operands, without matmul's
    reshapes and their autograd nodes (the critic step: 6 % faster, same
    bits); matmul itself where it would fold into one ``mm`` instead (a 2-D
    ``x`` that needs a gradient), which rounds differently on some CPUs."""
    k = wt.shape[0]
    if x.dim() == 3 and x.shape[0] == k:
        return torch.bmm(x, wt)
    if x.dim() == 2 and not x.requires_grad:
        return torch.bmm(x.expand(k, *x.shape), wt)
    return torch.matmul(x, wt)


def select(params: Params, index: int | slice) -> Params:
    """Some networks of a stack.

    Args:
        params: the stack.
        index: one network (an int) or a slice of them.

    Returns:
        A stack of those networks (of one for an int), views of ``params``.
    """
    if isinstance(index, int):
        index = slice(index, index + 1)
    return [p[index] for p in params]


def from_genomes(
    genomes: np.ndarray, shape: PolicyShape, device: str | torch.device = "cpu"
) -> Params:
    """A stack of the policies ``genomes``.

    Args:
        genomes: ``(K, n_params)`` in the layout of ``shape`` (a
            :class:`bdlab.policy.PolicyShape`).
        shape: their policy shape.
        device: where the stack lives.

    Returns:
        The stack of K policies: float32 leaf tensors that require grad.
    """
    params = []
    for w, b in shape.unflatten(np.asarray(genomes, dtype=np.float32)):
        params.append(torch.tensor(np.array(w), device=device).requires_grad_(True))
        params.append(torch.tensor(np.array(b), device=device).requires_grad_(True))
    return params


def to_device(params: Params, device: str | torch.device) -> Params:
    """The same stack on ``device``.

    Args:
        params: the stack.
        device: where to put it.

    Returns:
        New leaf tensors on ``device``, each requiring grad as its original.
    """
    return [p.detach().to(device).requires_grad_(p.requires_grad) for p in params]


def to_genomes(params: Params) -> np.ndarray:
    """The genomes of a stack of policies.

    Args:
        params: a stack of K policies (:func:`from_genomes`'s layout).

    Returns:
        ``(K, n_params)`` float32 genomes, on the CPU.
    """
    k = params[0].shape[0]
    flat = [p.detach().cpu().reshape(k, -1) for p in params]
    return torch.cat(flat, dim=1).numpy().astype(np.float32)


def clone(params: Params) -> Params:
    """A detached copy (target networks).

    Args:
        params: the stack.

    Returns:
        The same values in new tensors that require no grad.
    """
    return [p.detach().clone() for p in params]


@torch.no_grad()
def soft_update(target: Params, source: Params, tau: float) -> None:
    """Polyak averaging ``target <- tau * source + (1 - tau) * target``,
    in place.

    Args:
        target: the target networks' stack (changed).
        source: the trained networks' stack, of the same shapes.
        tau: the Polyak rate.
    """
    for t, s in zip(target, source, strict=True):
        t.lerp_(s.detach(), tau)
