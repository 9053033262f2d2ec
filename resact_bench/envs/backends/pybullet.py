"""PyBullet backend: small pixel tasks of our own on pybullet's bundled models, rendered on the CPU.

Frames come from ``getCameraImage`` with ``ER_TINY_RENDERER`` in a ``p.DIRECT`` client: no OpenGL, no display. Each env
owns its own physics client (``BulletClient``), so several live in one process. ``pybullet_envs`` is not used (it
needs the old ``gym``). Tasks (``env`` in the table kwargs):

- ``half_cheetah_run`` (locomotion): the planar cheetah of ``pybullet_data/mjcf/half_cheetah.xml`` (the model of
  Gym's and dm_control's cheetah), with dm_control's cheetah-run reward ``clip(v_x / 10, 0, 1)`` per step
  (``v_x``: forward speed of the torso, m/s). Actions: six joint torques in [-1, 1] times the MJCF gears
  (120, 90, 60, 120, 60, 30 N m); the MJCF joint springs and dampers are applied as torques (pybullet would ignore
  the springs). One step is 0.01 s (two 0.005 s physics steps). Never terminates. Camera ``side``: tracks the torso
  from the side over a checkered floor.
- ``panda_reach`` (manipulation): a Franka Panda moves its gripper to a red target drawn uniformly in a box in front
  of it. Actions ``[dx, dy, dz]`` in [-1, 1]: the commanded gripper position moves by up to ``0.02`` m per step
  (clipped to the workspace), tracked by inverse kinematics and joint position control (ten 1/240 s physics steps
  per step). Reward ``1 - tanh(5 d)`` per step, ``d`` the gripper-target distance in m; ``info["success"]`` when
  ``d < 0.05``. Never terminates. Camera ``front``.
- ``panda_push`` (manipulation): the same arm pushes a 5 cm cube to a green goal on the floor. Reward
  ``(1 - tanh(5 d_cube_goal)) / 2 + (1 - tanh(5 d_gripper_cube)) / 2`` per step; success when
  ``d_cube_goal < 0.05``. Never terminates. Camera ``front``.

Seeding: ``reset(seed=s)`` re-seeds the generator that draws the initial state (targets, cube, joint noise); the
simulation is restored from a saved state (``restoreState``, contact caches included), so one seed gives one episode.
Meta-data for the registry: ``info["success"]`` (manipulation) feeds ``SuccessMetric``. ``image_size`` is at most
``MAX_IMAGE_SIZE`` (512).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pybullet
import pybullet_data
from gymnasium import spaces
from pybullet_utils.bullet_client import BulletClient

from resact_bench.envs.backends import check_image_size
from resact_bench.envs.backends.metrics import SuccessMetric
from resact_bench.errors import InvalidOverrideError

EPISODE_METRICS = SuccessMetric  # placed above the time limit by resact_bench.make

__all__ = [
    "MAX_IMAGE_SIZE",
    "TASKS",
    "BulletPixelEnv",
    "HalfCheetahRun",
    "PandaReach",
    "PandaPush",
    "make_env",
]


MAX_IMAGE_SIZE = 512
"""Largest ``image_size``: the tiny renderer draws on the CPU, at a cost that grows with the pixels, and a frame is
drawn every agent step (``benchmarks/README.md``, "Figures behind the code's choices", has the costs)."""


class BulletPixelEnv(gym.Env):
    """Base: a ``p.DIRECT`` client of its own, a saved start state, and tiny-renderer frames from one camera.

    Subclasses set ``CAMERAS`` (name -> ``_view()`` arguments), build the scene in ``_build()``, draw the episode's
    initial state in ``_randomize()``, and define ``_apply(action)``, ``_reward()``, ``_observation()``.
    """

    metadata = {"render_modes": ["rgb_array"]}
    CAMERAS: dict[str, dict[str, Any]] = {}

    def __init__(self, image_size: int = 84, camera: str | None = None, render_mode: str | None = "rgb_array"):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"{type(self).__name__}: render_mode must be 'rgb_array' or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.image_size = int(image_size)
        self.camera = camera or next(iter(self.CAMERAS))
        if self.camera not in self.CAMERAS:
            raise ValueError(f"{type(self).__name__}: camera must be one of {list(self.CAMERAS)}, got {camera!r}")
        self.client = BulletClient(connection_mode=pybullet.DIRECT)
        self.client.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.client.setGravity(0, 0, -9.81)
        self._build()
        self._start = self.client.saveState()
        self._projection = self.client.computeProjectionMatrixFOV(
            fov=self.CAMERAS[self.camera].get("fov", 60.0), aspect=1.0, nearVal=0.05, farVal=20.0
        )

    # -- to define in subclasses
    def _build(self) -> None:
        raise NotImplementedError

    def _randomize(self) -> None:
        raise NotImplementedError

    def _apply(self, action: np.ndarray) -> None:
        raise NotImplementedError

    def _reward(self) -> tuple[float, dict[str, Any]]:
        raise NotImplementedError

    def _observation(self) -> np.ndarray:
        raise NotImplementedError

    def _camera_target(self) -> np.ndarray:
        return np.asarray(self.CAMERAS[self.camera]["target"], np.float64)

    # -- Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.client.restoreState(self._start)
        self._randomize()
        return self._observation(), {}

    def step(self, action):
        action = np.clip(np.asarray(action, np.float64), self.action_space.low, self.action_space.high)
        self._apply(action)
        reward, info = self._reward()
        return self._observation(), float(reward), False, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        cam = self.CAMERAS[self.camera]
        target = self._camera_target()
        view = self.client.computeViewMatrix(
            cameraEyePosition=target + np.asarray(cam["offset"]), cameraTargetPosition=target, cameraUpVector=[0, 0, 1]
        )
        size = self.image_size
        _, _, rgba, _, _ = self.client.getCameraImage(
            size, size, view, self._projection, renderer=pybullet.ER_TINY_RENDERER
        )
        return np.asarray(rgba, np.uint8).reshape(size, size, 4)[..., :3].copy()  # row 0 is the top

    def close(self) -> None:
        if getattr(self, "client", None) is not None:
            self.client.disconnect()
            self.client = None


class HalfCheetahRun(BulletPixelEnv):
    """Run forward fast: dm_control's cheetah-run reward on pybullet's planar MJCF cheetah (see the module doc)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}
    CAMERAS = {"side": {"offset": [0.0, -2.2, 0.25], "target": [0.0, 0.0, 0.35], "fov": 60.0}}
    GEARS = np.array([120.0, 90.0, 60.0, 120.0, 60.0, 30.0])  # N m at |action| = 1 (MJCF motor gears)
    STIFFNESS = np.array([240.0, 180.0, 120.0, 180.0, 120.0, 60.0])  # N m / rad (MJCF joint springs, at 0 rad)
    DAMPING = np.array([6.0, 4.5, 3.0, 4.5, 3.0, 1.5])  # N m s / rad (MJCF joint dampers)
    RUN_SPEED = 10.0  # m/s at which the reward saturates (dm_control's _RUN_SPEED)
    PHYSICS_DT, SUBSTEPS = 0.005, 2  # one env step = 0.01 s, dm_control's cheetah timestep
    JOINT_NOISE = 0.1  # rad, uniform noise on the leg joints at reset

    def __init__(self, image_size: int = 84, camera: str | None = None, render_mode: str | None = "rgb_array"):
        super().__init__(image_size, camera, render_mode)
        self.action_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (18,), np.float64)

    def _build(self) -> None:
        c = self.client
        c.setTimeStep(self.PHYSICS_DT)
        c.loadURDF("plane.urdf")
        self.body = c.loadMJCF("mjcf/half_cheetah.xml")[0]
        names = {c.getJointInfo(self.body, j)[1].decode(): j for j in range(c.getNumJoints(self.body))}
        self.root = [names[n] for n in ("ignorex", "ignorez", "ignorey")]  # x slide, z slide, pitch hinge
        self.legs = [names[n] for n in ("bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot")]
        for j in self.root + self.legs:  # free joints: no default velocity motors, no built-in damping
            c.setJointMotorControl2(self.body, j, pybullet.VELOCITY_CONTROL, force=0.0)
            c.changeDynamics(self.body, j, jointDamping=0.0, linearDamping=0.0, angularDamping=0.0)
        for _ in range(100):  # let it land on its feet before saving the start state
            self._torques(np.zeros(6))
            c.stepSimulation()

    def _randomize(self) -> None:
        noise = self.np_random.uniform(-self.JOINT_NOISE, self.JOINT_NOISE, len(self.legs))
        for j, q in zip(self.legs, noise):
            self.client.resetJointState(self.body, j, self.client.getJointState(self.body, j)[0] + q, 0.0)

    def _torques(self, action: np.ndarray) -> None:
        states = self.client.getJointStates(self.body, self.legs)
        q, qd = np.array([s[0] for s in states]), np.array([s[1] for s in states])
        tau = self.GEARS * action - self.STIFFNESS * q - self.DAMPING * qd
        self.client.setJointMotorControlArray(self.body, self.legs, pybullet.TORQUE_CONTROL, forces=tau.tolist())

    def _apply(self, action: np.ndarray) -> None:
        for _ in range(self.SUBSTEPS):
            self._torques(action)
            self.client.stepSimulation()

    def _reward(self) -> tuple[float, dict[str, Any]]:
        speed = self.client.getJointState(self.body, self.root[0])[1]
        return float(np.clip(speed / self.RUN_SPEED, 0.0, 1.0)), {"speed": speed}

    def _observation(self) -> np.ndarray:
        states = self.client.getJointStates(self.body, self.root + self.legs)
        return np.array([s[0] for s in states] + [s[1] for s in states], np.float64)

    def _camera_target(self) -> np.ndarray:
        x = self.client.getJointState(self.body, self.root[0])[0]
        return np.asarray(self.CAMERAS[self.camera]["target"], np.float64) + [x, 0.0, 0.0]


class _PandaTask(BulletPixelEnv):
    """A Franka Panda on the floor, its gripper pointing down, moved by commanded-position deltas (see module doc)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 24}
    CAMERAS = {"front": {"offset": [0.85, 0.8, 0.5], "target": [0.45, 0.0, 0.22], "fov": 55.0}}
    EE_LINK = 11  # panda_grasptarget: between the fingertips
    ARM = list(range(7))
    HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]  # rad, the Panda's "ready" pose: gripper at (0.31, 0, 0.49) m
    FORCES = [87.0] * 4 + [12.0] * 3  # N m, the Panda's joint torque limits
    STEP_M = 0.02  # m of commanded gripper motion at |action| = 1
    WORKSPACE = (np.array([0.3, -0.3, 0.02]), np.array([0.7, 0.3, 0.5]))  # m, box the command is clipped to
    SUBSTEPS = 10  # 1/240 s physics steps per env step (24 Hz control)
    SUCCESS_M = 0.05

    def __init__(self, image_size: int = 84, camera: str | None = None, render_mode: str | None = "rgb_array"):
        super().__init__(image_size, camera, render_mode)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (9,), np.float64)

    def _marker(self, shape: int, rgba, **size) -> int:
        visual = self.client.createVisualShape(shape, rgbaColor=rgba, **size)
        return self.client.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=visual)

    def _build(self) -> None:
        c = self.client
        c.setTimeStep(1 / 240)
        c.loadURDF("plane.urdf")
        self.robot = c.loadURDF("franka_panda/panda.urdf", useFixedBase=True)
        for j, q in zip(self.ARM, self.HOME):
            c.resetJointState(self.robot, j, q)
        for finger in (9, 10):  # closed fingers, held there
            c.resetJointState(self.robot, finger, 0.0)
            c.setJointMotorControl2(self.robot, finger, pybullet.POSITION_CONTROL, targetPosition=0.0, force=20.0)
        movable = self.ARM + [9, 10]  # the joints inverse kinematics solves for
        self._lower = [c.getJointInfo(self.robot, j)[8] for j in movable]
        self._upper = [c.getJointInfo(self.robot, j)[9] for j in movable]
        self._down = c.getQuaternionFromEuler([np.pi, 0.0, 0.0])
        self._build_objects()

    def _build_objects(self) -> None:
        raise NotImplementedError

    def _ee(self) -> np.ndarray:
        return np.array(self.client.getLinkState(self.robot, self.EE_LINK, computeForwardKinematics=1)[0])

    def _randomize(self) -> None:
        self._command = self._ee()
        self._hold()

    def _hold(self) -> None:
        joints = self.client.calculateInverseKinematics(
            self.robot,
            self.EE_LINK,
            self._command.tolist(),
            self._down,
            maxNumIterations=50,
            lowerLimits=self._lower,
            upperLimits=self._upper,
            jointRanges=[u - lo for lo, u in zip(self._lower, self._upper)],
            restPoses=self.HOME + [0.0, 0.0],
        )
        self.client.setJointMotorControlArray(
            self.robot, self.ARM, pybullet.POSITION_CONTROL, targetPositions=list(joints[:7]), forces=self.FORCES
        )

    def _apply(self, action: np.ndarray) -> None:
        self._command = np.clip(self._command + self.STEP_M * action, *self.WORKSPACE)
        self._hold()
        for _ in range(self.SUBSTEPS):
            self.client.stepSimulation()


class PandaReach(_PandaTask):
    """Move the gripper to a red target (see the module doc)."""

    TARGET_BOX = (np.array([0.35, -0.25, 0.05]), np.array([0.65, 0.25, 0.4]))  # m

    def _build_objects(self) -> None:
        self.target = self._marker(pybullet.GEOM_SPHERE, [0.9, 0.1, 0.1, 1.0], radius=0.03)

    def _randomize(self) -> None:
        self._goal = self.np_random.uniform(*self.TARGET_BOX)
        self.client.resetBasePositionAndOrientation(self.target, self._goal.tolist(), [0, 0, 0, 1])
        super()._randomize()

    def _reward(self) -> tuple[float, dict[str, Any]]:
        distance = float(np.linalg.norm(self._ee() - self._goal))
        return 1.0 - np.tanh(5.0 * distance), {"distance": distance, "success": distance < self.SUCCESS_M}

    def _observation(self) -> np.ndarray:
        return np.concatenate([self._ee(), self._goal, self._command])


class PandaPush(_PandaTask):
    """Push a 5 cm cube to a green goal on the floor (see the module doc)."""

    CUBE_BOX = (np.array([0.4, -0.15]), np.array([0.6, 0.15]))  # m, cube start (x, y)
    GOAL_BOX = (np.array([0.35, -0.25]), np.array([0.65, 0.25]))  # m, goal (x, y), at least 0.1 m from the cube
    CUBE_Z = 0.025

    def __init__(self, image_size: int = 84, camera: str | None = None, render_mode: str | None = "rgb_array"):
        super().__init__(image_size, camera, render_mode)
        self.observation_space = spaces.Box(-np.inf, np.inf, (12,), np.float64)

    def _build_objects(self) -> None:
        self.goal_marker = self._marker(pybullet.GEOM_CYLINDER, [0.1, 0.8, 0.2, 1.0], radius=0.05, length=0.002)
        self.cube = self.client.loadURDF("cube_small.urdf", [0.5, 0.0, self.CUBE_Z])
        self.client.changeVisualShape(self.cube, -1, rgbaColor=[0.9, 0.4, 0.1, 1.0], textureUniqueId=-1)

    def _randomize(self) -> None:
        cube = self.np_random.uniform(*self.CUBE_BOX)
        goal = self.np_random.uniform(*self.GOAL_BOX)
        while np.linalg.norm(goal - cube) < 0.1:
            goal = self.np_random.uniform(*self.GOAL_BOX)
        self._goal = np.array([*goal, self.CUBE_Z])
        self.client.resetBasePositionAndOrientation(self.goal_marker, [*goal, 0.001], [0, 0, 0, 1])
        self.client.resetBasePositionAndOrientation(self.cube, [*cube, self.CUBE_Z], [0, 0, 0, 1])
        super()._randomize()

    def _cube(self) -> np.ndarray:
        return np.array(self.client.getBasePositionAndOrientation(self.cube)[0])

    def _reward(self) -> tuple[float, dict[str, Any]]:
        to_goal = float(np.linalg.norm(self._cube()[:2] - self._goal[:2]))
        to_cube = float(np.linalg.norm(self._ee() - self._cube()))
        reward = 0.5 * (1.0 - np.tanh(5.0 * to_goal)) + 0.5 * (1.0 - np.tanh(5.0 * to_cube))
        return reward, {"distance": to_goal, "success": to_goal < self.SUCCESS_M}

    def _observation(self) -> np.ndarray:
        return np.concatenate([self._ee(), self._cube(), self._goal, self._command])


TASKS: dict[str, type[BulletPixelEnv]] = {
    "half_cheetah_run": HalfCheetahRun,
    "panda_reach": PandaReach,
    "panda_push": PandaPush,
}
"""Table ``env`` name -> env class."""


def make_env(spec) -> gym.Env:
    """The PyBullet task ``spec.kwargs['env']`` rendering ``spec.image_size`` squares from ``spec.camera``."""
    unknown = set(spec.kwargs) - {"env"}
    if unknown or spec.kwargs.get("env") not in TASKS:
        raise InvalidOverrideError(
            f"task {spec.name}: pybullet kwargs take one key, env, one of {list(TASKS)}; got {dict(spec.kwargs)}"
        )
    check_image_size(spec, MAX_IMAGE_SIZE, "the tiny renderer draws each frame on the CPU, 2.6 s at 1024 px")
    cls = TASKS[spec.kwargs["env"]]
    names = list(cls.CAMERAS)
    camera = names[spec.camera] if isinstance(spec.camera, int) and 0 <= spec.camera < len(names) else spec.camera
    if camera not in names:
        raise InvalidOverrideError(
            f"task {spec.name}: camera {spec.camera!r} does not exist for {spec.kwargs['env']}: use one of {names} "
            f"or an id in 0..{len(names) - 1}"
        )
    return cls(image_size=spec.image_size, camera=camera)
