import textwrap

import numpy as np
import pytest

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
