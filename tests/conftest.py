import sys
import textwrap

import numpy as np
import pytest

# jsonschema, which nbformat imports (and jupytext and papermill import
# nbformat), loads rfc3987_syntax where it is installed, for its "iri" and
# "iri-reference" format checks: 39 lark grammars compiled in every test
# process, about 5 CPU-s under pytest (measured: collecting the quick suite
# took 19 CPU-s, 11.5 without it). No schema that nbformat or bdlab checks
# uses those formats; a None entry makes jsonschema skip them, as where the
# package is not installed. Kernels and other child processes still load it.
sys.modules.setdefault("rfc3987_syntax", None)

TINY = """\
name = "tiny"
description = "two arms"
tasks = ["point-omni"]
seeds = [0, 1]
budget = "smoke"
baseline = "me"

[arms.me]
algo = "me"

[arms.bd]
algo = "bd-pga"
greedy_actors = 2
"""


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``-n``, with pyproject.toml's ``--dist loadgroup``)
    the tests of a module that use one of its module-scoped fixtures (a
    finished ablation, a run each test copies) run on one worker, so that the
    fixture is made once rather than once per worker; every other test goes
    wherever a worker is free. Without xdist the mark does nothing."""
    for item in items:
        info = getattr(item, "_fixtureinfo", None)  # pytest's; no public form
        if info is None:  # a doctest
            continue
        defs = [d for name in info.names_closure
                for d in info.name2fixturedefs.get(name, ())]  # fmt: skip
        if any(d.scope == "module" for d in defs):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Centroid caches go to a per-session temporary folder, never ~/.cache."""
    monkeypatch.setenv("BDLAB_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture(autouse=True)
def _no_host_calibration(monkeypatch):
    """Runs skip the host calibration (about a second each, hundreds of tiny
    runs); tests/test_calibration.py turns it back on where it checks it."""
    monkeypatch.setenv("BDLAB_CALIBRATION", "0")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def ablation_file(tmp_path_factory):
    """``ablation_file(text=TINY, name="ablation.toml")`` writes an ablation
    file into a folder of its own and returns its path; ``ablation_file.text``
    is the small file itself (two arms, point-omni, seeds 0 and 1, smoke), to
    edit with ``str.replace``. Session-scoped, so that a module's or the
    session's fixtures can write one too."""

    def write(text: str = TINY, name: str = "ablation.toml"):
        path = tmp_path_factory.mktemp("ablation") / name
        path.write_text(textwrap.dedent(text))
        return path

    write.text = TINY
    return write
