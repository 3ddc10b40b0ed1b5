"""What every QD task declares: dimensions, descriptor bounds, episode length, offsets."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

SIMULATORS = ("fast", "reference")
"""Implementations of the locomotion tasks (see :attr:`Task.simulator`)."""


def end_of_step(env, terminated: bool) -> tuple[bool, dict]:
    """``(truncated, info)`` of a locomotion env's step: the time limit, and on
    an episode's last step its ``descriptor``, ``fitness`` and ``steps``.

    ``env`` counts its steps in ``_t``, sums rewards in ``_fitness`` and has
    ``task`` and ``descriptor()``.
    """
    truncated = not terminated and env._t >= env.task.episode_length
    if not (terminated or truncated):
        return truncated, {}
    info = {"descriptor": env.descriptor(), "fitness": env._fitness, "steps": env._t}
    return truncated, info


class TaskError(ValueError):
    """A task name or task setting that bdlab does not know or cannot use."""


@dataclass(frozen=True)
class Task:
    """An environment plus its quality-diversity definition.

    Descriptors are measured in raw units (metres, contact fractions) between
    ``descriptor_low`` and ``descriptor_high`` and stored normalised to [0, 1]^d.
    """

    name: str
    """Short name used everywhere in bdlab (``walker``, ``ant-omni``, ...)."""
    gym_id: str
    """The gymnasium id registered on ``import bdlab``."""
    obs_dim: int
    action_dim: int
    descriptor_dim: int
    descriptor_names: tuple[str, ...]
    descriptor_low: tuple[float, ...]
    """Raw lower bound of each descriptor dimension (maps to 0)."""
    descriptor_high: tuple[float, ...]
    """Raw upper bound of each descriptor dimension (maps to 1)."""
    episode_length: int
    """Maximum number of env steps of one evaluation (time-limit truncation)."""
    reward_offset: float
    """Per-step constant that makes every reward non-negative; the QD-score offset
    is ``reward_offset * episode_length`` per filled cell, and the critic of later
    algorithms adds it to stored rewards. Fitness itself is never shifted."""
    vectorised: bool
    """True when a whole population is simulated at once in-process (numpy)."""
    description: str = ""
    stochastic: bool = False
    """True when an episode depends on its reset seed (random initial joints):
    one rollout then measures a genome only up to luck (see
    :mod:`bdlab.reevaluation`)."""
    simulator: str = "fast"
    """How a locomotion task is simulated: ``fast`` (bdlab's batched pybullet
    calls, :mod:`bdlab.tasks.bullet`) or ``reference`` (``pybullet_envs_gymnasium``).
    The two give bit-identical episodes; ``point-omni`` has one simulator."""
    descriptor_units: tuple[str, ...] = ()
    """The unit of each raw descriptor dimension (``"m"``; ``""`` for a fraction)."""
    descriptor_meaning: str = ""
    """What the descriptor measures, in a few words (written on rendered frames)."""

    @property
    def qd_offset(self) -> float:
        """Added to each elite's fitness in the offset QD-score."""
        return self.reward_offset * self.episode_length

    def normalise(self, raw: np.ndarray) -> np.ndarray:
        """Raw descriptors ``(..., d)`` -> clipped to bounds and scaled to [0, 1]."""
        low = np.asarray(self.descriptor_low)
        high = np.asarray(self.descriptor_high)
        return np.clip((np.asarray(raw) - low) / (high - low), 0.0, 1.0)

    def raw_descriptor(self, descriptor: np.ndarray) -> np.ndarray:
        """Normalised descriptors back in raw units (metres, fractions).

        Args:
            descriptor: ``(..., d)`` in [0, 1].

        Returns:
            ``(..., d)``: ``low + descriptor * (high - low)``.
        """
        low = np.asarray(self.descriptor_low)
        high = np.asarray(self.descriptor_high)
        return low + np.asarray(descriptor) * (high - low)

    def describe_descriptor(self, descriptor: np.ndarray) -> str:
        """One descriptor as text, with its names and units.

        Args:
            descriptor: ``(d,)`` normalised to [0, 1].

        Returns:
            e.g. ``"x = 1.20 m, y = -0.40 m"`` (raw units, two decimals).
        """
        raw = self.raw_descriptor(descriptor)
        units = self.descriptor_units or ("",) * self.descriptor_dim
        return ", ".join(
            f"{name} = {value:.2f}" + (f" {unit}" if unit else "")
            for name, value, unit in zip(self.descriptor_names, raw, units, strict=True)
        )

    def with_simulator(self, simulator: str) -> Task:
        """A copy simulated by ``simulator`` (one of :data:`SIMULATORS`)."""
        if simulator not in SIMULATORS:
            raise TaskError(
                f"unknown simulator {simulator!r}; choose one of {list(SIMULATORS)}"
            )
        return dataclasses.replace(self, simulator=simulator)

    def with_descriptor_bounds(self, bounds) -> Task:
        """A copy with other raw descriptor bounds ``[(low, high), ...]``."""
        bounds = [tuple(b) for b in bounds]
        if len(bounds) != self.descriptor_dim or any(len(b) != 2 for b in bounds):
            raise TaskError(
                f"descriptor bounds {bounds} do not fit task {self.name!r}: it needs "
                f"{self.descriptor_dim} (low, high) pairs, one per descriptor "
                f"{list(self.descriptor_names)}"
            )
        for (low, high), name in zip(bounds, self.descriptor_names, strict=True):
            if not (np.isfinite(low) and np.isfinite(high) and low < high):
                raise TaskError(
                    f"descriptor bounds ({low}, {high}) for {name!r} must be finite "
                    "with low < high"
                )
        return dataclasses.replace(
            self,
            descriptor_low=tuple(float(b[0]) for b in bounds),
            descriptor_high=tuple(float(b[1]) for b in bounds),
        )
