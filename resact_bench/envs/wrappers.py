"""Gymnasium wrappers that turn a simulator into a pixel task, one concern each.

- ``EnvStepCounter``: puts simulator-step counts in ``info`` (``env_steps`` of this call, ``episode_env_steps``).
- ``NormalizeAction``: exposes a float32 action space in [-1, 1], mapped affinely onto the simulator's bounds.
- ``ActionRepeat``: repeats each action, sums the rewards, stops early when the episode ends.
- ``PixelObservation``: replaces the observation with the rendered frame, uint8 and channel-first.
- ``PreviousStep``: adds the previous observation o_{t-1} and previous action a_{t-1} to the observation (ResAct).
- ``CheckAction``: refuses actions of the wrong shape or type, or with NaN or infinity, before the simulator sees them.
- ``EnforceStepOrder``: refuses ``step()`` before ``reset()``, after the episode ended, and after ``close()``.

The registry composes them (see ``resact_bench.envs.registry.make``); each also works on its own on any Gymnasium env.
Frame stacking is Gymnasium's ``FrameStackObservation`` followed by ``ReshapeObservation``.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from resact_bench.errors import ClosedEnvError, InvalidActionError, ResetNeededError

__all__ = [
    "EnvStepCounter",
    "NormalizeAction",
    "ActionRepeat",
    "PixelObservation",
    "PreviousStep",
    "CheckAction",
    "EnforceStepOrder",
]


def _require_box(space: gym.Space, what: str, wrapper: str) -> spaces.Box:
    if not isinstance(space, spaces.Box):
        raise TypeError(f"{wrapper} needs a Box {what} space, got {space!r}")
    return space


class EnvStepCounter(gym.Wrapper):
    """Count simulator steps, so budgets can always be stated in environment steps.

    Place it directly above the simulator (below ``ActionRepeat``): every simulator step then counts once.
    ``info`` of ``reset`` and ``step`` gets

    - ``env_steps``: simulator steps this call took (0 at reset; after ``ActionRepeat``, the repeat, or fewer when the
      episode ended inside it). A training loop adds it up: ``total += info["env_steps"]``.
    - ``episode_env_steps``: simulator steps in the current episode so far.

    The count since the env was created is the attribute ``total_env_steps``
    (``env.get_wrapper_attr("total_env_steps")`` from above). It stays out of ``info`` so that two episodes with the
    same seed give the same ``info``, as Gymnasium's ``check_env`` requires.

    Example:
        >>> import gymnasium as gym
        >>> env = EnvStepCounter(gym.make("Pendulum-v1"))
        >>> _, info = env.reset(seed=0)
        >>> info["env_steps"], info["episode_env_steps"]
        (0, 0)
        >>> _ = env.step(env.action_space.sample()); _, _, _, _, info = env.step(env.action_space.sample())
        >>> info["env_steps"], info["episode_env_steps"], env.total_env_steps
        (1, 2, 2)
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.total_env_steps = 0
        self.episode_env_steps = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.episode_env_steps = 0
        return obs, {**info, "env_steps": 0, "episode_env_steps": 0}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.total_env_steps += 1
        self.episode_env_steps += 1
        info = {**info, "env_steps": 1, "episode_env_steps": self.episode_env_steps}
        return obs, reward, terminated, truncated, info


class NormalizeAction(gym.ActionWrapper):
    """Expose ``Box(-1, 1, float32)`` actions, mapped affinely onto the wrapped env's finite bounds.

    Finite actions outside [-1, 1] are clipped first, so a policy can never drive the simulator out of its range
    (NaN and infinity have no place to be clipped to: ``CheckAction`` refuses them above this wrapper).
    Unlike Gymnasium's ``RescaleAction`` the new space is float32 whatever the simulator's dtype, as the agents emit.
    """

    def __init__(self, env: gym.Env):
        space = _require_box(env.action_space, "action", "NormalizeAction")
        if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise ValueError(f"NormalizeAction needs finite action bounds, got low={space.low}, high={space.high}")
        super().__init__(env)
        self._low = space.low.astype(np.float64)
        self._scale = (space.high.astype(np.float64) - self._low) / 2.0
        self._dtype = space.dtype
        self.action_space = spaces.Box(-1.0, 1.0, space.shape, np.float32)

    def action(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        return (self._low + (action + 1.0) * self._scale).astype(self._dtype)


class ActionRepeat(gym.Wrapper):
    """Repeat each action ``repeat`` times and sum the rewards (RAD/CURL/DrQ convention).

    The episode may end inside the repeat: then the loop stops there and the flags and ``info`` of that step are
    returned. ``info`` is the last simulator step's, except ``env_steps`` (from ``EnvStepCounter`` below), which is
    summed over the repeat so it still says how many simulator steps the call took.
    """

    def __init__(self, env: gym.Env, repeat: int):
        if isinstance(repeat, bool) or not isinstance(repeat, (int, np.integer)) or repeat < 1:
            raise ValueError(f"ActionRepeat: repeat must be an int >= 1, got {repeat!r}")
        super().__init__(env)
        self.repeat = int(repeat)

    def step(self, action):
        total_reward, env_steps = 0.0, 0
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total_reward += float(reward)
            env_steps += info.get("env_steps", 1)
            if terminated or truncated:
                break
        if "env_steps" in info:
            info = {**info, "env_steps": env_steps}
        return obs, total_reward, terminated, truncated, info


class PixelObservation(gym.ObservationWrapper):
    """Replace the observation with ``env.render()``, as uint8 channel-first ``(3, H, W)``.

    The wrapped env must have ``render_mode="rgb_array"`` and render ``(height, width, 3)`` frames. Placed above
    ``ActionRepeat`` it renders once per agent step, the only frame the agent sees. A frame that is entirely black at
    reset usually means a broken GL context (a lost EGL context, or the SDL dummy driver): it warns.
    """

    def __init__(self, env: gym.Env, height: int, width: int):
        if env.render_mode != "rgb_array":
            raise ValueError(
                f"PixelObservation needs an env made with render_mode='rgb_array', got render_mode={env.render_mode!r}"
            )
        for name, value in (("height", height), ("width", width)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"PixelObservation: {name} must be an int >= 1, got {value!r}")
        super().__init__(env)
        self._shape = (int(height), int(width), 3)
        self.observation_space = spaces.Box(0, 255, (3, int(height), int(width)), np.uint8)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = super().reset(seed=seed, options=options)
        if not obs.any():
            gym.logger.warn(
                "PixelObservation: the first frame after reset is entirely black; the renderer may have lost its "
                "GL context (try MUJOCO_GL=egl or osmesa, and do not set SDL_VIDEODRIVER=dummy for pygame renderers)"
            )
        return obs, info

    def observation(self, observation):
        frame = self.env.render()
        if frame is None or np.shape(frame) != self._shape:
            raise ValueError(
                f"PixelObservation: render() returned {None if frame is None else np.shape(frame)}, "
                f"expected an array of shape {self._shape}"
            )
        return np.ascontiguousarray(np.asarray(frame, dtype=np.uint8).transpose(2, 0, 1))


class PreviousStep(gym.Wrapper):
    """Add the previous observation and the previous action to the observation, as ResAct's agents need them.

    Observation space: ``Dict(pixels=S, prev_pixels=S, prev_action=Box(A))`` where ``S`` is the wrapped env's image
    (any ``Box``) observation space and ``A`` the action shape. ``prev_action`` is float32.

    - At reset, and so after every episode boundary, ``prev_pixels`` and ``prev_action`` are zeros (as the official
      ResAct code does), not copies of the reset observation.
    - After step t, ``prev_pixels`` is the ``pixels`` returned at step t-1 (a copy, never a view of it) and
      ``prev_action`` the action just executed, clipped to the action bounds.

    It pairs with a frame stack below it (``FrameStackObservation``), so ``prev_pixels`` is the previous *stack*.
    The replay buffer (``resact_bench.replay.buffer``) rebuilds the same fields by index instead of storing them.

    Example:
        >>> import gymnasium as gym, numpy as np
        >>> class Counter(gym.Env):  # the observation is a 1x2x2 image filled with the step number
        ...     observation_space = gym.spaces.Box(0, 255, (1, 2, 2), np.uint8)
        ...     action_space = gym.spaces.Box(-1, 1, (1,), np.float32)
        ...     def reset(self, *, seed=None, options=None):
        ...         self.t = 1
        ...         return np.full((1, 2, 2), self.t, np.uint8), {}
        ...     def step(self, action):
        ...         self.t += 1
        ...         return np.full((1, 2, 2), self.t, np.uint8), 0.0, False, False, {}
        >>> env = PreviousStep(Counter())
        >>> obs, _ = env.reset()
        >>> int(obs["pixels"].max()), int(obs["prev_pixels"].max()), obs["prev_action"]
        (1, 0, array([0.], dtype=float32))
        >>> obs, *_ = env.step(np.array([0.5], np.float32))
        >>> int(obs["pixels"].max()), int(obs["prev_pixels"].max()), obs["prev_action"]
        (2, 1, array([0.5], dtype=float32))
    """

    def __init__(self, env: gym.Env):
        obs_space = _require_box(env.observation_space, "observation", "PreviousStep")
        act_space = _require_box(env.action_space, "action", "PreviousStep")
        super().__init__(env)
        self._act_low, self._act_high = act_space.low, act_space.high
        # zeros must lie in the space (they are the "no previous action" value).
        prev_action_space = spaces.Box(
            np.minimum(act_space.low, 0).astype(np.float32),
            np.maximum(act_space.high, 0).astype(np.float32),
            act_space.shape,
            np.float32,
        )
        prev_pixels_space = spaces.Box(
            np.minimum(obs_space.low, 0), np.maximum(obs_space.high, 0), obs_space.shape, obs_space.dtype
        )
        self.observation_space = spaces.Dict(
            {"pixels": obs_space, "prev_pixels": prev_pixels_space, "prev_action": prev_action_space}
        )
        self._pixels: np.ndarray | None = None

    def _observation(self, pixels, prev_pixels, prev_action) -> dict[str, np.ndarray]:
        self._pixels = np.array(pixels, copy=True)
        return {"pixels": pixels, "prev_pixels": prev_pixels, "prev_action": prev_action}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        prev_pixels = np.zeros_like(obs)
        prev_action = np.zeros(self.observation_space["prev_action"].shape, np.float32)
        return self._observation(obs, prev_pixels, prev_action), info

    def step(self, action) -> tuple[dict[str, np.ndarray], SupportsFloat, bool, bool, dict[str, Any]]:
        if self._pixels is None:
            raise gym.error.ResetNeeded("PreviousStep: call reset() before step()")
        prev_pixels = self._pixels
        prev_action = np.clip(np.asarray(action, np.float32), self._act_low, self._act_high).astype(np.float32)
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._observation(obs, prev_pixels, prev_action), reward, terminated, truncated, info


class CheckAction(gym.Wrapper):
    """Refuse an action that is not a finite real array of the action space's shape, before the simulator sees it.

    A simulator handed NaN fails in its own way, or not at all: inverse kinematics that never returns, rewards that
    stay NaN for the rest of the episode, physics that diverge silently; an action of shape ``(1,)`` or a scalar is
    broadcast to every actuator by NumPy. This wrapper raises ``InvalidActionError`` (a ``ValueError``) naming the
    action space and what was given instead. A valid action goes on unchanged (the same object: no copy, no cast).
    Finite values outside the bounds are valid: ``NormalizeAction`` clips them, as before.

    Example:
        >>> import gymnasium as gym, numpy as np
        >>> env = CheckAction(gym.make("Pendulum-v1"))
        >>> _ = env.reset(seed=0)
        >>> env.step(np.array([np.nan], np.float32))  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        resact_bench.errors.InvalidActionError: action [nan] is not valid for Box(-2.0, 2.0, (1,), float32): it ...
    """

    def __init__(self, env: gym.Env):
        self._space = _require_box(env.action_space, "action", "CheckAction")
        super().__init__(env)

    def _refuse(self, action: Any, why: str) -> InvalidActionError:
        text = np.array2string(action, threshold=8) if isinstance(action, np.ndarray) else repr(action)
        return InvalidActionError(
            f"action {text[:200]} is not valid for {self._space}: {why}; nothing was sent to the simulator"
        )

    def step(self, action):
        try:
            array = np.asarray(action)
        except (TypeError, ValueError) as err:  # ragged lists and the like
            raise self._refuse(action, f"it is not an array ({err})") from None
        if array.dtype.kind not in "fiu":
            raise self._refuse(action, f"it is of dtype {array.dtype}, not real numbers")
        if array.shape != self._space.shape:
            raise self._refuse(action, f"its shape is {array.shape}, the space's is {self._space.shape}")
        finite = np.isfinite(array)
        if not finite.all():
            where = ", ".join(str(i) for i in np.flatnonzero(~finite.reshape(-1))[:8])
            raise self._refuse(action, f"it holds NaN or infinity (at index {where})")
        return self.env.step(action)


class EnforceStepOrder(gym.Wrapper):
    """``step()`` only inside an episode: after ``reset()``, before the episode ends, never after ``close()``.

    Gymnasium's ``OrderEnforcing`` refuses a step before the first reset; this also refuses a step after the episode
    ended (a time limit would otherwise count on past it, ``episode_env_steps`` 9, 10, 11 of 8) and any call after
    ``close()`` (whose errors would come from deep inside the simulator). Errors: ``ResetNeededError`` (a
    ``gymnasium.error.ResetNeeded``) and ``ClosedEnvError`` (a ``gymnasium.error.ClosedEnvironmentError``). A second
    ``close()`` does nothing.

    Example:
        >>> import gymnasium as gym, numpy as np
        >>> env = EnforceStepOrder(gym.make("Pendulum-v1", max_episode_steps=1))
        >>> _ = env.reset(seed=0); _ = env.step(np.zeros(1, np.float32))
        >>> env.step(np.zeros(1, np.float32))  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        resact_bench.errors.ResetNeededError: step() after the episode ended (truncated=True): call reset() ...
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._refusal: str | None = "step() before the first reset(): call reset() first"  # None: inside an episode
        self._closed = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if self._closed:
            raise ClosedEnvError("reset() after close(): this env is closed; make a new one")
        obs, info = self.env.reset(seed=seed, options=options)
        self._refusal = None
        return obs, info

    def step(self, action):
        if self._closed:
            raise ClosedEnvError("step() after close(): this env is closed; make a new one")
        if self._refusal is not None:
            raise ResetNeededError(self._refusal)
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            flag = "terminated=True" if terminated else "truncated=True"
            self._refusal = f"step() after the episode ended ({flag}): call reset() to start the next one"
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.env.close()
