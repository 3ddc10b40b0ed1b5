"""bdlab from an installed package, not only from a source checkout: the wheel
ships the notebooks and ablation files (pyproject.toml maps the top-level
notebooks/ and ablations/ folders into it as bdlab/notebooks and
bdlab/ablations), so `bdlab ablate` runs its notebooks and `bdlab init` copies
them into a working folder from either."""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

from bdlab.ablation import NOTEBOOKS, shipped
from bdlab.cli import main

ROOT = Path(__file__).resolve().parents[1]
SETUPTOOLS = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_the_wheel_lists_every_package_and_maps_the_shipped_folders():
    packages = set(SETUPTOOLS["packages"])
    src = ROOT / "src"
    on_disk = {
        ".".join(p.parent.relative_to(src).parts) for p in src.rglob("__init__.py")
    }
    assert on_disk, "no package under src/"
    assert on_disk <= packages, (
        f"add to pyproject.toml's packages: {on_disk - packages}"
    )
    mapped = {k: v for k, v in SETUPTOOLS["package-dir"].items() if k}
    assert mapped == {"bdlab.notebooks": "notebooks", "bdlab.ablations": "ablations"}
    for package, folder in mapped.items():
        assert package in packages and (ROOT / folder).is_dir()
    assert SETUPTOOLS["package-data"]["bdlab.ablations"] == ["*.toml"]


def test_a_checkout_runs_its_own_top_level_folders():
    assert shipped("notebooks") == NOTEBOOKS == ROOT / "notebooks"
    assert shipped("ablations") == ROOT / "ablations"
    with pytest.raises(FileNotFoundError, match="reinstall bdlab"):
        shipped("no-such-folder")


def test_bdlab_init_copies_the_notebooks_and_ablations_and_keeps_edits(
    tmp_path, capsys
):
    lab = tmp_path / "lab"
    assert main(["init", str(lab)]) == 0
    for folder, pattern in (("notebooks", "*.py"), ("ablations", "*.toml")):
        names = sorted(p.name for p in (ROOT / folder).glob(pattern))
        assert names and sorted(p.name for p in (lab / folder).iterdir()) == names
    assert "files copied" in capsys.readouterr().out
    edited = lab / "ablations" / "greedy_actors.toml"
    edited.write_text("# mine\n")
    assert main(["init", str(lab)]) == 0
    assert edited.read_text() == "# mine\n"
    assert "0 files copied" in capsys.readouterr().out


def _run(args, **kwargs):
    done = subprocess.run(args, capture_output=True, text=True, timeout=600, **kwargs)
    assert done.returncode == 0, f"{args}: {done.stdout}\n{done.stderr}"
    return done


@pytest.mark.slow
def test_a_wheel_runs_init_and_an_ablation_outside_the_checkout(
    tmp_path, ablation_file
):
    """A fresh wheel install, as a new user has it: ``bdlab init`` registers
    the ``bdlab`` kernel, plain papermill runs notebook 01 with it, ``bdlab
    ablate`` runs the init folder's own notebooks, and the rerun command the
    report prints works from that folder (it says "up to date").

    The wheel is built from a copy of the working tree (setuptools from this
    venv, offline) and installed without dependencies into a fresh venv
    that borrows this venv's site-packages for them through a .pth file: a
    real install would download torch and the rest again (minutes, and no
    network in CI's sandbox), and the dependencies are not what is tested;
    the .pth file puts only site-packages on the path, so the checkout's
    editable bdlab is not on it. JUPYTER_PATH names a folder that holds
    only this venv's nbconvert templates: not its share/jupyter, whose
    ``bdlab`` kernel runs this venv's Python and would hide whether ``bdlab
    init`` registered the new venv's."""
    tree = tmp_path / "tree"
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        (tree / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, tree / name)
    skip = shutil.ignore_patterns("__pycache__", "*.egg-info", ".ipynb_checkpoints")
    for name in ("src", "notebooks", "ablations"):
        shutil.copytree(ROOT / name, tree / name, ignore=skip)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    pip = [sys.executable, "-m", "pip"]
    _run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index",
          "--wheel-dir", str(tmp_path / "dist"), str(tree)], env=env)  # fmt: skip
    (wheel,) = (tmp_path / "dist").glob("bdlab-*.whl")

    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], env=env)
    python = venv / "bin" / "python"
    site = _run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                env=env).stdout.strip()  # fmt: skip
    borrowed = {sysconfig.get_path("purelib"), sysconfig.get_path("platlib")}
    (Path(site) / "borrowed-deps.pth").write_text("\n".join(sorted(borrowed)) + "\n")
    _run([*pip, "--python", str(python), "install", "--no-deps", "--no-index",
          str(wheel)], env=env)  # fmt: skip
    templates = tmp_path / "jupyter"
    templates.mkdir()
    (templates / "nbconvert").symlink_to(Path(sys.prefix) / "share/jupyter/nbconvert")
    env["JUPYTER_PATH"] = str(templates)
    env["JUPYTER_DATA_DIR"] = str(tmp_path / "user-jupyter")  # no user kernels
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"

    work = tmp_path / "work"
    work.mkdir()
    bdlab = str(venv / "bin" / "bdlab")
    import bdlab as here

    assert _run([bdlab, "--version"], env=env, cwd=work).stdout == (
        f"bdlab {here.__version__}\n"
    )
    where = _run(
        [python, "-c", "import bdlab, bdlab.ablation as a; "
         "print(bdlab.__file__); print(a.shipped('notebooks'))"],
        env=env, cwd=work,
    ).stdout.split()  # fmt: skip
    assert all(Path(p).is_relative_to(venv) for p in where), where
    init = _run([bdlab, "init", "lab"], env=env, cwd=work).stdout
    assert f"kernel 'bdlab' registered for {python}" in init, init
    lab = work / "lab"
    assert (lab / "notebooks" / "run_experiment.py").is_file()
    assert sorted(p.name for p in (lab / "ablations").iterdir()) == sorted(
        p.name for p in (ROOT / "ablations").glob("*.toml")
    )
    _papermill_runs_notebook_01_with_the_bdlab_kernel(python, lab, env)

    tiny = ablation_file.text.replace("seeds = [0, 1]", "seeds = [0]")  # two runs
    (lab / "ablations" / "tiny.toml").write_text(tiny)
    mine = lab / "notebooks" / "run_experiment.py"
    mine.write_text(mine.read_text() + '\n# %%\nprint("lab\'s own notebook ran")\n')
    done = _run([bdlab, "ablate", "ablations/tiny.toml"], env=env, cwd=lab)
    assert "report:" in done.stdout
    (report,) = (lab / "runs" / "reports" / "tiny").iterdir()
    assert (report / "index.html").is_file() and (report / "stats.md").is_file()
    run = lab / "runs" / "ablations" / "tiny" / "point-omni" / "smoke" / "me" / "s0"
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["status"] == "finished"
    assert manifest["git_sha"] is None  # it ran from the package, not a checkout
    executed = run.with_suffix(".run_experiment.ipynb").read_text()
    assert "lab's own notebook ran" in executed
    notebooks = json.loads((report / "manifest.json").read_text())["notebooks"]
    for name in ("run_experiment", "ablation_report"):  # bdlab init copied both
        assert notebooks[name]["path"] == f"notebooks/{name}.py"
        assert notebooks[name]["shipped"] is False
    # the command stats.md prints, run as printed where ablate ran
    stats = (report / "stats.md").read_text()
    command = stats.split("Made again (runs that exist are skipped) with `")[1]
    command = command.split("`", 1)[0]
    expected = "bdlab ablate ablations/tiny.toml --task point-omni --budget smoke"
    assert command == f"{expected} --seeds 1"
    again = _run([bdlab, *command.split()[1:]], env=env, cwd=lab)
    assert again.stdout == f"up to date: runs/reports/tiny/{report.name}\n"


def _papermill_runs_notebook_01_with_the_bdlab_kernel(python, lab, env):
    """Plain papermill (no kernel named) on notebook 01, at smoke: it starts
    the kernel the notebook's metadata names, ``bdlab``, which runs
    ``python`` (the new venv's)."""
    spec = _run(
        [python, "-c", "from jupyter_client.kernelspec import KernelSpecManager; "
         "print(KernelSpecManager().get_kernel_spec('bdlab').argv[0])"],
        env=env, cwd=lab,
    ).stdout.strip()  # fmt: skip
    assert spec == str(python)
    source = lab / "01.ipynb"
    _run([python, "-m", "jupytext", "--to", "ipynb", "-o", str(source),
          str(lab / "notebooks" / "01_map_elites.py")], env=env, cwd=lab)  # fmt: skip
    _run([python, "-m", "papermill", str(source), str(lab / "01_out.ipynb"),
          "-p", "budget", "smoke", "--no-progress-bar"], env=env, cwd=lab)  # fmt: skip
    executed = json.loads((lab / "01_out.ipynb").read_text())
    assert executed["metadata"]["kernelspec"]["name"] == "bdlab"
