"""Notebooks run top to bottom (papermill) with tiny parameters."""

from pathlib import Path

import jupytext
import nbformat
import papermill
import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


@pytest.mark.slow
def test_map_elites_notebook_runs_and_reaches_its_result(tmp_path):
    notebook = jupytext.read(NOTEBOOKS / "01_map_elites.py")
    source = tmp_path / "01.ipynb"
    nbformat.write(notebook, source)
    out = tmp_path / "01_out.ipynb"
    papermill.execute_notebook(
        str(source),
        str(out),
        parameters={"evaluations": 600},
        kernel_name="python3",
        progress_bar=False,
        cwd=str(tmp_path),
    )
    executed = nbformat.read(out, as_version=4)
    text = "".join(
        o.get("text", "")
        for c in executed.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
    )
    assert "coverage" in text and "argv[0]" not in text
    images = sum(
        "image/png" in o.get("data", {})
        for c in executed.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
    )
    assert images >= 4


def test_notebooks_declare_typed_parameters():
    for path in NOTEBOOKS.glob("*.py"):
        nb = jupytext.read(path)
        tagged = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
        assert len(tagged) == 1, f"{path.name} needs one 'parameters' cell"
        for line in tagged[0].source.splitlines():
            if line.strip():
                assert ":" in line.split("=")[0] and "#" in line, (
                    f"{path.name}: parameter line {line!r} needs a type and a comment"
                )
