"""Meta-World v3 backend: one MT1 task (a Sawyer arm, 50 goal/object variants) rendered from a named camera.

Built with ``gym.make("Meta-World/MT1", env_name=..., render_mode="rgb_array", camera_name=..., width, height)``; around
it, small wrappers fix what pixel RL needs:

- Upright frames: the corner cameras' "up" axis points at the floor (their images come out rotated by 180 degrees);
  frames of any camera whose up axis points down at reset are rotated by 180 degrees (both axes reversed: a
  vertical flip alone would mirror the scene left-right).
- The right GL context: before each frame this env's context is made current. Gymnasium's MuJoCo renderer renders into
  whichever context is current, so with two envs in one process frames came from the wrong one, and once one env was
  garbage-collected the others rendered black.
- Seeding: Meta-World ignores ``reset(seed=...)``; here it re-seeds the env's generator, which picks the variant
  (goal and object positions) of the episode among the 50 of MT1, so one seed gives one episode.
- ``info["episode_metrics"] = {"success": 1.0 | 0.0}``: whether ``info["success"]`` held at any step of the episode.
- Not a goal env: ``MetaWorldPixels`` owns the Meta-World env (``.world``, the ``SawyerXYZEnv``) instead of wrapping
  it, so ``env.unwrapped`` is this pixel task, with no ``compute_reward`` for Stable-Baselines3's checker to take for
  the goal-env interface, and a ``spec`` of its own for ``gymnasium.make``.

Table kwargs: ``env_name`` (a v3 name, e.g. ``"reach-v3"``), ``task_set_seed`` (seed of the 50 MT1 variants: part of
the task definition, not of the run; default 0) and ``fast_render`` (default false: shadows off and no multisampling,
faster frames that differ from the default look; an explicit, recorded choice, for smoke tests). Actions are
Meta-World's ``[dx, dy, dz, gripper]`` in [-1, 1] (hand moves up to 1 cm per step). Reward: Meta-World's v2 shaped
reward, in [0, 10] per step. Episodes are ``max_path_length = 500`` steps at most (the table's
``episode_env_steps``); Meta-World never terminates. ``image_size`` is at most ``MAX_IMAGE_SIZE`` (1024).
"""

from __future__ import annotations

import atexit
import difflib
import weakref
from typing import Any

from resact_bench.envs.rendering import ensure_mujoco_gl

ensure_mujoco_gl()

import gymnasium as gym  # noqa: E402
import metaworld  # noqa: E402,F401  (registers the Meta-World/ ids)
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from resact_bench.envs.backends import check_image_size, mark_gl_rendered, refuse_fork_after_gl_render  # noqa: E402
from resact_bench.envs.backends.metrics import SuccessMetric  # noqa: E402
from resact_bench.errors import InvalidOverrideError  # noqa: E402

EPISODE_METRICS = SuccessMetric  # placed above the time limit by resact_bench.make

__all__ = ["ENV_NAMES", "MAX_IMAGE_SIZE", "MAX_PATH_LENGTH", "MetaWorldPixels", "make_env"]

ENV_NAMES = tuple(metaworld.MT1.ENV_NAMES)
"""Every Meta-World v3 task name (``reach-v3``, ...)."""

MAX_PATH_LENGTH = 500
"""Meta-World's episode length; its envs refuse to step past it."""

MAX_IMAGE_SIZE = 1024
"""Largest ``image_size``: MuJoCo renders larger frames, but at seconds per step on a CPU renderer, far past what pixel
RL uses (64-128 px). ``benchmarks/README.md``, "Figures behind the code's choices", has the costs (and
``fast_render``'s)."""

_KWARGS = {"env_name": None, "task_set_seed": 0, "fast_render": False}


class MetaWorldPixels(gym.Env):
    """A Meta-World env as a pixel task: upright frames from its own GL context, ``reset(seed=s)`` that replays the same
    episode. It owns the env rather than wrapping it (``env.unwrapped`` is this, not a goal env; module docstring).

    ``env``: the env of ``gym.make("Meta-World/MT1", ...)``; ``world`` is its ``SawyerXYZEnv`` (model, data, state).
    ``rotate_frames``: rotate each frame by 180 degrees (cameras whose up axis points down).
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, env: gym.Env, rotate_frames: bool):
        self.env = env
        self.world = env.unwrapped
        self.rotate_frames = bool(rotate_frames)
        self.action_space = env.action_space
        self.observation_space = env.observation_space
        self.render_mode = "rgb_array"
        self.metadata = {**self.metadata, "render_fps": env.metadata.get("render_fps")}
        self._frees_at_exit = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)  # this env's own generator, which Gymnasium's checker looks for; Meta-World's:
        if seed is not None:
            # SawyerXYZEnv.seed re-seeds np_random (the variant picker) and the spaces; its reset ignores `seed`
            self.world.seed(seed)
        return self.env.reset(options=options)

    def step(self, action):
        return self.env.step(action)

    def render(self):
        mark_gl_rendered()
        viewer = self.world.mujoco_renderer.viewer
        if viewer is not None:
            viewer.make_context_current()
        frame = self.env.render()
        if not self._frees_at_exit:
            # MuJoCo terminates the EGL display at exit (an atexit hook made with the first context); renderers
            # garbage-collected after it raise EGLError tracebacks. Hooks run last-in first-out: free ours first.
            atexit.register(_free_renderer, weakref.ref(self))
            self._frees_at_exit = True
        return np.ascontiguousarray(frame[::-1, ::-1]) if self.rotate_frames else frame

    def close(self) -> None:
        self.env.close()


def _free_renderer(ref: weakref.ref) -> None:
    env = ref()
    if env is not None:
        env.world.mujoco_renderer.close()


def _camera_up_points_down(model, data, camera_id: int) -> bool:
    """Whether the camera's image "up" axis (its frame's y axis, a column of cam_xmat) points below the horizon."""
    return float(data.cam_xmat[camera_id].reshape(3, 3)[2, 1]) < 0.0


def _check_kwargs(spec) -> dict[str, Any]:
    unknown = set(spec.kwargs) - set(_KWARGS)
    if unknown:
        raise InvalidOverrideError(
            f"task {spec.name}: unknown metaworld kwargs {sorted(unknown)}; allowed: env_name (required), "
            "task_set_seed (default 0), fast_render (default false)"
        )
    kw = {**_KWARGS, **spec.kwargs}
    name = kw["env_name"]
    if name not in ENV_NAMES:
        close = difflib.get_close_matches(str(name), ENV_NAMES, n=3, cutoff=0.6)
        hint = f" Did you mean: {', '.join(close)}?" if close else ""
        raise InvalidOverrideError(
            f"task {spec.name}: {name!r} is not a Meta-World v3 task name.{hint} "
            "All names: resact_bench.envs.backends.metaworld.ENV_NAMES"
        )
    seed = kw["task_set_seed"]
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InvalidOverrideError(f"task {spec.name}: metaworld kwarg task_set_seed must be an int >= 0, got {seed!r}")
    if not isinstance(kw["fast_render"], bool):
        raise InvalidOverrideError(
            f"task {spec.name}: metaworld kwarg fast_render must be true or false, got {kw['fast_render']!r}"
        )
    if spec.episode_env_steps > MAX_PATH_LENGTH:
        raise InvalidOverrideError(
            f"task {spec.name}: episode_env_steps must be <= {MAX_PATH_LENGTH} (Meta-World's max_path_length), "
            f"got {spec.episode_env_steps}"
        )
    return kw


def make_env(spec) -> gym.Env:
    """Meta-World task ``spec.kwargs['env_name']`` rendering ``spec.image_size`` squares from ``spec.camera``."""
    kw = _check_kwargs(spec)
    check_image_size(spec, MAX_IMAGE_SIZE, "larger frames cost seconds per step")
    refuse_fork_after_gl_render(spec)
    size = spec.image_size
    camera = {"camera_id": spec.camera} if isinstance(spec.camera, int) else {"camera_name": spec.camera}
    env = gym.make(
        "Meta-World/MT1",
        env_name=kw["env_name"],
        seed=kw["task_set_seed"],
        render_mode="rgb_array",
        width=size,
        height=size,
        disable_env_checker=True,
        **camera,
    )
    model, data = env.unwrapped.model, env.unwrapped.data
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
    camera_id = (
        spec.camera if isinstance(spec.camera, int) else (names.index(spec.camera) if spec.camera in names else -1)
    )
    if not 0 <= camera_id < model.ncam:
        env.close()
        raise InvalidOverrideError(
            f"task {spec.name}: camera {spec.camera!r} does not exist in Meta-World; use one of {names} "
            f"or an id in 0..{model.ncam - 1}"
        )
    if kw["fast_render"]:
        # read when the GL context is made, at the first frame: no shadow map, no multisampling
        model.vis.quality.shadowsize = 0
        model.vis.quality.offsamples = 0
        model.light_castshadow[:] = 0
    env.reset()
    env = MetaWorldPixels(env, rotate_frames=_camera_up_points_down(model, data, camera_id))
    return env
