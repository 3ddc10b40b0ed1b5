import gymnasium
import numpy as np
import pytest

import bdlab  # noqa: F401  (registers the gymnasium ids)
from bdlab.evaluation import Evaluator, run_episode
from bdlab.policy import policy_shape_for
from bdlab.tasks import SIMULATORS, TASKS, TaskError, get_task, make_env, point

LOCOMOTION = ["walker", "ant", "ant-omni", "halfcheetah", "hopper"]


@pytest.mark.parametrize("name", sorted(TASKS))
def test_gym_id_is_registered_and_dims_match(name):
    task = get_task(name)
    env = gymnasium.make(task.gym_id)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (task.obs_dim,) and obs.dtype == np.float32
    assert env.action_space.shape == (task.action_dim,)
    obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert obs.shape == (task.obs_dim,) and np.isfinite(reward)
    assert len(task.descriptor_names) == task.descriptor_dim
    assert task.qd_offset == task.reward_offset * task.episode_length
    env.close()


def _episode_length(env, seed):
    env.reset(seed=seed)
    env.action_space.seed(seed)
    for t in range(1, 10**5):
        *_, terminated, truncated, info = env.step(env.action_space.sample())
        if terminated or truncated:
            return t, terminated, truncated, info["fitness"]
    raise AssertionError("the episode never ended")


@pytest.mark.parametrize("name", ["point-omni", "halfcheetah", "hopper"])
def test_registered_ids_carry_the_time_limit_and_keep_the_episode_length(name):
    """gymnasium's TimeLimit (``max_episode_steps``) truncates on the very step
    the env truncates itself: a registered id's episode equals make_env's
    (halfcheetah never terminates: it ends on the limit; hopper falls)."""
    task = get_task(name)
    wrapped = gymnasium.make(task.gym_id)
    assert wrapped.spec.max_episode_steps == task.episode_length
    for seed in (0, 1):
        episode = _episode_length(wrapped, seed)
        assert episode == _episode_length(make_env(task), seed)
        if name == "hopper":  # random actions: it falls long before the limit
            assert episode[0] < task.episode_length and episode[1:3] == (True, False)
        else:
            assert episode[:3] == (task.episode_length, False, True)
    wrapped.close()


@pytest.mark.parametrize("name", LOCOMOTION)
def test_locomotion_descriptors_stay_in_bounds(name, rng):
    task = get_task(name)
    shape = policy_shape_for(task)
    results = Evaluator(task, shape)(shape.init(3, rng), [1, 2, 3])
    assert results.descriptors.shape == (3, task.descriptor_dim)
    assert np.all((results.descriptors >= 0) & (results.descriptors <= 1))
    assert np.all((results.steps >= 1) & (results.steps <= task.episode_length))


def test_point_descriptors_stay_in_bounds_even_at_full_thrust(rng):
    task = get_task("point-omni")
    out = point.simulate(lambda obs: np.ones((len(obs), 2)), 2, task)
    assert np.all(out["descriptors"] == 1.0)  # 4.55 m > 4 m: clipped to the bound
    shape = policy_shape_for(task)
    d = Evaluator(task, shape)(shape.init(500, rng) * 5, np.zeros(500)).descriptors
    assert np.all((d >= 0) & (d <= 1))


def test_point_equations_reach_and_cost():
    # full thrust along x for the whole episode: ~4.55 m, reward 0.75 per step
    out = point.simulate(
        lambda obs: np.tile([1.0, 0.0], (len(obs), 1)),
        1,
        get_task("point-omni").with_descriptor_bounds([(-10, 10)] * 2),
    )
    x = out["descriptors"][0, 0] * 20 - 10
    assert 4.4 < x < 4.7
    assert out["fitness"][0] == pytest.approx(75.0)
    standing = point.simulate(lambda obs: np.zeros((len(obs), 2)), 1)
    assert standing["fitness"][0] == pytest.approx(100.0)
    np.testing.assert_allclose(standing["descriptors"][0], [0.5, 0.5])


def test_point_vectorised_equals_single_env(rng):
    task = get_task("point-omni")
    shape = policy_shape_for(task)
    genomes = shape.init(3, rng)
    batch = Evaluator(task, shape)(genomes, np.zeros(3))
    env = make_env(task)
    for i, genome in enumerate(genomes):
        obs, _ = env.reset(seed=0)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(shape.act(genome, obs))
            total += reward
            done = terminated or truncated
        # same equations; only float32 rounding of batched vs single matmuls differs
        assert info["fitness"] == pytest.approx(batch.fitness[i], rel=1e-6)
        assert total == pytest.approx(info["fitness"], abs=1e-9)
        np.testing.assert_allclose(info["descriptor"], batch.descriptors[i], atol=1e-5)


def test_ant_omni_is_deterministic(rng):
    task = get_task("ant-omni")
    shape = policy_shape_for(task)
    genome = shape.init(1, rng)[0]
    a = run_episode(task, shape, genome, seed=1)
    b = run_episode(task, shape, genome, seed=2)  # deterministic start: seed unused
    assert a[0] == b[0]
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[3]["obs"], b[3]["obs"])


def test_walker_fitness_is_the_sum_of_env_rewards(rng):
    task = get_task("walker", simulator="reference")
    env = make_env(task)
    shape = policy_shape_for(task)
    genome = shape.init(1, rng)[0] * 0.3
    obs, _ = env.reset(seed=5)
    rewards, done = [], False
    while not done:
        obs, reward, terminated, truncated, info = env.step(shape.act(genome, obs))
        # the reward is the base env's own: alive + progress + energy + limits
        assert reward == pytest.approx(sum(env._base.rewards))
        rewards.append(reward)
        done = terminated or truncated
    assert info["fitness"] == pytest.approx(sum(rewards))
    assert info["steps"] == len(rewards)
    contacts = info["descriptor"] * len(rewards)
    np.testing.assert_allclose(contacts, np.round(contacts), atol=1e-9)


def test_walker_init_is_stochastic_and_seeded(rng):
    task = get_task("walker")
    shape = policy_shape_for(task)
    genome = shape.init(1, rng)[0]
    a, b, c = (run_episode(task, shape, genome, s)[3]["obs"][0] for s in (1, 1, 2))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_halfcheetah_is_qdgyms_definition(rng):
    """QDHalfCheetah: the descriptor averages the contacts of feet 0 and 3 of
    the robot's six tracked parts (ffoot, bfoot), a knee or thigh on the floor
    costs the alive bonus (-1) but never ends the episode, and the fitness is
    the sum of the base env's rewards."""
    task = get_task("halfcheetah", simulator="reference")
    env = make_env(task)
    robot = env._base.robot
    assert list(robot.foot_list) == [
        "ffoot", "fshin", "fthigh", "bfoot", "bshin", "bthigh"
    ]  # fmt: skip
    obs, _ = env.reset(seed=3)
    contacts, rewards, knocked, done = np.zeros(2), [], 0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(
            rng.uniform(-1, 1, task.action_dim).astype(np.float32)
        )
        contacts += robot.feet_contact[[0, 3]]
        knocked += env._base._alive < 0
        rewards.append(reward)
        done = terminated or truncated
    assert not terminated and len(rewards) == task.episode_length
    assert knocked > 0  # random actions drop it on its knees, and it goes on
    np.testing.assert_array_equal(info["descriptor"], contacts / len(rewards))
    assert info["fitness"] == pytest.approx(sum(rewards))


def test_hopper_has_a_one_dimensional_descriptor_and_falls(rng):
    task = get_task("hopper")
    shape = policy_shape_for(task)
    fitness, descriptor, steps, _ = run_episode(task, shape, shape.init(1, rng)[0], 0)
    assert descriptor.shape == (1,) and 0 <= descriptor[0] <= 1
    assert steps < task.episode_length  # a random hopper falls: terminated
    assert descriptor[0] * steps == pytest.approx(round(descriptor[0] * steps))


@pytest.mark.parametrize("simulator", SIMULATORS)
def test_a_new_envs_first_episode_equals_the_same_episode_on_a_used_env(rng, simulator):
    """The base env computes a new env's first initial potential before the
    floor joins the robot's parts (so without the floor in the part-mean body
    position); bdlab recomputes state and potential after every reset. Without
    that, this episode's first reward differs on the new env."""
    task = get_task("walker", simulator=simulator)
    shape = policy_shape_for(task)
    g = shape.init(3, rng)
    reused = make_env(task)
    fresh = make_env(task)

    def episode(env, genome, seed):
        obs, _ = env.reset(seed=seed)
        rewards, done = [], False
        while not done:
            obs, r, term, trunc, info = env.step(shape.act(genome, obs))
            rewards.append(r)
            done = term or trunc
        return rewards, info["descriptor"]

    episode(reused, g[0], 11)
    episode(reused, g[1], 12)
    assert episode(reused, g[2], 13)[0] == episode(fresh, g[2], 13)[0]


def test_the_base_env_computes_its_first_potential_without_the_floor():
    """Why bdlab recomputes after reset (tasks/locomotion.py): the
    pybullet_envs base env's first potential is not the one of its world, its
    later ones are; and link frames are current after a reset without
    recomputing forward kinematics (so bdlab does not)."""
    from bdlab.tasks.locomotion import _base_env

    base = _base_env("walker")
    try:
        for episode in range(2):
            base.reset(seed=episode)
            potential, robot, p = base.potential, base.robot, base._p
            robot.initial_z = None
            robot.calc_state()
            assert (robot.calc_potential() == potential) == (episode > 0)
            links = list(range(p.getNumJoints(robot.objects[0])))
            assert links
            cached = [s[0] for s in p.getLinkStates(robot.objects[0], links)]
            fresh = p.getLinkStates(robot.objects[0], links, computeForwardKinematics=1)
            assert cached == [s[0] for s in fresh]
            base.step(np.ones(base.action_space.shape, np.float32))
    finally:
        base.close()


@pytest.mark.parametrize("simulator", SIMULATORS)
def test_creating_and_running_envs_prints_nothing(capfd, simulator):
    for name in LOCOMOTION:
        env = make_env(get_task(name, simulator=simulator))
        env.reset(seed=0)
        env.step(np.zeros(env.action_space.shape, np.float32))
        env.close()
    out, err = capfd.readouterr()
    assert "argv[0]" not in out + err
    assert out == "" and err == ""


def test_descriptor_bounds_override_and_validation():
    task = get_task("ant-omni", [(-2, 2), (-1, 3)])
    np.testing.assert_allclose(task.normalise([0.0, 1.0]), [0.5, 0.5])
    with pytest.raises(TaskError, match="needs 2 .low, high. pairs"):
        get_task("ant-omni", [(-2, 2)])
    with pytest.raises(TaskError, match="low < high"):
        get_task("point-omni", [(2, -2), (0, 1)])
    with pytest.raises(TaskError, match="unknown task 'humanoid'"):
        get_task("humanoid")
    with pytest.raises(
        TaskError, match="unknown simulator 'mujoco'.*'fast', 'reference'"
    ):
        get_task("walker", simulator="mujoco")
