import numpy as np
import pytest
import torch

from bdlab.policy import PolicyShape, policy_shape_for
from bdlab.tasks import get_task


def test_parameter_counts_match_pga_map_elites_actor():
    # PGA-MAP-Elites' actor: Walker 20 230 parameters, Ant 21 256
    assert policy_shape_for(get_task("walker")).n_params == 20230
    assert policy_shape_for(get_task("ant")).n_params == 21256


def test_genome_torch_round_trip_and_same_actions(rng):
    shape = PolicyShape(5, 3)
    genome = shape.init(1, rng)[0]
    net = shape.to_torch(genome)
    np.testing.assert_array_equal(shape.from_torch(net), genome)
    obs = rng.normal(size=(10, 5)).astype(np.float32)
    with torch.no_grad():
        expected = net(torch.from_numpy(obs)).numpy()
    ours = np.stack([shape.act(genome, o) for o in obs])
    np.testing.assert_allclose(ours, expected, atol=1e-6)
    assert np.all(np.abs(ours) <= 1)


def test_batched_forward_equals_one_by_one(rng):
    shape = PolicyShape(4, 2, (16, 8))
    genomes = shape.init(6, rng)
    obs = rng.normal(size=(6, 4)).astype(np.float32)
    batch = shape.act_batch(genomes, obs)
    single = np.stack([shape.act(g, o) for g, o in zip(genomes, obs, strict=True)])
    np.testing.assert_allclose(batch, single, atol=1e-6)
    many = rng.normal(size=(6, 9, 4)).astype(np.float32)
    out = shape.act_batch(genomes, many)
    assert out.shape == (6, 9, 2)
    np.testing.assert_allclose(out[2, 5], shape.act(genomes[2], many[2, 5]), atol=1e-6)


def test_init_uses_xavier_bounds(rng):
    shape = PolicyShape(22, 6)
    genome = shape.init(1, rng)[0]
    (w1, b1), _, _ = shape.unflatten(genome)
    assert genome.dtype == np.float32
    assert np.abs(w1).max() <= np.sqrt(6 / (22 + 128)) + 1e-7
    assert np.abs(b1).max() <= 1 / np.sqrt(22) + 1e-7
    assert w1.std() > 0.5 * np.sqrt(6 / 150) / np.sqrt(3)


def test_wrong_genome_length_is_refused():
    with pytest.raises(ValueError, match="genome length 7"):
        PolicyShape(2, 1, (3,)).unflatten(np.zeros(7))
