import numpy as np
import pytest

from bdlab.evaluation import Transitions
from bdlab.replay import ReplayBuffer


def transitions(n_episodes, length, obs_dim=3, action_dim=2, terminated_last=None):
    n = n_episodes * length
    terminated = np.zeros(n, bool)
    truncated = np.zeros(n, bool)
    for e in range(n_episodes):
        end = (e + 1) * length - 1
        if terminated_last is not None and terminated_last[e]:
            terminated[end] = True
        else:
            truncated[end] = True
    return Transitions(
        obs=np.arange(n * obs_dim, dtype=np.float32).reshape(n, obs_dim),
        action=np.ones((n, action_dim), np.float32),
        reward=np.arange(n, dtype=np.float32),
        next_obs=np.arange(n * obs_dim, dtype=np.float32).reshape(n, obs_dim) + 1,
        terminated=terminated,
        truncated=truncated,
        episode=np.repeat(np.arange(n_episodes), length),
    )


def test_every_transition_carries_its_episodes_final_descriptor():
    buffer = ReplayBuffer(100, 3, 2, 2)
    descriptors = np.array([[0.1, 0.2], [0.7, 0.9]])
    buffer.add(transitions(2, 4), descriptors)
    assert len(buffer) == 8
    np.testing.assert_allclose(buffer.descriptor[:4], [[0.1, 0.2]] * 4, rtol=1e-6)
    np.testing.assert_allclose(buffer.descriptor[4:8], [[0.7, 0.9]] * 4, rtol=1e-6)


def test_only_termination_stops_bootstrapping_not_the_time_limit():
    buffer = ReplayBuffer(100, 3, 2, 1)
    buffer.add(transitions(2, 3, terminated_last=[True, False]), np.zeros((2, 1)))
    # episode 0 ended by falling: not_done 0 on its last step; episode 1 was
    # truncated by the time limit: still bootstraps
    np.testing.assert_array_equal(buffer.not_done[:6], [1, 1, 0, 1, 1, 1])


def test_reward_offset_is_added_for_the_critic_only():
    buffer = ReplayBuffer(100, 3, 2, 1, reward_offset=3.0)
    t = transitions(1, 5)
    buffer.add(t, np.zeros((1, 1)))
    np.testing.assert_allclose(buffer.reward[:5], t.reward + 3.0)
    np.testing.assert_allclose(t.reward, np.arange(5))  # the caller's data is untouched


def test_ring_keeps_the_newest_transitions():
    buffer = ReplayBuffer(5, 3, 2, 1)
    buffer.add(transitions(1, 4), np.zeros((1, 1)))  # rewards 0..3
    buffer.add(transitions(1, 4), np.ones((1, 1)))  # rewards 0..3 again
    assert len(buffer) == 5 and buffer.added == 8
    # slots 0..2 were overwritten by the second batch's last three
    np.testing.assert_allclose(buffer.reward, [1, 2, 3, 3, 0])
    big = ReplayBuffer(3, 3, 2, 1)
    big.add(transitions(1, 7), np.zeros((1, 1)))
    assert sorted(big.reward.tolist()) == [4, 5, 6]


def test_sample_is_reproducible_and_typed():
    buffer = ReplayBuffer(50, 3, 2, 2)
    buffer.add(transitions(3, 5), np.random.default_rng(0).uniform(size=(3, 2)))
    a = buffer.sample(16, np.random.default_rng(1))
    b = buffer.sample(16, np.random.default_rng(1))
    assert a.obs.shape == (16, 3) and a.descriptor.shape == (16, 2)
    assert a.obs.dtype == np.float32 or str(a.obs.dtype) == "torch.float32"
    assert (a.reward == b.reward).all()
    # next_obs belongs to the same row as obs
    assert ((a.next_obs - a.obs) == 1).all()


def test_empty_buffer_refuses_to_sample():
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(10, 3, 2, 1).sample(4, np.random.default_rng(0))


def test_memory_is_float32_and_preallocated():
    # 1e6 ant-omni transitions (obs 30, action 8, descriptor 2) fit in 300 MB
    buffer = ReplayBuffer(1_000_000, 30, 8, 2)
    assert buffer.nbytes < 300e6


def test_the_buffer_stores_each_episodes_intended_descriptor():
    """Rows of NaN (GA, random and greedy policies) store the achieved one."""
    from bdlab.evaluation import Transitions

    buffer = ReplayBuffer(100, 2, 1, 2)
    t = Transitions(
        obs=np.zeros((5, 2), np.float32), action=np.zeros((5, 1), np.float32),
        reward=np.ones(5, np.float32), next_obs=np.zeros((5, 2), np.float32),
        terminated=np.zeros(5, bool), truncated=np.zeros(5, bool),
        episode=np.array([0, 0, 1, 1, 1]),
    )  # fmt: skip
    achieved = np.array([[0.1, 0.2], [0.3, 0.4]])
    buffer.add(t, achieved, np.array([[np.nan, np.nan], [0.9, 0.8]]))
    np.testing.assert_allclose(buffer.descriptor[:5], achieved[[0, 0, 1, 1, 1]])
    np.testing.assert_allclose(buffer.intended[:5], [[0.1, 0.2]] * 2 + [[0.9, 0.8]] * 3)
    buffer.add(t, achieved)  # no intended: the achieved one
    np.testing.assert_allclose(buffer.intended[5:10], achieved[[0, 0, 1, 1, 1]])
    batch = buffer.sample(50, np.random.default_rng(0))
    assert batch.intended.shape == (50, 2)
    # a checkpoint from before 'intended' existed loads with the achieved one
    state = buffer.state_dict()
    del state["intended"]
    fresh = ReplayBuffer(100, 2, 1, 2)
    fresh.load_state_dict(state)
    np.testing.assert_array_equal(fresh.intended[:10], fresh.descriptor[:10])
