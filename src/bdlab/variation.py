"""GA variation operators on flat genomes.

``iso_line_dd`` is the Iso+LineDD operator of Vassiliades & Mouret (2018), the
GA operator of PGA-MAP-Elites (thesis section 2.1.1):

    z = x + sigma_iso * N(0, I) + sigma_line * N(0, 1) * (y - x)

with x the parent and y a second parent drawn from the archive. The line
coefficient is drawn once per parameter tensor when ``tensor_sizes`` is given
(as PGA-MAP-Elites does, each weight matrix and bias its own draw), otherwise
once per offspring (as QDax does).
"""

from __future__ import annotations

import numpy as np


def iso_line_dd(
    parents: np.ndarray,
    others: np.ndarray,
    rng: np.random.Generator,
    sigma_iso: float = 0.005,
    sigma_line: float = 0.05,
    tensor_sizes: list[int] | None = None,
) -> np.ndarray:
    """Offspring ``(n, genome_dim)`` of ``parents`` and ``others`` (same shape)."""
    parents = np.asarray(parents, dtype=np.float32)
    others = np.asarray(others, dtype=np.float32)
    if parents.shape != others.shape:
        raise ValueError(f"parents {parents.shape} and others {others.shape} differ")
    n, dim = parents.shape
    iso = rng.normal(0.0, sigma_iso, size=(n, dim))
    if tensor_sizes is None:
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
    """Plain Gaussian mutation: ``x + sigma * N(0, I)``."""
    parents = np.asarray(parents, dtype=np.float32)
    return (parents + rng.normal(0.0, sigma, size=parents.shape)).astype(np.float32)
