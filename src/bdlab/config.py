"""Run configuration: frozen dataclasses, one docstring per field, budget presets.

Every value is checked when a config is built, before any compute, and a bad
one raises :class:`ConfigError` naming the value and what is allowed.

    >>> config = make_config("demo", task="walker", seed=3)
    >>> dataclasses.replace(config, evaluations=500)      # derive a variant
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import os
import textwrap
from dataclasses import dataclass, field

ALGORITHMS = ("me",)
"""Named algorithm configurations of the driver (:mod:`bdlab.algorithms`)."""

ARCHIVES = ("cvt", "grid")
GA_OPERATORS = ("iso_line_dd", "gaussian")


class ConfigError(ValueError):
    """A configuration value that bdlab cannot use."""


@dataclass(frozen=True)
class Budget:
    """A budget preset: evaluations plus the archive and batch sizes that fit them."""

    name: str
    evaluations: int
    """Total number of episodes (the budget unit)."""
    batch_size: int
    """Offspring evaluated per generation."""
    initial_population: int
    """Random genomes evaluated in generation 0."""
    n_cells: int
    """Archive cells."""
    cvt_samples: int
    """Uniform samples the CVT's k-means runs on."""


BUDGETS = {
    b.name: b
    for b in (
        # CI: seconds.
        Budget(
            "smoke",
            evaluations=60,
            batch_size=20,
            initial_population=20,
            n_cells=32,
            cvt_samples=5_000,
        ),
        # The README's main command: about 10 minutes on 2 cores for ant-omni.
        Budget(
            "demo",
            evaluations=2_000,
            batch_size=100,
            initial_population=200,
            n_cells=256,
            cvt_samples=25_000,
        ),
        # Committed reports: about an hour on 2 cores for ant-omni.
        Budget(
            "small",
            evaluations=10_000,
            batch_size=100,
            initial_population=500,
            n_cells=1024,
            cvt_samples=50_000,
        ),
        # The thesis: 1e6 evaluations (a cluster).
        Budget(
            "paper",
            evaluations=1_000_000,
            batch_size=100,
            initial_population=500,
            n_cells=1024,
            cvt_samples=100_000,
        ),
    )
}


@dataclass(frozen=True)
class VariationConfig:
    """The GA operator and its settings."""

    operator: str = "iso_line_dd"
    """GA operator: 'iso_line_dd' (Iso+LineDD) or 'gaussian'."""
    sigma_iso: float = 0.005
    """Iso+LineDD isotropic noise (PGA-ME 2022 re-analysis and thesis Fig. 4.3)."""
    sigma_line: float = 0.05
    """Iso+LineDD line noise (same source)."""
    line_per_tensor: bool = True
    """Draw the line coefficient once per parameter tensor (PGA-ME) rather than
    once per offspring (QDax)."""
    sigma_gauss: float = 0.02
    """Standard deviation of plain Gaussian mutation."""

    def __post_init__(self):
        _choice("variation.operator", self.operator, GA_OPERATORS)
        for name in ("sigma_iso", "sigma_line", "sigma_gauss"):
            value = getattr(self, name)
            if not _is_number(value) or not math.isfinite(value) or value < 0:
                raise ConfigError(
                    f"variation.{name} = {value!r} must be a finite number >= 0"
                )
        _bool("variation.line_per_tensor", self.line_per_tensor)


@dataclass(frozen=True)
class RunConfig:
    """One run: task, algorithm, budget, seed and every setting they need.

    Build it with :func:`make_config`, which fills the budget's numbers in.
    """

    task: str = "ant-omni"
    """Task name: 'walker', 'ant', 'ant-omni' or 'point-omni'."""
    algo: str = "me"
    """Algorithm: one of ALGORITHMS."""
    budget: str = "demo"
    """Budget preset the numbers below came from ('smoke', 'demo', 'small',
    'paper'); recorded, the numbers themselves are what counts."""
    seed: int = 0
    """Root of the run's seed tree (>= 0)."""
    evaluations: int = BUDGETS["demo"].evaluations
    """Total episodes to run, the initial population included."""
    batch_size: int = BUDGETS["demo"].batch_size
    """Offspring per generation."""
    initial_population: int = BUDGETS["demo"].initial_population
    """Random genomes evaluated in generation 0."""
    archive: str = "cvt"
    """Archive kind: 'cvt' (Voronoi cells) or 'grid'."""
    n_cells: int = BUDGETS["demo"].n_cells
    """Number of archive cells (for 'grid': a perfect power, resolution^d)."""
    cvt_samples: int = BUDGETS["demo"].cvt_samples
    """Uniform samples for the CVT's k-means (>= n_cells)."""
    centroid_seed: int = 0
    """Seed of the CVT; shared by all run seeds so their archives compare."""
    descriptor_bounds: tuple[tuple[float, float], ...] | None = None
    """Raw (low, high) bounds per descriptor dimension; None keeps the task's."""
    policy_hidden: tuple[int, ...] = (128, 128)
    """Hidden layer widths of the MLP policies."""
    variation: VariationConfig = field(default_factory=VariationConfig)
    """The GA operator."""
    snapshots: tuple[float, ...] = (0.1, 0.5, 1.0)
    """Fractions of the budget at which the archive is saved as .npz."""
    workers: int = 0
    """Evaluation worker processes; 0 means one per core. Never changes results."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self):
        from bdlab.tasks import TASKS, TaskError, get_task

        _choice("task", self.task, sorted(TASKS))
        _choice("algo", self.algo, ALGORITHMS)
        _choice("budget", self.budget, [*BUDGETS, "custom"])
        _choice("archive", self.archive, ARCHIVES)
        _int("seed", self.seed, minimum=0)
        for name in ("evaluations", "batch_size", "initial_population", "n_cells"):
            _int(name, getattr(self, name), minimum=1)
        _int("cvt_samples", self.cvt_samples, minimum=self.n_cells)
        _int("centroid_seed", self.centroid_seed, minimum=0)
        _int("workers", self.workers, minimum=0)
        _bool("progress", self.progress)
        if self.initial_population > self.evaluations:
            raise ConfigError(
                f"initial_population = {self.initial_population} exceeds the budget "
                f"of {self.evaluations} evaluations"
            )
        if not self.policy_hidden or any(
            not isinstance(h, int) or isinstance(h, bool) or h < 1
            for h in self.policy_hidden
        ):
            raise ConfigError(
                f"policy_hidden = {self.policy_hidden!r} must be positive integers"
            )
        if not self.snapshots or any(
            not _is_number(s) or not 0 < s <= 1 for s in self.snapshots
        ):
            raise ConfigError(
                f"snapshots = {self.snapshots!r} must be fractions in (0, 1]"
            )
        if not isinstance(self.variation, VariationConfig):
            raise ConfigError("variation must be a VariationConfig")
        try:
            task = get_task(self.task, self.descriptor_bounds)
        except TaskError as err:
            raise ConfigError(str(err)) from None
        if self.archive == "grid":
            resolution = round(self.n_cells ** (1 / task.descriptor_dim))
            if resolution**task.descriptor_dim != self.n_cells:
                raise ConfigError(
                    f"n_cells = {self.n_cells} is not resolution^{task.descriptor_dim} "
                    f"for a {task.descriptor_dim}-D grid; try "
                    f"{resolution**task.descriptor_dim} or "
                    f"{(resolution + 1) ** task.descriptor_dim}"
                )

    # ------------------------------------------------------------ derived
    def task_spec(self):
        """The :class:`bdlab.tasks.Task` this config runs."""
        from bdlab.tasks import get_task

        return get_task(self.task, self.descriptor_bounds)

    def n_workers(self) -> int:
        return self.workers or os.cpu_count() or 1

    # ------------------------------------------------------------ files
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> RunConfig:
        data = dict(data)
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ConfigError(f"unknown config keys {sorted(unknown)}")
        if "variation" in data and isinstance(data["variation"], dict):
            data["variation"] = VariationConfig(**data["variation"])
        for key in ("policy_hidden", "snapshots"):
            if key in data and isinstance(data[key], list):
                data[key] = tuple(data[key])
        if data.get("descriptor_bounds") is not None:
            data["descriptor_bounds"] = tuple(
                tuple(b) for b in data["descriptor_bounds"]
            )
        return cls(**data)


def make_config(budget: str = "demo", **overrides) -> RunConfig:
    """A :class:`RunConfig` with ``budget``'s numbers, then ``overrides`` on top."""
    _choice("budget", budget, BUDGETS)
    preset = BUDGETS[budget]
    values = {
        "budget": budget,
        "evaluations": preset.evaluations,
        "batch_size": preset.batch_size,
        "initial_population": preset.initial_population,
        "n_cells": preset.n_cells,
        "cvt_samples": preset.cvt_samples,
    }
    values.update({k: v for k, v in overrides.items() if v is not None})
    known = {f.name for f in dataclasses.fields(RunConfig)}
    unknown = set(values) - known
    if unknown:
        raise ConfigError(
            f"unknown config keys {sorted(unknown)}; known: {sorted(known)}"
        )
    return RunConfig(**values)


def field_docs(cls) -> dict[str, str]:
    """The docstring written under each field of dataclass ``cls``."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


# ------------------------------------------------------------------ checks


def _is_number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _choice(name, value, allowed) -> None:
    if value not in allowed:
        raise ConfigError(
            f"{name} = {value!r} is not known; choose one of {list(allowed)}"
        )


def _int(name, value, minimum) -> None:
    if not isinstance(value, int) or isinstance(value, bool):
        raise ConfigError(f"{name} = {value!r} must be an integer >= {minimum}")
    if value < minimum:
        raise ConfigError(f"{name} = {value} must be >= {minimum}")


def _bool(name, value) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{name} = {value!r} must be true or false")
