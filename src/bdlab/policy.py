"""MLP controllers and their genomes.

A policy is ``obs -> 128 -> 128 -> action`` with ReLU hidden layers and a tanh
output (thesis section 4.1; PGA-MAP-Elites' actor). Its genome is the flat
float32 vector of its parameters in torch's ``nn.Linear`` order
(weight ``(out, in)`` then bias, layer by layer), so a genome converts to a
torch module and back without copying rules of its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PolicyShape:
    """Layer sizes of an MLP policy; knows how genomes are laid out."""

    obs_dim: int
    action_dim: int
    hidden: tuple[int, ...] = (128, 128)

    @property
    def layer_sizes(self) -> list[tuple[int, int]]:
        """``(in, out)`` of each linear layer."""
        dims = [self.obs_dim, *self.hidden, self.action_dim]
        return list(zip(dims[:-1], dims[1:], strict=True))

    @property
    def tensor_sizes(self) -> list[int]:
        """Number of entries of each parameter tensor, in genome order."""
        sizes = []
        for fan_in, fan_out in self.layer_sizes:
            sizes += [fan_in * fan_out, fan_out]
        return sizes

    @property
    def n_params(self) -> int:
        """Parameters of one policy: a genome's length."""
        return int(sum(self.tensor_sizes))

    def init(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` random genomes ``(n, n_params)``: Xavier-uniform weights and
        torch's default bias init U(-1/sqrt(fan_in), 1/sqrt(fan_in)), as in
        PGA-MAP-Elites' actor."""
        parts = []
        for fan_in, fan_out in self.layer_sizes:
            w_bound = np.sqrt(6.0 / (fan_in + fan_out))
            b_bound = 1.0 / np.sqrt(fan_in)
            parts.append(rng.uniform(-w_bound, w_bound, (n, fan_out * fan_in)))
            parts.append(rng.uniform(-b_bound, b_bound, (n, fan_out)))
        return np.concatenate(parts, axis=1).astype(np.float32)

    def unflatten(self, genomes: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Views ``[(W (..., out, in), b (..., out)), ...]`` into ``genomes (..., n)``."""
        genomes = np.asarray(genomes)
        if genomes.shape[-1] != self.n_params:
            raise ValueError(
                f"genome length {genomes.shape[-1]} does not match this policy "
                f"({self.n_params} parameters for {self.layer_sizes})"
            )
        lead = genomes.shape[:-1]
        layers, start = [], 0
        for fan_in, fan_out in self.layer_sizes:
            w = genomes[..., start : start + fan_in * fan_out]
            start += fan_in * fan_out
            b = genomes[..., start : start + fan_out]
            start += fan_out
            layers.append((w.reshape(*lead, fan_out, fan_in), b))
        return layers

    def act(self, genome: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Action ``(action_dim,)`` of one genome for one observation."""
        x = np.asarray(obs, dtype=np.float32)
        layers = self.unflatten(genome)
        for i, (w, b) in enumerate(layers):
            x = w @ x + b
            x = np.tanh(x) if i == len(layers) - 1 else np.maximum(x, 0.0)
        return x

    def act_batch(self, genomes: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Actions of many genomes at once.

        ``genomes (P, n_params)`` and ``obs (P, obs_dim)`` (one observation per
        genome) or ``obs (P, B, obs_dim)`` (a batch per genome) -> actions
        ``(P, action_dim)`` or ``(P, B, action_dim)``.
        """
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 2
        if single:
            x = x[:, None, :]
        layers = self.unflatten(genomes)
        for i, (w, b) in enumerate(layers):
            x = np.einsum("poi,pbi->pbo", w, x) + b[:, None, :]
            x = np.tanh(x) if i == len(layers) - 1 else np.maximum(x, 0.0)
        return x[:, 0, :] if single else x

    def to_torch(self, genome: np.ndarray):
        """A ``torch.nn.Sequential`` holding a copy of ``genome``'s parameters."""
        import torch

        modules = []
        for i, (fan_in, fan_out) in enumerate(self.layer_sizes):
            modules.append(torch.nn.Linear(fan_in, fan_out))
            last = i == len(self.layer_sizes) - 1
            modules.append(torch.nn.Tanh() if last else torch.nn.ReLU())
        net = torch.nn.Sequential(*modules)
        linears = [m for m in net if isinstance(m, torch.nn.Linear)]
        with torch.no_grad():
            for lin, (w, b) in zip(linears, self.unflatten(genome), strict=True):
                lin.weight.copy_(torch.from_numpy(np.array(w, dtype=np.float32)))
                lin.bias.copy_(torch.from_numpy(np.array(b, dtype=np.float32)))
        return net

    def from_torch(self, net) -> np.ndarray:
        """The genome ``(n_params,)`` of a module built by :meth:`to_torch`."""
        import torch

        params = [p.detach().reshape(-1) for p in net.parameters()]
        genome = torch.cat(params).cpu().numpy().astype(np.float32)
        if genome.shape[0] != self.n_params:
            raise ValueError(
                f"module has {genome.shape[0]} parameters, not {self.n_params}"
            )
        return genome


def policy_shape_for(task, hidden: tuple[int, ...] = (128, 128)) -> PolicyShape:
    """The policy shape of a task's controllers.

    Args:
        task: a :class:`bdlab.tasks.Task` (its ``obs_dim``, ``action_dim``).
        hidden: hidden layer widths.
    """
    return PolicyShape(task.obs_dim, task.action_dim, tuple(hidden))
