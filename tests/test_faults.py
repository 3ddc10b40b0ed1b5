"""Faults during a run: dying and hung workers, non-finite numbers, a full disk."""

import errno
import json
import os
import signal
import threading
import time

import numpy as np
import pytest
import torch

from bdlab.algorithms import Algorithm
from bdlab.cli import main
from bdlab.config import make_config
from bdlab.critic import NonFiniteError
from bdlab.evaluation import Evaluations, Evaluator
from bdlab.io import MetricsWriter
from bdlab.policy import policy_shape_for
from bdlab.runner import Runner
from bdlab.seeding import episode_seeds
from bdlab.tasks import get_task


def _ant_batch():
    """12 full-length episodes: ants pushing with constant torques stand for
    all 1000 steps (a batch of several seconds on 2 workers)."""
    task = get_task("ant")
    shape = policy_shape_for(task)
    genomes = np.zeros((12, shape.n_params), np.float32)
    genomes[:, -task.action_dim :] = np.random.default_rng(0).uniform(-2, 2, (12, 8))
    return task, shape, genomes, episode_seeds(3, 1, 12)


def _disturb(evaluator, action, after_s):
    """Warm the pool up (workers spawned and busy-ready), then send ``action``
    to one worker ``after_s`` into the next batch."""
    task, shape, genomes, seeds = _ant_batch()
    evaluator(genomes[:2], seeds[:2])

    def act():
        time.sleep(after_s)
        pid = next(iter(evaluator.executor._processes))
        os.kill(pid, action)

    thread = threading.Thread(target=act, daemon=True)
    thread.start()
    return thread


@pytest.mark.slow
def test_a_worker_killed_mid_generation_is_replaced_with_the_same_results():
    task, shape, genomes, seeds = _ant_batch()
    reference = Evaluator(task, shape, workers=1)(genomes, seeds)
    with Evaluator(task, shape, workers=2) as evaluator:
        thread = _disturb(evaluator, signal.SIGKILL, after_s=1.0)
        results = evaluator(genomes, seeds)
        thread.join()
        assert evaluator.replacements == 1
    np.testing.assert_array_equal(results.fitness, reference.fitness)
    np.testing.assert_array_equal(results.descriptors, reference.descriptors)
    np.testing.assert_array_equal(results.transitions.obs, reference.transitions.obs)


@pytest.mark.slow
def test_a_hung_worker_is_detected_within_the_timeout_and_replaced():
    task, shape, genomes, seeds = _ant_batch()
    began = time.perf_counter()
    reference = Evaluator(task, shape, workers=1)(genomes, seeds)
    serial_s = time.perf_counter() - began  # this machine's speed, as loaded now
    # the timeout leaves room for a fresh pool to start and run one episode
    with Evaluator(task, shape, workers=2, episode_timeout_s=10.0) as evaluator:
        thread = _disturb(evaluator, signal.SIGSTOP, after_s=0.5)  # frozen, not dead
        start = time.perf_counter()
        results = evaluator(genomes, seeds)
        thread.join()
        assert evaluator.replacements == 1
    # the healthy worker's episodes, the 10 s wait, then the whole batch
    # again: well under the wait plus twice the serial batch (a hang that is
    # never detected waits for ever; one detected late, another timeout)
    assert time.perf_counter() - start < 10.0 + 2 * serial_s + 10.0
    np.testing.assert_array_equal(results.fitness, reference.fitness)


class _Poisoned:
    """An evaluator that returns a NaN in one field from generation 2 on."""

    def __init__(self, inner, field):
        self.inner, self.field, self.calls = inner, field, 0

    def __call__(self, genomes, seeds, collect=True):
        results = self.inner(genomes, seeds, collect)
        self.calls += 1
        if self.calls >= 3:
            if self.field == "fitness":
                results.fitness[1] = np.nan
            else:
                results.transitions.reward[5] = np.inf
        return results

    def close(self):
        self.inner.close()


@pytest.mark.parametrize(
    "field, message",
    [("fitness", r"generation 2: the evaluation's fitness hold a non-finite value \(nan\)"),
     ("reward", r"generation 2: the evaluation's rewards hold a non-finite value \(inf\)")],
)  # fmt: skip
def test_non_finite_results_stop_the_run_naming_generation_component_value(
    field, message, tmp_path
):
    config = make_config(
        "smoke", task="point-omni", algo="pga-me", checkpoint_every=1, progress=False
    )
    driver = Runner(config, tmp_path / "run")
    driver.algorithm.evaluator = _Poisoned(driver.algorithm.evaluator, field)
    with pytest.raises(NonFiniteError, match=message):
        driver.run()
    assert np.isfinite(
        driver.algorithm.archive.fitness[driver.algorithm.archive.filled]
    ).all()
    assert (tmp_path / "run" / "checkpoint" / "failure.pt").exists()
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["status"] == "failed" and "generation 2" in manifest["error"]
    # the last good checkpoint (generation 1) is kept and resumable
    assert Runner.resume(tmp_path / "run").algorithm.generation == 1


def test_a_non_finite_critic_loss_stops_before_the_update():
    config = make_config("smoke", task="point-omni", algo="bd-pga", progress=False)
    driver = Algorithm(config)
    driver.step()
    driver.buffer.reward[:] = np.nan
    before = [p.detach().clone() for p in driver.learner.critic.params]
    with pytest.raises(
        NonFiniteError, match=r"generation 1: the critic loss is nan at critic step 1"
    ):
        driver.step()
    for a, b in zip(before, driver.learner.critic.params, strict=True):
        assert torch.equal(a, b.detach())


def test_a_full_disk_is_one_clear_message_not_a_traceback(
    tmp_path, monkeypatch, capsys
):
    def full(self, row):
        raise OSError(errno.ENOSPC, "No space left on device", str(self.path))

    monkeypatch.setattr(MetricsWriter, "append", full)
    out = tmp_path / "run"
    code = main(
        [
            "run",
            "--task",
            "point-omni",
            "--budget",
            "smoke",
            "--no-progress",
            "--out",
            str(out),
        ]
    )
    err = capsys.readouterr().err
    assert code == 1
    assert (
        err.startswith("bdlab: error: cannot write to")
        and "No space left on device" in err
    )
    assert len(err.strip().splitlines()) == 1


def test_evaluations_type_is_unchanged_by_the_poisoned_wrapper():
    # guards the test helper above: it must hand on real Evaluations
    task = get_task("point-omni")
    shape = policy_shape_for(task)
    inner = Evaluator(task, shape)
    out = _Poisoned(inner, "fitness")(shape.init(2, np.random.default_rng(0)), [1, 2])
    assert isinstance(out, Evaluations) and np.isfinite(out.fitness).all()
