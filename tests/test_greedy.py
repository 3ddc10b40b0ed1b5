import numpy as np
import pytest
import torch

from bdlab.greedy import GreedyActors, target_descriptors
from bdlab.policy import PolicyShape
from bdlab.tasks import TASKS


def test_one_greedy_actor_targets_the_centre():
    np.testing.assert_array_equal(target_descriptors(1, 2), [[0.5, 0.5]])
    np.testing.assert_array_equal(target_descriptors(1, 4), [[0.5] * 4])


@pytest.mark.parametrize("m", [3, 4, 8, 16])
def test_many_target_descriptors_are_spread_over_the_space(m):
    targets = target_descriptors(m, 2)
    assert targets.shape == (m, 2)
    assert (targets > 0).all() and (targets < 1).all()
    # spread: their mean is near the centre and no two are close together
    np.testing.assert_allclose(targets.mean(axis=0), [0.5, 0.5], atol=0.05)
    gaps = np.linalg.norm(targets[:, None] - targets[None], axis=-1)
    gaps[np.diag_indices(m)] = np.inf
    assert gaps.min() > 0.5 / np.sqrt(m)
    # every point of the space is near some target (a covering, not a cluster)
    probe = np.random.default_rng(0).uniform(size=(2000, 2))
    nearest = np.linalg.norm(probe[:, None] - targets[None], axis=-1).min(axis=1)
    assert nearest.max() < 1.2 / np.sqrt(m)


def test_the_closest_greedy_actor_is_chosen():
    shape = PolicyShape(3, 2, (4,))
    targets = np.array([[0.1, 0.1], [0.9, 0.1], [0.5, 0.9]])
    actors = GreedyActors(
        shape.init(3, np.random.default_rng(0)), shape, 1e-3, 0.005, targets
    )
    goals = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.5, 1.0], [0.45, 0.6], [0.7, 0.12]])
    assert actors.closest(goals).tolist() == [0, 1, 2, 2, 1]


def test_actions_come_from_each_rows_actor():
    shape = PolicyShape(3, 2, (4,))
    genomes = shape.init(3, np.random.default_rng(0))
    actors = GreedyActors(genomes, shape, 1e-3, 0.005, np.eye(3)[:, :2])
    obs = torch.randn(5, 3)
    which = torch.tensor([2, 0, 1, 1, 2])
    got = actors.act(obs, which).detach().numpy()
    for n, k in enumerate(which.tolist()):
        np.testing.assert_allclose(
            got[n], shape.act(genomes[k], obs[n].numpy()), atol=1e-6
        )


def test_genomes_round_trip_and_targets_must_match():
    shape = PolicyShape(3, 2, (4,))
    genomes = shape.init(2, np.random.default_rng(1))
    actors = GreedyActors(genomes, shape, 1e-3, 0.005, None)
    np.testing.assert_array_equal(actors.genomes(), genomes)
    with pytest.raises(ValueError, match="target descriptors"):
        GreedyActors(genomes, shape, 1e-3, 0.005, np.zeros((3, 2)))


# ------------------------------------------------------ descriptor-conditioned


def _conditioned(task_name, seed=0):
    from bdlab.greedy import ConditionedActor
    from bdlab.policy import policy_shape_for
    from bdlab.tasks import get_task

    task = get_task(task_name)
    shape = policy_shape_for(task)
    d = task.descriptor_dim
    wide = ConditionedActor.widened(shape, d)
    genome = wide.init(1, np.random.default_rng(seed))[0]
    return task, shape, ConditionedActor(genome, shape, d, 3e-4, 0.005)


@pytest.mark.parametrize("task_name", sorted(TASKS))
def test_an_injected_policy_acts_as_the_conditioned_actor_at_its_descriptor(task_name):
    """DCRL-ME's actor injection: the archive policy folded from pi(. | d)
    gives pi(s | d)'s actions on random states, for every task, to float32
    rounding, and different descriptors give different policies."""
    task, shape, actor = _conditioned(task_name)
    rng = np.random.default_rng(1)
    descriptors = rng.uniform(size=(5, task.descriptor_dim))
    genomes = actor.inject(descriptors)
    assert genomes.shape == (5, shape.n_params)
    states = rng.normal(size=(5, 64, task.obs_dim)).astype(np.float32)
    injected = shape.act_batch(genomes, states)
    with torch.no_grad():
        conditioned = np.stack(
            [
                actor.act(torch.from_numpy(s), goal=torch.tensor(d)).numpy()
                for s, d in zip(states, descriptors, strict=True)
            ]
        )
    np.testing.assert_allclose(injected, conditioned, atol=2e-6)
    assert (
        np.abs(injected[0] - shape.act_batch(genomes[1:2], states[:1])[0]).max() > 1e-4
    )


def test_the_conditioned_actor_climbs_the_critic_at_each_goal():
    """Its update raises mean Q1(s, pi(s | d), d) over the minibatch's goals,
    and its target network follows by Polyak averaging."""
    from bdlab.critic import Critic

    task, shape, actor = _conditioned("ant-omni")
    g = torch.Generator().manual_seed(0)
    critic = Critic(task.obs_dim, task.action_dim, task.descriptor_dim, (64, 64), g)
    obs = torch.randn(256, task.obs_dim, generator=g)
    goal = torch.rand(256, task.descriptor_dim, generator=g)

    def value():
        with torch.no_grad():
            return critic.q1(obs, actor.act(obs, goal=goal), goal).mean().item()

    before, target_before = value(), [t.clone() for t in actor.target]
    for _ in range(20):
        actor.update(critic, obs, goal)
    assert value() > before
    moved = [
        (t - b).abs().max().item()
        for t, b in zip(actor.target, target_before, strict=True)
    ]
    assert max(moved) > 0
    with pytest.raises(ValueError, match="needs the goal descriptor"):
        actor.act(obs)


def test_the_two_actors_share_only_what_both_do():
    """A conditioned actor is no greedy actor: it has no genomes (its input
    holds the goal; inject makes archive policies), no target descriptors and
    no closest actor; both bootstrap the TD target and update alike."""
    from bdlab.greedy import Actor, ConditionedActor

    task, shape, actor = _conditioned("point-omni")
    greedy = GreedyActors(shape.init(2, np.random.default_rng(0)), shape, 1e-3, 0.005)
    assert isinstance(actor, Actor) and isinstance(greedy, Actor)
    assert not isinstance(actor, GreedyActors)
    assert not isinstance(greedy, ConditionedActor)
    for name in ("genomes", "target_descriptors", "closest"):
        assert hasattr(greedy, name) and not hasattr(actor, name)
    obs = torch.zeros(4, task.obs_dim)
    goal = torch.full((4, task.descriptor_dim), 0.5)
    with torch.no_grad():
        torch.testing.assert_close(
            actor.next_actions(obs, goal), actor.act(obs, goal, target=True)
        )
        torch.testing.assert_close(
            greedy.next_actions(obs, None), greedy.act(obs, target=True)
        )
