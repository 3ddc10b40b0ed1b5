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


TEACHING = [
    "02_td3_critic",
    "03_pga_map_elites",
    "04_bd_aware_critic",
    "05_many_greedy_actors",
]


def _execute(name, tmp_path, parameters):
    source = tmp_path / f"{name}.ipynb"
    nbformat.write(jupytext.read(NOTEBOOKS / f"{name}.py"), source)
    out = tmp_path / f"{name}_out.ipynb"
    papermill.execute_notebook(
        str(source), str(out), parameters=parameters, kernel_name="python3",
        progress_bar=False, cwd=str(tmp_path),
    )  # fmt: skip
    executed = nbformat.read(out, as_version=4)
    outputs = [
        o for c in executed.cells if c.cell_type == "code" for o in c.get("outputs", [])
    ]
    return "".join(o.get("text", "") for o in outputs), sum(
        "image/png" in o.get("data", {}) for o in outputs
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, parameters, expected_text, images",
    [
        (
            "02_td3_critic",
            {"critic_steps": 60, "pg_steps": 5},
            "fitness of the offspring",
            2,
        ),
        (
            "03_pga_map_elites",
            {"evaluations": 400, "critic_steps": 10, "pg_steps": 3},
            "pga-me",
            3,
        ),
        (
            "04_bd_aware_critic",
            {"evaluations": 400, "critic_steps": 20},
            "bd-pga: coverage",
            3,
        ),
        (
            "05_many_greedy_actors",
            {"evaluations": 400, "critic_steps": 10},
            "M = 16",
            3,
        ),
    ],
)
def test_teaching_notebooks_run_at_the_smoke_budget(
    name, parameters, expected_text, images, tmp_path
):
    text, n_images = _execute(name, tmp_path, {"budget": "smoke", **parameters})
    assert expected_text in text
    assert n_images >= images


def test_every_teaching_notebook_is_tested():
    names = {p.stem for p in NOTEBOOKS.glob("0*.py")}
    assert names == {"01_map_elites", *TEACHING}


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


def test_papermill_lists_every_notebooks_parameters(tmp_path):
    """What ``papermill --help-notebook`` prints, for every notebook."""
    for path in NOTEBOOKS.glob("*.py"):
        source = tmp_path / f"{path.stem}.ipynb"
        nbformat.write(jupytext.read(path), source)
        parameters = papermill.inspect_notebook(str(source))
        assert "seed" in parameters or path.stem == "ablation_report", path.name
        for name, spec in parameters.items():
            assert spec["inferred_type_name"] != "None", (
                f"{path.name}: {name} has no type"
            )
            assert spec["help"], f"{path.name}: {name} has no comment"


@pytest.mark.slow
def test_a_bad_notebook_parameter_stops_before_any_compute(tmp_path):
    source = tmp_path / "run_experiment.ipynb"
    nbformat.write(jupytext.read(NOTEBOOKS / "run_experiment.py"), source)
    out = tmp_path / "run"
    with pytest.raises(papermill.PapermillExecutionError) as err:
        papermill.execute_notebook(
            str(source), str(tmp_path / "out.ipynb"), kernel_name="python3",
            parameters={"algo": "sac", "out": str(out)}, progress_bar=False,
        )  # fmt: skip
    assert "algo = 'sac' is not known" in str(err.value)
    assert not out.exists()
