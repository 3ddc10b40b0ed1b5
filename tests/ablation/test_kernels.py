"""papermill execution and kernel managers (bdlab.ablation.kernels)."""

import signal
import subprocess
import sys
import textwrap

import pytest


def test_bdlabs_kernel_managers_send_no_interrupt_at_shutdown(monkeypatch):
    """jupyter_client interrupts a kernel before shutting it down; a kernel
    that gets the SIGINT while it handles the shutdown request logs an ERROR
    line ("KeyboardInterrupt caught in kernel") in a run that succeeded, as
    often happens at the end of a papermill run. bdlab's kernel managers pass
    an interrupt on only while the kernel is not shutting down."""
    import asyncio

    from jupyter_client.manager import AsyncKernelManager

    from bdlab.ablation.kernels import _quiet, _tracked

    calls = []

    async def interrupt(self):
        calls.append(self.shutting_down)

    monkeypatch.setattr(AsyncKernelManager, "_async_interrupt_kernel", interrupt)
    for manager_class in (_quiet(), _tracked(stop=None)):
        manager = manager_class()
        for shutting_down in (True, False):
            manager.shutting_down = shutting_down
            asyncio.run(manager._async_interrupt_kernel())
    assert calls == [False, False]


@pytest.mark.slow  # a kernel killed mid-write
def test_a_run_notebook_killed_mid_write_is_never_left_truncated(tmp_path):
    """papermill rewrites its output after every cell; an ablate killed while
    it writes must leave the executed notebook whole (the report step reads
    every run's notebook, so a truncated one would fail every later report)."""
    output = tmp_path / "s0.run_experiment.ipynb"
    output.write_text('{"old": "complete"}')
    code = textwrap.dedent("""\
        import os, signal, sys
        from pathlib import Path
        import papermill
        from bdlab import ablation

        def killed_mid_write(source, out, **kwargs):
            Path(out).write_text('{"cells": [')
            os.kill(os.getpid(), signal.SIGKILL)

        papermill.execute_notebook = killed_mid_write
        ablation.execute_notebook("run_experiment", Path(sys.argv[1]), {})
        """)
    done = subprocess.run([sys.executable, "-c", code, str(output)])
    assert done.returncode == -signal.SIGKILL
    assert output.read_text() == '{"old": "complete"}'


def test_the_working_folders_notebook_runs_when_it_has_one_else_bdlabs(tmp_path):
    """bdlab ablate runs lab/notebooks/<name>.py for lab/ablations/x.toml (the
    layout bdlab init makes), notebook by notebook, else bdlab's own."""
    from bdlab.ablation.file import NOTEBOOKS
    from bdlab.ablation.kernels import notebook_path

    lab = tmp_path / "lab"
    (lab / "ablations").mkdir(parents=True)
    (lab / "notebooks").mkdir()
    path = lab / "ablations" / "x.toml"
    own = lab / "notebooks" / "run_experiment.py"
    own.write_text("# mine\n")
    assert notebook_path("run_experiment", path) == own.resolve()
    assert (
        notebook_path("ablation_report", path)
        == (NOTEBOOKS / "ablation_report.py").resolve()
    )
    elsewhere = tmp_path / "x.toml"  # no notebooks/ beside its folder
    assert (
        notebook_path("run_experiment", elsewhere)
        == (NOTEBOOKS / "run_experiment.py").resolve()
    )
    shipped = NOTEBOOKS.parent / "ablations" / "contrastive_only.toml"
    assert notebook_path("run_experiment", shipped).parent == NOTEBOOKS.resolve()


def test_the_bdlab_kernel_is_registered_for_this_interpreter_once(tmp_path):
    import json
    from pathlib import Path

    from bdlab.ablation.kernels import install_kernel

    line = install_kernel(tmp_path)
    spec = tmp_path / "share" / "jupyter" / "kernels" / "bdlab" / "kernel.json"
    assert line.startswith(f"kernel 'bdlab' registered for {sys.executable} (")
    kernel = json.loads(spec.read_text())
    assert (
        kernel["argv"][0] == sys.executable and "ipykernel_launcher" in kernel["argv"]
    )
    assert kernel["display_name"] == "bdlab"
    assert install_kernel(tmp_path).startswith(
        f"kernel 'bdlab' already runs {sys.executable} ("
    )
    here = Path(sys.executable)
    twins = [p for p in here.parent.glob("python*") if p != here and p.samefile(here)]
    for twin in twins[:1]:  # .venv/bin/python3.11 for .venv/bin/python: the same
        kernel["argv"][0] = str(twin)
        spec.write_text(json.dumps(kernel))
        assert "already runs" in install_kernel(tmp_path)
    other = tmp_path / "other-venv" / "bin" / "python"  # a link to the same file
    other.parent.mkdir(parents=True)
    other.symlink_to(here)
    kernel["argv"][0] = str(other)  # in another venv: another interpreter
    spec.write_text(json.dumps(kernel))
    assert "registered for" in install_kernel(tmp_path)
    kernel["argv"][0] = "/elsewhere/bin/python"  # another interpreter's spec
    spec.write_text(json.dumps(kernel))
    assert "registered for" in install_kernel(tmp_path)
    assert json.loads(spec.read_text())["argv"][0] == sys.executable
    blocked = tmp_path / "file"
    blocked.write_text("")
    line = install_kernel(blocked)  # a prefix that cannot hold a folder
    assert line.startswith("kernel 'bdlab' not registered (")
    assert line.endswith("-m ipykernel install --user --name bdlab registers it")


def test_bdlab_init_registers_the_kernel(tmp_path, monkeypatch, capsys):
    """bdlab init ends with the kernel line (here into a temporary prefix:
    the registration itself is the test above)."""
    import bdlab.ablation.kernels as kernels
    from bdlab.cli import main

    real = kernels.install_kernel
    monkeypatch.setattr(kernels, "install_kernel", lambda: real(tmp_path / "env"))
    assert main(["init", str(tmp_path / "lab")]) == 0
    assert "kernel 'bdlab' registered for" in capsys.readouterr().out, (
        "cli._init must end with `from bdlab.ablation.kernels import "
        "install_kernel` and `print(install_kernel())` (before its 'next:' line)"
    )
    assert (tmp_path / "env" / "share" / "jupyter" / "kernels" / "bdlab").is_dir()
