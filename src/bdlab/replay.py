"""The replay buffer: every transition of every evaluation, with its episode's descriptor.

Preallocated float32 arrays of fixed capacity, written as a ring. Each
transition carries ``not_done`` for bootstrapping (0 only when the episode
*terminated*; a time-limit truncation is not terminal, as in PGA-ME) and the
final descriptor of the episode it came from (thesis section 3.2.2: "all
transitions are associated with the final BD"), normalised to [0, 1], and the
descriptor its policy was meant to reach (``intended``, DCRL-ME's
``desc_prime``): a PG offspring's goal, an injected or rolled-out conditioned
actor's goal; the achieved one for every other policy.

Rewards are stored as ``max(r + reward_offset, 0)`` (``reward_clip``, as
DCRL-ME's ``OffsetRewardWrapper`` then ``ClipRewardWrapper``): the contrastive
kernel weights rewards, so they must be non-negative (thesis section 4.1), and
every critic of a run sees the same transform. Only the critic sees it;
fitness in the archive is the env's own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from bdlab.evaluation import Transitions

FIELDS = ("obs", "action", "reward", "next_obs", "not_done", "descriptor", "intended")


@dataclass
class Batch:
    """A minibatch of transitions as float32 tensors (N rows each)."""

    obs: torch.Tensor  # (N, obs_dim)
    action: torch.Tensor  # (N, action_dim)
    reward: torch.Tensor  # (N,) with the buffer's reward offset
    next_obs: torch.Tensor  # (N, obs_dim)
    not_done: torch.Tensor  # (N,) 0.0 where the episode terminated
    descriptor: torch.Tensor  # (N, descriptor_dim) in [0, 1], achieved
    intended: torch.Tensor | None = None  # (N, descriptor_dim), None: = descriptor

    def __post_init__(self) -> None:
        if self.intended is None:
            self.intended = self.descriptor

    def __len__(self) -> int:
        return len(self.reward)

    def rows(self, index: torch.Tensor | slice) -> Batch:
        """The rows ``index`` of this batch."""
        return Batch(*(getattr(self, f)[index] for f in FIELDS))

    def to(self, device: str | torch.device) -> Batch:
        """This batch on ``device`` (itself when it is there already)."""
        if self.obs.device == torch.device(device):
            return self
        return Batch(*(getattr(self, f).to(device) for f in FIELDS))


class ReplayBuffer:
    """A ring of the last ``capacity`` transitions.

    Args:
        capacity: transitions kept (>= 1).
        obs_dim: observation size.
        action_dim: action size.
        descriptor_dim: d.
        reward_offset: added to every stored reward.
        reward_clip: clip the offset rewards at 0.

    Raises:
        ValueError: ``capacity < 1``.
    """

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        action_dim: int,
        descriptor_dim: int,
        reward_offset: float = 0.0,
        reward_clip: bool = False,
    ):
        if capacity < 1:
            raise ValueError(f"capacity = {capacity} must be >= 1")
        self.capacity = int(capacity)
        self.reward_offset = float(reward_offset)
        self.reward_clip = bool(reward_clip)
        # np.zeros maps pages lazily: an unused capacity costs no memory.
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros((capacity, action_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.not_done = np.zeros(capacity, np.float32)
        self.descriptor = np.zeros((capacity, descriptor_dim), np.float32)
        self.intended = np.zeros((capacity, descriptor_dim), np.float32)
        self.size = 0
        self.added = 0  # transitions ever added

    def __len__(self) -> int:
        return self.size

    def transform(self, reward: np.ndarray) -> np.ndarray:
        """The reward the critic trains on: offset, then clipped at 0
        (``reward_clip``); same shape as ``reward``."""
        shifted = reward + self.reward_offset
        return np.maximum(shifted, 0.0) if self.reward_clip else shifted

    def add(
        self,
        transitions: Transitions,
        descriptors: np.ndarray,
        intended: np.ndarray | None = None,
    ) -> None:
        """Store ``transitions`` (only the newest ``capacity`` if more).

        Args:
            transitions: one generation's, with ``episode`` indexing the rows
                below.
            descriptors: ``(n_episodes, d)`` the final descriptors of the
                episodes they came from.
            intended: ``(n_episodes, d)`` the descriptors their policies were
                meant to reach (None, or a row of NaN: the achieved one).
        """
        n = len(transitions)
        if n == 0:
            return
        descriptors = np.asarray(descriptors)
        if intended is None:
            intended = descriptors
        else:
            intended = np.where(np.isnan(intended), descriptors, intended)
        values = {
            "obs": transitions.obs,
            "action": transitions.action,
            "reward": self.transform(transitions.reward),
            "next_obs": transitions.next_obs,
            "not_done": 1.0 - transitions.terminated.astype(np.float32),
            "descriptor": descriptors[transitions.episode],
            "intended": intended[transitions.episode],
        }
        if n > self.capacity:  # only the newest fit
            values = {k: v[-self.capacity :] for k, v in values.items()}
            n = self.capacity
        slots = (self.added + np.arange(n)) % self.capacity
        for name, value in values.items():
            getattr(self, name)[slots] = value
        self.added += n
        self.size = min(self.size + n, self.capacity)

    def sample(self, n: int, rng: np.random.Generator) -> Batch:
        """``n`` transitions drawn uniformly with replacement (CPU tensors).

        Raises:
            ValueError: the buffer is empty.
        """
        if self.size == 0:
            raise ValueError("the replay buffer is empty")
        index = rng.integers(0, self.size, n)
        return Batch(*(torch.from_numpy(getattr(self, f)[index]) for f in FIELDS))

    def sample_states(self, n: int, rng: np.random.Generator) -> torch.Tensor:
        """``(n, obs_dim)`` observations drawn uniformly (the PG variation's states).

        Raises:
            ValueError: the buffer is empty.
        """
        if self.size == 0:
            raise ValueError("the replay buffer is empty")
        return torch.from_numpy(self.obs[rng.integers(0, self.size, n)])

    def state_dict(self) -> dict:
        """The stored transitions and counters (for checkpoints).

        The arrays are views of the buffer, not copies (a full ant-omni buffer
        is 296 MB): write them out before the buffer takes more transitions."""
        state = {f: getattr(self, f)[: self.size] for f in FIELDS}
        return {**state, "size": self.size, "added": self.added}

    def load_state_dict(self, state: dict) -> None:
        """Continue from a :meth:`state_dict`.

        Raises:
            ValueError: more transitions than this buffer's capacity.
        """
        size = int(state["size"])
        if size > self.capacity:
            raise ValueError(
                f"{size} stored transitions exceed capacity {self.capacity}"
            )
        for f in FIELDS:  # checkpoints before 'intended' existed: the achieved
            getattr(self, f)[:size] = np.asarray(state.get(f, state["descriptor"]))
        self.size, self.added = size, int(state["added"])

    @property
    def nbytes(self) -> int:
        """Bytes of the preallocated arrays."""
        return sum(getattr(self, f).nbytes for f in FIELDS)
