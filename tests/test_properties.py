"""Property-based tests (hypothesis) of input validation: any generated
setting is either accepted and runs, or refused with one line naming it,
never a traceback."""

import dataclasses
import itertools
import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bdlab.ablation import AblationError, load_ablation
from bdlab.algorithms import Algorithm
from bdlab.cli import main
from bdlab.config import EXECUTION_ONLY, RUN_AXES, setting_paths
from bdlab.critic import NonFiniteError

NAMES = sorted(
    name
    for name, path in setting_paths().items()
    if path not in EXECUTION_ONLY and name not in RUN_AXES
)
VALUES = st.one_of(
    st.integers(-3, 40),
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.booleans(),
    st.text(max_size=6),
    st.lists(st.integers(-2, 40), max_size=3),
    st.sampled_from(["cvt", "grid", "gaussian", "extra", "bd-pga", "pga-me"]),
)
KEYS = st.one_of(st.sampled_from(NAMES), st.from_regex(r"[a-z_]{1,12}", fullmatch=True))
counter = itertools.count()


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, str):
        return json.dumps(value)
    return str(value)


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
@given(arm=st.dictionaries(KEYS, VALUES, max_size=3))
def test_any_arm_is_loaded_and_runs_or_refused_in_one_line(arm, tmp_path):
    lines = [f"{key} = {toml_value(value)}" for key, value in arm.items()]
    text = "\n".join(
        [
            'name = "p"',
            'tasks = ["point-omni"]',
            "seeds = [0]",
            'budget = "smoke"',
            'baseline = "a"',
            "",
            "[arms.a]",
            'algo = "bd-pga"',
            *lines,
        ]  # fmt: skip
    )
    path = tmp_path / f"p{next(counter)}.toml"
    path.write_text(text)
    try:
        ablation = load_ablation(path)
    except AblationError as err:
        assert "\n" not in str(err) and str(path) in str(err)
        return
    except Exception as err:  # a traceback: the property fails
        pytest.fail(f"{type(err).__name__} for {arm}: {err}")
    (job,) = ablation.jobs()
    config = dataclasses.replace(job.config, workers=1)
    driver = Algorithm(config)
    for _ in range(3):  # the initial population and two generations
        if driver.finished:
            break
        try:
            driver.step()
        except NonFiniteError as err:
            # an accepted but divergent learning setting (say critic_lr =
            # 37909.0, found by this test) stops the run with one line that
            # names the generation and the step, never a traceback
            message = str(err)
            assert "\n" not in message and message.startswith("generation "), message
            return
    assert driver.evaluations > 0


FLAGS = {
    "--critic-steps": st.one_of(st.integers(-5, 30), st.just(10**12)),
    "--greedy-actors": st.integers(-2, 25),
    "--length-scale": st.floats(allow_nan=True, allow_infinity=True),
    "--reward-offset": st.floats(allow_nan=True, allow_infinity=True),
    "--evaluations": st.one_of(st.integers(-5, 80), st.just(10**10)),
    "--cells": st.integers(-1, 40),
    "--batch-size": st.integers(-1, 30),
    "--greedy-slots": st.sampled_from(["shared", "extra", "many"]),
    "--descriptor-bounds": st.lists(
        st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=5
    ),
}


@pytest.mark.slow
@settings(max_examples=30, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
@given(flags=st.dictionaries(st.sampled_from(sorted(FLAGS)), st.nothing(), max_size=0)
       | st.fixed_dictionaries({}, optional=FLAGS))  # fmt: skip
def test_any_run_flags_run_or_exit_2_with_one_line(flags, tmp_path, capsys):
    argv = ["run", "--task", "point-omni", "--algo", "bd-pga", "--budget", "smoke",
            "--no-progress", "--workers", "1", "--out",
            str(tmp_path / f"r{next(counter)}")]  # fmt: skip
    for flag, value in flags.items():
        argv += [flag, *(map(str, value) if isinstance(value, list) else [str(value)])]
    try:
        code = main(argv)
    except SystemExit as exit_:
        code = exit_.code
    except Exception as err:  # a traceback: the property fails
        pytest.fail(f"{type(err).__name__} for {argv}: {err}")
    err = capsys.readouterr().err
    if code == 0:
        return
    lines = [line for line in err.splitlines() if line.strip()]
    if code == 1:  # accepted, ran, and failed cleanly (e.g. a diverging critic)
        assert len(lines) == 1 and lines[0].startswith("bdlab: error:"), err
        return
    assert code == 2, (argv, err)
    assert len(lines) == 1 and lines[0].startswith("bdlab run: error:"), err


LEAVES = st.one_of(
    st.none(), st.booleans(), st.integers(-3, 3), st.floats(), st.text(max_size=4)
)
TREES = st.recursive(
    LEAVES,
    lambda inner: st.one_of(
        st.lists(inner, max_size=3),
        st.dictionaries(
            st.sampled_from(
                [
                    "schema",
                    "config",
                    "archive",
                    "buffer",
                    "learner",
                    "rows",
                    "genomes",
                    "size",
                ]
            ),
            inner,
            max_size=4,
        ),  # fmt: skip
    ),
    max_leaves=12,
)


@settings(max_examples=60, deadline=None)
@given(tree=TREES)
def test_any_checkpoint_contents_are_accepted_or_refused_in_one_line(tree):
    """A file with a matching digest but any contents: the layout check
    accepts only what ``save`` writes, and says why it refuses the rest."""
    from pathlib import Path

    from bdlab.checkpoint import CheckpointError, check_layout

    try:
        check_layout(tree, Path("gen_000001.pt"))
    except CheckpointError as err:
        assert "\n" not in str(err) and "gen_000001.pt" in str(err)
    else:
        raise AssertionError(f"accepted {tree!r}")


@settings(max_examples=60, deadline=None)
@given(
    data=st.one_of(
        st.binary(max_size=64),
        st.integers(1, 3000).map(lambda n: ("[" * n + "]" * n).encode()),
        st.integers(1, 3000).map(lambda n: ('{"a":' * n + "1" + "}" * n).encode()),
        TREES.map(lambda t: json.dumps(t).encode()),
    )
)
def test_any_json_file_bytes_are_an_object_or_one_line(data):
    """Whatever bytes a config, manifest or latest.json holds: a JSON object
    of bounded depth, or one RunFolderError line (never a RecursionError)."""
    import tempfile
    from pathlib import Path

    from bdlab.io import (
        JSON_DEPTH,
        RunFolderError,
        json_depth_exceeded,
        read_json_object,
    )

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "config.json"
        path.write_bytes(data)
        try:
            obj = read_json_object(path, "the run's config")
        except RunFolderError as err:
            assert "\n" not in str(err) and "config.json" in str(err)
        else:
            assert isinstance(obj, dict) and not json_depth_exceeded(obj, JSON_DEPTH)


ARRAYS = st.tuples(
    st.one_of(st.none(), st.lists(st.integers(0, 4), max_size=3)),  # None: right
    st.sampled_from([0.5, 0.0, 1.0, -0.1, 1.5, math.nan, math.inf]),
)


@settings(max_examples=200, deadline=None)
@given(n=st.integers(0, 4), genomes=ARRAYS, descriptors=ARRAYS, fitness=ARRAYS)
def test_any_archive_add_is_accepted_or_refused_naming_the_argument(
    n, genomes, descriptors, fitness
):
    """Arrays of any shape and value: ``Archive.add`` adds them, exactly when
    they are ``(n, 3)``, ``(n, 2)`` in [0, 1] and ``(n,)`` finite, or refuses
    them naming the wrong argument, the archive unchanged."""
    import numpy as np

    from bdlab.archive import CVTArchive

    archive = CVTArchive(np.array([[0.25, 0.25], [0.75, 0.75]]), genome_dim=3)
    right = {"genomes": (n, 3), "descriptors": (n, 2), "fitness": (n,)}
    arrays = {
        name: np.full(right[name] if shape is None else shape, value)
        for name, (shape, value) in zip(
            right, (genomes, descriptors, fitness), strict=True
        )
    }
    n = arrays["genomes"].shape[0] if arrays["genomes"].ndim else 0
    shapes = {"genomes": (n, 3), "descriptors": (n, 2), "fitness": (n,)}
    # what add refuses, in the order it checks: shapes, finite values, range
    wrong = [
        f"{k} has shape" for k, shape in shapes.items() if arrays[k].shape != shape
    ]
    if n and not math.isfinite(fitness[1]):
        wrong.append("non-finite fitness")
    if n and not math.isfinite(descriptors[1]):
        wrong.append("non-finite descriptors")
    if n and descriptors[1] in (-0.1, 1.5):
        wrong.append("outside the archive's range [0, 1]")
    try:
        status = archive.add(**arrays)
    except ValueError as err:
        assert wrong and wrong[0] in str(err) and "\n" not in str(err), err
        assert archive.filled_cells == 0
        return
    assert not wrong, wrong
    assert status.shape == (n,) and archive.filled_cells == min(n, 1)
