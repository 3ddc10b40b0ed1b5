"""Ablations: a TOML file of arms x tasks x seeds, run as papermill jobs, and
their reports.

The package is layered, lowest room first (each imports only rooms below
it; docs/design.md has the table and tests/ablation/test_layers.py checks
it): ``file`` (the file, its arms and jobs) and ``tables``; ``jobs``,
``kernels`` and ``tidy``; ``stats`` and ``figures``; ``markdown`` and
``provenance``; ``publish``; ``run``. This module gives the entry points of
``bdlab ablate``: :func:`load_ablation` and :func:`run_ablation`. The report's
functions are in their rooms (``bdlab.ablation.tidy.collect``,
``bdlab.ablation.figures.write_figures``, ...); importing this package loads
no plotting library.
"""

from bdlab.ablation.file import (
    NOTEBOOKS,
    Ablation,
    AblationError,
    Arm,
    Job,
    ablation_path,
    load_ablation,
    shipped,
)
from bdlab.ablation.jobs import job_state, reevaluate_runs
from bdlab.ablation.kernels import execute_notebook
from bdlab.ablation.run import AblationInterrupted, run_ablation

__all__ = [
    "NOTEBOOKS",
    "Ablation",
    "AblationError",
    "AblationInterrupted",
    "Arm",
    "Job",
    "ablation_path",
    "execute_notebook",
    "job_state",
    "load_ablation",
    "reevaluate_runs",
    "run_ablation",
    "shipped",
]
