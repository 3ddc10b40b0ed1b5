"""One seed tree per run: every random draw in bdlab is addressed by a path in it.

A run seed is the root. Each consumer names a *stream* (what the randomness is
for) and a path inside it (generation, individual, ...). Because a draw is
addressed by its path rather than by the order in which draws happen, results do
not depend on how many workers ran, in which order episodes finished, or whether
a run was resumed half-way.

    >>> episode_seed(run_seed=0, generation=3, index=7)  # the env's reset seed
    3427708674
    >>> int(episode_seeds(run_seed=0, generation=3, n=8)[7])  # the same, in a batch
    3427708674
"""

from __future__ import annotations

import numpy as np

#: The streams of the tree. Adding a stream never changes the draws of the others.
STREAMS = {
    "init": 0,  # initial population genomes
    "selection": 1,  # parents drawn from the archive
    "variation": 2,  # mutation noise
    "evaluation": 3,  # env reset seeds, one per (generation, individual)
    "torch": 4,  # network initialisation and minibatch sampling
    "centroids": 5,  # CVT samples (derived from the centroid seed, not the run seed)
    "reevaluation": 6,  # reset seeds of re-evaluation rollouts, per (cell, rollout)
}


def seed_sequence(run_seed: int, stream: str, *path: int) -> np.random.SeedSequence:
    """The node ``(stream, *path)`` of run ``run_seed``'s seed tree."""
    if stream not in STREAMS:
        raise KeyError(f"unknown seed stream {stream!r}; known: {sorted(STREAMS)}")
    key = (STREAMS[stream], *(int(p) for p in path))
    return np.random.SeedSequence(int(run_seed), spawn_key=key)


def generator(run_seed: int, stream: str, *path: int) -> np.random.Generator:
    """A numpy generator seeded from one node of the tree."""
    return np.random.Generator(np.random.PCG64(seed_sequence(run_seed, stream, *path)))


def episode_seed(run_seed: int, generation: int, index: int) -> int:
    """The reset seed of evaluation ``index`` in ``generation`` (a 32-bit int)."""
    state = seed_sequence(run_seed, "evaluation", generation, index).generate_state(1)
    return int(state[0])


def episode_seeds(run_seed: int, generation: int, n: int) -> np.ndarray:
    """Reset seeds of the ``n`` evaluations of one generation, shape ``(n,)``."""
    return np.array(
        [episode_seed(run_seed, generation, i) for i in range(n)], dtype=np.int64
    )


def torch_seed(run_seed: int, *path: int) -> int:
    """A 63-bit seed for ``torch.Generator.manual_seed``."""
    state = seed_sequence(run_seed, "torch", *path).generate_state(2, np.uint32)
    return int((int(state[0]) << 31) ^ int(state[1]))
