"""Where evaluations and ablation jobs run: this machine, or a Dask cluster.

bdlab talks to both through the ``concurrent.futures.Executor`` seam: the
evaluator maps episodes over it, the ablation runner submits whole runs to it.
A Dask cluster's executor is ``distributed.Client(address).get_executor()``;
on SLURM or PBS, ``dask-jobqueue`` starts one (docs/clusters.md). Dask is the
optional extra ``dask`` (``pip install -e '.[dask]'`` from a checkout: bdlab is
not on PyPI); nothing else needs it.
"""

from __future__ import annotations

from concurrent.futures import Executor

EXECUTORS = ("local", "dask")


class ExecutorError(RuntimeError):
    """An executor that cannot be started, and why."""


def dask_client(scheduler: str | None = None, workers: int | None = None):
    """A ``distributed.Client``: of the scheduler at ``scheduler`` (for example
    ``tcp://10.0.0.5:8786``), or of a new local cluster of ``workers``
    single-threaded worker processes."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ExecutorError(
            "--executor dask needs Dask: run 'pip install -e .[dask]' in a bdlab "
            "checkout (bdlab is not on PyPI), or 'make venv' there"
        ) from None
    if scheduler:
        try:
            return Client(scheduler, timeout=30)
        except OSError as err:
            raise ExecutorError(
                f"cannot reach the Dask scheduler at {scheduler!r}: {err}"
            ) from None
    cluster = LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
    )
    return Client(cluster)


def executor_for(client) -> Executor:
    """The ``concurrent.futures`` view of a Dask client."""
    return client.get_executor()
