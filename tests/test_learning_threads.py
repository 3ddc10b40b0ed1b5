"""Torch threads of the learning phases (``rl.torch_threads``): the main
thread's critic and PG on that many, the PG shares on one each."""

import pytest
import torch

from bdlab.algorithms import Algorithm
from bdlab.config import make_config


@pytest.fixture
def torch_threads():
    """Give back torch's thread count of this test process afterwards."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("schedule", ["sync", "pipelined"])
def test_pg_shares_take_one_thread_each_the_critic_rl_torch_threads(
    schedule, torch_threads
):
    config = make_config(
        "smoke", task="point-omni", algo="pga-me", workers=2, schedule=schedule,
        evaluations=60, progress=False, rl={"torch_threads": 2},
    )  # fmt: skip
    algorithm = Algorithm(config)
    try:
        algorithm.step()  # generation 0: the random population, no learning
        algorithm.step()  # 1: critic, then the PG offspring in 2 shares
        assert torch.get_num_threads() == 2  # the main thread: the critic's
        pg = algorithm._pg_threads
        # the two shares' threads: each computes on one torch thread
        threads = [pg.submit(torch.get_num_threads) for _ in range(8)]
        assert {f.result() for f in threads} == {1}
        if schedule == "pipelined":  # the next critic trains on its own thread
            critic = algorithm._critic_thread.submit(torch.get_num_threads)
            assert critic.result() == 2
    finally:
        algorithm.close()
