r"""``point-omni``: a 2-D point mass that must reach every (x, y) cheaply.

A fast numpy analogue of ``ant-omni`` for teaching and tests: the start is
deterministic, reaching far needs sustained thrust, and thrust costs fitness, so
quality and diversity pull against each other exactly as on the ant.

Equations (per step t = 0 .. T-1, dt = 0.1 s, T = 100 steps, thrust u = 0.5 m/s^2,
drag k = 1 /s):

.. math::

    a_t &= \mathrm{clip}(\pi(o_t), -1, 1) \in [-1, 1]^2 \\
    v_{t+1} &= v_t + dt\,(u\,a_t - k\,v_t) \\
    p_{t+1} &= p_t + dt\,v_{t+1} \\
    r_t &= 1 - c\,\lVert a_t \rVert^2, \quad c = 0.25 \quad (r_t \in [0.5, 1]) \\
    o_t &= (p_t / 4,\ v_t), \quad p_0 = v_0 = 0

Fitness is :math:`\sum_t r_t` (at most 100). The descriptor is the final
position :math:`p_T`, bounds [-4, 4] m per axis, stored normalised to [0, 1]^2.
Top speed is 0.5 m/s, so a straight full-thrust dash along one axis travels
about 4.5 m: the edges of the box take nearly full, costly thrust on one axis
for the whole episode, and its corners full thrust on both (fitness near the
minimum, 50). Random policies stay near the centre. Episodes never terminate
early.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from bdlab.tasks.base import Task

DT = 0.1
THRUST = 0.5
DRAG = 1.0
ENERGY_COST = 0.25
EPISODE_LENGTH = 100
POSITION_SCALE = 4.0
RENDER_SIZE = 240
"""Default width and height of a rendered frame, in pixels."""

TASK = Task(
    name="point-omni",
    gym_id="bdlab/PointOmni-v0",
    obs_dim=4,
    action_dim=2,
    descriptor_dim=2,
    descriptor_names=("x", "y"),
    descriptor_low=(-4.0, -4.0),
    descriptor_high=(4.0, 4.0),
    episode_length=EPISODE_LENGTH,
    reward_offset=0.0,  # rewards already lie in [0.5, 1]
    vectorised=True,
    descriptor_units=("m", "m"),
    descriptor_meaning="final (x, y) of the point",
    description="2-D point mass, final position descriptor, energy-penalised",
)


def observe(position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """Observation ``(..., 4)`` from positions and velocities ``(..., 2)``."""
    return np.concatenate([position / POSITION_SCALE, velocity], axis=-1).astype(
        np.float32
    )


def dynamics(position: np.ndarray, velocity: np.ndarray, action: np.ndarray):
    """One step for any batch shape ``(..., 2)``: returns (position, velocity, reward)."""
    action = np.clip(action, -1.0, 1.0)
    velocity = velocity + DT * (THRUST * action - DRAG * velocity)
    position = position + DT * velocity
    reward = 1.0 - ENERGY_COST * np.sum(action * action, axis=-1)
    return position, velocity, reward


class PointOmniEnv(gymnasium.Env):
    """The single-episode gymnasium view of ``point-omni`` (same equations).

    ``info["descriptor"]`` (normalised) and ``info["fitness"]`` appear on the
    last step, as on the locomotion tasks. Given the same float32 actions, an
    episode equals :func:`simulate`'s bit for bit. With
    ``render_mode="rgb_array"``, :meth:`render` draws the arena (the
    descriptor's bounds), the point and its trail with matplotlib.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1 / DT)}

    def __init__(
        self,
        task: Task = TASK,
        render_mode: str | None = None,
        width: int = RENDER_SIZE,
        height: int = RENDER_SIZE,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"render_mode={render_mode!r}: bdlab's envs render only "
                "'rgb_array' (offscreen frames) or nothing (None)"
            )
        self.render_mode = render_mode
        self.render_size = (int(width), int(height))
        self._drawing = None
        self.task = task
        self.observation_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (task.obs_dim,), np.float32
        )
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._position = np.zeros(2)
        self._velocity = np.zeros(2)
        self._t = 0
        self._fitness = 0.0
        self._trail = [self._position] if self.render_mode else None
        return observe(self._position, self._velocity), {}

    def step(self, action):
        # float32, as simulate() gets them from the policies: the same numbers
        self._position, self._velocity, reward = dynamics(
            self._position, self._velocity, np.asarray(action, dtype=np.float32)
        )
        if self._trail is not None:
            self._trail.append(self._position)
        self._t += 1
        self._fitness += float(reward)
        truncated = self._t >= self.task.episode_length
        info = {}
        if truncated:
            info = {
                "descriptor": self.task.normalise(self._position),
                "fitness": self._fitness,
            }
        obs = observe(self._position, self._velocity)
        return obs, float(reward), False, truncated, info

    def render(self) -> np.ndarray | None:
        """The current frame ``(height, width, 3)`` uint8: the arena, the path
        so far and the point (None unless ``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            return None
        if self._trail is None:
            raise RuntimeError("render() needs an episode: call reset() first")
        if self._drawing is None:
            self._drawing = _drawing(self.task, *self.render_size)
        canvas, trail, point = self._drawing
        xy = np.array(self._trail)
        trail.set_data(xy[:, 0], xy[:, 1])
        point.set_data(xy[-1:, 0], xy[-1:, 1])
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _drawing(task: Task, width: int, height: int):
    """A matplotlib (Agg) canvas of the arena of ``width`` x ``height``
    pixels, with its trail and point artists."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    dpi = 100
    figure = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(figure)
    ax = figure.add_axes((0.0, 0.0, 1.0, 1.0))
    (x0, y0), (x1, y1) = task.descriptor_low, task.descriptor_high
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=1.5))
    pad = 0.12 * max(x1 - x0, y1 - y0)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_axis_off()
    ax.plot([0.0], [0.0], "+", color="grey", ms=8)  # the start
    (trail,) = ax.plot([], [], "-", color="tab:blue", lw=1.2)
    (point,) = ax.plot([], [], "o", color="tab:red", ms=6)
    return canvas, trail, point


def simulate(act, n: int, task: Task = TASK, collect: bool = True) -> dict:
    """Roll out ``n`` policies together, every step for all of them at once.

    ``act`` maps observations ``(n, 4)`` to actions ``(n, 2)`` (for example
    ``lambda obs: shape.act_batch(genomes, obs)``). Returns ``fitness (n,)``,
    ``descriptors (n, 2)`` (normalised) and, with ``collect``, the transitions
    ordered episode by episode: ``obs, action, reward, next_obs`` with leading
    dimension ``n * T``.
    """
    T = task.episode_length
    position = np.zeros((n, 2))
    velocity = np.zeros((n, 2))
    fitness = np.zeros(n)
    obs = observe(position, velocity)
    record = {"obs": [], "action": [], "reward": [], "next_obs": []}
    for _ in range(T):
        action = np.asarray(act(obs), dtype=np.float32)
        position, velocity, reward = dynamics(position, velocity, action)
        fitness += reward
        next_obs = observe(position, velocity)
        if collect:
            record["obs"].append(obs)
            record["action"].append(np.clip(action, -1.0, 1.0))
            record["reward"].append(reward.astype(np.float32))
            record["next_obs"].append(next_obs)
        obs = next_obs
    out = {"fitness": fitness, "descriptors": task.normalise(position)}
    if collect:
        for key, steps in record.items():
            stacked = np.stack(steps, axis=1)  # (n, T, ...): episode-major
            out[key] = stacked.reshape(n * T, *stacked.shape[2:])
    return out
