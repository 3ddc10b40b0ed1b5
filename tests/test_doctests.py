"""The examples in bdlab's docstrings run and print what they say."""

import doctest
import importlib
import pkgutil

import pytest

import bdlab

MODULES = sorted(m.name for m in pkgutil.walk_packages(bdlab.__path__, prefix="bdlab."))


def _has_examples(name: str) -> bool:
    finder = doctest.DocTestFinder()
    return any(t.examples for t in finder.find(importlib.import_module(name)))


@pytest.mark.parametrize("name", [m for m in MODULES if _has_examples(m)])
def test_the_module_examples_run(name):
    result = doctest.testmod(importlib.import_module(name), verbose=False)
    assert result.attempted > 0
    assert result.failed == 0, f"{name}: {result.failed} example(s) failed"


def test_the_generation_api_has_examples():
    """The module example of the generation object and of the runner exist
    (an example that is removed cannot rot unnoticed)."""
    assert _has_examples("bdlab.algorithms") and _has_examples("bdlab.runner")
