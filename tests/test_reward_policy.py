"""The reward policy: one offset per task, the same for every critic, and it
makes every reward the critic sees non-negative (the contrastive kernel
weighting needs r >= 0: a negative reward would reward missing the goal)."""

import numpy as np
import pytest

from bdlab.config import make_config
from bdlab.policy import policy_shape_for
from bdlab.runner import Runner
from bdlab.tasks import TASKS, get_task, make_env


@pytest.mark.parametrize("name", sorted(TASKS))
def test_the_task_offset_makes_random_rewards_non_negative(name):
    """Random policies (the initial population's genomes) and uniformly random
    actions over the whole action box, several episodes each."""
    task = get_task(name)
    env = make_env(task)
    shape = policy_shape_for(task, (128, 128))
    rng = np.random.default_rng(0)
    genomes = shape.init(2, rng)
    lowest = np.inf
    for episode in range(4):
        obs, _ = env.reset(seed=episode)
        for _ in range(min(task.episode_length, 400)):
            if episode >= 2:
                action = rng.uniform(-1, 1, task.action_dim).astype(np.float32)
            else:
                action = shape.act(genomes[episode], np.asarray(obs, np.float32))
            obs, reward, terminated, truncated, _ = env.step(action)
            lowest = min(lowest, reward)
            if terminated or truncated:
                break
    if name in ("walker", "hopper"):  # the falling step: alive bonus -1 plus costs
        assert -3 < lowest + task.reward_offset < 0  # so reward_clip is needed
    else:
        assert lowest + task.reward_offset >= 0, (name, lowest)


def test_the_critic_reward_is_offset_then_clipped_at_zero():
    from bdlab.replay import ReplayBuffer

    reward = np.array([-5.0, -1.0, 0.0, 2.0], np.float32)
    clipped = ReplayBuffer(10, 1, 1, 1, 3.0, reward_clip=True).transform(reward)
    np.testing.assert_array_equal(clipped, [0.0, 2.0, 3.0, 5.0])
    raw = ReplayBuffer(10, 1, 1, 1, 0.0, reward_clip=False).transform(reward)
    np.testing.assert_array_equal(raw, reward)
    assert clipped.dtype == np.float32


@pytest.mark.slow
@pytest.mark.parametrize("name", ["walker", "ant-omni"])
def test_every_reward_in_the_buffer_is_non_negative_after_learning(name):
    """The critic's buffer after a short PGA-ME run holds the rewards of random,
    GA, PG-trained and greedy policies, all shifted by the task's offset."""
    config = make_config(
        "smoke", task=name, algo="pga-me", evaluations=50, batch_size=15,
        initial_population=20, workers=1, progress=False,
    )  # fmt: skip
    driver = Runner(config).run().algorithm
    rewards = driver.buffer.state_dict()["reward"][: len(driver.buffer)]
    assert driver.buffer.reward_offset == get_task(name).reward_offset
    assert len(rewards) > 1000 and float(np.min(rewards)) >= 0
