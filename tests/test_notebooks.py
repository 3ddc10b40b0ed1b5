"""Notebooks run top to bottom (papermill) with tiny parameters."""

import ast
import json
import math
from pathlib import Path

import jupytext
import matplotlib
import nbformat
import papermill
import pytest
import torch
from IPython.core.getipython import get_ipython
from notebook_runner import NotebookCellError, run_notebook

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


TEACHING = [
    "01_map_elites",
    "02_td3_critic",
    "03_pga_map_elites",
    "04_bd_aware_critic",
    "05_many_greedy_actors",
    "06_descriptor_conditioned_actor",
]


def _execute(name, tmp_path, parameters) -> tuple[dict, int]:
    """Run a notebook with papermill in a fresh kernel; see :func:`_results`."""
    source = tmp_path / f"{name}.ipynb"
    nbformat.write(jupytext.read(NOTEBOOKS / f"{name}.py"), source)
    out = tmp_path / f"{name}_out.ipynb"
    papermill.execute_notebook(
        str(source), str(out), parameters=parameters, kernel_name="python3",
        progress_bar=False, cwd=str(tmp_path),
    )  # fmt: skip
    executed = nbformat.read(out, as_version=4)
    return _results(name, [o for c in executed.cells for o in c.get("outputs", [])])


def _execute_here(name, tmp_path, parameters) -> tuple[dict, int]:
    """Run a notebook in this process (tests/notebook_runner.py: papermill's
    injection, an IPython shell, no kernel); see :func:`_results`."""
    return _results(name, run_notebook(NOTEBOOKS / f"{name}.py", parameters, tmp_path))


def _results(name, outputs) -> tuple[dict, int]:
    """A run's ``summary:`` line (JSON) and how many figures it drew, from its
    code cells' outputs. A failing assertion cell has failed the run."""
    text = "".join(o.get("text", "") for o in outputs)
    lines = [line for line in text.splitlines() if line.startswith("summary: ")]
    assert len(lines) == 1, f"{name} prints no single 'summary:' line"
    images = sum("image/png" in o.get("data", {}) for o in outputs)
    return json.loads(lines[0].removeprefix("summary: ")), images


def _checks_hold(name: str, summary: dict) -> None:
    """Every hand-made step equals the API's (the notebook asserts it too)."""
    checks = {k: v for k, v in summary.items() if k.endswith("_equal")}
    assert checks, f"{name} checks no hand-made step against the API"
    assert all(v is True for v in checks.values()), checks
    assert summary["seconds"] > 0


# The quick suite runs each notebook in the test's own process (notebook_runner:
# papermill's parameter injection, an IPython shell with the inline backend,
# the outputs as a kernel's): a kernel and papermill cost each notebook about
# 4 s, importing bdlab and torch again 2 s and torch's first optimiser step
# (it imports torch._dynamo) 1.5 s, which the test's process pays once
# (measured with -n 0 on a loaded machine: 57.6 CPU-s for this file's quick
# tests with papermill, 30.1 in-process). The slow twins below run them with
# papermill in real kernels: at smoke (the same summary and figures as this
# route's) and at their defaults (their RESULTS).
@pytest.mark.parametrize("name", TEACHING)
def test_teaching_notebooks_run_at_the_smoke_budget(name, tmp_path):
    summary, images = _execute_here(name, tmp_path, {"budget": "smoke"})
    _checks_hold(name, summary)
    assert images >= 1


@pytest.mark.slow
@pytest.mark.parametrize("name", TEACHING)
def test_teaching_notebooks_in_a_kernel_match_the_in_process_run(name, tmp_path):
    (tmp_path / "here").mkdir()
    here = _execute_here(name, tmp_path / "here", {"budget": "smoke"})
    kernel = _execute(name, tmp_path, {"budget": "smoke"})
    for summary, _ in (here, kernel):
        _checks_hold(name, summary)
        for key in [k for k in summary if "seconds" in k]:  # the clocks differ
            del summary[key]
    assert here == kernel


TOY = """\
# ---
# jupyter:
#   kernelspec:
#     display_name: bdlab
#     language: python
#     name: bdlab
# ---

# %% tags=["parameters"]
n: int = 1  # a number

# %%
import matplotlib.pyplot as plt

print("n is", n)
plt.plot([0, n])
plt.show()
plt.figure()
plt.plot([n, 0]);  # left open: shown at the cell's end; ";": no result

# %%
%matplotlib inline
from IPython.display import display

display({"n": n}, raw=True)
n * 10

# %%
assert n == 2, "n is not 2"

# %%
open("last_cell_ran", "w").close()  # in the working directory
"""


def test_the_in_process_run_injects_shows_and_fails_as_a_kernel(tmp_path):
    path = tmp_path / "toy.py"
    path.write_text(TOY)
    before = matplotlib.get_backend(), torch.get_num_threads(), Path.cwd()
    outputs = run_notebook(path, {"n": 2}, tmp_path)
    text = "".join(o.get("text", "") for o in outputs)
    assert "n is 2\n" in text and (tmp_path / "last_cell_ran").exists()
    assert sum("image/png" in o.get("data", {}) for o in outputs) == 2
    shown = [o["data"] for o in outputs if o["output_type"] == "display_data"]
    assert {"n": 2} in shown
    results = [o["data"] for o in outputs if o["output_type"] == "execute_result"]
    assert results == [{"text/plain": "20"}]
    (tmp_path / "last_cell_ran").unlink()
    with pytest.raises(NotebookCellError, match="code cell 4") as failed:
        run_notebook(path, {"n": 3}, tmp_path)  # 4: the injected cell is 1
    assert str(failed.value).endswith("AssertionError: n is not 2\n")
    assert not (tmp_path / "last_cell_ran").exists()
    with pytest.raises(ValueError, match="declares no parameter"):
        run_notebook(path, {"m": 2}, tmp_path)
    assert get_ipython() is None
    assert (matplotlib.get_backend(), torch.get_num_threads(), Path.cwd()) == before


def _rises(pair) -> bool:
    first, last = pair
    return last > first


RESULTS = {
    # MAP-Elites fills cells and raises the QD-score over the run
    "01_map_elites": lambda s: _rises(s["coverage"]) and _rises(s["qd_score"]),
    # TD3's critic learns: its loss falls well below the first step's
    # (measured: 1.88 -> 0.006); the greedy actor values its own actions above
    # the data's (1.49 against 1.11); most PG offspring are valued above their
    # parent (8 of 8) but fall in fitness (96 -> 50: extrapolation error)
    "02_td3_critic": lambda s: (
        all(math.isfinite(v) for v in s["critic_loss"])
        and s["critic_loss"][1] < 0.5 * s["critic_loss"][0]
        and s["actor_value"] > s["mean_q"]
        and s["valued_higher"] > 4
        and s["fitness_change"][1] < s["fitness_change"][0] - 20
    ),
    # at this budget PGA-ME ends slightly ahead of MAP-Elites (measured:
    # +3 % on one CPU, +1.4 % on another); generation 1's PG offspring are
    # far less fit than the GA's (about 50 against 96), the later ones fitter
    # (97-99 against 91-94); the GA makes more new cells and improvements
    # than PG (27 and 171 against 10 and 49)
    "03_pga_map_elites": lambda s: (
        set(s["qd_score"]) == {"me", "pga-me"}
        and s["qd_score"]["pga-me"] > s["qd_score"]["me"]
        and s["generation_1_fitness"]["pg"] < s["generation_1_fitness"]["ga"] - 20
        and s["later_fitness"]["pg"] > s["later_fitness"]["ga"]
        and all(
            s["contributed"]["pga-me ga"][k] > s["contributed"]["pga-me pg"][k]
            for k in ("new_cells", "improvements")
        )
    ),
    # the BD-aware critic's best action heads for the goal's side, and BD-aware
    # PGA (M = 1) beats PGA-ME (measured: x = -0.6 / +0.6; about twice the
    # QD-score); y_n below y_p; the kernel's median weight at l = 0.1 is 0,
    # at l = 1 about one half (0.43-0.49 on different CPUs)
    "04_bd_aware_critic": lambda s: (
        s["best_action_x"]["left"] < 0 < s["best_action_x"]["right"]
        and s["qd_score"]["bd-pga"] > 1.5 * s["qd_score"]["pga-me"]
        and s["y_means"]["y_n"] < s["y_means"]["y_p"]
        and s["median_delta"]["0.1"] < 0.01
        and 0.2 < s["median_delta"]["1.0"] < 0.8
    ),
    # 16 greedy actors reach spread-out descriptors, one actor a single point
    # (measured: spread 0.28 against 0), each on its target (mean distance
    # under 0.01), and they find or improve many more cells (65 against 3)
    "05_many_greedy_actors": lambda s: (
        set(s["qd_score"]) == {"M=1", "M=16"}
        and s["greedy_spread"]["M=16"] > 0.1 > s["greedy_spread"]["M=1"]
        and s["greedy_miss"]["M=16"] < 0.05
        and s["found_by_greedy"]["M=16"] > s["found_by_greedy"]["M=1"]
    ),
    # the injected offspring land near their targets (measured: 0.005, a
    # small fraction of a cell), the PG offspring far from theirs (0.09-0.2);
    # the injected first actions point outwards (100 of 100), harder for
    # farther targets (correlation about 1); the actor values its actions
    # above the buffer's; dcrl-me ends below bd-pga at this budget
    "06_descriptor_conditioned_actor": lambda s: (
        set(s["qd_score"]) >= {"dcrl-me", "bd-pga"}
        and s["ai_descriptor_error"] < 0.03
        and s["last_errors"]["pg"] > 2 * s["last_errors"]["ai"]
        and s["outward"] >= 0.9
        and s["far_corr"] > 0.8
        and s["actor_q"]["before"] > s["q_buffer"]
        and s["qd_score"]["dcrl-me"] < s["qd_score"]["bd-pga"]
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", TEACHING)
def test_teaching_notebooks_reach_their_results_at_their_defaults(name, tmp_path):
    summary, images = _execute(name, tmp_path, {})
    _checks_hold(name, summary)
    assert RESULTS[name](summary), summary
    assert images >= 2


def reading_minutes(path) -> float:
    """The minutes a reader needs for a notebook: 200 words of prose a minute
    (every markdown cell, hidden answers included) and 10 code lines a minute
    (non-blank lines that are not only a comment).

    Args:
        path: a jupytext ``.py`` notebook.

    Returns:
        words / 200 + code lines / 10.
    """
    cells = jupytext.read(path).cells
    words = sum(len(c.source.split()) for c in cells if c.cell_type == "markdown")
    code = sum(
        1
        for c in cells
        if c.cell_type == "code"
        for line in c.source.splitlines()
        if line.strip() and not line.strip().startswith("#")
    )
    return words / 200 + code / 10


def test_reading_minutes_follow_the_rule(tmp_path):
    path = tmp_path / "nb.py"
    prose = " ".join(["word"] * 400)
    path.write_text(
        f"# %% [markdown]\n# {prose}\n\n# %%\n# a comment\nx = 1\n\ny = 2\n"
    )
    assert reading_minutes(path) == 400 / 200 + 2 / 10


def test_the_six_teaching_notebooks_read_in_about_two_hours():
    """Issue 49's aim: all six readable in about two hours (README's 'read')."""
    minutes = {name: reading_minutes(NOTEBOOKS / f"{name}.py") for name in TEACHING}
    assert sum(minutes.values()) <= 130, {k: round(v, 1) for k, v in minutes.items()}


def test_every_teaching_notebook_is_tested():
    names = {p.stem for p in NOTEBOOKS.glob("0*.py")}
    assert names == set(TEACHING) == set(RESULTS)


def _parameters(path) -> tuple[list[str], str]:
    """The names a notebook's parameters cell declares, and the rest of its code."""
    nb = jupytext.read(path)
    code = [c for c in nb.cells if c.cell_type == "code"]
    tagged = [c for c in code if "parameters" in c.metadata.get("tags", [])]
    names = [
        node.target.id
        for node in ast.parse(tagged[0].source).body
        if isinstance(node, ast.AnnAssign)
    ]
    rest = "\n".join(c.source for c in code if c is not tagged[0])
    return names, rest


@pytest.mark.parametrize("path", sorted(NOTEBOOKS.glob("*.py")), ids=lambda p: p.stem)
def test_every_parameter_a_notebook_declares_is_read(path):
    names, rest = _parameters(path)
    read = {
        node.id
        for node in ast.walk(ast.parse(rest))
        if isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load)
    }
    unread = [n for n in names if n not in read]
    assert not unread, f"{path.name} declares parameters it never reads: {unread}"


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
