"""papermill execution and kernel managers (bdlab.ablation.kernels)."""

import signal
import subprocess
import sys
import textwrap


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
