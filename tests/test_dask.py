"""A real Dask cluster (LocalCluster, worker processes) gives the local pool's results."""

import numpy as np
import pytest

from bdlab.cli import main
from bdlab.config import make_config
from bdlab.runner import run

distributed = pytest.importorskip("distributed")

DROP = {"wall_time_s", "time_evaluation_s", "time_critic_s", "time_variation_s"}


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    with distributed.Client(cluster) as c:
        yield c
    cluster.close()


class Counting:
    """An executor that passes everything on to ``inner`` and records what was
    submitted: a run that quietly ignored its executor gives the same numbers
    (bdlab is deterministic), so equal results alone do not show it was used."""

    def __init__(self, inner):
        self.inner = inner
        self.submitted = []

    def submit(self, fn, *args, **kwargs):
        self.submitted.append(fn)
        return self.inner.submit(fn, *args, **kwargs)

    def map(self, fn, *args, **kwargs):
        self.submitted.append(fn)
        return self.inner.map(fn, *args, **kwargs)

    def shutdown(self, *args, **kwargs):
        return self.inner.shutdown(*args, **kwargs)


def rows(driver):
    return [{k: v for k, v in r.items() if k not in DROP} for r in driver.rows]


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["me", "bd-pga"])
def test_evaluations_on_dask_equal_the_local_pool(algo, client):
    config = make_config("smoke", task="walker", algo=algo, workers=2, progress=False)
    local = run(config).algorithm
    executor = Counting(client.get_executor())
    on_dask = run(config, executor=executor).algorithm
    assert len(executor.submitted) >= len(on_dask.rows)  # every batch went there
    np.testing.assert_equal(rows(on_dask), rows(local))
    np.testing.assert_array_equal(on_dask.archive.genomes, local.archive.genomes)


@pytest.mark.slow
def test_ablation_jobs_run_on_dask(client, tmp_path, ablation_file):
    from bdlab.ablation import load_ablation, run_ablation

    path = ablation_file(ablation_file.text.replace("seeds = [0, 1]", "seeds = [0]"))
    executor = Counting(client.get_executor())
    folder = run_ablation(
        load_ablation(path),
        tmp_path / "runs",
        tmp_path / "reports",
        executor=executor,
        log=lambda *a: None,
    )
    assert len(executor.submitted) == 2  # each run is a job on the cluster
    assert (folder / "stats.md").exists() and (folder / "index.html").exists()
    local = run(
        make_config(
            "smoke", task="point-omni", algo="bd-pga", greedy_actors=2, progress=False
        )
    ).algorithm
    from bdlab.io import read_metrics

    bd = load_ablation(path).jobs()[-1].folder(tmp_path / "runs")  # arm bd, seed 0
    m = read_metrics(bd / "metrics.csv")
    assert m["qd_score"][-1] == local.rows[-1]["qd_score"]


def test_a_scheduler_without_dask_executor_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--task", "point-omni", "--scheduler", "tcp://nowhere:1"])
    assert exit_.value.code == 2
    assert "--scheduler needs --executor dask" in capsys.readouterr().err


@pytest.mark.slow
def test_an_unreachable_scheduler_is_one_clear_message(capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--task", "point-omni", "--executor", "dask",
              "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "x")])  # fmt: skip
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "cannot reach the Dask scheduler" in err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_a_run_resumed_on_dask_equals_the_uninterrupted_run(
    client, tmp_path, monkeypatch
):
    """``--resume`` with ``--executor dask`` sends the rest of the run's
    evaluations to the cluster (it was once silently ignored)."""
    import bdlab.executors
    from bdlab.runner import Runner

    config = make_config(
        "smoke", task="walker", algo="bd-pga", evaluations=240, checkpoint_every=2,
        workers=2, progress=False,
    )  # fmt: skip
    driver = Runner(config, tmp_path / "run")
    for _ in range(3):
        driver.step()
    driver.close()
    executors = []

    def counting(c):
        executors.append(Counting(c.get_executor()))
        return executors[-1]

    monkeypatch.setattr(bdlab.executors, "executor_for", counting)
    address = client.scheduler.address
    assert main(["run", "--resume", str(tmp_path / "run"), "--no-progress",
                 "--executor", "dask", "--scheduler", address]) == 0  # fmt: skip
    assert executors[0].submitted, "no evaluation went to the Dask cluster"
    from bdlab.io import read_metrics

    reference = run(config, tmp_path / "reference").algorithm
    resumed = read_metrics(tmp_path / "run" / "metrics.csv")
    assert list(resumed["qd_score"]) == [r["qd_score"] for r in reference.rows]
