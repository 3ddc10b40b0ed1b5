import os

import numpy as np
import pytest

from bdlab.evaluation import Evaluator
from bdlab.policy import policy_shape_for
from bdlab.seeding import episode_seeds
from bdlab.tasks import get_task


def _assert_same(a, b):
    np.testing.assert_array_equal(a.fitness, b.fitness)
    np.testing.assert_array_equal(a.descriptors, b.descriptors)
    np.testing.assert_array_equal(a.steps, b.steps)
    for field in (
        "obs",
        "action",
        "reward",
        "next_obs",
        "terminated",
        "truncated",
        "episode",
    ):
        np.testing.assert_array_equal(
            getattr(a.transitions, field), getattr(b.transitions, field)
        )


@pytest.mark.slow
def test_one_and_two_workers_give_identical_results(rng):
    task = get_task("walker")
    shape = policy_shape_for(task)
    genomes = shape.init(6, rng) * 0.5
    seeds = episode_seeds(7, 1, 6)
    import time

    in_process = Evaluator(task, shape, workers=1)
    start = time.process_time()
    serial = in_process(genomes, seeds)
    serial_cpu = time.process_time() - start
    with Evaluator(task, shape, workers=2) as pool:
        parallel = pool(genomes, seeds)
        once = pool.worker_cpu_s
        again = pool(genomes[::-1], seeds[::-1])  # other worker assignment
    _assert_same(serial, parallel)
    np.testing.assert_array_equal(again.fitness[::-1], serial.fitness)
    # the workers report their episodes' CPU (the OS counts a child's only
    # once it has ended); in-process episodes are this process's own
    assert in_process.worker_cpu_s == 0.0
    assert 0.3 * serial_cpu < once < 3 * serial_cpu
    assert pool.worker_cpu_s > 1.5 * once


def test_transitions_are_consistent_with_episodes(rng):
    task = get_task("walker")
    shape = policy_shape_for(task)
    genomes = shape.init(3, rng)
    results = Evaluator(task, shape)(genomes, [4, 5, 6])
    tr = results.transitions
    assert len(tr) == results.env_steps == results.steps.sum()
    assert np.array_equal(np.bincount(tr.episode), results.steps)
    for i in range(3):
        mine = tr.episode == i
        assert tr.reward[mine].sum() == pytest.approx(results.fitness[i], rel=1e-5)
        # consecutive transitions chain: next_obs of t is obs of t + 1
        np.testing.assert_array_equal(tr.next_obs[mine][:-1], tr.obs[mine][1:])
        ends = tr.terminated[mine] | tr.truncated[mine]
        assert ends[-1] and not ends[:-1].any()
    assert tr.obs.dtype == np.float32 and tr.action.dtype == np.float32


def test_point_transitions_mark_time_limit_as_truncation(rng):
    task = get_task("point-omni")
    shape = policy_shape_for(task)
    results = Evaluator(task, shape)(shape.init(4, rng), np.zeros(4))
    tr = results.transitions
    assert len(tr) == 4 * task.episode_length
    assert not tr.terminated.any()
    assert tr.truncated.sum() == 4
    assert np.all(tr.truncated.reshape(4, -1)[:, -1])
    per_episode = tr.reward.reshape(4, -1).sum(axis=1)
    np.testing.assert_allclose(per_episode, results.fitness, rtol=1e-5)


def test_seed_tree_addresses_draws_by_path():
    a = episode_seeds(0, 3, 5)
    np.testing.assert_array_equal(a, episode_seeds(0, 3, 5))
    np.testing.assert_array_equal(a[:2], episode_seeds(0, 3, 2))  # prefix-stable
    assert len(set(a.tolist())) == 5
    assert not np.array_equal(a, episode_seeds(1, 3, 5))
    assert not np.array_equal(a, episode_seeds(0, 4, 5))


def test_mismatched_seeds_are_refused(rng):
    task = get_task("point-omni")
    shape = policy_shape_for(task)
    with pytest.raises(ValueError, match="3 genomes but 2 seeds"):
        Evaluator(task, shape)(shape.init(3, rng), [1, 2])


@pytest.mark.parametrize("n, workers", [(1, 2), (7, 2), (100, 2), (100, 16), (3, 16)])
def test_guided_chunks_cover_every_episode_once_in_order(n, workers):
    from bdlab.evaluation import guided_chunks

    chunks = guided_chunks(n, workers)
    assert [i for c in chunks for i in range(n)[c]] == list(range(n))
    sizes = [c.stop - c.start for c in chunks]
    assert sizes == sorted(sizes, reverse=True)  # large first, shrinking
    assert sizes[-1] == 1  # the last ones are single episodes
    if n >= 8 * workers:  # fewer messages than episodes
        assert len(chunks) <= n // 2


def test_workers_end_when_their_run_is_killed(tmp_path):
    """A SIGKILLed run leaves no evaluation workers behind (they would wait
    for work for ever, 80 MB each)."""
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "pool.py"
    script.write_text(
        "import os, time\n"
        "from bdlab.evaluation import make_pool\n"
        "if __name__ == '__main__':\n"
        "    pool = make_pool(2)\n"
        "    pids = {pool.submit(os.getpid).result() for _ in range(8)}\n"
        "    print(' '.join(map(str, sorted(pids))), flush=True)\n"
        "    time.sleep(600)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, text=True
    )
    workers = [int(p) for p in proc.stdout.readline().split()]
    assert workers
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 10
    alive = workers
    while alive and time.time() < deadline:
        time.sleep(0.2)
        alive = [p for p in workers if _alive(p)]
    assert not alive, f"workers {alive} outlived their run"


EARLY_KILL = """\
import os, signal
from multiprocessing import resource_tracker
from bdlab.evaluation import make_pool
if __name__ == "__main__":
    pool = make_pool(2)
    for _ in range(2):  # each submit spawns one worker (spawn context)
        pool.submit(os.getpid)
    tracker = resource_tracker._resource_tracker._pid
    print(*pool._processes, *([tracker] if tracker else []), flush=True)
    os.kill(os.getpid(), signal.SIGKILL)  # before the workers reach their code
"""


@pytest.mark.slow  # 3 s: a fresh interpreter imports bdlab
def test_workers_killed_with_their_run_as_the_pool_starts_end_too(tmp_path):
    """kill -9 of a run while its workers are still starting (their
    initializer not yet run): they end anyway, and the pool's resource tracker
    with them (they used to outlive it under PID 1, waiting for work)."""
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "early.py"
    script.write_text(EARLY_KILL)
    proc = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, text=True
    )
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert proc.wait(timeout=60) == -signal.SIGKILL
    assert len(pids) >= 2, pids  # two workers (and the tracker)
    try:
        deadline = time.time() + 5
        alive = pids
        while alive and time.time() < deadline:
            time.sleep(0.1)
            alive = [p for p in pids if _alive(p)]
        assert not alive, f"processes {alive} of {pids} outlived their run"
    finally:
        for pid in pids:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie that no one reaps does not)."""
    try:
        stat = open(f"/proc/{pid}/stat").read()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"
