"""bdlab's fast locomotion simulator is the same task as the reference.

Fixed action sequences from fixed seeds, rolled out for whole episodes in both
``simulator="fast"`` (tasks/bullet.py, batched pybullet calls) and
``simulator="reference"`` (pybullet_envs_gymnasium): observations, rewards,
terminations, fitness and descriptors must agree. The issue asks for 1e-6; the
fast env repeats the reference's arithmetic operation by operation, so the
tests demand bit-identical numbers, which is what makes the simulator a
result-neutral setting (a run may be resumed on either).
"""

from __future__ import annotations

import numpy as np
import pytest

from bdlab.evaluation import run_episode
from bdlab.policy import policy_shape_for
from bdlab.tasks import get_task, make_env
from bdlab.tasks.bullet import BulletLocomotionEnv, pairwise_sum
from bdlab.tasks.locomotion import QDLocomotionEnv

LOCOMOTION = ("walker", "ant", "ant-omni", "halfcheetah", "hopper")


def rollout(env, seed: int, actions: np.ndarray) -> dict:
    """One whole episode (until terminated or truncated) of fixed actions."""
    obs, _ = env.reset(seed=seed)
    out = {"obs": [obs], "reward": [], "terminated": [], "truncated": []}
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        out["obs"].append(obs)
        out["reward"].append(reward)
        out["terminated"].append(terminated)
        out["truncated"].append(truncated)
        if terminated or truncated:
            out["fitness"], out["descriptor"] = info["fitness"], info["descriptor"]
            return {k: np.asarray(v) for k, v in out.items()}
    raise AssertionError("the episode did not end within the action sequence")


def assert_same_episode(ref: dict, fast: dict) -> None:
    assert len(ref["reward"]) == len(fast["reward"])
    for key in ("obs", "reward", "terminated", "truncated", "fitness", "descriptor"):
        np.testing.assert_array_equal(fast[key], ref[key], err_msg=key)


def test_make_env_picks_the_simulator():
    assert isinstance(make_env("walker"), BulletLocomotionEnv)  # the default
    assert isinstance(
        make_env(get_task("walker", simulator="reference")), QDLocomotionEnv
    )


@pytest.mark.parametrize(
    "name",
    # halfcheetah's 3 x 1 000 steps in both simulators: slow; its fast suite
    # counterpart is test_fast_equals_reference_under_a_policy[halfcheetah]
    [n if n != "halfcheetah" else pytest.param(n, marks=pytest.mark.slow)
     for n in LOCOMOTION],
)  # fmt: skip
def test_fast_equals_reference_on_fixed_action_sequences(name):
    ref_task = get_task(name, simulator="reference")
    fast_task = get_task(name)
    ref, fast = make_env(ref_task), make_env(fast_task)
    T = ref_task.episode_length
    lengths = []
    # full-scale and gentle random actions; both envs run the seeds in order,
    # so the later episodes also check that restoring the world is the same
    for seed, scale in [(0, 1.0), (1, 0.3), (2, 0.1)]:
        rng = np.random.default_rng(seed)
        actions = (scale * rng.uniform(-1, 1, (T, ref_task.action_dim))).astype(
            np.float32
        )
        a, b = rollout(ref, seed, actions), rollout(fast, seed, actions)
        assert_same_episode(a, b)
        lengths.append(len(a["reward"]))
    if name in ("ant", "ant-omni", "halfcheetah"):  # no fall ends them early
        assert max(lengths) == T


@pytest.mark.parametrize("name", ["walker", "ant-omni"])
def test_fast_equals_reference_on_actions_beyond_the_torque_limits(name):
    # the torques clip actions to [-1, 1], the electricity and stall costs
    # take them unclipped (in float32): the other tests' actions stay inside
    ref_task = get_task(name, simulator="reference")
    ref, fast = make_env(ref_task), make_env(get_task(name))
    rng = np.random.default_rng(3)
    actions = rng.uniform(-3, 3, (ref_task.episode_length, ref_task.action_dim))
    actions = actions.astype(np.float32)
    a, b = rollout(ref, 3, actions), rollout(fast, 3, actions)
    assert_same_episode(a, b)
    assert (np.abs(actions[: len(a["reward"])]) > 1).mean() > 0.5


@pytest.mark.parametrize("name", ["walker", "ant-omni", "halfcheetah", "hopper"])
def test_fast_equals_reference_under_a_policy(name, rng):
    # actions computed from observations: any difference would compound
    fast_task = get_task(name)
    shape = policy_shape_for(fast_task)
    genome = shape.init(1, rng)[0] * 0.5
    ref = run_episode(get_task(name, simulator="reference"), shape, genome, seed=4)
    fast = run_episode(fast_task, shape, genome, seed=4)
    assert fast[0] == ref[0] and fast[2] == ref[2]
    np.testing.assert_array_equal(fast[1], ref[1])
    for key in ref[3]:
        np.testing.assert_array_equal(fast[3][key], ref[3][key], err_msg=key)


def test_fast_env_refuses_a_bad_action():
    env = make_env("ant-omni")
    env.reset(seed=0)
    action = np.zeros(8, np.float32)
    action[3] = np.nan
    with pytest.raises(ValueError, match="must be 8 finite numbers"):
        env.step(action)
    with pytest.raises(ValueError, match="must be 8 finite numbers"):
        env.step(np.zeros(6, np.float32))


def test_pairwise_sum_is_numpys_sum_bit_for_bit():
    # the fast env's body-part mean sums in Python as numpy's np.add.reduce
    # would (the reference takes parts_xyz[0::3].mean()): check the order on
    # every short length (fewer than 8, up to 128, halves above) and on sums
    # whose rounding depends on it
    rng = np.random.default_rng(0)
    for n in [*range(0, 140), 255, 256, 300, 1000]:
        for _ in range(20):
            x = rng.normal(size=n) * 10.0 ** rng.integers(-8, 9, size=n)
            assert pairwise_sum(x.tolist()) == np.add.reduce(x), n
    for zeros in ([-0.0], [-0.0] * 9, []):
        assert np.copysign(1.0, pairwise_sum(zeros)) == np.copysign(
            1.0, np.add.reduce(np.array(zeros, dtype=np.float64))
        )
