"""The docs cannot rot: README.md and every docs/*.md page are checked for
their links and anchors, the paths, test names and bdlab names they mention,
the bdlab and make commands in their code blocks, and the claims that can be
computed (the metrics columns, the layers of the imports); the README's Python
example runs."""

from __future__ import annotations

import ast
import csv
import importlib
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "bdlab"
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
TEXT = {page: page.read_text() for page in PAGES}
README = TEXT[ROOT / "README.md"]
IDS = [str(page.relative_to(ROOT)) for page in PAGES]


def _doc(name: str) -> str:
    return TEXT[ROOT / "docs" / name]


def _anchor(heading: str) -> str:
    """The code host's anchor of a Markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)


def _prose(text: str) -> str:
    """The page without its fenced code blocks."""
    return FENCE.sub("", text)


def _blocks(text: str, language: str) -> list[str]:
    return [body for lang, body in FENCE.findall(text) if lang == language]


def _anchors(text: str) -> set[str]:
    return {_anchor(h) for h in re.findall(r"^#+ (.+)$", _prose(text), re.M)}


def _links(text: str) -> list[str]:
    return re.findall(r"\]\(([^)\s]+)\)", _prose(text))


def test_the_docs_pages_are_there():
    names = {page.name for page in PAGES}
    expected = {"cli.md", "algorithms.md", "tasks.md", "run-folder.md",
                "ablations.md", "clusters.md", "benchmarks.md", "results.md",
                "reproducibility.md", "design.md"}  # fmt: skip
    assert expected <= names


def test_the_readme_links_every_docs_page():
    linked = {Path(t.split("#")[0]).name for t in _links(README)}
    assert {page.name for page in PAGES[1:]} <= linked


def test_the_readme_is_a_front_door():
    """About 10 000 characters, reference material in docs/."""
    assert len(README) <= 11_000, len(README)


@pytest.mark.parametrize("page", PAGES, ids=IDS)
def test_every_link_resolves_inside_the_repository(page):
    """Relative links resolve to a file of the repository; a link with an
    anchor names a heading of its target; no link leaves the repository."""
    links = _links(TEXT[page])
    assert links, f"{page.name} links nothing: the test would check nothing"
    bad = []
    for link in links:
        target, _, anchor = link.partition("#")
        if "://" in link or link.startswith("mailto:"):
            bad.append(f"{link} (leaves the repository)")
            continue
        path = (page.parent / target).resolve() if target else page
        if not path.is_relative_to(ROOT) or not path.exists():
            bad.append(f"{link} (no such file in the repository)")
            continue
        if anchor and path.suffix == ".md":
            text = TEXT.get(path) or path.read_text()
            if anchor not in _anchors(text):
                bad.append(f"{link} (no heading with that anchor)")
    assert not bad, f"{page.name}: {bad}"


PATH = re.compile(
    r"`((?:reports|ablations|benchmarks|notebooks|tests|src/bdlab|docs)/[^`*<> ]+)`"
)


@pytest.mark.parametrize("page", PAGES, ids=IDS)
def test_every_path_a_page_names_exists(page):
    """Report folders, ablation files, benchmark scripts, notebooks, tests and
    modules named in backticks (from the repository's root) are there."""
    paths = {p.rstrip("/") for p in PATH.findall(TEXT[page])}
    # a notebook may be named without its jupytext '.py'
    missing = sorted(
        p for p in paths if not any((ROOT / (p + ext)).exists() for ext in ("", ".py"))
    )
    assert not missing, f"{page.name} names files that do not exist: {missing}"


def test_the_pages_name_paths():
    assert sum(len(PATH.findall(t)) for t in TEXT.values()) > 40


def _test_names() -> set[str]:
    names = set()
    for path in (ROOT / "tests").rglob("test_*.py"):
        names |= set(re.findall(r"^def (test_\w+)", path.read_text(), re.M))
    return names


@pytest.mark.parametrize("page", PAGES, ids=IDS)
def test_every_test_a_page_names_exists(page):
    """`test_...` names (a trailing '...' names a prefix) are tests of tests/."""
    tests = _test_names()
    missing = []
    for name, prefix in re.findall(r"`(test_\w+)(\.\.\.)?`", TEXT[page]):
        if not (any(t.startswith(name) for t in tests) if prefix else name in tests):
            missing.append(name)
    assert not missing, f"{page.name} names tests that do not exist: {missing}"


def _resolve(dotted: str) -> object:
    """The module, or the attribute of the longest importable module prefix."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for name in parts[i:]:
            obj = getattr(obj, name)
        return obj
    raise ImportError(dotted)


def _bdlab_names(text: str) -> list[str]:
    """`bdlab.x.y` names, and names listed after one as "`bdlab.x`: `a`, `b.c`"."""
    names = re.findall(r"`(bdlab(?:\.\w+)+)`", text)
    for module, rest in re.findall(r"`(bdlab(?:\.\w+)+)`: ([^|\n]+)", text):
        names += [f"{module}.{n}" for n in re.findall(r"`(\w+(?:\.\w+)*)`", rest)]
    return names


@pytest.mark.parametrize("page", PAGES, ids=IDS)
def test_every_bdlab_name_a_page_names_exists(page):
    missing = []
    for name in _bdlab_names(TEXT[page]):
        try:
            _resolve(name)
        except (ImportError, AttributeError):
            missing.append(name)
    assert not missing, f"{page.name} names what bdlab does not have: {missing}"


def _commands(prefixes: tuple[str, ...]) -> list[tuple[str, str]]:
    found = []
    for page in PAGES:
        for block in _blocks(TEXT[page], "bash"):
            for line in block.splitlines():
                line = line.split("  #")[0].strip()
                for prefix in prefixes:
                    if line.startswith(prefix):
                        found.append((page.name, line.removeprefix(prefix)))
    return found


BDLAB = (".venv/bin/bdlab ", "bdlab ")


def _inline_ablate_commands() -> list[tuple[str, str]]:
    """`bdlab ablate FILE ...` in running text and tables (the README's
    "Reproduce the thesis")."""
    return [
        (page.name, command)
        for page in PAGES
        for command in re.findall(r"`bdlab (ablate ablations/[^`]+)`", TEXT[page])
    ]


@pytest.mark.parametrize(
    ("page", "command"), _commands(BDLAB) + _inline_ablate_commands()
)
def test_every_bdlab_command_in_the_docs_parses(page, command):
    """Parsed by bdlab's own argument parser (no compute, no files): a flag
    renamed or removed breaks this. An ablation file it names exists."""
    from bdlab.cli import _parser

    args = shlex.split(command)
    if "--help" in args:
        with pytest.raises(SystemExit) as exit_:
            _parser().parse_args(args)
        assert exit_.value.code == 0
        return
    parsed = _parser().parse_args(args)
    assert parsed.command == args[0]
    if parsed.command == "ablate":
        assert (ROOT / parsed.file).is_file(), parsed.file


def test_the_docs_name_some_commands():
    assert len(_commands(BDLAB)) >= 12
    assert len(_inline_ablate_commands()) >= 6


@pytest.mark.parametrize(("page", "command"), _commands(("make ",)))
def test_every_make_command_in_the_docs_is_a_target(page, command):
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([\w-]+):", makefile, re.M))
    assert set(command.split()) <= targets, command


def test_every_flag_docs_cli_names_is_a_flag_of_bdlab():
    """docs/cli.md's flag tables name only flags bdlab has."""
    from bdlab.cli import _parser

    parser = _parser()
    flags = set()
    for sub in parser._subparsers._group_actions[0].choices.values():
        for action in sub._actions:
            flags |= set(action.option_strings)
    named = set(re.findall(r"`(--[a-z][a-z-]*)", _doc("cli.md")))
    assert len(named) > 25
    assert named <= flags, sorted(named - flags)


def test_the_citation_names_this_version():
    import bdlab

    assert f"Version {bdlab.__version__}" in README


def test_the_readme_python_example_runs():
    """The first Python block (stepping the generation object by hand at
    smoke) runs as written and leaves it past generation 1."""
    example = _blocks(README, "python")[0]
    assert "Algorithm(" in example and "smoke" in example
    namespace = {"print": lambda *a, **k: None}
    exec(compile(example, "README.md", "exec"), namespace)  # noqa: S102
    algorithm = namespace["algorithm"]
    assert algorithm.generation == 1 and algorithm.archive.filled_cells > 0
    algorithm.close()


# ------------------------------------------------------------- run folder


def _documented_metrics_columns() -> list[str]:
    text = _doc("run-folder.md")
    section = text.split("## Metrics columns", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `([\w<>]+)` \|", section, re.M)
    operators = re.findall(
        r"`(\w+)`", re.search(r"^Operators: (.*)$", section, re.M)[1]
    )
    columns, i = [], 0
    while i < len(rows):
        if rows[i].startswith("<op>"):
            group = []
            while i < len(rows) and rows[i].startswith("<op>"):
                group.append(rows[i])
                i += 1
            columns += [c.replace("<op>", op) for op in operators for c in group]
        else:
            columns.append(rows[i])
            i += 1
    return columns


def test_the_metrics_columns_documented_are_those_a_run_writes(tmp_path, capsys):
    from bdlab.cli import main

    out = tmp_path / "run"
    args = ["run", "--task", "point-omni", "--algo", "bd-pga", "--budget", "smoke"]
    assert main([*args, "--no-progress", "--out", str(out)]) == 0
    with open(out / "metrics.csv") as f:
        header = next(csv.reader(f))
    assert _documented_metrics_columns() == header


# ------------------------------------------------------------- layers


def _module_name(path: Path) -> str:
    parts = ("bdlab", *path.relative_to(SRC).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def _layers() -> dict[str, tuple[int, str]]:
    """Module -> (layer, its entry in the picture) from docs/design.md."""
    picture = _blocks(_doc("design.md").split("## Layers", 1)[1], "text")[0]
    layers = {}
    for line in picture.splitlines():
        if not re.match(r"^\d+\s", line):
            continue
        layer = int(line.split()[0])
        for entry in line.split():
            if entry.endswith("/"):
                package = "bdlab." + entry.rstrip("/").replace("/", ".")
                members = [
                    m for m in MODULES if m == package or m.startswith(package + ".")
                ]
            elif entry.endswith(".py"):
                members = [_module_name(SRC / entry)]
            else:
                continue
            for module in members:
                assert module not in layers, f"{module} is in the picture twice"
                layers[module] = (layer, entry)
    return layers


def _imports(module: str) -> list[tuple[str, bool]]:
    """(bdlab module imported, inside a function?) for each import in ``module``."""
    path = MODULES[module]
    tree = ast.parse(path.read_text())
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(
                child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)
            )
            targets = []
            if isinstance(child, ast.Import):
                targets = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    up = package.rsplit(".", child.level - 1)[0]
                    base = f"{up}.{base}" if base else up
                for alias in child.names:
                    full = f"{base}.{alias.name}"
                    targets.append(full if full in MODULES else base)
            for target in targets:
                while target and target not in MODULES and "." in target:
                    target = target.rpartition(".")[0]
                if target in MODULES and target != module:
                    found.append((target, inner))
            visit(child, inner)

    visit(tree, False)
    return found


def test_the_layer_picture_holds_every_module_once():
    assert set(_layers()) == set(MODULES)


def test_module_level_imports_point_down_or_sideways():
    layers = _layers()
    upward = [
        f"{layers[m][1]} (layer {layers[m][0]}) imports {layers[t][1]} (layer {layers[t][0]})"
        for m in MODULES
        for t, inside in _imports(m)
        if not inside and layers[t][0] > layers[m][0]
    ]
    assert not upward


def test_the_upward_imports_inside_functions_are_the_ones_listed():
    layers = _layers()
    actual = {
        (layers[m][1], layers[t][1])
        for m in MODULES
        for t, inside in _imports(m)
        if inside and layers[t][0] > layers[m][0]
    }
    text = _doc("design.md").split("point upwards", 1)[1].split("\n\n", 2)[1]
    listed = set(re.findall(r"^- `([\w/.]+)` imports `([\w/.]+)`", text, re.M))
    assert listed, "the list of upward imports is missing"
    assert actual == listed


def test_what_an_evaluation_worker_loads_never_imports_torch():
    """bdlab.evaluation and every bdlab module it can reach (at module level
    or inside functions, the package's __init__ included) import torch only
    inside functions, if at all."""
    reach, todo = set(), ["bdlab.evaluation", "bdlab"]
    while todo:
        module = todo.pop()
        if module not in reach:
            reach.add(module)
            todo += [t for t, _ in _imports(module)]
    assert {"bdlab.tasks.bullet", "bdlab.policy"} <= reach
    with_torch = []
    for module in reach:
        for node in ast.parse(MODULES[module].read_text()).body:
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            if any(n.split(".")[0] == "torch" for n in names):
                with_torch.append(module)
    assert not with_torch
    code = (
        "import sys; import numpy as np; from bdlab.evaluation import run_episode; "
        "from bdlab.policy import policy_shape_for; from bdlab.tasks import get_task; "
        "t = get_task('walker'); s = policy_shape_for(t); "
        "run_episode(t, s, s.init(1, np.random.default_rng(0))[0], 0); "
        "assert 'torch' not in sys.modules, 'torch imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
