"""The README cannot rot: its anchors, paths, commands and Python example."""

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _anchor(heading: str) -> str:
    """The code host's anchor of a Markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _blocks(language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```", README, re.M | re.S)


def test_every_anchor_link_names_a_heading():
    anchors = {_anchor(h) for h in re.findall(r"^#+ (.+)$", README, re.M)}
    links = re.findall(r"\]\(#([^)]+)\)", README)
    assert links, "the README links no heading: the test would check nothing"
    assert not [a for a in links if a not in anchors]


def test_no_link_leaves_the_repository():
    targets = re.findall(r"\]\(([^)#][^)]*)\)", README)
    outside = [t for t in targets if "://" in t or t.startswith("..")]
    assert not outside
    missing = [t for t in targets if not (ROOT / t.split("#")[0]).exists()]
    assert not missing


PATH = re.compile(
    r"`((?:reports|ablations|benchmarks|notebooks|tests|src/bdlab)/[^`*<> ]+)`"
)


def test_every_path_the_readme_names_exists():
    """Report folders, ablation files, benchmark scripts, notebooks, tests and
    modules named in backticks are there (a renamed file breaks this)."""
    paths = {p.rstrip("/") for p in PATH.findall(README)}
    assert len(paths) > 10
    # a notebook may be named without its jupytext '.py'
    missing = sorted(
        p for p in paths if not any((ROOT / (p + ext)).exists() for ext in ("", ".py"))
    )
    assert not missing, f"the README names files that do not exist: {missing}"


def _bdlab_commands() -> list[str]:
    lines = []
    for block in _blocks("bash"):
        for line in block.splitlines():
            line = line.split("  #")[0].strip()
            if line.startswith(".venv/bin/bdlab "):
                lines.append(line.removeprefix(".venv/bin/bdlab "))
    return lines


@pytest.mark.parametrize("command", _bdlab_commands())
def test_every_bdlab_command_in_the_readme_parses(command):
    """Parsed by bdlab's own argument parser (no compute, no files): a flag
    renamed or removed breaks this."""
    from bdlab.cli import _parser

    args = shlex.split(command)
    if "--help" in args:
        with pytest.raises(SystemExit) as exit_:
            _parser().parse_args(args)
        assert exit_.value.code == 0
        return
    parsed = _parser().parse_args(args)
    assert parsed.command == args[0]


def test_the_readme_names_some_commands():
    assert len(_bdlab_commands()) >= 8


def test_the_readme_python_example_runs():
    """The first Python block (stepping a driver by hand at smoke) runs as
    written and leaves a driver past generation 1."""
    example = _blocks("python")[0]
    assert "Driver(" in example and "smoke" in example
    namespace = {"print": lambda *a, **k: None}
    exec(compile(example, "README.md", "exec"), namespace)  # noqa: S102
    driver = namespace["driver"]
    assert driver.generation == 1 and driver.archive.filled_cells > 0
    driver.close()
