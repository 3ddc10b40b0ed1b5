"""Notebooks executed with papermill, each in its own kernel process.

The kernel managers here keep a batch run's output clean (no interrupt
before a shutdown, no tqdm warning) and tell a stop-request handler each
kernel's PID, so that SIGINT / SIGTERM can reach the runs.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from bdlab.ablation.file import NOTEBOOKS


def notebook(name: str):
    """A jupytext notebook of ``notebooks/`` as an nbformat object."""
    import jupytext

    return jupytext.read(NOTEBOOKS / f"{name}.py")


def execute_notebook(
    name: str, output: Path, parameters: dict, attempts: int = 3, stop=None
) -> None:
    """Execute ``notebooks/<name>.py`` with papermill into ``output`` (its own
    kernel process), retrying when the kernel fails to start.

    papermill rewrites its output file after every cell, so it writes to a
    hidden partial file beside ``output``, moved into place once papermill is
    done (also when the notebook raised: that notebook shows the error). A
    process killed mid-write leaves ``output`` as it was, never truncated.

    Args:
        name: the notebook's name in ``notebooks/``.
        output: the executed notebook's path.
        parameters: papermill's parameters.
        attempts: kernel starts to try.
        stop: a stop-request handler told each kernel's PID (None: none).

    Raises:
        papermill.PapermillExecutionError: the notebook raised.
    """
    import nbformat
    import papermill

    output.parent.mkdir(parents=True, exist_ok=True)
    source = output.with_name(f".{output.stem}.input.ipynb")
    partial = output.with_name(f".{output.stem}.partial.ipynb")
    nbformat.write(notebook(name), source)
    try:
        for attempt in range(1, attempts + 1):
            try:
                try:
                    papermill.execute_notebook(
                        str(source),
                        str(partial),
                        parameters=parameters,
                        kernel_name="python3",
                        progress_bar=False,
                        # the kernel's start-up warnings are noise in a batch run
                        extra_arguments=["--IPKernelApp.log_level=ERROR"],
                        kernel_manager_class=_quiet()
                        if stop is None
                        else _tracked(stop),
                    )  # no cwd=: papermill's chdir is process-wide; jobs run in threads
                finally:  # papermill saved the whole notebook, failed or not
                    if partial.exists():
                        os.replace(partial, output)
                return
            except (RuntimeError, TimeoutError) as err:
                if "kernel" not in str(err).lower() or attempt == attempts:
                    raise
                print(
                    f"bdlab: kernel failed to start ({err}); retry {attempt}",
                    file=sys.stderr,
                )
                time.sleep(2 * attempt)
    finally:
        source.unlink(missing_ok=True)
        partial.unlink(missing_ok=True)


KERNEL_WARNINGS = ("ignore:IProgress not found",)
"""Warning filters (``PYTHONWARNINGS`` entries) of the kernels that run the
notebooks. tqdm.auto, imported by bdlab.runner, warns in any kernel without
ipywidgets that it cannot draw a notebook bar ("IProgress not found"), and
every executed run notebook carried that TqdmWarning; the runs of an ablation
draw no bar at all, and tqdm falls back to its text bar in any case."""


def _quiet():
    """papermill's kernel manager, without the interrupt that jupyter_client
    sends before every shutdown (the notebook has finished, so it interrupts
    nothing, and the kernel answers it with an ERROR line, "KeyboardInterrupt
    caught in kernel", in every successful ablation), and with
    :data:`KERNEL_WARNINGS` in the kernel's environment."""
    from jupyter_client.manager import AsyncKernelManager

    class Quiet(AsyncKernelManager):
        async def _async_interrupt_kernel(self) -> None:
            if not self.shutting_down:
                await super()._async_interrupt_kernel()

        async def _async_pre_start_kernel(self, **kw):
            kw["env"] = kernel_env(kw.get("env"))
            return await super()._async_pre_start_kernel(**kw)

    return Quiet


def kernel_env(env: dict | None = None) -> dict:
    """``env`` (default: this process's) with :data:`KERNEL_WARNINGS` added
    to its ``PYTHONWARNINGS``."""
    env = dict(os.environ if env is None else env)
    filters = [f for f in env.get("PYTHONWARNINGS", "").split(",") if f]
    env["PYTHONWARNINGS"] = ",".join(
        [*filters, *(f for f in KERNEL_WARNINGS if f not in filters)]
    )
    return env


def _tracked(stop):
    """A kernel manager class that tells ``stop`` its kernel's PID."""

    class Tracked(_quiet()):
        async def _async_launch_kernel(self, kernel_cmd, **kw):
            await super()._async_launch_kernel(kernel_cmd, **kw)
            pid = getattr(self.provisioner, "pid", None)
            if pid is not None:
                stop.started(pid)

    return Tracked
