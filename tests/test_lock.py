"""environment.lock must pin, exactly, everything pyproject.toml asks for."""

import importlib.metadata
import tomllib
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]


def read_lock() -> dict[str, Version]:
    pins = {}
    for number, line in enumerate(
        (ROOT / "environment.lock").read_text().splitlines(), 1
    ):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        req = Requirement(line)
        spec = list(req.specifier)
        assert len(spec) == 1 and spec[0].operator == "==", (
            f"environment.lock line {number} ({line!r}) is not an exact '==' pin"
        )
        name = canonicalize_name(req.name)
        assert name not in pins, f"{req.name} pinned twice in environment.lock"
        pins[name] = Version(spec[0].version)
    return pins


def project_requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        reqs += extra
    return [Requirement(r) for r in reqs]


def test_every_project_requirement_is_pinned_compatibly():
    pins = read_lock()
    for req in project_requirements():
        name = canonicalize_name(req.name)
        assert name in pins, (
            f"{req.name} is in pyproject.toml but not in environment.lock"
        )
        assert req.specifier.contains(pins[name], prereleases=True), (
            f"environment.lock pins {req.name}=={pins[name]}, which pyproject.toml's "
            f"'{req}' does not allow; run 'make lock'"
        )


def test_fixed_versions_of_the_thesis_stack():
    pins = read_lock()
    assert pins["torch"].public == "2.13.0"
    assert str(pins["pybullet"]) == "3.2.7"
    assert str(pins["pybullet-envs-gymnasium"]) == "0.6.0"
    for name in (
        "gymnasium",
        "numpy",
        "jupyterlab",
        "papermill",
        "matplotlib",
        "pytest",
    ):
        assert name in pins


def test_lock_is_closed_under_dependencies():
    """Every requirement of every locked package is itself locked (transitively)."""
    pins = read_lock()
    env = default_environment()
    missing = []
    for name in pins:
        try:
            requires = importlib.metadata.requires(name) or []
        except importlib.metadata.PackageNotFoundError:
            continue  # not installed here (checked in CI's fresh venv)
        for text in requires:
            req = Requirement(text)
            if req.marker is not None and not req.marker.evaluate({**env, "extra": ""}):
                continue
            if canonicalize_name(req.name) not in pins:
                missing.append(f"{name} -> {req}")
    assert not missing, f"environment.lock lacks dependencies: {missing}"


def test_installed_versions_match_the_lock():
    pins = read_lock()
    wrong = []
    for name, version in pins.items():
        try:
            installed = Version(importlib.metadata.version(name))
        except importlib.metadata.PackageNotFoundError:
            wrong.append(f"{name} not installed")
            continue
        # a pin without a local label (torch==2.13.0) is met by any build of
        # that version (PEP 440): the CPU build 2.13.0+cpu here
        if installed != version and not (
            version.local is None and Version(installed.public) == version
        ):
            wrong.append(f"{name} {installed} != {version}")
    assert not wrong, (
        f"the environment differs from environment.lock: {wrong}; run 'make test'"
    )
