"""A run's trained policy, rebuilt from its run directory, and rollouts of it: what the policy analyses share.

- ``Policy`` / ``load_policy(run_dir, agent_file=None, env=None)``: the run's actor, built by the agent file's own
  ``make_learner`` from the ``Args`` in ``config.json`` and loaded from ``checkpoint.pt``, on the run's own task,
  acting by the file's own action rule. The agent file is the roster's (``agent_files.AGENTS``) of the recorded name,
  or the user's ``--agent-file``; the task a registry name, or the user's ``--env`` for a ``module:suite/task`` id:
  nothing a run directory says is imported.
- ``load_policies(run_dirs)``: the same for several runs, to be shown side by side.
- ``capture(*modules)``: the outputs of some modules in a forward pass (forward hooks), e.g. a conv layer's maps.
- ``Rollout`` / ``rollout(policy, episodes, seed)``: episodes of the policy mean with every action, previous action
  and latent z_t, a progress bar in env steps on stderr; episode ``i`` is reset with ``seed + i``, as
  ``resact_bench.training.evaluate.evaluate`` does.

What an agent file needs for these analyses (the eight in ``agents/`` have it, and so may a user's agent): what
``resact_bench.agent_files.AgentFile`` states (``Args``, whose fields the run recorded in ``config.json``;
``make_learner``, whose ``"actor"`` the checkpoint saved; ``network_input``, what the networks see of the frames;
``act``, the action rule, whose policy mean the analyses take), and of the actor:

- ``actor.encoder``, whose output is z_t; ``actor.ral`` true when the actor outputs a residual on a_{t-1} (RAL);
- for ``attention``, the conv layers in ``actor.encoder.convs``, each followed by a ReLU, and with ODL the o_{t-1}
  stack in ``actor.encoder.prev_convs``.

The checkpoint holds the networks as of the last checkpoint, which for a finished run are the final ones (a run
checkpoints at its end); every analysis states its ``env_steps``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from resact_bench.agent_files import AGENTS, AGENTS_DIR, AgentFile, load_agent, network_input_shape
from resact_bench.envs import registry as rb
from resact_bench.envs.registry import OVERRIDABLE_FIELDS
from resact_bench.errors import AnalysisError, CheckpointError
from resact_bench.training.checkpoint import load_checkpoint
from resact_bench.training.evaluate import mean_action_distance
from resact_bench.training.progress import TrainingProgress
from resact_bench.training.records import _task_name

__all__ = ["Policy", "Rollout", "capture", "load_policies", "load_policy", "read_config", "rollout"]


def read_config(run_dir: Path) -> dict[str, Any]:
    """``config.json`` of ``run_dir``, or an ``AnalysisError`` saying that this is not a run directory."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise AnalysisError(
            f"{run_dir}: not a run directory (no config.json); pass the folder of one run, "
            "e.g. runs/sac_pixel_resact/dmc__cartpole_swingup/seed1"
        )
    try:
        config = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as err:
        raise AnalysisError(f"{path}: not readable as JSON ({type(err).__name__}: {err})") from None
    kinds = {"agent": str, "task": str, "seed": int, "args": dict}
    wrong = [k for k, t in kinds.items() if not isinstance(config, dict) or not isinstance(config.get(k), t)]
    if wrong or isinstance(config.get("seed"), bool):
        raise AnalysisError(f"{path}: not a run's config ({', '.join(wrong) or 'seed'} missing or of the wrong type)")
    return config


def _agent_file(run_dir: Path, agent: str, agent_file: str | Path | None) -> Path:
    """``agent_file`` (the user's, from the command line); else the roster's ``agents/<agent>.py``. A name outside the
    roster is refused: the record is data from wherever the run came from, and importing a file runs it."""
    if agent_file is not None:
        if not Path(agent_file).is_file():
            raise AnalysisError(f"--agent-file {agent_file}: no such file")
        return Path(agent_file)
    if agent not in AGENTS:
        raise AnalysisError(
            f"{run_dir}: its config.json names agent {agent!r}, which is not one of the roster's "
            f"({', '.join(AGENTS)}); an analysis imports only those agent files or the one you name: if you trust "
            "the agent's code, pass its file with --agent-file PATH"
        )
    return AGENTS_DIR / f"{agent}.py"


def _env_id(run_dir: Path, config: dict[str, Any], env: str | None) -> str:
    """The task to roll out on: ``env`` (the user's ``--env``), else the record's, which must be a registry name: a
    ``module:suite/task`` id imports its module (runs its code), so one from a record is refused."""
    recorded = config["args"].get("env", config["task"])
    if not isinstance(recorded, str):
        raise AnalysisError(f"{run_dir}: its config.json's env is {recorded!r}, not a task id")
    if env is not None:
        if _task_name(env) != _task_name(recorded):
            raise AnalysisError(f"--env {env}: {run_dir} was trained on {recorded}, not on {_task_name(env)}")
        return env
    if ":" in recorded:
        raise AnalysisError(
            f"{run_dir}: its config.json's env {recorded!r} names a module to import (its code would run); an "
            f"analysis imports only what you name: if you trust it, pass --env {recorded}"
        )
    return recorded


@contextlib.contextmanager
def capture(*modules: torch.nn.Module) -> Iterator[list[torch.Tensor | None]]:
    """The output of each of ``modules`` in the forward passes run inside the block (the last one each)."""
    outputs: list[torch.Tensor | None] = [None] * len(modules)

    def hook(index: int):
        return lambda module, inputs, output: outputs.__setitem__(index, output.detach())

    handles = [module.register_forward_hook(hook(i)) for i, module in enumerate(modules)]
    try:
        yield outputs
    finally:
        for handle in handles:
            handle.remove()


@dataclasses.dataclass
class Policy:
    """A run's actor on the run's task, acting as the agent's loop does in evaluation (the policy mean)."""

    run_dir: Path
    agent: str
    task: str
    seed: int
    """The run's training seed."""
    env_steps: int
    """Environment steps of training when the checkpoint was taken."""
    args: Any
    """The agent's ``Args``, as the run resolved them."""
    agent_file: AgentFile
    """The agent file, imported: its ``network_input`` and ``act`` are how the actor sees and acts."""
    actor: torch.nn.Module
    env_id: str
    """What ``rb.make`` is given: the run's registry task, or the analysis' ``--env`` (``module:`` prefix included)."""
    env_overrides: dict[str, Any]
    action_dim: int

    @property
    def ral(self) -> bool:
        """The actor outputs a residual on a_{t-1} (ResAct's RAL)."""
        return bool(getattr(self.actor, "ral", False))

    @property
    def odl(self) -> bool:
        """The encoder has an o_{t-1} conv stack whose features it subtracts (ResAct's ODL)."""
        return getattr(self.actor.encoder, "prev_convs", None) is not None  # None with --no-odl

    @property
    def label(self) -> str:
        return f"{self.agent} seed{self.seed}"

    def describe(self) -> dict[str, Any]:
        """What the numbers of an analysis came from."""
        return {
            "run_dir": str(self.run_dir),
            "agent": self.agent,
            "task": self.task,
            "seed": self.seed,
            "checkpoint_env_steps": self.env_steps,
            "ral": self.ral,
            "odl": self.odl,
        }

    def make_env(self) -> Any:
        return rb.make(self.env_id, previous_step=True, **self.env_overrides)

    def inputs(self, obs: dict[str, np.ndarray]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(o_t, o_{t-1}, a_{t-1}) of one observation as the networks see them (the agent's ``network_input``): a
        batch of one."""
        pixels, prev_pixels = (
            self.agent_file.network_input(self.args, torch.as_tensor(obs[key]).unsqueeze(0))
            for key in ("pixels", "prev_pixels")
        )
        return pixels, prev_pixels, torch.as_tensor(obs["prev_action"]).unsqueeze(0)

    @torch.no_grad()
    def forward(self, obs: dict[str, np.ndarray], *watch: torch.nn.Module) -> tuple[np.ndarray, np.ndarray, list]:
        """The policy mean a_t (the agent's ``act``), the latent z_t, and the output of each module in ``watch``, for
        one observation."""
        with capture(self.actor.encoder, *watch) as outputs:
            action = self.agent_file.act(self.actor, self.args, obs, True, "cpu")
        latent, *watched = outputs
        return action, latent[0].numpy(), watched


def load_policy(run_dir: str | Path, agent_file: str | Path | None = None, env: str | None = None) -> Policy:
    """The actor of the run in ``run_dir``, on CPU, with its checkpoint's weights.

    What the run directory says is data, never code: the checkpoint is read safely and must be the run's own
    (``checkpoint.load_checkpoint``), the agent file is the roster's of the recorded name or ``agent_file``, and the
    task a registry name or ``env`` (both given by the user, on the command line).

    Raises:
        AnalysisError: ``run_dir`` is not a run directory, it holds no checkpoint, its agent is not in the roster (and
            no ``agent_file`` given), its task names a module (and no ``env`` given), or the agent file cannot be
            found.
        AgentFileError: the agent file lacks a name of ``agent_files.AgentFile`` (it says which).
        CheckpointError: the checkpoint is damaged, unsafe, of an old format, another run's, or does not fit the
            agent's networks.
    """
    run_dir = Path(run_dir)
    config = read_config(run_dir)
    path = _agent_file(run_dir, config["agent"], agent_file)
    env_id = _env_id(run_dir, config, env)
    checkpoint = load_checkpoint(run_dir)
    if checkpoint is None:
        raise AnalysisError(
            f"{run_dir}: no checkpoint.pt, so no trained policy to analyse: the run kept none "
            "(--checkpoint-every 0) or stopped before its first; train with --checkpoint-every N "
            "(environment steps, at most the budget) to keep one"
        )
    module = load_agent(path.stem, path.parent)  # AgentFileError where it lacks a name the analyses call
    known = {field.name for field in dataclasses.fields(module.Args)}
    args = module.Args(**{key: value for key, value in config["args"].items() if key in known})

    spec = config.get("task_spec") or {}
    overrides = {key: spec[key] for key in OVERRIDABLE_FIELDS if isinstance(spec, dict) and spec.get(key) is not None}
    probe = rb.make(env_id, previous_step=True, **overrides)
    obs_shape = probe.observation_space["pixels"].shape
    action_dim = probe.action_space.shape[0]
    probe.close()
    try:
        input_shape = network_input_shape(module, args, obs_shape)
        learner = module.make_learner(args, input_shape, action_dim, torch.device("cpu"))
    except (TypeError, ValueError, RuntimeError, KeyError, AttributeError) as err:
        raise AnalysisError(
            f"{run_dir}: the args of its config.json do not build the networks of {path} ({type(err).__name__}: "
            f"{err}); pass the run's own agent file with --agent-file PATH"
        ) from None
    saved = checkpoint.get("learner")
    if "actor" not in learner or not isinstance(saved, dict) or "actor" not in saved:
        raise AnalysisError(
            f"{run_dir}: agent {config['agent']!r} has no 'actor' in its make_learner() or its "
            "checkpoint, which the analyses act with"
        )
    actor = learner["actor"]
    try:
        actor.load_state_dict(saved["actor"])
    except (RuntimeError, KeyError, TypeError, ValueError, AttributeError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"checkpoint {run_dir / 'checkpoint.pt'} holds an actor that {path} does not build ({first}): it is "
            "of another agent or other network sizes; pass the run's own agent file with --agent-file PATH"
        ) from None
    actor.eval()
    if not hasattr(actor, "encoder"):
        raise AnalysisError(
            f"{run_dir}: the actor of agent {config['agent']!r} has no .encoder (the module whose "
            "output is z_t), which the analyses read"
        )
    return Policy(
        run_dir=run_dir,
        agent=config["agent"],
        task=config["task"],
        seed=int(config["seed"]),
        env_steps=int(checkpoint["env_steps"]),
        args=args,
        agent_file=module,
        actor=actor,
        env_id=env_id,
        env_overrides=overrides,
        action_dim=action_dim,
    )


@dataclasses.dataclass(frozen=True)
class Rollout:
    """Every agent step of some episodes of a policy, in order; row ``i`` of each array is one step."""

    actions: np.ndarray
    """(N, A) a_t, the policy mean as executed."""
    prev_actions: np.ndarray
    """(N, A) a_{t-1} as the env gave it in the observation: zeros at each episode start."""
    latents: np.ndarray
    """(N, F) z_t, the actor's encoder output."""
    episode: np.ndarray
    """(N,) the episode of each step (0, 1, ...)."""
    step: np.ndarray
    """(N,) the agent step of each step within its episode (0 at its start)."""
    returns: list[float]
    observations: list[dict[str, np.ndarray]]
    """The first episode's observations, when ``rollout(..., keep_observations=True)``; else empty."""

    @property
    def residuals(self) -> np.ndarray:
        """(N, A) a_t - a_{t-1} (a_t itself at an episode start, where a_{t-1} = 0)."""
        return self.actions - self.prev_actions

    @property
    def mads(self) -> list[float]:
        """Each episode's Mean Action Distance (``resact_bench.training.evaluate.mean_action_distance``)."""
        return [mean_action_distance(self.actions[self.episode == e]) for e in range(len(self.returns))]


def rollout(
    policy: Policy, episodes: int, seed: int, *, keep_observations: bool = False, progress: bool = True
) -> Rollout:
    """Run ``episodes`` full episodes of the policy mean; episode ``i`` starts from ``env.reset(seed=seed + i)``."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise AnalysisError(f"--episodes must be an int >= 1, got {episodes!r}")
    env = policy.make_env()
    rows: dict[str, list] = {"actions": [], "prev_actions": [], "latents": [], "episode": [], "step": []}
    returns, observations, env_steps = [], [], 0
    bar = TrainingProgress(
        episodes * env.task_spec.episode_env_steps,
        desc=f"{policy.label} {policy.task} rollout",
        action_repeat=env.task_spec.action_repeat,
        disable=not progress,
        step_label="policy step",
    )
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            done, t, episode_return = False, 0, 0.0
            while not done:
                if keep_observations and i == 0:
                    observations.append({key: np.array(value) for key, value in obs.items()})
                action, latent, _ = policy.forward(obs)
                step = {
                    "actions": action,
                    "prev_actions": np.array(obs["prev_action"]),
                    "latents": latent,
                    "episode": i,
                    "step": t,
                }
                for key, value in step.items():
                    rows[key].append(value)
                obs, reward, terminated, truncated, info = env.step(action)
                episode_return += float(reward)
                done, t, env_steps = bool(terminated or truncated), t + 1, env_steps + info["env_steps"]
                bar.update(env_steps)
            returns.append(episode_return)
    finally:
        bar.close()
        env.close()
    arrays = {
        key: np.asarray(value, dtype=np.float64 if key in ("actions", "prev_actions", "latents") else np.int64)
        for key, value in rows.items()
    }
    return Rollout(**arrays, returns=returns, observations=observations)


def load_policies(
    run_dirs: Sequence[str | Path], agent_file: str | Path | None = None, env: str | None = None
) -> list[Policy]:
    """``load_policy`` of each run directory (one ``--agent-file`` and one ``--env`` serve them all, where given)."""
    if not run_dirs:
        raise AnalysisError("no run directory given")
    return [load_policy(run_dir, agent_file, env) for run_dir in run_dirs]
