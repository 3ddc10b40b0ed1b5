"""The critic's targets and training on hand-made inputs (thesis Algorithms 2, 4, 6)."""

import numpy as np
import pytest
import torch

from bdlab import nets
from bdlab.config import RLConfig
from bdlab.critic import (
    ActorCritic,
    Critic,
    contrastive_goals,
    kernel,
    smoothed_actions,
    td3_target,
)
from bdlab.evaluation import Transitions
from bdlab.greedy import GreedyActors
from bdlab.policy import PolicyShape
from bdlab.replay import Batch, ReplayBuffer
from bdlab.tasks import point


def test_td3_target_takes_the_min_and_stops_only_at_termination():
    reward = torch.tensor([1.0, 2.0, 3.0])
    not_done = torch.tensor([1.0, 0.0, 1.0])  # row 1 terminated
    next_q = torch.tensor([[10.0, 5.0, -1.0], [4.0, 7.0, 2.0]])
    y = td3_target(reward, not_done, next_q, gamma=0.5)
    torch.testing.assert_close(y, torch.tensor([1 + 0.5 * 4, 2.0, 3 + 0.5 * -1]))


def test_smoothing_noise_is_clipped_and_actions_stay_in_range():
    g = torch.Generator().manual_seed(0)
    actions = torch.zeros(10_000, 2)
    noisy = smoothed_actions(actions, noise=0.2, clip=0.5, generator=g)
    assert noisy.abs().max() <= 0.5 + 1e-7
    assert 0.15 < noisy.std() < 0.21
    edge = smoothed_actions(torch.ones(100, 2), 0.2, 0.5, g)
    assert edge.max() <= 1.0


def test_kernel_is_one_for_identical_descriptors_and_falls_with_distance():
    goal = torch.tensor([[0.5, 0.5]] * 4)
    other = torch.tensor([[0.5, 0.5], [0.51, 0.5], [0.6, 0.5], [0.9, 0.5]])
    delta = kernel(goal, other, length_scale=0.1)
    assert delta[0] == 1.0
    assert (delta[1:] < delta[:-1]).all()
    # distances on the critic's [-1, 1] scale: 0.1 in [0, 1] is 0.2 there
    torch.testing.assert_close(delta[2], torch.exp(torch.tensor(-0.2 / 0.1)))


def test_contrastive_goals_pair_negatives_with_the_positives_goals():
    d = torch.tensor([[0.1, 0.1], [0.9, 0.9], [0.1, 0.1], [0.5, 0.1]])
    goal, delta = contrastive_goals(d, length_scale=0.5)
    torch.testing.assert_close(
        goal, torch.tensor([[0.1, 0.1], [0.9, 0.9], [0.1, 0.1], [0.9, 0.9]])
    )
    expected_last = np.exp(-np.linalg.norm([0.8, 1.6]) / 0.5)
    torch.testing.assert_close(
        delta, torch.tensor([1.0, 1.0, 1.0, expected_last], dtype=torch.float32)
    )
    with pytest.raises(ValueError, match="at least 2"):
        contrastive_goals(d[:1], 0.1)


def _learner(mode, descriptor_dim, m=1, delay=2, seed=0, **rl):
    shape = PolicyShape(3, 2, (8,))
    g = torch.Generator().manual_seed(seed)
    critic = Critic(3, 2, descriptor_dim, (16, 16), g)
    targets = None
    if descriptor_dim:
        targets = np.linspace(0.1, 0.9, m)[:, None].repeat(descriptor_dim, 1)
    genomes = shape.init(m, np.random.default_rng(seed))
    greedy = GreedyActors(genomes, shape, 1e-3, 0.005, targets)
    settings = RLConfig(policy_delay=delay, **rl)
    return ActorCritic(critic, greedy, mode, settings, torch.Generator().manual_seed(1))


def _batch(n=6, d=1, seed=0):
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(n, 3, generator=g),
        action=torch.rand(n, 2, generator=g) * 2 - 1,
        reward=torch.rand(n, generator=g) + 0.5,
        next_obs=torch.randn(n, 3, generator=g),
        not_done=torch.tensor([1.0, 1, 0, 1, 1, 0])[:n],
        descriptor=torch.rand(n, d, generator=g),
    )


def test_contrastive_targets_match_algorithm_6_by_hand():
    learner = _learner("contrastive", 1, m=3, length_scale=0.3, gamma=0.9)
    batch = _batch()
    # the same noise the learner will draw
    noise_gen = torch.Generator().manual_seed(1)
    goal, y = learner.td_targets(batch)
    half = 3
    b = batch.descriptor
    expected_goal = torch.cat([b[:half], b[:half]])
    torch.testing.assert_close(goal, expected_goal)
    delta = torch.ones(6)
    dist = (2 * expected_goal[half:] - 2 * b[half:]).norm(dim=1)
    delta[half:] = torch.exp(-dist / 0.3)
    # closest greedy actor per goal, its *target* network, smoothed
    closest = (expected_goal - learner.greedy.target_descriptors.T).abs().argmin(dim=1)
    actions = torch.stack(
        [
            nets.forward(
                nets.select(learner.greedy.target, int(k)),
                batch.next_obs[i : i + 1],
                True,
            )[0, 0]
            for i, k in enumerate(closest)
        ]
    )
    eps = (torch.randn(actions.shape, generator=noise_gen) * 0.2).clamp(-0.5, 0.5)
    next_a = (actions + eps).clamp(-1, 1)
    x = torch.cat([batch.next_obs, next_a, 2 * expected_goal - 1], dim=1)
    q = nets.forward(learner.critic.target, x, False)[..., 0]
    expected_y = delta * batch.reward + 0.9 * batch.not_done * q.min(dim=0).values
    torch.testing.assert_close(y, expected_y)
    assert len(set(closest.tolist())) > 1  # the hand-made goals reach several actors


def test_positives_targets_use_each_samples_own_descriptor():
    learner = _learner("positives", 1)
    batch = _batch()
    goal, y = learner.td_targets(batch)
    torch.testing.assert_close(goal, batch.descriptor)
    contrast = _learner("contrastive", 1)
    _, y_contrastive = contrast.td_targets(batch)
    # same networks (same seeds); the positives keep their rewards unweighted
    torch.testing.assert_close(y[:3], y_contrastive[:3])


def test_td3_mode_has_no_goal_and_needs_a_plain_critic():
    learner = _learner("td3", 0)
    goal, _ = learner.td_targets(_batch())
    assert goal is None
    with pytest.raises(ValueError, match="does not fit"):
        _learner("td3", 1)


def test_delayed_updates_happen_every_policy_delay_steps():
    learner = _learner("contrastive", 1, m=2, delay=3)
    batch = _batch()
    changed = []
    for _ in range(6):
        actor = [p.detach().clone() for p in learner.greedy.params]
        actor_target = [p.clone() for p in learner.greedy.target]
        critic_target = [p.clone() for p in learner.critic.target]
        critic = [p.detach().clone() for p in learner.critic.params]
        log = learner.step(batch)
        moved = lambda before, now: any(  # noqa: E731
            not torch.equal(a, b.detach()) for a, b in zip(before, now, strict=True)
        )
        assert moved(critic, learner.critic.params)  # the critic learns every step
        changed.append(
            (
                moved(actor, learner.greedy.params),
                moved(actor_target, learner.greedy.target),
                moved(critic_target, learner.critic.target),
                "actor_loss" in log,
            )
        )
    expected = [(s % 3 == 0,) * 4 for s in range(1, 7)]
    assert changed == expected


def test_vectorised_greedy_update_equals_one_actor_at_a_time():
    learner = _learner("positives", 1, m=4)
    obs = torch.randn(32, 3, generator=torch.Generator().manual_seed(5))
    before = learner.greedy.genomes()
    learner.greedy.update(learner.critic, obs)
    together = learner.greedy.genomes()
    shape = learner.greedy.shape
    for m in range(4):
        single = GreedyActors(
            before[m : m + 1],
            shape,
            1e-3,
            0.005,
            learner.greedy.target_descriptors[m : m + 1],
        )
        single.update(learner.critic, obs)
        np.testing.assert_allclose(single.genomes()[0], together[m], atol=1e-6)


def test_critic_descriptor_maps_unit_box_to_minus_one_one():
    torch.testing.assert_close(
        nets.critic_descriptor(torch.tensor([0.0, 0.5, 1.0])),
        torch.tensor([-1.0, 0.0, 1.0]),
    )


def _point_buffer():
    """Transitions of two point-omni policies: one stays still (fitness 100,
    descriptor the centre), one thrusts right all episode (fitness 75, far right)."""
    out = point.simulate(lambda obs: np.array([[0.0, 0.0], [1.0, 0.0]]), 2)
    n = len(out["reward"])
    t = Transitions(
        obs=out["obs"],
        action=out["action"],
        reward=out["reward"],
        next_obs=out["next_obs"],
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        episode=np.repeat([0, 1], n // 2),
    )
    buffer = ReplayBuffer(10_000, 4, 2, 2)
    buffer.add(t, out["descriptors"])
    return buffer, out["descriptors"]


def _trained(mode, descriptor_dim):
    torch.manual_seed(0)
    buffer, descriptors = _point_buffer()
    shape = PolicyShape(4, 2, (32,))
    g = torch.Generator().manual_seed(0)
    critic = Critic(4, 2, descriptor_dim, (64, 64), g)
    targets = np.full((1, 2), 0.5) if descriptor_dim else None
    greedy = GreedyActors(
        shape.init(1, np.random.default_rng(0)), shape, 3e-4, 0.005, targets
    )
    settings = RLConfig(gamma=0.9, critic_lr=1e-3, critic_batch=128)
    learner = ActorCritic(
        critic, greedy, mode, settings, torch.Generator().manual_seed(1)
    )
    learner.train(buffer, 400, np.random.default_rng(0))  # margins as at 1 000 steps
    return critic, descriptors


def test_bd_aware_critic_ranks_each_policy_first_for_its_own_descriptor():
    critic, descriptors = _trained("contrastive", 2)
    s0 = torch.zeros(1, 4)
    still, far = torch.tensor([[0.0, 0.0]]), torch.tensor([[1.0, 0.0]])
    b_still = torch.tensor(descriptors[0:1], dtype=torch.float32)
    b_far = torch.tensor(descriptors[1:2], dtype=torch.float32)
    with torch.no_grad():
        q = lambda a, b: critic.q(s0, a, b)[0].item()  # noqa: E731
        # Q(s, a, b) values one action, then the greedy actor: the two actions
        # differ by one step's (weighted) reward, 0.75 and 1.0 here.
        # Conditioned on the far descriptor, thrusting is worth more than
        # staying still, although staying still earns more reward ...
        assert q(far, b_far) > q(still, b_far) + 0.4
        # ... and conditioned on the centre, the order flips.
        assert q(still, b_still) > q(far, b_still) + 0.4


def test_plain_critic_prefers_the_high_reward_policy_whatever_the_goal():
    critic, _ = _trained("td3", 0)
    s0 = torch.zeros(1, 4)
    with torch.no_grad():
        q_still = critic.q(s0, torch.tensor([[0.0, 0.0]]))[0].item()
        q_far = critic.q(s0, torch.tensor([[1.0, 0.0]]))[0].item()
    assert q_still > q_far  # reward 1.0 vs 0.75 per step


def _conditioned_learner(seed=0, **rl):
    """A contrastive critic with DCRL-ME's negatives and one conditioned actor."""
    from bdlab.greedy import ConditionedActor

    shape = PolicyShape(3, 2, (8,))
    g = torch.Generator().manual_seed(seed)
    critic = Critic(3, 2, 1, (16, 16), g)
    wide = ConditionedActor.widened(shape, 1)
    actor = ConditionedActor(
        wide.init(1, np.random.default_rng(seed))[0], shape, 1, 1e-3, 0.005
    )
    settings = RLConfig(**rl)
    generator = torch.Generator().manual_seed(1)
    return ActorCritic(critic, actor, "contrastive", settings, generator, "intended")


def test_intended_negatives_weight_rewards_by_similarity_by_hand():
    """DCRL-ME: every sample's goal is its intended descriptor d', its reward
    is S r with S = exp(-||d_hat - d_hat'|| / l) on the [-1, 1] scale, and the
    next action is the conditioned actor's target network at d'."""
    learner = _conditioned_learner(length_scale=0.3, gamma=0.9)
    batch = _batch()
    batch.intended = torch.tensor([[0.1], [0.5], [0.9], [0.3], [0.7], [0.2]])
    noise_gen = torch.Generator().manual_seed(1)
    goal, y = learner.td_targets(batch)
    torch.testing.assert_close(goal, batch.intended)
    similarity = torch.exp(
        -(2 * batch.intended - 2 * batch.descriptor).norm(dim=1) / 0.3
    )
    x = torch.cat([batch.next_obs, 2 * batch.intended - 1], dim=1)
    actions = nets.forward(learner.greedy.target, x, True)[0]
    eps = (torch.randn(actions.shape, generator=noise_gen) * 0.2).clamp(-0.5, 0.5)
    next_a = (actions + eps).clamp(-1, 1)
    q = nets.forward(
        learner.critic.target,
        torch.cat([batch.next_obs, next_a, 2 * batch.intended - 1], dim=1),
        False,
    )[..., 0]
    expected = similarity * batch.reward + 0.9 * batch.not_done * q.min(dim=0).values
    torch.testing.assert_close(y, expected)
    # a transition that reached its target keeps its whole reward
    batch.intended = batch.descriptor.clone()
    _, y_same = _conditioned_learner(length_scale=0.3, gamma=0.9).td_targets(batch)
    assert (y_same > y).any()


def test_the_conditioned_actor_climbs_the_critic_at_the_minibatch_goals():
    """Its delayed update ascends Q1(s, pi(s | d'), d') at the intended goals."""
    learner = _conditioned_learner(policy_delay=1)
    batch = _batch()
    batch.intended = torch.rand(6, 1, generator=torch.Generator().manual_seed(3))
    actor = learner.greedy

    def value():
        with torch.no_grad():
            actions = actor.act(batch.obs, goal=batch.intended)
            return learner.critic.q1(batch.obs, actions, batch.intended).mean()

    before = value()
    for _ in range(20):
        learner.greedy.update(learner.critic, batch.obs, batch.intended)
    assert value() > before
    # and the learner's own step gives the actor the intended goals, not the
    # achieved descriptors
    goals = []
    update = actor.update

    def spy(critic, obs, goal):
        goals.append(goal)
        return update(critic, obs, goal)

    actor.update = spy
    batch.descriptor = 1 - batch.intended  # far from every intended goal
    learner.step(batch)
    assert len(goals) == 1
    torch.testing.assert_close(goals[0], batch.intended, rtol=0, atol=0)


@pytest.mark.parametrize(
    "k, x_shape, x_grad",
    [
        (2, (64, 12), False),  # the twin critics on a minibatch: one bmm
        (1, (64, 12), False),  # one target actor: bmm of a stack of one
        (3, (3, 64, 12), True),  # a stack with its own batches (PG, M actors)
        (1, (64, 12), True),  # Q1 of actions that need a gradient: matmul's mm
        (1, (5, 64, 12), True),  # a stack of one against 5 batches: broadcast
    ],
)
def test_forward_gives_torch_matmul_bits_values_and_gradients(k, x_shape, x_grad):
    # nets.forward calls bmm itself where torch.matmul would: the same bits
    # as the matmul-per-layer forward, forward and backward
    sizes = [(12, 16), (16, 16), (16, 3)]

    def run(product):
        params = nets.init_linear(k, sizes, torch.Generator().manual_seed(1))
        x = torch.randn(x_shape, generator=torch.Generator().manual_seed(2))
        x.requires_grad_(x_grad)
        with pytest.MonkeyPatch.context() as mp:
            if product is not None:
                mp.setattr(nets, "_product", product)
            out = nets.forward(params, x, tanh_output=True)
        (out**2).sum().backward()
        grads = [p.grad for p in params] + ([x.grad] if x_grad else [])
        return [out.detach(), *grads]

    for ours, reference in zip(run(None), run(torch.matmul), strict=True):
        assert torch.equal(ours, reference)
