"""Policy evaluation on a separate environment, with the paper's Mean Action Distance.

- ``evaluate``: run full episodes of a deterministic policy, seeding episode ``i`` with ``seed + i``.
- ``evaluate_vector``: the same episodes, run several at a time on a vector env with the policy called on a batch.
- ``make_eval_env``: an agent's evaluation env, one env or ``num_envs`` of them in subprocesses (``--eval-envs``);
  ``eval_envs_problems``: what it refuses, for ``validate`` to refuse the flags before any env is built.
- ``EvalResult``: returns, their mean and standard deviation, MAD, episode lengths, task metrics, wall time.
- ``mean_action_distance``: mean Euclidean distance between adjacent actions of one episode.

Why here: the protocol (separate env, policy mean, N episodes, MAD, the env's task metrics) is stated once for all
agents, instead of eight times with room to drift. The agent builds the evaluation env with ``rb.make`` and its own
seed (the agents use ``seed + 10_000``), never the training env (DrQ-v2 evaluates on the training seed).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv

__all__ = ["EvalResult", "eval_envs_problems", "evaluate", "evaluate_vector", "make_eval_env", "mean_action_distance"]


@dataclasses.dataclass(frozen=True)
class EvalResult:
    """The outcome of ``evaluate``; per-episode lists are in episode order."""

    returns: list[float]
    """Undiscounted return of each episode."""
    return_mean: float
    return_std: float
    """Population standard deviation (ddof=0) over the episodes."""
    mad_mean: float
    """Mean over episodes of each episode's ``mean_action_distance``; NaN if no episode had two actions."""
    episode_env_steps: list[int]
    """Simulator steps (action repeat included) of each episode, from ``info["episode_env_steps"]``."""
    metrics: dict[str, float]
    """Each key of ``info["episode_metrics"]`` (reported at episode ends), averaged over the episodes reporting it."""
    wall_time_s: float
    """Seconds the whole evaluation took."""

    @property
    def episodes(self) -> int:
        return len(self.returns)


def mean_action_distance(actions: Any) -> float:
    """Mean Euclidean distance between adjacent actions, ``mean_t ||a_{t+1} - a_t||_2`` (the paper's MAD).

    Args:
        actions: ``(T, A)`` array-like, the actions of one episode in order (a ``(T,)`` array is read as ``A = 1``).

    Returns:
        The mean over the ``T - 1`` adjacent pairs; NaN when ``T < 2`` (no pair, so no distance).

    Example:
        >>> mean_action_distance([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0]])  # distances 5 and 0
        2.5
    """
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"actions must have shape (T, A), got {a.shape}")
    if len(a) < 2:
        return math.nan
    return float(np.linalg.norm(np.diff(a, axis=0), axis=1).mean())


def evaluate(policy: Callable[[Any], np.ndarray], env: Any, episodes: int, seed: int) -> EvalResult:
    """Run ``episodes`` full episodes of ``policy`` on ``env``; episode ``i`` starts with ``env.reset(seed=seed + i)``.

    Args:
        policy: Maps one observation (an array, or the ``previous_step`` dict) to one action. It should be the
            deterministic policy (the mean action) and run without gradients; ``evaluate`` calls it as given.
        env: A Gymnasium env that ends its episodes (``rb.make`` envs truncate at the time limit), separate from the
            training env; or a vector env of them (``make_eval_env``), whose sub-envs run the episodes in parallel
            while ``policy`` is called on each of their observations in turn (``evaluate_vector``; the episodes and
            their order are the same).
        episodes: Number of episodes, at least 1.
        seed: Seed of the first episode's reset.

    Returns:
        An ``EvalResult``. ``episode_env_steps`` comes from ``info["episode_env_steps"]`` at the last step; an env that
        does not report it (not made by ``rb.make``) gets its count of ``step()`` calls instead.
    """
    _check_episodes_seed(episodes, seed)
    if isinstance(env, VectorEnv):
        return evaluate_vector(_row_by_row(policy), env, episodes, seed)

    start = time.perf_counter()
    returns, mads, lengths = [], [], []
    metric_values: dict[str, list[float]] = {}
    for i in range(int(episodes)):
        obs, info = env.reset(seed=int(seed) + i)
        actions, episode_return, agent_steps, done = [], 0.0, 0, False
        while not done:
            action = policy(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            actions.append(np.asarray(action, dtype=np.float64).reshape(-1))
            episode_return += float(reward)
            agent_steps += 1
            done = bool(terminated or truncated)
        returns.append(episode_return)
        mads.append(mean_action_distance(np.stack(actions)))
        lengths.append(int(info.get("episode_env_steps", agent_steps)))
        for key, value in info.get("episode_metrics", {}).items():
            metric_values.setdefault(key, []).append(float(value))
    return _result(returns, mads, lengths, metric_values, start)


def _row_by_row(policy: Callable[[Any], Any]) -> Callable[[Any], np.ndarray]:
    """A batch policy that calls a one-observation ``policy`` on each row (of an array, or of a dict of arrays)."""

    def batch_policy(obs: Any) -> np.ndarray:
        if isinstance(obs, dict):
            rows = [{key: value[j] for key, value in obs.items()} for j in range(len(next(iter(obs.values()))))]
        else:
            rows = list(obs)
        return np.stack([np.asarray(policy(row)) for row in rows])

    return batch_policy


def eval_envs_problems(num_envs: int, episodes: int | None = None, record_first_episode: bool = False) -> list[str]:
    """What is wrong with ``num_envs`` evaluation envs, each in the agents' terms (``--eval-envs N: <this>``); empty if
    nothing. One rule for ``make_eval_env``, which refuses them, and ``validate``, which refuses the flags before any
    env is built: ``episodes`` (the episodes per evaluation; None or < 1: not checked here) bounds ``num_envs``, and
    ``record_first_episode`` (``--capture-video``, a GIF of one env's first episode) needs ``num_envs`` 1."""
    if num_envs < 1:
        return ["must be an int >= 1"]
    problems = []
    if episodes is not None and episodes >= 1 and num_envs > episodes:
        problems.append(f"must be between 1 and --eval-episodes ({episodes})")
    if record_first_episode and num_envs > 1:
        problems.append("must be 1 with --capture-video (the GIF is of one env's first episode)")
    return problems


def make_eval_env(
    make_env: Callable[[], gym.Env],
    num_envs: int = 1,
    *,
    episodes: int | None = None,
    record_first_episode: bool = False,
) -> gym.Env | VectorEnv:
    """An agent's evaluation env: ``make_env()`` for ``num_envs`` 1, else an ``AsyncVectorEnv`` of ``num_envs`` of them.

    ``episodes`` (the episodes per evaluation) bounds ``num_envs``; ``record_first_episode`` (the agents'
    ``--capture-video``, a GIF of one env's first episode) needs ``num_envs`` 1. Either violated raises ``ValueError``
    naming the agents' flags (``eval_envs_problems``).

    Each sub-env runs in its own process, started with ``spawn`` (an OpenGL renderer's state does not survive a fork),
    with autoreset off, as ``evaluate_vector`` needs; ``evaluate`` takes either. Rendering is the cost of an
    evaluation on a CPU renderer (``benchmarks/README.md``, "Figures behind the code's choices"), so on a machine
    with spare cores the episodes run about ``num_envs`` times faster. Close it with ``.close()``.
    """
    if isinstance(num_envs, bool) or not isinstance(num_envs, int):
        raise ValueError(f"make_eval_env: num_envs must be an int >= 1, got {type(num_envs).__name__} {num_envs!r}")
    problems = eval_envs_problems(num_envs, episodes, record_first_episode)
    if problems:
        raise ValueError(f"--eval-envs {num_envs}: {'; '.join(problems)}")
    if num_envs == 1:
        return make_env()
    return AsyncVectorEnv([make_env] * num_envs, autoreset_mode=AutoresetMode.DISABLED, context="spawn")


def _check_episodes_seed(episodes: Any, seed: Any) -> None:
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)):
        raise TypeError(f"episodes must be an int >= 1, got {type(episodes).__name__} {episodes!r}")
    if episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__} {seed!r}")


def _result(returns, mads, lengths, metric_values, start) -> EvalResult:
    finite_mads = [m for m in mads if not math.isnan(m)]
    return EvalResult(
        returns=returns,
        return_mean=float(np.mean(returns)),
        return_std=float(np.std(returns)),
        mad_mean=float(np.mean(finite_mads)) if finite_mads else math.nan,
        episode_env_steps=lengths,
        metrics={key: float(np.mean(values)) for key, values in metric_values.items()},
        wall_time_s=time.perf_counter() - start,
    )


def _sub_info(infos: dict[str, Any], j: int) -> dict[str, Any]:
    """Sub-env ``j``'s entries of a vector env's info (Gymnasium's layout: ``infos[key][j]`` where
    ``infos["_" + key][j]`` is true; nested dicts likewise)."""
    out = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get("_" + key)
        if mask is not None and not mask[j]:
            continue
        out[key] = _sub_info(value, j) if isinstance(value, dict) else value[j]
    return out


def evaluate_vector(
    policy: Callable[[Any], Any], envs: VectorEnv | Sequence[Callable[[], gym.Env]], episodes: int, seed: int
) -> EvalResult:
    """``evaluate``'s episodes, several at a time: each step calls ``policy`` once on the batch of observations.

    Episode ``i`` is reset with ``seed + i``, as in ``evaluate``, whichever sub-env runs it (episode ``j < num_envs``
    on sub-env ``j``, then each next episode on the first sub-env to finish), and the result lists are in episode
    order. So the result equals ``evaluate(policy_for_one_obs, env, episodes, seed)`` episode for episode (wall time
    aside) when (a) ``reset(seed=s)`` fully determines an episode, whatever ran on that env before (true of the
    ``rb.make`` backends), and (b) the policy's action for an observation does not depend on the rest of the batch.
    (b) holds for row-wise code; a torch network's batched kernels may round differently from batch 1 (last bits), and a
    chaotic simulator can grow that into a different episode: compare such runs statistically, not exactly.

    Args:
        policy: Maps a batch of observations (an array with the ``num_envs`` sub-envs along axis 0, or a dict of such
            arrays for ``previous_step`` envs) to a batch of actions, shape ``(num_envs, *action_shape)`` (an array or a
            CPU tensor). Rows of sub-envs with no episode left are stepped but not recorded.
        envs: A ``gymnasium.vector.VectorEnv`` made with ``autoreset_mode=AutoresetMode.DISABLED`` (Sync or Async;
            kept open, so it can be reused across evaluations), or a sequence of env factories, from which a
            ``SyncVectorEnv`` is built and closed here. ``num_envs`` must not exceed ``episodes``.
        episodes: Number of episodes, at least 1.
        seed: Seed of the first episode's reset.

    Returns:
        An ``EvalResult``, as ``evaluate`` returns it.

    Speed: the policy runs once per step on ``num_envs`` observations instead of ``num_envs`` times on one (a big win
    on a GPU); an ``AsyncVectorEnv`` also steps (renders) the sub-envs in parallel processes. Sub-envs whose episodes
    are over keep stepping until the last episode ends (a vector env steps all of them), so choose ``num_envs``
    dividing ``episodes`` for tasks of fixed episode length.

    Example:
        >>> import gymnasium as gym, numpy as np
        >>> fns = [lambda: gym.wrappers.TimeLimit(gym.make("Pendulum-v1"), 20)] * 2
        >>> result = evaluate_vector(lambda obs: -obs[:, 2:3], fns, episodes=4, seed=7)
        >>> one = evaluate(lambda obs: -obs[2:3], fns[0](), episodes=4, seed=7)
        >>> result.returns == one.returns, result.episode_env_steps
        (True, [20, 20, 20, 20])
    """
    _check_episodes_seed(episodes, seed)
    episodes, seed = int(episodes), int(seed)
    if isinstance(envs, VectorEnv):
        vec, owned = envs, False
        mode = vec.metadata.get("autoreset_mode")
        if mode not in (AutoresetMode.DISABLED, AutoresetMode.DISABLED.value):
            raise ValueError(
                "evaluate_vector: the vector env must be made with autoreset_mode=gymnasium.vector.AutoresetMode."
                f"DISABLED, so that each episode can be reset with its own seed; got autoreset_mode={mode!r}"
            )
    elif isinstance(envs, Sequence) and any(isinstance(f, gym.Env) for f in envs):
        raise TypeError("evaluate_vector: pass env factories (e.g. lambda: rb.make(...)), not env instances")
    elif isinstance(envs, Sequence) and not isinstance(envs, (str, bytes)) and envs and all(callable(f) for f in envs):
        vec, owned = SyncVectorEnv(list(envs), autoreset_mode=AutoresetMode.DISABLED), True
    else:
        raise TypeError(
            "evaluate_vector: envs must be a gymnasium.vector.VectorEnv (autoreset_mode DISABLED) or a non-empty "
            f"sequence of env factories, got {type(envs).__name__}"
        )
    try:
        return _evaluate_vector(policy, vec, episodes, seed)
    finally:
        if owned:
            vec.close()


def _evaluate_vector(policy: Callable[[Any], Any], vec: VectorEnv, episodes: int, seed: int) -> EvalResult:
    n = vec.num_envs
    if n > episodes:
        raise ValueError(f"evaluate_vector: num_envs ({n}) must not exceed episodes ({episodes})")
    action_shape = (n, *vec.single_action_space.shape)

    start = time.perf_counter()
    returns, mads, lengths = [0.0] * episodes, [math.nan] * episodes, [0] * episodes
    metrics_of: list[dict[str, float]] = [{} for _ in range(episodes)]
    episode_of = list(range(n))  # the episode each sub-env runs; -1: none left for it
    actions: list[list[np.ndarray]] = [[] for _ in range(n)]
    agent_steps, running = [0] * n, [0.0] * n
    next_episode = n
    obs, _ = vec.reset(seed=[seed + j for j in range(n)])
    while any(e >= 0 for e in episode_of):
        batch = np.asarray(policy(obs))
        if batch.shape != action_shape:
            raise ValueError(
                f"evaluate_vector: policy returned actions of shape {batch.shape}, expected {action_shape}"
            )
        obs, rewards, terminated, truncated, infos = vec.step(batch)
        reset_seeds: list[int | None] = [None] * n
        reset_mask = np.zeros(n, dtype=bool)
        for j in range(n):
            if episode_of[j] >= 0:
                actions[j].append(np.asarray(batch[j], dtype=np.float64).reshape(-1))
                running[j] += float(rewards[j])
                agent_steps[j] += 1
            if not (terminated[j] or truncated[j]):
                continue
            reset_mask[j] = True  # in DISABLED mode a finished sub-env must be reset before its next step
            if episode_of[j] >= 0:
                i, info = episode_of[j], _sub_info(infos, j)
                returns[i], mads[i] = running[j], mean_action_distance(np.stack(actions[j]))
                lengths[i] = int(info.get("episode_env_steps", agent_steps[j]))
                metrics_of[i] = {key: float(value) for key, value in info.get("episode_metrics", {}).items()}
                actions[j], running[j], agent_steps[j] = [], 0.0, 0
                if next_episode < episodes:
                    episode_of[j], reset_seeds[j] = next_episode, seed + next_episode
                    next_episode += 1
                else:
                    episode_of[j] = -1  # stepped on, unrecorded, until the others finish
        if reset_mask.any() and any(e >= 0 for e in episode_of):
            obs, _ = vec.reset(seed=reset_seeds, options={"reset_mask": reset_mask})

    metric_values: dict[str, list[float]] = {}
    for metrics in metrics_of:  # episode order, as evaluate averages them
        for key, value in metrics.items():
            metric_values.setdefault(key, []).append(value)
    return _result(returns, mads, lengths, metric_values, start)
