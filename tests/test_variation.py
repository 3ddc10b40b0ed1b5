import numpy as np
import pytest

from bdlab.variation import gaussian, iso_line_dd


def test_iso_noise_has_sigma_iso_when_parents_coincide(rng):
    x = rng.normal(size=(200, 500)).astype(np.float32)
    z = iso_line_dd(x, x, rng, sigma_iso=0.005, sigma_line=0.05)
    assert z.dtype == np.float32 and z.shape == x.shape
    noise = (z - x).ravel()
    assert abs(noise.mean()) < 2e-5
    assert abs(noise.std() - 0.005) < 1e-4


def test_line_term_moves_along_the_parents_line(rng):
    x = rng.normal(size=(4000, 10))
    y = rng.normal(size=(4000, 10))
    z = iso_line_dd(x, y, rng, sigma_iso=0.0, sigma_line=0.05)
    # one coefficient per offspring, shared by all its parameters (float32 output)
    beta = ((z - x) * (y - x)).sum(1) / ((y - x) ** 2).sum(1)
    np.testing.assert_allclose(z, x + beta[:, None] * (y - x), atol=1e-5)
    assert abs(beta.std() - 0.05) < 0.003


def test_line_coefficient_per_tensor(rng):
    x = rng.normal(size=(3000, 6))
    y = rng.normal(size=(3000, 6))
    z = iso_line_dd(x, y, rng, sigma_iso=0.0, sigma_line=0.1, tensor_sizes=[4, 2])

    def coefficient(sl):
        step, line = (z - x)[:, sl], (y - x)[:, sl]
        beta = (step * line).sum(1) / (line**2).sum(1)
        np.testing.assert_allclose(step, beta[:, None] * line, atol=1e-5)
        return beta

    first, second = coefficient(slice(0, 4)), coefficient(slice(4, 6))
    # the two tensors draw independently, each with sigma_line
    assert abs(np.corrcoef(first, second)[0, 1]) < 0.1
    assert abs(first.std() - 0.1) < 0.006 and abs(second.std() - 0.1) < 0.006


def test_variation_is_seeded():
    x = np.zeros((5, 7))
    y = np.ones((5, 7))
    a = iso_line_dd(x, y, np.random.default_rng(1))
    b = iso_line_dd(x, y, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, iso_line_dd(x, y, np.random.default_rng(2)))


def test_gaussian_mutation_std(rng):
    x = np.zeros((100, 1000))
    z = gaussian(x, rng, sigma=0.3)
    assert abs(z.std() - 0.3) < 0.005


# ---------------------------------------------------------------- PG variation


def _pg_setup(descriptor_dim, n_parents=6, seed=0):
    import torch

    from bdlab.critic import Critic
    from bdlab.policy import PolicyShape

    shape = PolicyShape(5, 3, (16, 16))
    rng = np.random.default_rng(seed)
    parents = shape.init(n_parents, rng)
    g = torch.Generator().manual_seed(seed)
    critic = Critic(5, 3, descriptor_dim, (32, 32), g)
    states = torch.randn(4, 64, 5, generator=g)
    goals = rng.uniform(size=(n_parents, descriptor_dim)) if descriptor_dim else None
    return shape, parents, critic, states, goals


@pytest.mark.parametrize("descriptor_dim", [0, 2])
def test_vectorised_pg_equals_the_per_offspring_loop(descriptor_dim):
    from bdlab.variation import pg_variation, pg_variation_loop

    shape, parents, critic, states, goals = _pg_setup(descriptor_dim)
    together = pg_variation(parents, shape, critic, states, 0.005, goals)
    one_by_one = pg_variation_loop(parents, shape, critic, states, 0.005, goals)
    assert np.abs(together - parents).max() > 1e-3  # the step did something
    np.testing.assert_allclose(together, one_by_one, atol=1e-6)


@pytest.mark.parametrize("threads", [2, 3, 7])
@pytest.mark.parametrize("descriptor_dim", [0, 2])
def test_pg_variation_split_over_threads_changes_no_number(descriptor_dim, threads):
    """The parents' shares on ``threads`` threads (7 > 6 parents: three
    shares of two, never a share of one) give the very offspring of the
    single stack, bit for bit."""
    from concurrent.futures import ThreadPoolExecutor

    from bdlab.variation import pg_variation

    shape, parents, critic, states, goals = _pg_setup(descriptor_dim)
    alone = pg_variation(parents, shape, critic, states, 0.005, goals)
    shares = []

    class Counting(ThreadPoolExecutor):
        def submit(self, fn, *args, **kwargs):
            shares.append(len(args[0]))  # the parents of one share
            return super().submit(fn, *args, **kwargs)

    with Counting(threads) as pool:
        split = pg_variation(
            parents, shape, critic, states, 0.005, goals, pool, threads
        )
    assert np.abs(alone - parents).max() > 1e-3
    np.testing.assert_array_equal(split, alone)
    # the parents really went out in min(threads, parents // 2) shares
    assert len(shares) == min(threads, len(parents) // 2)
    assert sum(shares) == len(parents) and min(shares) >= 2


@pytest.mark.parametrize(
    ("n_parents", "threads"), [(3, 2), (5, 2), (50, 2), (50, 4), (50, 32)]
)
def test_pg_variation_split_at_the_runs_sizes_changes_no_number(n_parents, threads):
    """At a small run's sizes (50 PG offspring of point-omni's 128x128
    policies, a 256x256 BD-aware critic, minibatches of 256 states) and with
    unsplit (3), uneven (5: 3 + 2) and many-thread (32 > 25) splits."""
    from concurrent.futures import ThreadPoolExecutor

    import torch

    from bdlab.critic import Critic
    from bdlab.policy import PolicyShape
    from bdlab.variation import pg_variation

    shape = PolicyShape(4, 2, (128, 128))
    rng = np.random.default_rng(1)
    parents = shape.init(n_parents, rng)
    g = torch.Generator().manual_seed(1)
    critic = Critic(4, 2, 2, (256, 256), g)
    states = torch.randn(3, 256, 4, generator=g)
    goals = rng.uniform(size=(n_parents, 2))
    alone = pg_variation(parents, shape, critic, states, 0.005, goals)
    with ThreadPoolExecutor(threads) as pool:
        split = pg_variation(
            parents, shape, critic, states, 0.005, goals, pool, threads
        )
    assert np.abs(alone - parents).max() > 1e-4
    np.testing.assert_array_equal(split, alone)


@pytest.mark.parametrize("descriptor_dim", [0, 2])
def test_pg_variation_raises_the_critics_value_of_each_policy(descriptor_dim):
    import torch

    from bdlab import nets
    from bdlab.variation import pg_variation

    shape, parents, critic, states, goals = _pg_setup(descriptor_dim, seed=3)
    goal = (
        None if goals is None else torch.tensor(goals, dtype=torch.float32)[:, None, :]
    )

    def value(genomes):
        with torch.no_grad():
            actions = nets.forward(nets.from_genomes(genomes, shape), states[0], True)
            return critic.q1(states[0], actions, goal).mean(dim=1).numpy()

    offspring = pg_variation(parents, shape, critic, states, 0.005, goals)
    assert (value(offspring) > value(parents)).all()
    # the critic itself is not trained by the PG variation
    assert all(p.grad is None for p in critic.params)


def test_pg_goals_change_the_offspring():
    from bdlab.variation import pg_variation

    shape, parents, critic, states, goals = _pg_setup(2)
    a = pg_variation(parents, shape, critic, states, 0.005, goals)
    b = pg_variation(parents, shape, critic, states, 0.005, 1 - goals)
    assert np.abs(a - b).max() > 1e-5


@pytest.mark.parametrize("section, name", [("variation", "sigma_iso"),
                                           ("variation", "sigma_line"),
                                           ("variation", "sigma_gauss"),
                                           ("rl", "policy_noise"),
                                           ("rl", "noise_clip")])  # fmt: skip
def test_a_negative_zero_scale_is_stored_as_zero_and_the_sampler_takes_it(
    section, name
):
    # -0.0 == 0 passes a ">= 0" check, yet numpy's samplers refuse it
    # ("scale < 0"): the config must store it as +0.0 (a property test found it).
    from bdlab.config import ConfigError, RLConfig, VariationConfig

    kind = {"variation": VariationConfig, "rl": RLConfig}[section]
    value = getattr(kind(**{name: -0.0}), name)
    assert value == 0 and not np.signbit(value)
    np.random.default_rng(0).normal(0.0, value, size=3)
    message = rf"{section}\.{name} = -1e-09 must be a finite number >= 0"
    with pytest.raises(ConfigError, match=message):
        kind(**{name: -1e-9})
