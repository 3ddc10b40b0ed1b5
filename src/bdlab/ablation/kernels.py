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


def notebook(name: str, folder: Path = NOTEBOOKS):
    """A jupytext notebook of ``folder`` (default: bdlab's ``notebooks/``)
    as an nbformat object."""
    import jupytext

    return jupytext.read(Path(folder) / f"{name}.py")


def notebook_path(name: str, ablation_file: str | os.PathLike) -> Path:
    """The notebook ``<name>.py`` that ``bdlab ablate`` runs for
    ``ablation_file``: the working folder's own, when the folder beside the
    ablation file's folder holds ``notebooks/<name>.py`` (``lab/notebooks/``
    for ``lab/ablations/x.toml``, the layout ``bdlab init`` makes), else
    bdlab's (:data:`bdlab.ablation.file.NOTEBOOKS`). In a checkout the two
    are one folder.

    Args:
        name: ``"run_experiment"`` or ``"ablation_report"``.
        ablation_file: the ablation file's path.

    Returns:
        The notebook's path (absolute).
    """
    own = Path(ablation_file).resolve().parent.parent / "notebooks" / f"{name}.py"
    return own if own.is_file() else (NOTEBOOKS / f"{name}.py").resolve()


def execute_notebook(
    name: str,
    output: Path,
    parameters: dict,
    attempts: int = 3,
    stop=None,
    folder: Path = NOTEBOOKS,
) -> None:
    """Execute ``<folder>/<name>.py`` with papermill into ``output`` (its own
    kernel process), retrying when the kernel fails to start.

    papermill rewrites its output file after every cell, so it writes to a
    hidden partial file beside ``output``, moved into place once papermill is
    done (also when the notebook raised: that notebook shows the error). A
    process killed mid-write leaves ``output`` as it was, never truncated.

    Args:
        name: the notebook's name in ``folder``.
        output: the executed notebook's path.
        parameters: papermill's parameters.
        attempts: kernel starts to try.
        stop: a stop-request handler told each kernel's PID (None: none).
        folder: the notebooks' folder (default: bdlab's; see
            :func:`notebook_path`).

    Raises:
        papermill.PapermillExecutionError: the notebook raised.
    """
    import nbformat
    import papermill

    output.parent.mkdir(parents=True, exist_ok=True)
    source = output.with_name(f".{output.stem}.input.ipynb")
    partial = output.with_name(f".{output.stem}.partial.ipynb")
    nbformat.write(notebook(name, folder), source)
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


KERNEL_NAME = "bdlab"
"""The Jupyter kernel that bdlab's notebooks name in their metadata (what
JupyterLab opens them with and plain papermill runs them with)."""


def install_kernel(prefix: str | os.PathLike | None = None) -> str:
    """Register the Jupyter kernel ``bdlab`` for the running interpreter
    (``bdlab init`` does), so that JupyterLab and a plain ``papermill`` run
    of a notebook find it; what ``make venv`` does with ``ipykernel install
    --sys-prefix``. A spec there that already runs this interpreter is kept.

    Args:
        prefix: where the spec goes (``<prefix>/share/jupyter/kernels/bdlab``);
            None: the interpreter's own prefix in a virtual or conda
            environment, else the user's Jupyter folder.

    Returns:
        One line saying what was done, also when the spec could not be
        written (then with the command that writes it) or when Jupyter
        finds another ``bdlab`` kernel first.
    """
    from ipykernel.kernelspec import install
    from jupyter_client.kernelspec import KernelSpecManager

    if prefix is None and _own_prefix():
        prefix = sys.prefix
    manager = KernelSpecManager()
    folder = (
        Path(prefix) / "share" / "jupyter" / "kernels"
        if prefix is not None
        else Path(manager.user_kernel_dir)
    ) / KERNEL_NAME
    if _runs_this_interpreter(folder):
        line = f"kernel '{KERNEL_NAME}' already runs {sys.executable} ({folder})"
    else:
        try:
            install(
                kernel_name=KERNEL_NAME,
                display_name=KERNEL_NAME,
                prefix=None if prefix is None else str(prefix),
                user=prefix is None,
            )
        except OSError as err:
            return (
                f"kernel '{KERNEL_NAME}' not registered ({err.strerror or err}); "
                f"{sys.executable} -m ipykernel install --user --name {KERNEL_NAME}"
                " registers it"
            )
        line = f"kernel '{KERNEL_NAME}' registered for {sys.executable} ({folder})"
    return line + _shadowed_note(folder)


def _own_prefix() -> bool:
    """Whether this interpreter runs in a virtual or conda environment."""
    return sys.prefix != sys.base_prefix or os.environ.get("CONDA_PREFIX") == sys.prefix


def _runs_this_interpreter(folder: Path) -> bool:
    """Whether ``folder`` holds a kernel spec that starts this interpreter."""
    import json

    try:
        argv = json.loads((folder / "kernel.json").read_text()).get("argv", [])
    except (OSError, ValueError, AttributeError):
        return False
    return bool(argv) and _is_this_interpreter(argv[0])


def _is_this_interpreter(executable: str) -> bool:
    """Whether ``executable`` is this interpreter: the same file in the same
    folder (``.venv/bin/python`` and ``.venv/bin/python3.11`` are; another
    venv's ``python``, a link to the same base interpreter, is not)."""
    here = Path(sys.executable)
    there = Path(executable)
    try:
        return there.parent.resolve() == here.parent.resolve() and there.samefile(here)
    except OSError:
        return False


def _shadowed_note(folder: Path) -> str:
    """``""``, or a note when Jupyter finds a ``bdlab`` kernel elsewhere
    first (an earlier folder of its path, e.g. ``JUPYTER_PATH``)."""
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    try:
        found = KernelSpecManager().get_kernel_spec(KERNEL_NAME)
    except NoSuchKernel:
        return ""
    if Path(found.resource_dir).resolve() == folder.resolve() or (
        found.argv and _is_this_interpreter(found.argv[0])
    ):
        return ""
    return (
        f"; note: Jupyter finds the '{KERNEL_NAME}' kernel of {found.resource_dir} "
        f"first (it runs {found.argv[0] if found.argv else 'nothing'})"
    )
