"""QDgym locomotion tasks on the robots of ``pybullet_envs_gymnasium`` (the reference simulator).

Five tasks, defined as in QDgym / QDgym_extended (see docs/tasks.md):

* ``walker`` (QDWalker2D): stochastic joint init U(-0.1, 0.1), fitness = summed
  pybullet reward, descriptor = fraction of executed steps each foot
  (``foot``, ``foot_left``) touches the floor.
* ``ant`` (QDAnt): the same with the ant's four feet.
* ``halfcheetah`` (QDHalfCheetah): the same with the cheetah's front and back
  feet (``ffoot``, ``bfoot``; the robot also tracks its shins' and thighs'
  contacts, which cost the alive bonus); its episodes never terminate early.
* ``hopper`` (QDHopper): the same with the hopper's one foot (1-D descriptor).
* ``ant-omni`` (QDDeterministicAntOmnidirectional): joints start at 0, progress
  reward off (fitness = alive bonus + energy and joint-limit penalties),
  30-D observation with yaw and (x - x0, y - y0), descriptor = final part-mean
  (x - x0, y - y0), raw bounds [-4, 4] m.

This is ``simulator="reference"``; the default, ``simulator="fast"``
(:mod:`bdlab.tasks.bullet`), gives bit-identical episodes at twice the speed.

Each env returns ``info["descriptor"]`` (normalised to [0, 1]^d) and
``info["fitness"]`` on its last step. Episodes end when the robot dies (the base
env's ``terminated``) or after ``episode_length`` steps (``truncated``).

One correction to the base env: its first episode differs from every later
one. ``WalkerBaseBulletEnv.reset`` lets the robot compute its first state and
initial potential (``MJCFBaseBulletEnv.reset``: ``robot.reset`` then
``calc_potential``) and only *then* adds the floor to the robot's ``parts``
(``addToScene(ground_plane_mjcf)``). The body position ``calc_state`` takes is
the mean over ``parts``, so a fresh env's first initial potential (and first
observation) is computed without the floor, and every later one with it: the
first step's progress reward, and so the fitness, of an episode would depend on
whether its env was new. The env below recomputes the state and the potential
(and the omni ant's x0, y0) after every reset, once the floor has joined, so an
episode depends only on its genome and seed, whichever worker runs it and
however many episodes that worker's env ran before. (pybullet 3.2.7's link
frames are already up to date after a reset: recomputing forward kinematics
there changes no number, so bdlab does not.)
"""

from __future__ import annotations

import contextlib

import gymnasium
import numpy as np

from bdlab.io import quiet_c_output
from bdlab.tasks.base import Task, end_of_step

WALKER = Task(
    name="walker",
    gym_id="bdlab/QDWalker2D-v0",
    obs_dim=22,
    action_dim=6,
    descriptor_dim=2,
    descriptor_names=("foot", "foot_left"),
    descriptor_low=(0.0, 0.0),
    descriptor_high=(1.0, 1.0),
    episode_length=1000,
    reward_offset=1.413,  # QDax walker2d_uni reward offset
    vectorised=False,
    stochastic=True,
    descriptor_units=("",) * 2,
    descriptor_meaning="fraction of steps each foot touches the floor",
    description="QDWalker2D: feet-contact fractions, summed pybullet reward",
)

ANT = Task(
    name="ant",
    gym_id="bdlab/QDAnt-v0",
    obs_dim=28,
    action_dim=8,
    descriptor_dim=4,
    descriptor_names=(
        "front_left_foot",
        "front_right_foot",
        "left_back_foot",
        "right_back_foot",
    ),
    descriptor_low=(0.0, 0.0, 0.0, 0.0),
    descriptor_high=(1.0, 1.0, 1.0, 1.0),
    episode_length=1000,
    reward_offset=3.24,  # QDax ant_uni reward offset
    vectorised=False,
    stochastic=True,
    descriptor_units=("",) * 4,
    descriptor_meaning="fraction of steps each foot touches the floor",
    description="QDAnt: four feet-contact fractions, summed pybullet reward",
)

ANT_OMNI = Task(
    name="ant-omni",
    gym_id="bdlab/QDDeterministicAntOmni-v0",
    obs_dim=30,
    action_dim=8,
    descriptor_dim=2,
    descriptor_names=("x", "y"),
    descriptor_low=(-4.0, -4.0),
    descriptor_high=(4.0, 4.0),
    episode_length=1000,
    reward_offset=3.0,  # QDax ant_omni reward offset (the thesis inflates too)
    vectorised=False,
    descriptor_units=("m", "m"),
    descriptor_meaning="final (x, y) of the body from its start",
    description="QDDeterministicAntOmni: final (x, y), energy + alive fitness",
)

HALFCHEETAH = Task(
    name="halfcheetah",
    gym_id="bdlab/QDHalfCheetah-v0",
    obs_dim=26,
    action_dim=6,
    descriptor_dim=2,
    descriptor_names=("ffoot", "bfoot"),
    descriptor_low=(0.0, 0.0),
    descriptor_high=(1.0, 1.0),
    episode_length=1000,
    reward_offset=9.231,  # QDax halfcheetah_uni reward offset
    vectorised=False,
    stochastic=True,
    descriptor_units=("",) * 2,
    descriptor_meaning="fraction of steps the front and back foot touch the floor",
    description="QDHalfCheetah: front and back feet-contact fractions, summed "
    "pybullet reward, no early termination",
)

HOPPER = Task(
    name="hopper",
    gym_id="bdlab/QDHopper-v0",
    obs_dim=15,
    action_dim=3,
    descriptor_dim=1,
    descriptor_names=("foot",),
    descriptor_low=(0.0,),
    descriptor_high=(1.0,),
    episode_length=1000,
    reward_offset=0.9,  # QDax hopper_uni reward offset
    vectorised=False,
    stochastic=True,
    descriptor_units=("",) * 1,
    descriptor_meaning="fraction of steps the foot touches the floor",
    description="QDHopper: foot-contact fraction, summed pybullet reward",
)

TASKS = {t.name: t for t in (WALKER, ANT, ANT_OMNI, HALFCHEETAH, HOPPER)}


def _base_env(name: str):
    """Build the ``pybullet_envs_gymnasium`` env of a task (quietly)."""
    with quiet_c_output():
        from pybullet_envs_gymnasium import gym_locomotion_envs as envs
        from pybullet_envs_gymnasium.robot_locomotors import Ant, WalkerBase

    plain = {
        "walker": envs.Walker2DBulletEnv,
        "ant": envs.AntBulletEnv,
        "halfcheetah": envs.HalfCheetahBulletEnv,
        "hopper": envs.HopperBulletEnv,
    }
    if name in plain:
        return plain[name]()
    if name != "ant-omni":
        raise KeyError(name)

    class OmnidirectionalAnt(Ant):
        """QDgym_extended's deterministic omnidirectional ant robot."""

        def __init__(self):
            super().__init__()
            high = np.full(ANT_OMNI.obs_dim, np.inf, dtype=np.float32)
            self.observation_space = gymnasium.spaces.Box(-high, high)
            self.start_xy = None

        def robot_specific_reset(self, bullet_client):
            # Deterministic start: every joint at 0 with zero velocity, no draw.
            self._p = bullet_client
            for joint in self.ordered_joints:
                joint.reset_current_position(0.0, 0.0)
            self.feet = [self.parts[f] for f in self.foot_list]
            self.feet_contact = np.zeros(len(self.foot_list), dtype=np.float32)
            self.scene.actor_introduce(self)
            self.initial_z = None
            self.start_xy = None

        def calc_state(self):
            state = WalkerBase.calc_state(self)  # [more8, joints16, feet4]
            xy = np.asarray(self.body_xyz[:2])
            if self.start_xy is None:
                self.start_xy = xy
            yaw = self.body_rpy[2]
            more = state[:8].copy()
            more[1], more[2] = np.sin(yaw), np.cos(yaw)
            obs = np.concatenate([more, (xy - self.start_xy), state[8:]])
            return np.clip(obs, -5, 5).astype(np.float32)

        def calc_potential(self):
            return -1.0  # constant potential: the progress reward is always 0

    class OmniAntEnv(envs.WalkerBaseBulletEnv):
        def __init__(self):
            self.robot = OmnidirectionalAnt()
            envs.WalkerBaseBulletEnv.__init__(self, self.robot)

    return OmniAntEnv()


class QDLocomotionEnv(gymnasium.Env):
    """A QDgym task as a gymnasium env (see the module docstring); renders as
    :class:`bdlab.tasks.bullet.BulletLocomotionEnv` does."""

    # One frame per env step of 0.0165 s, as bullet.RENDER_FPS (pybullet is
    # imported only when an env is made).
    metadata = {"render_modes": ["rgb_array"], "render_fps": 61}

    def __init__(
        self,
        task: Task,
        render_mode: str | None = None,
        width: int | None = None,
        height: int | None = None,
    ):
        from bdlab.tasks import bullet

        if task.name not in TASKS:
            raise KeyError(f"not a locomotion task: {task.name!r}")
        bullet.check_render_mode(render_mode)
        self.render_mode = render_mode
        self.render_size = (
            int(width or bullet.RENDER_WIDTH),
            int(height or bullet.RENDER_HEIGHT),
        )
        self.task = task
        self._base = _base_env(task.name)
        self.observation_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (task.obs_dim,), np.float32
        )
        self.action_space = gymnasium.spaces.Box(
            -1.0, 1.0, (task.action_dim,), np.float32
        )
        self._connected = False
        # The contacts the descriptor averages (the half cheetah's robot also
        # tracks shins and thighs; QDgym's descriptor takes feet 0 and 3).
        feet = list(self._base.robot.foot_list)
        self._descriptor_feet = (
            [feet.index(n) for n in task.descriptor_names]
            if task.name != "ant-omni"
            else []
        )

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        base = self._base
        if seed is None:
            seed = int(self.np_random.integers(2**31))
        with quiet_c_output() if not self._connected else contextlib.nullcontext():
            base.reset(seed=int(seed))
        self._connected = True
        robot = base.robot
        # base.reset computed the first state and potential before the floor
        # joined robot.parts (see the module docstring): compute them again.
        robot.initial_z = None
        if self.task.name == "ant-omni":
            robot.start_xy = None
        obs = robot.calc_state()
        base.potential = robot.calc_potential()
        self._t = 0
        self._fitness = 0.0
        self._contacts = np.zeros(len(self._descriptor_feet))
        return obs, {}

    def step(self, action):
        obs, reward, terminated, _, _ = self._base.step(
            np.asarray(action, dtype=np.float32)
        )
        self._t += 1
        self._fitness += reward
        self._contacts += self._base.robot.feet_contact[self._descriptor_feet]
        truncated, info = end_of_step(self, terminated)
        return obs, float(reward), bool(terminated), truncated, info

    def descriptor(self) -> np.ndarray:
        """The normalised descriptor of the episode so far."""
        if self.task.name == "ant-omni":
            robot = self._base.robot
            raw = np.asarray(robot.body_xyz[:2]) - robot.start_xy
        else:
            raw = self._contacts / max(self._t, 1)
        return self.task.normalise(raw)

    def render(self) -> np.ndarray | None:
        """The current frame ``(height, width, 3)`` uint8 (None unless
        ``render_mode="rgb_array"``), the camera on the torso."""
        from bdlab.tasks import bullet

        if self.render_mode is None:
            return None
        if not self._connected:
            raise RuntimeError("render() needs an episode: call reset() first")
        torso = self._base.robot.robot_body.get_position()
        camera = bullet.CAMERAS[self.task.name]
        return bullet.camera_image(
            self._base._p._client, torso, camera, *self.render_size
        )

    def close(self):
        self._base.close()
