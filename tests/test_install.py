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
    """Build the wheel from a copy of the working tree (setuptools from this
    venv, offline), install it without dependencies into a fresh venv that
    borrows this venv's site-packages for them (through a .pth file, so the
    checkout's editable bdlab is not on the path) and its share/jupyter for
    the kernel spec and nbconvert's templates, then, in a folder outside the
    checkout: --version, init, and an ablation with its report."""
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
    env["JUPYTER_PATH"] = str(Path(sys.prefix) / "share" / "jupyter")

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
    _run([bdlab, "init", "lab"], env=env, cwd=work)
    lab = work / "lab"
    assert (lab / "notebooks" / "run_experiment.py").is_file()
    assert sorted(p.name for p in (lab / "ablations").iterdir()) == sorted(
        p.name for p in (ROOT / "ablations").glob("*.toml")
    )
    tiny = ablation_file.text.replace("seeds = [0, 1]", "seeds = [0]")  # two runs
    (lab / "ablations" / "tiny.toml").write_text(tiny)
    done = _run(
        [bdlab, "ablate", "ablations/tiny.toml", "--runs-dir", "runs",
         "--reports-dir", "reports"],
        env=env, cwd=lab,
    )  # fmt: skip
    assert "report:" in done.stdout
    (report,) = (lab / "reports" / "tiny").iterdir()
    assert (report / "index.html").is_file() and (report / "stats.md").is_file()
    run = lab / "runs" / "tiny" / "point-omni" / "smoke" / "me" / "s0"
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["status"] == "finished"
    assert manifest["git_sha"] is None  # it ran from the package, not a checkout
