"""Run a notebook's code cells in this process, as papermill runs them in a kernel.

A papermill run pays, per notebook, a fresh kernel (about 4 s) that imports
bdlab and torch again (about 2 s) and imports ``torch._dynamo`` at its first
optimiser step (about 1.5 s): most of a notebook's 10 s at ``smoke``. The
quick suite runs the teaching notebooks here instead, in the test's process,
which has paid those once; the slow suite still runs them with papermill in
real kernels (tests/test_notebooks.py).

What stays as in a kernel: papermill's own parameter injection (the
``parameters`` cell, then an ``injected-parameters`` cell); an IPython shell
(magics, ``display()``, the inline matplotlib backend, whose ``plt.show()``
and figures left open at a cell's end become ``image/png`` outputs, as
ipykernel sets it up); a fresh namespace with ``__main__`` as its module;
the outputs as nbformat output dicts; the first failing cell stops the run.

What the run leaves behind, restored when it ends: the working directory,
``sys.path``, ``sys.modules`` (``__main__``, and any module imported from the
working directory), the builtins the shell adds, ``os.environ``, the warnings
filters, matplotlib's rc parameters, backend and figures, torch's thread
count, and the global random states of ``random``, numpy and torch (inside,
they start from fresh entropy, as in a new process). The shell is dropped, so
``get_ipython()`` is None again for the tests that follow (matplotlib_inline's
settings object keeps the last one, its namespace emptied).
"""

import ast
import atexit
import builtins
import contextlib
import io
import os
import random
import sys
import warnings
from pathlib import Path

import jupytext
import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import torch
from IPython.core.displayhook import DisplayHook
from IPython.core.displaypub import DisplayPublisher
from IPython.core.interactiveshell import InteractiveShell
from IPython.core.pylabtools import select_figure_formats
from matplotlib_inline.backend_inline import InlineBackend
from papermill.parameterize import parameterize_notebook
from traitlets import List
from traitlets.config import Config


class NotebookCellError(AssertionError):
    """A code cell raised: its index among the code cells, source and traceback."""


class _Shell(InteractiveShell):
    """IPython's shell, as ipykernel's for ``%matplotlib inline``."""

    def enable_gui(self, gui=None):
        """Inline figures need no GUI event loop (the base class raises)."""


class _Publisher(DisplayPublisher):
    """``display()`` and the inline backend's figures: ``display_data`` outputs."""

    outputs = List()

    def publish(
        self, data, metadata=None, source=None, *, transient=None, update=False
    ):
        output = {"output_type": "display_data", "data": data}
        self.outputs.append(output | {"metadata": metadata or {}})

    def clear_output(self, wait=False):
        self.outputs.clear()


class _Hook(DisplayHook):
    """A cell's last expression: an ``execute_result`` output (no ``Out[n]:``)."""

    def write_output_prompt(self):
        pass

    def write_format_data(self, format_dict, md_dict=None):
        output = {"output_type": "execute_result", "data": format_dict}
        self.shell.display_pub.outputs.append(output | {"metadata": md_dict or {}})


def code_cells(path: Path, parameters: dict) -> list[str]:
    """A jupytext notebook's code cells after papermill's parameter injection.

    Args:
        path: a jupytext ``.py`` notebook with one cell tagged ``parameters``.
        parameters: the values papermill would be given (may be empty: then
            nothing is injected, as papermill does).

    Returns:
        The code cells' sources, in order, the injected cell included.

    Raises:
        ValueError: a parameter the ``parameters`` cell does not declare
            (papermill only logs a warning and runs with the default).
    """
    nb = jupytext.read(path)
    if parameters:
        tagged = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
        declared = set()
        for node in (n for c in tagged for n in ast.parse(c.source).body):
            targets = [node.target] if isinstance(node, ast.AnnAssign) else []
            targets += getattr(node, "targets", [])  # plain assignments
            declared |= {t.id for t in targets if isinstance(t, ast.Name)}
        unknown = sorted(set(parameters) - declared)
        if unknown:
            raise ValueError(f"{path.name} declares no parameter {unknown}")
        nb.metadata["papermill"] = {}  # what papermill's loader adds to a notebook
        for cell in nb.cells:  # ... and to its cells (iorw.load_notebook_node)
            cell.metadata.setdefault("tags", [])
        nb = parameterize_notebook(nb, parameters, kernel_name="python3")
    return [c.source for c in nb.cells if c.cell_type == "code"]


def run_notebook(path: Path, parameters: dict, cwd: Path) -> list[dict]:
    """Run a notebook top to bottom in a fresh IPython shell in this process.

    Args:
        path: a jupytext ``.py`` notebook.
        parameters: papermill's parameters, injected as papermill does.
        cwd: the working directory while it runs (papermill's ``cwd``).

    Returns:
        Every code cell's outputs in cell order, as nbformat output dicts:
        ``stream`` (``name``, ``text``), ``display_data`` and
        ``execute_result`` (``data``: mime type -> content).

    Raises:
        NotebookCellError: a cell raised (the rest do not run).
    """
    cells = code_cells(path, parameters)
    outputs = []
    with _isolated(cwd) as shell:
        for index, source in enumerate(cells):
            shell.display_pub.outputs = cell_outputs = []
            stdout, stderr = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
                result = shell.run_cell(source, store_history=True)
            for name, stream in (("stdout", stdout), ("stderr", stderr)):
                if text := stream.getvalue():
                    outputs.append(
                        {"output_type": "stream", "name": name, "text": text}
                    )
            outputs.extend(cell_outputs)
            if not result.success:
                raise NotebookCellError(
                    f"{path.name}, code cell {index}:\n{source}\n\n"
                    f"{stdout.getvalue()}{stderr.getvalue()}"
                ) from result.error_in_exec or result.error_before_exec
    return outputs


@contextlib.contextmanager
def _isolated(cwd: Path):
    """A fresh shell with the inline backend, and this process as it was after."""
    if InteractiveShell.initialized():
        raise RuntimeError("an IPython shell already runs in this process")
    config = Config()
    config.HistoryManager.hist_file = ":memory:"  # no history.sqlite anywhere
    config.InteractiveShell.colors = "nocolor"  # plain tracebacks in messages
    saved_path, saved_modules = list(sys.path), set(sys.modules)
    saved_main, saved_environ = sys.modules["__main__"], dict(os.environ)
    saved_builtins = set(vars(builtins))  # the shell adds display, __IPYTHON__
    saved_cwd, saved_threads = Path.cwd(), torch.get_num_threads()
    saved_random = random.getstate(), np.random.get_state(), torch.get_rng_state()
    saved_backend = matplotlib.get_backend()
    with warnings.catch_warnings(), matplotlib.rc_context():
        try:
            os.chdir(cwd)
            sys.path.insert(0, "")  # ipykernel puts '' first: the working directory
            random.seed()  # fresh entropy, as in a new process
            np.random.seed()
            torch.seed()
            shell = _Shell.instance(
                config=config,
                ipython_dir=str(cwd / ".ipython"),
                displayhook_class=_Hook,
                display_pub_class=_Publisher,
            )
            plt.close("all")
            shell.run_line_magic("matplotlib", "inline")
            # %matplotlib selects the figure formats only for the first shell
            # of a process (matplotlib_inline remembers it did); every shell
            # here is the first of its "kernel"
            inline = InlineBackend.instance(parent=shell)
            select_figure_formats(
                shell, inline.figure_formats, **inline.print_figure_kwargs
            )
            yield shell
        finally:
            plt.close("all")
            if _Shell.initialized():
                shell = _Shell.instance()
                # the notebook's objects; reset() would also gc.collect() (0.5 s)
                shell.user_ns.clear()
                shell.history_manager.close()
                atexit.unregister(shell.atexit_operations)
                _Shell.clear_instance()
            plt.switch_backend(saved_backend)
            os.chdir(saved_cwd)
            sys.path[:] = saved_path
            sys.modules["__main__"] = saved_main
            for name in set(vars(builtins)) - saved_builtins:
                delattr(builtins, name)
            for name in set(sys.modules) - saved_modules:
                file = getattr(sys.modules[name], "__file__", None) or ""
                if Path(file).resolve().is_relative_to(Path(cwd).resolve()):
                    del sys.modules[name]
            os.environ.clear()
            os.environ.update(saved_environ)
            torch.set_num_threads(saved_threads)
            random.setstate(saved_random[0])
            np.random.set_state(saved_random[1])
            torch.set_rng_state(saved_random[2])
