"""``rl.device``: critic training, greedy actors and PG variation on a GPU give
what the CPU gives, up to float rounding. Runs only where torch sees a GPU
(CI here has none: see the README's measured figures for where it was run)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bdlab import nets
from bdlab.algorithms import make_actor_critic
from bdlab.config import make_config
from bdlab.evaluation import Transitions
from bdlab.policy import policy_shape_for
from bdlab.variation import pg_variation

pytestmark = pytest.mark.skipif(
    not torch.cuda.is_available(), reason="torch sees no GPU"
)


def learner_on(device: str, transitions: Transitions, descriptors: np.ndarray):
    config = make_config("smoke", task="ant-omni", algo="bd-pga", rl={"device": device})
    shape = policy_shape_for(config.task_spec())
    learner, buffer = make_actor_critic(config, shape)
    buffer.add(transitions, descriptors)
    learner.train(buffer, 6, np.random.default_rng(3))  # 3 greedy updates
    return learner, buffer, shape


def test_gpu_training_and_pg_match_the_cpu():
    rng = np.random.default_rng(0)
    n = 2_000
    transitions = Transitions(
        obs=rng.standard_normal((n, 30), np.float32),
        action=rng.uniform(-1, 1, (n, 8)).astype(np.float32),
        reward=rng.standard_normal(n, np.float32),
        next_obs=rng.standard_normal((n, 30), np.float32),
        terminated=rng.random(n) < 0.01,
        truncated=np.zeros(n, bool),
        episode=np.repeat(np.arange(4), n // 4),
    )
    descriptors = rng.uniform(0, 1, (4, 2))
    cpu, buffer, shape = learner_on("cpu", transitions, descriptors)
    gpu, _, _ = learner_on("cuda", transitions, descriptors)
    batch = buffer.sample(256, np.random.default_rng(4))
    q_cpu = cpu.critic.q(batch.obs, batch.action, batch.descriptor)
    gb = batch.to("cuda")
    q_gpu = gpu.critic.q(gb.obs, gb.action, gb.descriptor)
    torch.testing.assert_close(
        q_gpu.detach().cpu(), q_cpu.detach(), atol=1e-3, rtol=1e-3
    )
    np.testing.assert_allclose(
        gpu.greedy.genomes(), cpu.greedy.genomes(), atol=1e-3, rtol=1e-3
    )
    # PG variation from one and the same critic, moved to the GPU
    gpu.critic.params = nets.to_device(cpu.critic.params, "cuda")
    parents = shape.init(5, np.random.default_rng(1))
    states = buffer.sample_states(4 * 64, np.random.default_rng(2)).reshape(4, 64, 30)
    goals = rng.uniform(0, 1, (5, 2))
    on_cpu = pg_variation(parents, shape, cpu.critic, states, 1e-3, goals)
    on_gpu = pg_variation(parents, shape, gpu.critic, states.cuda(), 1e-3, goals)
    np.testing.assert_allclose(on_gpu, on_cpu, atol=1e-4, rtol=1e-3)
