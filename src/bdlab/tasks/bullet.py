"""bdlab's own pybullet simulation of the locomotion tasks (walker, ant, ant-omni, halfcheetah, hopper).

The reference (``locomotion.QDLocomotionEnv``) wraps ``pybullet_envs_gymnasium``,
whose step makes one pybullet call per joint (torques, joint states) and per
body part (link poses, foot contacts), each wrapped in Python objects. Here
the same world is built with the same pybullet calls in the same order, and a
step makes a fixed handful of batched calls whatever the robot:

* ``setJointMotorControlArray``: every torque at once;
* ``stepSimulation``;
* ``getJointStates``: every actuated joint;
* ``getLinkStates``: every body part's pose (and the torso's velocity);
* ``getContactPoints(robot, floor)``: every foot contact.

The arithmetic of the reward, observation and descriptor repeats the
reference's operation by operation and dtype by dtype, so the two are the same
task: ``tests/test_bullet.py`` rolls out fixed action sequences in both and
compares observations, rewards, terminations, fitness and descriptors.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os

import gymnasium
import numpy as np

from bdlab.io import quiet_c_output
from bdlab.tasks.base import Task, end_of_step

with quiet_c_output():  # pybullet prints its build time on import
    import pybullet
    import pybullet_data
    from pybullet_utils import bullet_client


@dataclasses.dataclass(frozen=True)
class Robot:
    """What differs between the robots of pybullet_envs_gymnasium's walkers."""

    mjcf: str
    body_name: str
    power: float
    feet: tuple[str, ...]  # the parts whose floor contacts are observed
    power_coefs: dict  # joint name -> coefficient other than the default 100
    random_init: bool  # joints start at U(-0.1, 0.1) (else exactly 0)
    min_z: float | None  # alive while the torso is above this height ...
    max_pitch: float | None  # ... pitches less than this ...
    deadly_contacts: tuple[int, ...] = ()  # ... and these parts (rows of feet)
    # did not touch the floor on the previous step (the half cheetah's knees)
    terminates: bool = True  # the episode ends when the alive bonus is -1


WALKER_ROBOT = Robot(
    mjcf="walker2d.xml",
    body_name="torso",
    power=0.40,
    feet=("foot", "foot_left"),
    power_coefs={"foot_joint": 30.0, "foot_left_joint": 30.0},
    random_init=True,
    min_z=0.8,
    max_pitch=1.0,
)
ANT_ROBOT = Robot(
    mjcf="ant.xml",
    body_name="torso",
    power=2.5,
    feet=("front_left_foot", "front_right_foot", "left_back_foot", "right_back_foot"),
    power_coefs={},
    random_init=True,
    min_z=0.26,
    max_pitch=None,
)
HALFCHEETAH_ROBOT = Robot(
    mjcf="half_cheetah.xml",
    body_name="torso",
    power=0.90,
    feet=("ffoot", "fshin", "fthigh", "bfoot", "bshin", "bthigh"),
    power_coefs={
        "bthigh": 120.0,
        "bshin": 90.0,
        "bfoot": 60.0,
        "fthigh": 140.0,
        "fshin": 60.0,
        "ffoot": 30.0,
    },  # fmt: skip
    random_init=True,
    min_z=None,
    max_pitch=1.0,
    deadly_contacts=(1, 2, 4, 5),  # shins and thighs
    terminates=False,  # HalfCheetahBulletEnv._isDone is always False
)
HOPPER_ROBOT = Robot(
    mjcf="hopper.xml",
    body_name="torso",
    power=0.75,
    feet=("foot",),
    power_coefs={},
    random_init=True,
    min_z=0.8,
    max_pitch=1.0,
)
ROBOTS = {
    "walker": WALKER_ROBOT,
    "ant": ANT_ROBOT,
    "ant-omni": dataclasses.replace(ANT_ROBOT, random_init=False),  # joints at 0
    "halfcheetah": HALFCHEETAH_ROBOT,
    "hopper": HOPPER_ROBOT,
}

# The stadium scene of pybullet_envs_gymnasium: 4 substeps of 0.0165 / 4 s.
TIMESTEP = 0.0165 / 4
FRAME_SKIP = 4
DT = TIMESTEP * FRAME_SKIP
GRAVITY = 9.8
SOLVER_ITERATIONS = 5
WALK_TARGET = (1e3, 0.0)  # the progress reward's target, a kilometre ahead
ELECTRICITY_COST = -2.0
STALL_TORQUE_COST = -0.1
JOINTS_AT_LIMIT_COST = -0.1
AT_LIMIT = float(np.float32(0.99))  # |position| > 0.99, compared in float32


def pairwise_sum(values: list[float]) -> float:
    """``np.add.reduce`` of float64 numbers, bit for bit, without an array.

    numpy sums pairwise (``pairwise_sum`` in its ``loops_utils.h.src``):
    fewer than 8 numbers one after the other; up to 128, in 8 interleaved
    partial sums combined as a tree, then the remainder one by one; more, as
    two halves (the first a multiple of 8 long) summed so. The reduction
    starts from 0.0 (so ``-0.0`` sums to ``0.0``). ``tests/test_bullet.py``
    checks this against numpy.

    Args:
        values: the numbers, ``(n,)``.

    Returns:
        Their sum, as ``float(np.add.reduce(np.array(values)))``.
    """
    return 0.0 + _pairwise(values)


def _pairwise(v: list[float]) -> float:
    n = len(v)
    if n < 8:
        total = 0.0
        for x in v:
            total += x
        return total
    if n > 128:
        half = n // 2 - (n // 2) % 8
        return _pairwise(v[:half]) + _pairwise(v[half:])
    end = n - n % 8
    r0, r1, r2, r3, r4, r5, r6, r7 = v[:8]
    for i in range(8, end, 8):
        x0, x1, x2, x3, x4, x5, x6, x7 = v[i : i + 8]
        r0 += x0
        r1 += x1
        r2 += x2
        r3 += x3
        r4 += x4
        r5 += x5
        r6 += x6
        r7 += x7
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for x in v[end:]:
        total += x
    return total


RENDER_WIDTH, RENDER_HEIGHT = 240, 180
"""Default size of a rendered frame, in pixels."""
RENDER_FPS = round(1 / DT)
"""Frames per second of real time (one frame per env step of ``DT`` s)."""


@dataclasses.dataclass(frozen=True)
class Camera:
    """Where the camera looks from: ``distance`` (m) from the torso it
    follows, ``yaw`` and ``pitch`` (degrees)."""

    distance: float
    yaw: float
    pitch: float


SIDE_VIEW = Camera(distance=3.0, yaw=0.0, pitch=-20.0)  # the planar robots
CAMERAS = {
    "walker": SIDE_VIEW,
    "ant": Camera(distance=3.5, yaw=30.0, pitch=-35.0),
    "ant-omni": Camera(distance=4.5, yaw=30.0, pitch=-50.0),  # sees it wander
    "halfcheetah": SIDE_VIEW,
    "hopper": SIDE_VIEW,
}


def camera_image(
    client: int, target, camera: Camera, width: int, height: int
) -> np.ndarray:
    """An offscreen picture of a pybullet world.

    pybullet's CPU TinyRenderer, without shadows or segmentation mask: no GUI
    or OpenGL needed, and it only reads the world, so a rendered episode equals
    an unrendered one (tests/test_render.py checks it).

    Args:
        client: the pybullet physics client id.
        target: ``(x, y, z)`` the camera looks at, in metres.
        camera: where it looks from.
        width: picture width in pixels.
        height: picture height in pixels.

    Returns:
        ``(height, width, 3)`` uint8 RGB.
    """
    view = pybullet.computeViewMatrixFromYawPitchRoll(
        target, camera.distance, camera.yaw, camera.pitch, 0.0, 2,
        physicsClientId=client,
    )  # fmt: skip
    projection = pybullet.computeProjectionMatrixFOV(
        60.0, width / height, 0.1, 100.0, physicsClientId=client
    )
    _, _, rgba, _, _ = pybullet.getCameraImage(
        width, height, view, projection,
        shadow=0, flags=pybullet.ER_NO_SEGMENTATION_MASK,
        renderer=pybullet.ER_TINY_RENDERER, physicsClientId=client,
    )  # fmt: skip
    return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()


def check_render_mode(render_mode) -> None:
    """Refuse a render mode other than None and ``"rgb_array"``."""
    if render_mode not in (None, "rgb_array"):
        raise ValueError(
            f"render_mode={render_mode!r}: bdlab's envs render only 'rgb_array' "
            "(offscreen frames) or nothing (None)"
        )


class BulletLocomotionEnv(gymnasium.Env):
    """A QDgym locomotion task simulated with batched pybullet calls.

    The same interface and results as ``locomotion.QDLocomotionEnv``:
    ``info["fitness"]`` and ``info["descriptor"]`` on an episode's last step.
    With ``render_mode="rgb_array"``, :meth:`render` returns a ``(height,
    width, 3)`` frame from a camera that follows the torso; rendering costs
    nothing unless :meth:`render` is called.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS}

    def __init__(
        self,
        task: Task,
        render_mode: str | None = None,
        width: int = RENDER_WIDTH,
        height: int = RENDER_HEIGHT,
    ):
        if task.name not in ROBOTS:
            raise KeyError(f"not a locomotion task: {task.name!r}")
        check_render_mode(render_mode)
        self.render_mode = render_mode
        self.render_size = (int(width), int(height))
        self.task = task
        self.robot = ROBOTS[task.name]
        self.omni = task.name == "ant-omni"
        self.observation_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (task.obs_dim,), np.float32
        )
        self.action_space = gymnasium.spaces.Box(
            -1.0, 1.0, (task.action_dim,), np.float32
        )
        self._p = None
        self._saved_state = -1

    # ------------------------------------------------------------ the world

    def _world_parameters(self):
        p = self._p
        p.setGravity(0, 0, -GRAVITY)
        p.setDefaultContactERP(0.9)
        p.setPhysicsEngineParameter(
            fixedTimeStep=TIMESTEP * FRAME_SKIP,
            numSolverIterations=SOLVER_ITERATIONS,
            numSubSteps=FRAME_SKIP,
        )

    def _build_world(self):
        """Connect and load floor and robot as pybullet_envs_gymnasium does."""
        with quiet_c_output():
            p = self._p = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        p.resetSimulation()
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1)
        self._world_parameters()  # the scene's World() ...
        self._world_parameters()  # ... and its first episode_restart
        data = pybullet_data.getDataPath()
        floor_bodies = p.loadSDF(os.path.join(data, "plane_stadium.sdf"))
        for body in floor_bodies:
            p.changeDynamics(body, -1, lateralFriction=0.8, restitution=0.5)
        bodies = p.loadMJCF(
            os.path.join(data, "mjcf", self.robot.mjcf),
            flags=pybullet.URDF_USE_SELF_COLLISION
            | pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS
            | pybullet.URDF_GOOGLEY_UNDEFINED_COLORS,
        )
        parts, joints, torso = self._parts_and_joints(bodies, floor_bodies)
        self._torso_link = torso
        if len(bodies) != 1:  # pragma: no cover - every robot here is one body
            raise RuntimeError(f"{self.robot.mjcf}: expected one body, got {bodies}")
        self._body = bodies[0]
        (self._floor,) = [b for name, (b, link) in parts.items() if name == "floor"]

        self._joint_ids = [j for _, j, _, _ in joints]
        self._joint_limits = [(lo, hi - lo) for _, _, lo, hi in joints]
        self._gains = [
            self.robot.power * self.robot.power_coefs.get(n, 100.0) for n, *_ in joints
        ]
        # Body parts in the reference's order (the floor, static, included).
        self._part_links = [link for b, link in parts.values() if b == self._body]
        floor_xyz = [
            p.getBasePositionAndOrientation(b)[0]
            for b, link in parts.values()
            if b != self._body
        ]
        self._floor_x = [xyz[0] for xyz in floor_xyz]
        self._floor_y = [xyz[1] for xyz in floor_xyz]
        self._step_buffers(parts, joints, torso)
        self._bind_step_calls()

    def _step_buffers(self, parts, joints, torso):
        """The arrays and row indices each step reuses, made once per world.

        Args:
            parts: body-part name -> ``(body, link)``
                (:meth:`_parts_and_joints`).
            joints: ``(name, joint id, lower, upper)`` of each motor.
            torso: the torso's link (-1: the base).
        """
        # Arrays the step writes into (the same numbers as fresh ones each
        # step, without making them) and their views.
        self._to_target = np.zeros(2)
        self._target_views = (self._to_target[0:1], self._to_target[1:2])
        self._theta = np.zeros(1)
        self._angles = np.zeros(3)
        self._sin_cos = (np.zeros(3), np.zeros(3))
        self._rotation = np.eye(3)
        self._speed = np.zeros(3)
        self._heading_speed = np.zeros(3)
        self._joints = np.zeros(2 * len(joints), np.float32)
        self._speeds = self._joints[1::2]
        first = 10 if self.omni else 8  # the joints' place in an observation
        self._position_slice = slice(first, first + 2 * len(joints), 2)
        self._costs = np.zeros((2, len(joints)), np.float32)
        self._cost_rows = (self._costs[0], self._costs[1])
        self._cost_means = np.zeros(2, np.float32)
        self._n_joints = np.float32(len(joints))
        self._link_ids = [link for link in self._part_links if link >= 0]
        # The parts are the links in order, with the base among them where it
        # is a part: its row there.
        self._base_part = -1 in self._part_links
        self._base_row = self._part_links.index(-1) if self._base_part else None
        self._torso_row = self._part_links.index(torso)
        self._vel = int(torso >= 0)  # the torso is a link: read its velocity there
        self._feet = [parts[f][1] for f in self.robot.feet]
        # Rows of the observed contacts that the descriptor averages.
        self._descriptor_feet = (
            [self.robot.feet.index(n) for n in self.task.descriptor_names]
            if not self.omni
            else []
        )

    def _parts_and_joints(self, bodies, floor_bodies):
        """Name body parts and joints with pybullet_envs_gymnasium's rules.

        Returns ``parts`` (name -> (body, link), in the reference's order),
        the actuated joints ``(name, index, low, high)`` and the torso's link.
        """
        p = self._p
        parts: dict[str, tuple[int, int]] = {}
        joints = []
        torso = None
        for i, body in enumerate(bodies):
            if p.getNumJoints(body) == 0:  # pragma: no cover - robots have joints
                parts[p.getBodyInfo(body)[0].decode()] = (body, -1)
            for j in range(p.getNumJoints(body)):
                p.setJointMotorControl2(
                    body, j, pybullet.POSITION_CONTROL,
                    positionGain=0.1, velocityGain=0.1, force=0,
                )  # fmt: skip
                info = p.getJointInfo(body, j)
                joint_name, part_name = info[1].decode(), info[12].decode()
                parts[part_name] = (body, j)
                if part_name == self.robot.body_name:
                    torso = parts[part_name]
                if i == 0 and j == 0 and torso is None:
                    parts[self.robot.body_name] = torso = (body, -1)
                if joint_name.startswith("ignore"):  # the planar robots' root
                    self._disable_motor(body, j)
                    continue
                if not joint_name.startswith("jointfix"):
                    joints.append((joint_name, j, info[8], info[9]))
        for body in floor_bodies:
            parts[p.getBodyInfo(body)[0].decode()] = (body, -1)
        return parts, joints, torso[1]

    def _disable_motor(self, body, joint):
        self._p.setJointMotorControl2(
            body, joint, controlMode=pybullet.POSITION_CONTROL,
            targetPosition=0, targetVelocity=0,
            positionGain=0.1, velocityGain=0.1, force=0,
        )  # fmt: skip

    # ----------------------------------------------------------- an episode

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31))
        rng, _ = gymnasium.utils.seeding.np_random(int(seed))
        first = self._p is None
        if first:
            self._build_world()
        else:
            self._p.restoreState(self._saved_state)
            self._world_parameters()
        p, body = self._p, self._body
        n = len(self._joint_ids)
        if self.robot.random_init:  # one draw per joint, in order, as the reference
            x = [rng.uniform(low=-0.1, high=0.1) for _ in range(n)]
        else:
            x = [0.0] * n
        p.resetJointStatesMultiDof(
            body,
            self._joint_ids,
            targetValues=[[v] for v in x],
            targetVelocities=[[0.0]] * n,
        )
        p.setJointMotorControlArray(  # the reference's disable_motor, every joint
            body, self._joint_ids, pybullet.POSITION_CONTROL,
            targetPositions=[0.0] * n, targetVelocities=[0.0] * n,
            positionGains=[0.1] * n, velocityGains=[0.1] * n, forces=[0.0] * n,
        )  # fmt: skip
        if first:
            self._saved_state = p.saveState()
        self._feet_contact = [0.0] * len(self._feet)
        self._initial_z = None
        self._start_xy = None
        obs = self._observe()
        self._potential = 0.0 if self.omni else -self._target_dist / DT
        self._t = 0
        self._fitness = 0.0
        self._counts = [0.0] * len(self._descriptor_feet)
        return obs, {}

    def _bind_step_calls(self):
        """The batched pybullet calls of a step, bound to this world once.

        (``BulletClient`` builds a ``functools.partial`` on every attribute
        access, which alone costs more than some of these calls.) Arguments
        are positional where pybullet allows it, which its argument parsing
        reads faster than keywords: ``getLinkStates(body, links,
        computeLinkVelocity, computeForwardKinematics=0, client)``,
        ``getContactPoints(bodyA, bodyB, linkIndexA=-2, linkIndexB=-2, client)``
        (-2: any link).
        """
        cid, body = self._p._client, self._body
        call = functools.partial
        self._set_torques = call(
            pybullet.setJointMotorControlArray,
            body,
            self._joint_ids,
            pybullet.TORQUE_CONTROL,
            physicsClientId=cid,
        )
        self._step_simulation = call(pybullet.stepSimulation, cid)
        self._joint_states = call(pybullet.getJointStates, body, self._joint_ids, cid)
        self._link_states = call(
            pybullet.getLinkStates, body, self._link_ids, self._vel, 0, cid
        )
        self._base_pose = call(pybullet.getBasePositionAndOrientation, body, cid)
        self._base_velocity = call(pybullet.getBaseVelocity, body, cid)
        self._floor_contacts = call(
            pybullet.getContactPoints, body, self._floor, -2, -2, cid
        )

    def _observe(self) -> np.ndarray:
        """WalkerBase.calc_state's observation, clipped to [-5, 5], as float32.

        Also fills ``self._joints`` (the joint positions and speeds before
        clipping, float32, which the step's costs read). For ant-omni, the
        heading and (x, y) - (x0, y0) as QDgym_extended puts them in.

        Scalars are Python floats, which round exactly as the reference's
        float64 numpy scalars do; numpy is kept where the reference calls
        numpy's trig functions or BLAS (``dot``), whose results can differ in
        the last bit from ``math``'s or from a plain sum, on arrays made once.
        The float32 rounding and the clipping happen once, for the whole
        observation: rounding is monotonic and -5 and 5 are float32 numbers,
        so clipping before it is clipping after it. So every number matches
        the reference bit for bit (tests/test_bullet.py checks it).
        """
        j = []
        append = j.append
        for (pos, vel, _, _), (low, span) in zip(
            self._joint_states(), self._joint_limits, strict=True
        ):
            append(2 * (pos - low) / span - 1.0)
            append(0.1 * vel)
        self._joints[:] = j
        x, y, torso = self._centre_and_torso()
        z = torso[0][2]
        speed = self._speed
        speed[:] = torso[6] if self._vel else self._base_velocity()[0]
        roll, pitch, yaw = pybullet.getEulerFromQuaternion(torso[1])
        self._xy = (x, y)
        self._pitch = pitch
        if self._initial_z is None:
            self._initial_z = z

        angles = self._angles
        if self.omni:  # no walk target: its angle and distance are unused
            angles[1], angles[2] = -yaw, yaw
        else:
            to_target = self._to_target
            to_target[0], to_target[1] = WALK_TARGET[1] - y, WALK_TARGET[0] - x
            self._target_dist = math.sqrt(to_target.dot(to_target))  # np.linalg.norm
            np.arctan2(*self._target_views, out=self._theta)
            angles[0], angles[1], angles[2] = self._theta.item() - yaw, -yaw, yaw
        sin, cos = self._sin_cos
        sin0, sin1, sin2 = np.sin(angles, out=sin).tolist()
        cos0, cos1, cos2 = np.cos(angles, out=cos).tolist()
        # The torso's velocity in its own heading, as np.dot(rotation, speed).
        rotation = self._rotation
        rotation[0, 0] = rotation[1, 1] = cos1
        rotation[0, 1], rotation[1, 0] = -sin1, sin1
        vx, vy, vz = np.dot(rotation, speed, out=self._heading_speed).tolist()
        head = [z - self._initial_z, sin0, cos0, 0.3 * vx, 0.3 * vy, 0.3 * vz]
        head += (roll, pitch)
        if self.omni:  # the heading, then (x, y) - (x0, y0) after the first 8
            if self._start_xy is None:
                self._start_xy = (x, y)
            head[1], head[2] = sin2, cos2
            head += (x - self._start_xy[0], y - self._start_xy[1])
        head += j
        head += self._feet_contact
        # (a NaN stays NaN)
        return np.array(
            [5.0 if v > 5.0 else -5.0 if v < -5.0 else v for v in head], np.float32
        )

    def _centre_and_torso(self):
        """The body parts' mean (x, y), floor included, as numpy's mean sums
        it, and the torso's link state (the base's pose where it is a part).

        Returns:
            ``(x, y, torso)``: two Python floats and the torso's
            ``getLinkState`` tuple.
        """
        links = self._link_states()
        if self._base_part:  # the base among the links, in the parts' order
            poses = list(links)
            poses.insert(self._base_row, self._base_pose())
        else:
            poses = links
        xs = [pose[0][0] for pose in poses]
        xs += self._floor_x
        ys = [pose[0][1] for pose in poses]
        ys += self._floor_y
        x = pairwise_sum(xs) / len(xs)
        y = pairwise_sum(ys) / len(ys)
        return x, y, poses[self._torso_row]

    def torques(self, values: list[float]) -> list[float]:
        """The motor torques of an action: each joint's gain times its value
        clipped to [-1, 1].

        Args:
            values: the action's float32 values as Python floats, one a joint.

        Returns:
            One torque a joint, in the order of the joints.
        """
        return [
            g * (1.0 if v > 1.0 else -1.0 if v < -1.0 else v)
            for g, v in zip(self._gains, values, strict=True)
        ]

    def step(self, action):
        a = np.asarray(action, dtype=np.float32)
        values = a.tolist()
        if a.shape != self.action_space.shape or not all(map(math.isfinite, values)):
            raise ValueError(
                f"action {values} must be {self.action_space.shape[0]} finite numbers"
            )
        self._set_torques(forces=self.torques(values))
        self._step_simulation()

        obs = self._observe()
        # The costs, in float32 on the joints before clipping: the means of
        # |a * speed| and of a * a, in one reduction (row by row, as two).
        power, stall = self._cost_rows
        np.multiply(a, self._speeds, out=power)
        np.abs(power, out=power)
        np.multiply(a, a, out=stall)
        means = self._cost_means
        np.add.reduce(self._costs, 1, None, means)
        np.divide(means, self._n_joints, out=means)
        power, stall = means.tolist()
        electricity = ELECTRICITY_COST * power
        electricity += STALL_TORQUE_COST * stall
        # (the positions in obs: clipping to 5 keeps |p| > 0.99 as it was)
        state = obs.tolist()
        at_limit = JOINTS_AT_LIMIT_COST * len(
            [p for p in state[self._position_slice] if abs(p) > AT_LIMIT]
        )
        alive = self._alive(state[0] + self._initial_z, self._pitch)
        # (clipped, obs has no infinity: its sum is NaN when one number is)
        terminated = (alive < 0 and self.robot.terminates) or math.isnan(sum(state))
        if self.omni:  # QDgym_extended: no progress reward
            progress = 0.0
        else:
            potential_old = self._potential
            self._potential = -self._target_dist / DT
            progress = self._potential - potential_old

        touching = {c[3] for c in self._floor_contacts() if c[4] == -1}
        self._feet_contact = [1.0 if foot in touching else 0.0 for foot in self._feet]
        reward = alive + progress + electricity + at_limit + 0.0

        self._t += 1
        self._fitness += reward
        if self._descriptor_feet:
            self._counts = [
                c + self._feet_contact[i]
                for c, i in zip(self._counts, self._descriptor_feet, strict=True)
            ]
        truncated, info = end_of_step(self, terminated)
        return obs, reward, terminated, truncated, info

    def _alive(self, z: float, pitch: float) -> float:
        """The robot's alive bonus, +1 or -1; contacts are the previous step's,
        as in the reference, whose step updates them after this call."""
        robot = self.robot
        ok = robot.min_z is None or z > robot.min_z
        if robot.max_pitch is not None:
            ok = ok and abs(pitch) < robot.max_pitch
        if ok and robot.deadly_contacts:
            ok = not any(self._feet_contact[i] for i in robot.deadly_contacts)
        return 1.0 if ok else -1.0

    def descriptor(self) -> np.ndarray:
        """The normalised descriptor of the episode so far."""
        if self.omni:
            raw = np.asarray(self._xy) - np.asarray(self._start_xy)
        else:
            raw = np.array(self._counts) / max(self._t, 1)
        return self.task.normalise(raw)

    def render(self) -> np.ndarray | None:
        """The current frame ``(height, width, 3)`` uint8 (None unless
        ``render_mode="rgb_array"``), the camera on the torso."""
        if self.render_mode is None:
            return None
        if self._p is None:
            raise RuntimeError("render() needs an episode: call reset() first")
        cid, body = self._p._client, self._body
        if self._torso_link >= 0:
            torso = pybullet.getLinkState(body, self._torso_link, physicsClientId=cid)
        else:
            torso = pybullet.getBasePositionAndOrientation(body, physicsClientId=cid)
        return camera_image(cid, torso[0], CAMERAS[self.task.name], *self.render_size)

    def close(self):
        if self._p is not None:
            self._p.disconnect()
            self._p = None
