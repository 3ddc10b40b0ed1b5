import numpy as np
import pytest
import torch

from bdlab.greedy import GreedyActors, target_descriptors
from bdlab.policy import PolicyShape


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
