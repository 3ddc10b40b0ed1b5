"""Packaging, read offline from the files' text: environment.lock installs on
any machine, pyproject.toml declares every package src/bdlab imports, and the
version is written in one place only."""

import ast
import re
import sys
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import InvalidVersion, Version

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "bdlab"

# Import names whose distribution is named otherwise. A requirement with an
# extra ("dask[distributed]") means the import comes with that extra.
DISTRIBUTION_OF = {
    "yaml": "pyyaml",
    "PIL": "pillow",
    "sklearn": "scikit-learn",
    "cv2": "opencv-python",
    "dateutil": "python-dateutil",
    "zmq": "pyzmq",
    "pybullet_data": "pybullet",
    "pybullet_utils": "pybullet",
    "distributed": "dask[distributed]",
}
# Imports needed only by one of bdlab's extras (imported where they are used),
# with that extra; every other import belongs in [project] dependencies.
EXTRA_OF = {"distributed": "dask"}

PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s=+;#]+)$")


def lock_lines(text: str) -> list[tuple[int, str]]:
    lines = []
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if line and not line.startswith("#"):
            lines.append((number, line))
    return lines


def bad_lock_lines(text: str) -> list[str]:
    """Lines that are not an exact, public 'name==version' pin."""
    bad = []
    for number, line in lock_lines(text):
        match = PIN.match(line)
        try:
            version = Version(match[2]) if match else None
        except InvalidVersion:
            version = None
        if version is None:
            why = "a local version label" if "+" in line else "not an exact pin"
            bad.append(f"line {number} {line!r}: {why}")
        elif version.local is not None:
            bad.append(f"line {number} {line!r}: a local version label")
    return bad


def test_the_lock_pins_every_line_exactly_without_local_labels():
    text = (ROOT / "environment.lock").read_text()
    assert lock_lines(text), "environment.lock pins nothing"
    bad = bad_lock_lines(text)
    assert not bad, (
        "environment.lock must hold only 'name==version' pins that a default pip "
        f"configuration can resolve (no '+cpu' and the like): {bad}"
    )


def test_the_lock_check_catches_what_breaks_a_fresh_install():
    assert bad_lock_lines("# comment\n\nnumpy==2.4.6\n") == []
    assert bad_lock_lines("torch==2.13.0+cpu\n")
    assert bad_lock_lines("torch\n")
    assert bad_lock_lines("torch>=2.13\n")
    assert bad_lock_lines("torch==2.13.*\n")
    assert bad_lock_lines("-e .\n")
    assert bad_lock_lines("torch===2.13.0\n")


def imported_top_level_names() -> dict[str, list[str]]:
    """Top-level names that src/bdlab imports (absolute imports), each with
    the files that import it."""
    names: dict[str, list[str]] = {}
    for path in sorted(SRC.rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                modules = [node.module]
            else:
                continue
            for module in modules:
                top = module.split(".")[0]
                names.setdefault(top, []).append(str(path.relative_to(ROOT)))
    return names


def third_party_imports() -> dict[str, list[str]]:
    return {
        name: files
        for name, files in imported_top_level_names().items()
        if name != "bdlab" and name not in sys.stdlib_module_names
    }


def project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def declared(requirements: list[str]) -> dict[str, set[str]]:
    """Canonical distribution name -> the extras asked of it."""
    out: dict[str, set[str]] = {}
    for text in requirements:
        req = Requirement(text)
        out.setdefault(canonicalize_name(req.name), set()).update(req.extras)
    return out


def test_the_import_scan_sees_bdlabs_third_party_imports():
    names = third_party_imports()
    for name in ("torch", "numpy", "pybullet", "nbformat", "nbconvert"):
        assert name in names, f"the scan of src/bdlab missed {name}"
    for name in ("os", "tomllib", "__future__", "bdlab"):
        assert name not in names


def test_every_imported_package_is_declared():
    meta = project()
    main = declared(meta["dependencies"])
    extras = {
        extra: declared(reqs)
        for extra, reqs in meta.get("optional-dependencies", {}).items()
    }
    missing = []
    for name, files in sorted(third_party_imports().items()):
        need = Requirement(DISTRIBUTION_OF.get(name, name))
        where = "dependencies"
        have = main
        if name in EXTRA_OF:
            where = f"optional-dependencies.{EXTRA_OF[name]}"
            have = extras.get(EXTRA_OF[name], {})
        dist = canonicalize_name(need.name)
        if dist not in have or not need.extras <= have[dist]:
            missing.append(f"{need} (imported as {name} in {files[0]}) in {where}")
    assert not missing, f"pyproject.toml does not declare: {missing}"


def test_dependencies_are_ranges_and_exact_versions_live_in_the_lock():
    meta = project()
    reqs = list(meta["dependencies"])
    for extra in meta.get("optional-dependencies", {}).values():
        reqs += extra
    exact = [
        r
        for r in reqs
        if any(s.operator in ("==", "===") for s in Requirement(r).specifier)
    ]
    assert not exact, f"pin these in environment.lock, not pyproject.toml: {exact}"


def version_assignments(tree: ast.Module) -> list[ast.Assign]:
    return [
        node
        for node in tree.body
        if isinstance(node, ast.Assign)
        and any(isinstance(t, ast.Name) and t.id == "__version__" for t in node.targets)
    ]


def test_the_version_is_written_once_in_bdlab_init():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    meta = config["project"]
    assert "version" not in meta, "pyproject.toml must not write the version"
    assert "version" in meta.get("dynamic", [])
    dynamic = config["tool"]["setuptools"]["dynamic"]
    assert dynamic["version"] == {"attr": "bdlab.__version__"}

    init = SRC / "__init__.py"
    assignments = version_assignments(ast.parse(init.read_text()))
    assert len(assignments) == 1, "__version__ is assigned more than once"
    value = assignments[0].value
    # a literal, so that setuptools reads it without importing bdlab (and torch)
    assert isinstance(value, ast.Constant) and isinstance(value.value, str)
    assert str(Version(value.value)) == value.value, (
        f"{value.value!r} is not a normalised version"
    )
