"""The scaffolding of an agent's training run, so that the agent file keeps only its algorithm and its loop.

Every agent in ``agents/`` does the same things around its algorithm: check its flags, seed, pick the device, resolve
the task, build the training env (on a worker thread), the evaluation env and the replay buffer, open the run
directory and its records, start wandb, resume from a checkpoint, count environment and agent steps, apply the
warm-up (``--learning-starts``: ``resact_bench.training.budget.LearningStart``), sample the batches of the updates,
evaluate on schedule, check the losses, log, save checkpoints between episodes (on schedule, every
``--checkpoint-minutes``, and at a stop asked for with SIGINT or SIGTERM: ``resact_bench.training.stopping``), show
progress and a time estimate in the first minute, and remove the directory of a run that fails before its first
update. ``TrainingRun`` does them, in the order the agents always did them (so a fixed seed draws the same random
numbers), and the agent's ``while`` loop calls it::

    run = TrainingRun(args)                    # flags, seeds, device, task, envs, replay buffer, records, --resume
    learner = make_learner(args, input_shape, run.action_dim, run.device)
    run.prepare(learner, update)               # --channels-last, --bf16, --compile; batches of --batch-size
    obs = run.start(policy)                    # restores a checkpoint; the step-0 evaluation; the first reset
    while run.training():                      # until the budget is spent
        action = ...                           # the agent's action rule; at random while run.warming_up()
        next_obs, reward, terminated, truncated = run.step(action)    # --overlap: the update runs meanwhile
        run.replay_buffer.add(action, reward, next_obs["pixels"], terminated, truncated)
        run.update_when_due()                  # update() once --learning-starts is reached; losses checked
        if terminated or truncated:
            obs = run.next_episode()           # checkpoint when due; the next episode, in the env and the buffer
        run.evaluate_when_due()                # at every --eval-every env steps and at the budget
    run.close()

An agent provides what ``resact_bench.agent_files.AgentFile`` states (its ``Args`` extends ``RunArgs``, the flags
every run shares); the run takes ``policy(obs, deterministic)``, one action for one observation, for its evaluations.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import os
import shutil
import signal
import sys
import time
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Callable, Literal, Mapping, Optional

import gymnasium as gym
import numpy as np
import torch

from resact_bench.atomic_files import remove_stale_temp_files
from resact_bench.envs import registry as rb
from resact_bench.errors import (
    CheckpointError,
    DiskFullError,
    NonFiniteActionError,
    ResumeError,
    RunDirLockedError,
    UnsafeLockFileError,
)
from resact_bench.perf.allocator import keep_freed_memory
from resact_bench.perf.fastpath import FastPath, select_fast_path
from resact_bench.perf.threads import configure_threads
from resact_bench.perf.torch_utils import resolve_device, seed_everything
from resact_bench.replay.buffer import ReplayBuffer, resume_problem
from resact_bench.training.budget import LearningStart, fit_to_budget
from resact_bench.training.checkpoint import (
    disk_full_message,
    is_disk_full,
    resume_checkpoint,
    save_checkpoint,
    verify_checkpoint,
)
from resact_bench.training.evaluate import EvalResult, evaluate, make_eval_env
from resact_bench.training.finite import check_finite
from resact_bench.training.overlap import BackgroundStepper
from resact_bench.training.progress import TrainingProgress, format_duration
from resact_bench.training.records import CHECKPOINT_NAME, PREVIOUS_CHECKPOINT_NAME
from resact_bench.training.rng_state import rng_state, set_rng_state
from resact_bench.training.runlog import RunLogger, run_dir_for
from resact_bench.training.schedule import CheckpointSchedule, episode_seed
from resact_bench.training.stopping import StopSignals, exit_status, resume_command, signal_name
from resact_bench.training.training_state import Counters, restore_training_state, training_state
from resact_bench.training.validate import Bounds, check_args

__all__ = ["LOG_EVERY_UPDATES", "Bounds", "DeferredLossCheck", "RunArgs", "TrainingRun"]

LOG_EVERY_UPDATES = 100
"""Losses are read (checked finite, sent to TensorBoard) at the first update and then every this many."""


Policy = Callable[[Any, bool], np.ndarray]
"""``policy(obs, deterministic)``: one action for one observation (the policy mean when ``deterministic``)."""


@dataclass
class RunArgs:
    # The flags every agent shares, of the run around its algorithm; an agent's ``Args(RunArgs)`` adds the algorithm's
    # (and redeclares ``exp_name`` as its file's name, a field keeping its place in --help).
    exp_name: str = "agent"
    """the name of this experiment (the agent's name in the run directory)"""
    env: str = "dmc/cartpole_swingup"
    """the task id in the resact_bench registry (`rb.list_tasks()` lists them)"""
    preset: str = "sources"
    """named defaults (training/presets.py): sources (per task), cheetah-everywhere, official-script, official-readme"""
    seed: Annotated[int, Bounds(ge=0)] = 1  # Gymnasium's reset takes no negative seed
    """seed of the experiment (the evaluation env is seeded with seed + 10_000)"""
    total_timesteps: Annotated[Optional[int], Bounds(ge=1)] = None
    """environment steps to train for (simulator steps, action repeat included); None: the task's largest budget"""
    eval_every: Annotated[int, Bounds(ge=1)] = 10_000
    """evaluate at every multiple of this many environment steps (simulator steps, action repeat included)"""
    eval_episodes: Annotated[int, Bounds(ge=1)] = 10
    """episodes per evaluation, on a separate env, with the policy mean"""
    eval_envs: int = 1
    """evaluation episodes run at once, each env in its own process (resact_bench.training.evaluate.make_eval_env)"""
    device: str = "auto"
    """torch device: "auto" (CUDA if available, else CPU), "cpu", "cuda", "cuda:1", ..."""
    overlap: bool = False
    """step the env on a worker thread during the update, which then samples only up to the previous step"""
    channels_last: bool = True
    """the learner's networks in torch.channels_last, the fast layout of oneDNN and cuDNN (--no-channels-last: off)"""
    bf16: Literal["off", "on", "auto"] = "off"
    """bf16 autocast of the update: off (fp32, as the official code; TF32 on CUDA), on, or auto (on bf16 hardware)"""
    out_dir: str = "runs"
    """root of the run directories (<out_dir>/<agent>/<task>/seed<seed>/)"""
    checkpoint_every: Annotated[int, Bounds(ge=0)] = 50_000
    """environment steps (action repeat included) between checkpoints, each at the next episode end; 0: none"""
    checkpoint_minutes: Annotated[
        float, Bounds(ge=0, what="a number of minutes", note="0: no time-based checkpoints")
    ] = 15.0
    """also checkpoint at the first episode end after this many minutes of wall time since the last one; 0: off"""
    keep_checkpoints: bool = False
    """keep checkpoint.prev.pt when the run finishes (by default only the final checkpoint.pt stays)"""
    resume: bool = False
    """continue the run in its run directory from checkpoint.pt (one without results starts afresh)"""
    resume_with_changes: bool = False
    """with --resume, go on even where an algorithm flag differs from the run's config.json (recorded in provenance)"""
    overwrite: bool = False
    """start afresh where the run directory holds results, after moving them to <out_dir>.overwritten/<time>/"""
    track: bool = False
    """if toggled, this experiment will be tracked with Weights and Biases (pip install "resact-bench[track]")"""
    wandb_project_name: str = "resact-bench"
    """the wandb's project name"""
    wandb_entity: Optional[str] = None
    """the entity (team) of wandb's project"""
    capture_video: bool = False
    """whether to save the first episode of every evaluation as a GIF (in the run directory's `videos` folder)"""
    image_size: Optional[int] = None
    """side of the rendered frames in pixels; None: the task table's (84 for DMC)"""
    episode_env_steps: Annotated[Optional[int], Bounds(ge=1)] = None
    """episode length in environment steps (simulator steps); None: the task table's (1000 for DMC)"""
    threads: Annotated[Optional[int], Bounds(ge=1)] = None
    """torch's intra-op threads; None: OMP_NUM_THREADS if set, else every core (OpenMP waits passively), 1 on CUDA"""
    compile: bool = False
    """torch.compile the update (graph breaks at each optimizer step; the first updates wait while it compiles)"""
    replay_on_device: bool = True
    """on a GPU, keep the replay frames in its memory too, so batches are gathered there (--no-replay-on-device)"""

    # The loop's: the replay buffer, the batches of the updates, the warm-up (the same for every agent)
    batch_size: Annotated[int, Bounds(ge=1)] = 128
    """the batch size of samples from the replay memory"""
    buffer_size: int = 100_000
    """the replay memory buffer size (frame slots: one per agent step, plus one per episode start)"""
    learning_starts: Annotated[int, Bounds(ge=0)] = 8_000
    """environment steps (action repeat included) of random actions before learning; per task: 1000 agent steps"""


def _start_wandb(args: Any) -> None:
    try:
        import wandb
    except ImportError as err:
        raise ImportError('--track needs wandb: pip install "resact-bench[track]"') from err
    wandb.init(
        project=args.wandb_project_name,
        entity=args.wandb_entity,
        sync_tensorboard=True,
        config=vars(args),
        name=f"{args.env}__{args.exp_name}__{args.seed}",
        save_code=True,
    )


def _on_uncaught_exception(run: TrainingRun) -> Callable[..., None]:
    """The ``sys.excepthook`` of a run, for an exception that ends its process (``TrainingRun`` installs it once the
    bar is up, ``close`` takes it off):

    - the progress bar is closed first, so that the error starts on a line of its own;
    - a fresh run that fails before its first update and its first checkpoint has its run directory removed: it holds
      at most the step-0 evaluation of a run without checkpoints (``--checkpoint-every 0``), which the rerun computes
      again, while it would make the same command refuse to start (it holds results). A run with a checkpoint
      (``start`` takes one right after the step-0 evaluation) is kept for ``--resume``, and so is one stopped by a
      ``KeyboardInterrupt``: a stop asked for never deletes work;
    - a full disk (``DiskFullError``, or an OSError ENOSPC under whatever torch or the records raised) ends in one
      line naming the run directory and the ``--resume`` command, exit 1, no traceback; the envs are closed first
      (their renderers then leave no error at exit). Other errors keep Python's traceback.
    """
    previous, ref = sys.excepthook, weakref.ref(run)

    def hook(kind: type[BaseException], err: BaseException, tb: Any) -> None:
        run = ref()
        if run is None:
            previous(kind, err, tb)
            return
        run.progress.close(finished=False)
        run_dir = run.run_dir
        discard = (
            run._discard_on_failure
            and run.counters.updates == 0
            and not issubclass(kind, KeyboardInterrupt)  # a stop asked for keeps what was done
            and run_dir.is_dir()
            and not (run_dir / CHECKPOINT_NAME).exists()
        )
        if discard:
            shutil.rmtree(run_dir, ignore_errors=True)
        if isinstance(err, DiskFullError) or is_disk_full(err):
            message = str(err) if isinstance(err, DiskFullError) else disk_full_message(run_dir, "its records")
            prog = os.path.basename(sys.argv[0]) or "agent"
            print(f"{prog}: error: {message}", file=sys.stderr, flush=True)
            for env in (run.env, run.eval_env):
                try:
                    env.close()
                except Exception:  # the run is over either way; the line above says why
                    pass
        else:
            previous(kind, err, tb)
        if discard:
            print(
                f"The run stopped before its first update: removed {run_dir} (it held at most the step-0 "
                "evaluation); the same command starts it again.",
                file=sys.stderr,
            )

    return hook


class DeferredLossCheck:
    """The finite-loss check without a host-device sync per update: losses stay on the device and are read together.

    ``add(losses, env_steps)`` keeps an update's losses (tensors, no read); ``flush()`` reads every kept loss in one
    transfer and raises ``NonFiniteLossError`` for the first update with a NaN or infinite one, naming its env step.
    The run flushes every ``every`` updates, before each checkpoint (so a checkpoint never holds a diverged learner)
    and at the end; on a GPU that is one sync per ``every`` updates instead of one per loss per update.
    """

    def __init__(self, every: int, run_dir: str | os.PathLike | None = None):
        self.every, self.run_dir = every, run_dir
        self._pending: list[tuple[int, Mapping[str, Any]]] = []
        self.reads = 0
        """Transfers made so far (one per ``flush`` with something to read)."""

    def add(self, losses: Mapping[str, Any], env_steps: int) -> None:
        self._pending.append((env_steps, losses))
        if len(self._pending) >= self.every:
            self.flush()

    def flush(self) -> None:
        if not self._pending:
            return
        pending, self._pending = self._pending, []
        values = [torch.as_tensor(v).detach().reshape(()).float() for _, losses in pending for v in losses.values()]
        self.reads += 1
        finite = torch.stack(values).isfinite().cpu().tolist()  # the one read
        if all(finite):
            return
        for env_steps, losses in pending:  # the first update with a bad loss raises, naming it
            check_finite({k: torch.as_tensor(v).detach().cpu() for k, v in losses.items()}, env_steps, self.run_dir)


class TrainingRun:
    """One agent's training run: its envs, replay buffer, records, counters and schedules (the module's docstring).

    Attributes:
        args: The agent's ``Args``.
        device: The torch device ``--device`` resolved to.
        env: The training env, a ``BackgroundStepper`` (it steps the env on a worker thread).
        task: The task table's ``TaskSpec`` with the run's overrides (``--image-size``, ``--episode-env-steps``).
        obs_shape: ``(3 * frame_stack, H, W)``: the frames as rendered and stored.
        action_dim: The size of the (continuous) action.
        total_env_steps: The budget in environment steps (simulator steps, action repeat included).
        learning_start: The warm-up rule (``LearningStart``): which steps act at random, which update.
        eval_env: The evaluation env: separate, seeded with ``seed + 10_000``.
        replay_buffer: The run's ``ReplayBuffer``: memory-mapped in the run directory when checkpoints are on (a
            checkpoint then holds only its counters), and on a GPU mirrored in its memory, where batches are
            gathered and augmented.
        progress: The ``TrainingProgress`` bar; it printed the budget.
        log: The run's ``RunLogger``; with ``--resume``, from ``start()`` on (the records go on only once the
            checkpoint is restored).
        counters: ``Counters``: environment steps, agent steps, episodes, updates and the next evaluation's step (a
            resumed run's from its checkpoint).
    """

    def __init__(self, args: Any):
        # every flag, before any env or directory: one line per mistake, exit 2; then --overwrite, which says where
        # the earlier run went
        self._overwritten = check_args(args)
        self.args = args
        self._run_dir = run_dir_for(args.out_dir, args.exp_name, args.env, args.seed)
        # SIGINT, SIGTERM: at once while nothing is worth saving; from start() on, a checkpoint at the episode's end
        self._stop = StopSignals(self._stop_requested_text, self._hard_stop_text)
        seed_everything(args.seed, deterministic=True)
        self.device = resolve_device(args.device)
        print(configure_threads(self.device, args.threads), flush=True)  # resact_bench.perf.threads: the policy and why
        print(keep_freed_memory(), flush=True)  # resact_bench.perf.allocator: each update reuses the last one's memory
        overrides = {"image_size": args.image_size, "episode_env_steps": args.episode_env_steps}
        overrides = {key: value for key, value in overrides.items() if value is not None}

        # resolved once: the envs are built from it and the run records it (config.json's task_spec)
        self.task = task = rb.resolve(args.env, **overrides)

        def make_env() -> gym.Env:
            rb.spec(args.env)  # a "module:suite/task" id imports its module, which registers its backend (any process)
            return rb.make(task, previous_step=True)

        # the training env lives on a worker thread (training.overlap), which builds it: EGL contexts are per thread
        self.env = BackgroundStepper(make_env, name="train-env")
        if not isinstance(self.env.action_space, gym.spaces.Box):
            raise TypeError(
                f"{args.env} has a {type(self.env.action_space).__name__} action space; the agents "
                "support continuous (Box) actions only"
            )
        self.action_dim = self.env.action_space.shape[0]
        self.obs_shape = self.env.observation_space["pixels"].shape
        # every budget is in environment steps (simulator steps, action repeat included), compared with the sum of the
        # env's info["env_steps"] (simulator steps each call took); agent steps are counted beside it
        self.total_env_steps = max(self.task.budgets) if args.total_timesteps is None else args.total_timesteps
        self.learning_start = LearningStart(args.learning_starts, task.action_repeat)
        self.eval_env = make_eval_env(
            make_env, args.eval_envs, episodes=args.eval_episodes, record_first_episode=args.capture_video
        )
        if args.track:
            _start_wandb(args)
        # --resume continues from the run directory's checkpoint.pt (docs/run_records.md), once every check passed:
        # till start() restores it, nothing in the directory is written (a refused resume leaves it as it was)
        self._checkpoint = self._resume_checkpoint() if args.resume else None
        if args.resume and self._checkpoint is None:  # resume_checkpoint refuses a run with results but no checkpoint
            print(
                f"--resume: {self._run_dir} holds no checkpoint and no evaluation (the run stopped before its "
                "step-0 evaluation ended, or never started): starting it afresh",
                flush=True,
            )
        fresh = self._checkpoint is None
        counters = (0,) * len(Counters._fields) if fresh else (int(self._checkpoint[k]) for k in Counters._fields)
        self.counters = Counters(*counters)  # a resumed run's as its checkpoint has them (start() restores the rest)
        # the budget now, a wall-time estimate after the first updates, the results' place at the end
        self.progress = TrainingProgress.for_run(
            args, task, self.total_env_steps, self.run_dir, self.device, env_steps=self.env_steps
        )
        minutes = args.checkpoint_minutes
        self._checkpoints = CheckpointSchedule(
            args.checkpoint_every, last_env_steps=self.env_steps, every_s=60.0 * minutes if minutes else None
        )
        self._discard_on_failure = False  # set once this (fresh) run has written its run directory
        self._previous_excepthook = sys.excepthook
        sys.excepthook = _on_uncaught_exception(self)
        self.log: RunLogger | None = None
        if fresh:
            self.log = self._open_log(None)
            remove_stale_temp_files(self.run_dir)  # locked now: no write of another process is under way
            self._discard_on_failure = True
        with self.progress.printing():  # the buffer says its size
            self.replay_buffer = ReplayBuffer(
                args.buffer_size,
                (3, *self.obs_shape[1:]),
                task.frame_stack,
                self.action_dim,
                seed=args.seed,
                storage_dir=self.run_dir / "replay" if args.checkpoint_every else None,
                device=self.device if args.replay_on_device and self.device.type == "cuda" else None,
            )
        self._loss_check = DeferredLossCheck(LOG_EVERY_UPDATES, self.run_dir)
        # what the agent gives: its learner and update (prepare), its policy (start)
        self._learner: Mapping[str, Any] = {}
        self._update: Callable[..., Any] | None = None
        self._learn: Callable[[int], Mapping[str, Any]] | None = None
        self._fast: FastPath | None = None
        self._policy: Policy | None = None
        self._learns_now = False  # the step taken last updates (LearningStart.updates)
        self._overlapped_losses: Mapping[str, Any] | None = None  # its update's, run during the env step (--overlap)
        self._episode_return = 0.0
        self._episode_start = 0  # env steps when this episode started
        self._looped = False

    @property
    def run_dir(self) -> Path:
        return self._run_dir

    @property
    def env_steps(self) -> int:
        return self.counters.env_steps

    @property
    def agent_steps(self) -> int:
        return self.counters.agent_steps

    # ---- what the agent builds -----------------------------------------------------------------------------------

    def prepare(self, learner: Mapping[str, Any], update: Callable[..., Any]) -> None:
        """The agent's learner (its networks and optimizers by name: what a checkpoint saves) and its
        ``update(batch, agent_steps, args, **learner)``, which each step calls from ``--learning-starts`` on
        (``update_when_due``) on a batch of ``--batch-size`` sampled then from the replay buffer.

        The modules go in the fast path (``--channels-last``, ``--bf16``), which this says; the update runs in its
        autocast, compiled with ``--compile`` (``torch.compile``). ``start`` also times ``update`` on a copy of the
        learner, for the estimate of the first minute.
        """
        args, device, buffer = self.args, self.device, self.replay_buffer
        fast = select_fast_path(device, bf16=args.bf16, channels_last=args.channels_last)
        fast.prepare(*(module for module in learner.values() if isinstance(module, torch.nn.Module)))
        self.progress.write(f"learner: {fast.name} on {device} ({fast.reason})")
        update_step = torch.compile(update) if args.compile else update

        def learn(agent_steps: int) -> Mapping[str, Any]:
            """One update, the ``agent_steps``-th agent step's, on a batch sampled now (in --bf16's autocast)."""
            with fast.autocast():
                return update_step(buffer.sample(args.batch_size, device), agent_steps, args, **learner)

        self._learner, self._update, self._learn, self._fast = learner, update, learn, fast

    # ---- the loop ------------------------------------------------------------------------------------------------

    def start(self, policy: Policy) -> Any:
        """Restore the checkpoint (with --resume) into the learner (``prepare``) and the replay buffer; the first
        observation, whose episode the replay buffer starts too. Evaluations act with
        ``policy(obs, deterministic=True)``.

        Call it after building the networks and optimizers as a fresh run does: their construction draws from the
        RNGs, which the checkpoint then resets. Before the first reset: a few updates timed on a copy of the learner
        (the time estimate follows the step-0 evaluation's first steps: within the first minute), the evaluation due
        here (step 0), and then a checkpoint, so that a stop or a crash during the warm-up keeps it. The evaluation
        uses its own env and draws from no training RNG, so it gives the records it gave after the reset.
        """
        self._policy = policy
        self.env.action_space.seed(self.args.seed)
        if self._checkpoint is not None:
            try:
                self.counters = restore_training_state(
                    self._checkpoint,
                    self._learner,
                    replay_buffer=self.replay_buffer,
                    action_space=self.env.action_space,
                )
            except CheckpointError as err:
                self.progress.close(finished=False)
                self._refuse_resume(err)
            # every check passed and the replay ring is back: now the records go on (evals.jsonl cut back to the
            # checkpoint's, provenance.json's resumes), and what a killed write left is cleared
            remove_stale_temp_files(self.run_dir)
            self.log = self._open_log(self._checkpoint["log"])
            self._checkpoint = None  # restored: let its tensors go
        self._probe()
        self._stop.graceful = True  # from here a stop keeps the run: a checkpoint at the next episode boundary
        c = self.counters
        if c.env_steps >= c.next_eval and c.env_steps < self.total_env_steps:
            self._evaluate_due()
            if self.args.checkpoint_every:
                self._save_checkpoint()  # the evaluation kept: a checkpoint between two episodes, as at an episode end
        if self._stop.requested:
            self._stop_here()
        self._looped = True
        return self._reset()

    def training(self) -> bool:
        """Whether to take another step: until the budget is spent."""
        return self.env_steps < self.total_env_steps

    def warming_up(self) -> bool:
        """The next step starts before ``--learning-starts`` environment steps: it acts at random."""
        return self.learning_start.acts_at_random(self.env_steps)

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool]:
        """Step the env with ``action``; the last step of the budget is shortened to end exactly at it.

        With ``--overlap``, this step's update (``update_when_due``) runs while the env steps, on the transitions
        before this one. A stop asked for with no checkpoint to wait for (``--checkpoint-every 0``) ends the run here.
        """
        c = self.counters
        if self._stop.requested and not self.args.checkpoint_every:
            self._stop_here()
        if not np.all(np.isfinite(action)):  # a learner gone NaN acts NaN: say which loss went first, where
            self._loss_check.flush()
            raise NonFiniteActionError(
                f"training stopped: the policy gave a non-finite action {action} at env step "
                f"{c.env_steps} (its losses were finite so far). Check the observations and the action rule for NaN; "
                "--resume continues from the last checkpoint, which was taken while the losses were finite."
            )
        self._learns_now = self.learning_start.updates(c.env_steps)
        overlapped = self._learns_now and self.args.overlap and len(self.replay_buffer) > 0
        fit_to_budget(self.env, c.env_steps, self.total_env_steps, self.task.action_repeat)
        self.env.step_async(action)
        self._overlapped_losses = self._learn(c.agent_steps + 1) if overlapped else None
        next_obs, reward, terminated, truncated, infos = self.env.step_wait()
        self.counters = c._replace(env_steps=c.env_steps + infos["env_steps"], agent_steps=c.agent_steps + 1)
        self._episode_return += float(reward)
        return next_obs, reward, terminated, truncated

    def update_when_due(self) -> None:
        """The update of the step just taken, once it is past the warm-up (``LearningStart.updates``), on a batch
        sampled now (``prepare``): the replay buffer then holds the step's transition, unless ``--overlap`` ran the
        update during the step. Its losses stay where they are (no host-device sync) until they are read, all
        together: at the first update and every ``LOG_EVERY_UPDATES``, before an evaluation, a checkpoint and the end.
        A NaN or infinite loss then stops the run, naming the update's env step; losses go to TensorBoard then."""
        if not self._learns_now:
            return
        losses, self._overlapped_losses = self._overlapped_losses, None
        if losses is None:  # not overlapped: the update may sample the transition just added
            losses = self._learn(self.agent_steps)
        c = self.counters
        self._loss_check.add(losses, c.env_steps)
        self.counters = c = c._replace(updates=c.updates + 1)
        if c.updates % LOG_EVERY_UPDATES == 1:  # the first update, then every LOG_EVERY_UPDATES
            self._loss_check.flush()
            sps = int(c.env_steps / self.log.wall_time_s)  # environment steps per second
            self.log.scalars({**losses, "charts/updates": c.updates, "charts/SPS": sps}, c.env_steps)

    def next_episode(self) -> Any:
        """End the episode (its return to TensorBoard; a checkpoint when one is due) and start the next, in the env and
        in the replay buffer: its first observation."""
        c = self.counters
        self.log.scalars(
            {"charts/episodic_return": self._episode_return, "charts/agent_steps": c.agent_steps}, c.env_steps
        )
        self.counters = c._replace(episodes=c.episodes + 1)
        stopping = self._stop.requested is not None and self.args.checkpoint_every
        if stopping or self._checkpoints.due(self.env_steps, episode_ended=True):
            self._save_checkpoint()
        if stopping and self.env_steps < self.total_env_steps:
            self._stop_here()
        return self._reset()

    def evaluate_when_due(self) -> None:
        """Evaluate the policy mean on the eval env when an evaluation is due: at every multiple of ``--eval-every``
        environment steps and at the budget. Call it at the end of every step (it moves the progress bar too)."""
        self.progress.update(self.env_steps)
        c = self.counters
        if c.env_steps >= c.next_eval or c.env_steps >= self.total_env_steps:
            self._evaluate_due()

    def close(self) -> None:
        """The run is over: a final checkpoint (the analyses load its networks), the envs and the records closed,
        the replay ring deleted and ``checkpoint.prev.pt`` too (unless ``--keep-checkpoints``); where the results are.
        """
        self._loss_check.flush()
        if self.args.checkpoint_every and self._checkpoints.last != self.env_steps:
            self._save_checkpoint()
        self._stop.graceful = False  # a signal from here on ends the process at once, the records written or not
        self.env.close()
        self.eval_env.close()
        self.log.close(finished=True)
        self.replay_buffer.delete_storage()
        if not self.args.keep_checkpoints:
            (self.run_dir / PREVIOUS_CHECKPOINT_NAME).unlink(missing_ok=True)
        self.progress.close()
        self._stop.restore()
        sys.excepthook = self._previous_excepthook  # the run is whole: nothing of it to remove, no disk of its to fill

    # ---- inside ------------------------------------------------------------------------------------------------

    def _open_log(self, resume_state: Mapping[str, Any] | None) -> RunLogger:
        args = self.args
        with self.progress.printing():  # what the records have to say (a warning of their provenance)
            return RunLogger(
                args.out_dir,
                agent=args.exp_name,
                task=args.env,
                seed=args.seed,
                args=args,
                task_spec=self.task,
                resume_state=resume_state,
            )

    def _resume_checkpoint(self) -> dict[str, Any] | None:
        """``--resume``: the checkpoint, once the lock, the checkpoint (intact, safe, this run's), the evaluations it
        counts and the replay ring it was taken with all check out; reads only. A refusal ends the process with one
        line, exit 2, the run directory as it was."""
        args = self.args
        try:
            checkpoint = resume_checkpoint(self.run_dir, agent=args.exp_name, task=args.env, seed=args.seed)
            if checkpoint is None:
                return None
            problem = resume_problem(
                checkpoint["replay_buffer"],
                capacity=args.buffer_size,
                frame_shape=(3, *self.obs_shape[1:]),
                frame_stack=self.task.frame_stack,
                action_dim=self.action_dim,
                storage_dir=self.run_dir / "replay" if args.checkpoint_every else None,
            )
            steps = int(checkpoint["env_steps"])
            if problem is None and steps > self.total_env_steps:  # it would end at once, "finished" past its budget
                problem = (
                    f"it was taken at env step {steps:,}, past this run's budget of {self.total_env_steps:,} "
                    "(--total-timesteps): a run cannot go back. Give a budget of at least that, or start afresh "
                    "elsewhere (another --out-dir)"
                )
            if problem is not None:
                raise CheckpointError(f"checkpoint {self.run_dir / 'checkpoint.pt'} cannot be resumed: {problem}")
        except (CheckpointError, ResumeError, RunDirLockedError, UnsafeLockFileError) as err:
            self._refuse_resume(err)
        return checkpoint

    def _refuse_resume(self, err: Exception) -> None:
        """End a refused ``--resume`` with one line (no traceback), exit 2; nothing of the run directory was written."""
        self.env.close()
        self.eval_env.close()
        prog = os.path.basename(sys.argv[0]) or "agent"
        print(f"{prog}: error: --resume: {err}", file=sys.stderr, flush=True)
        raise SystemExit(2)

    def _reset(self) -> Any:
        """The next episode's first observation, which also starts the episode in the replay buffer."""
        obs, _ = self.env.reset(seed=episode_seed(self.args.seed, self.counters.episodes))  # seed: run's and index
        self.replay_buffer.reset(obs["pixels"])
        self._episode_return = 0.0
        self._episode_start = self.env_steps
        return obs

    def _evaluate_due(self) -> None:
        c = self.counters
        self._loss_check.flush()  # a diverged learner stops before its policy is evaluated
        result = self._evaluate()
        self.progress.update(c.env_steps, eval_return=result.return_mean)
        self.counters = c._replace(next_eval=(c.env_steps // self.args.eval_every + 1) * self.args.eval_every)

    def _save_checkpoint(self) -> None:
        """Save the checkpoint now (between two episodes); a second signal meanwhile waits for the file."""
        with self._stop.critical():
            self._loss_check.flush()  # a checkpoint never holds a learner whose losses were not finite
            state = training_state(
                self.counters,
                self._learner,
                replay_buffer=self.replay_buffer,
                log=self.log,
                action_space=self.env.action_space,
            )
            save_checkpoint(self.run_dir, state)
            self._checkpoints.taken(self.env_steps)

    # ---- the first minute ----------------------------------------------------------------------------------------

    def _probe(self) -> None:
        """Time an action and a few updates before the step-0 evaluation, for the estimate of the first minute.

        The updates run on a deep copy of the learner, on a small buffer of random frames of its own, and every
        global RNG is put back afterwards (``rng_state``): the run learns and records exactly what it would without
        the probe. The estimate itself follows the first steps of the evaluation (its env steps) or of the warm-up
        (``TrainingProgress.prime_updates``).
        """
        args = self.args
        state = rng_state()
        probe_rng = np.random.default_rng(12345)  # frames and actions of the probe: drawn from no RNG of the run
        obs = {key: np.zeros(space.shape, space.dtype) for key, space in self.env.observation_space.spaces.items()}
        update_s, act_s, measured = float("nan"), float("nan"), ""
        try:
            started = time.perf_counter()
            self._policy(obs, True)
            act_s = time.perf_counter() - started
            if self._update is not None and self._learner and not args.compile:
                frame_stack, frame = self.task.frame_stack, (3, *self.obs_shape[1:])
                with contextlib.redirect_stderr(io.StringIO()):  # not the run's buffer: no size line for it
                    buffer = ReplayBuffer(64, frame, frame_stack, self.action_dim, seed=0)
                stack = np.concatenate([probe_rng.integers(0, 256, frame, dtype=np.uint8)] * frame_stack)
                buffer.reset(stack)
                for _ in range(48):
                    stack = np.concatenate([stack[3:], probe_rng.integers(0, 256, frame, dtype=np.uint8)])
                    buffer.add(probe_rng.uniform(-1, 1, self.action_dim).astype(np.float32), 0.0, stack, False, False)
                learner = copy.deepcopy(dict(self._learner))  # the run's own learner is never touched
                times: list[float] = []
                deadline = time.perf_counter() + 10.0
                for agent_steps in range(1, 5):  # the first is a warm-up (allocations, oneDNN's kernel choice)
                    started = time.perf_counter()
                    with self._fast.autocast() if self._fast is not None else contextlib.nullcontext():
                        self._update(buffer.sample(args.batch_size, self.device), agent_steps, args, **learner)
                    if self.device.type == "cuda":
                        torch.cuda.synchronize(self.device)
                    times.append(time.perf_counter() - started)
                    if time.perf_counter() > deadline:  # seconds an update (a CPU): the first one says enough
                        break
                timed = times[1:] or times
                update_s = float(np.median(timed))
                measured = f"{_count(len(timed), 'update')} timed on a copy of the learner"
                del learner, buffer
        finally:
            set_rng_state(state)
        self.progress.prime_updates(update_s, act_s, measured)

    # ---- stopping ------------------------------------------------------------------------------------------------

    def _last_checkpoint(self) -> str:
        """The run directory's checkpoint in words: ``"the checkpoint at env step 1,200"``, or why there is none."""
        path = self._run_dir / CHECKPOINT_NAME
        if not self.args.checkpoint_every:
            return "no checkpoint (--checkpoint-every 0)"
        try:
            steps = verify_checkpoint(path).get("env_steps") if path.is_file() else None
        except (CheckpointError, OSError):
            return f"no usable checkpoint ({path} is damaged)"
        return "no checkpoint yet" if steps is None else f"the checkpoint at env step {steps:,}"

    def _where_else(self) -> str:
        if self._overwritten is None:
            return ""
        return f"; the earlier run that --overwrite moved aside is in {self._overwritten}"

    def _stop_requested_text(self, signum: int) -> str:
        """The line of the first signal: what the run does before it stops, how long that takes, and the way out."""
        bar, task = self.progress, self.task
        eval_left = bar.evaluation_left_s()
        steps: list[str] = []
        if eval_left is not None:
            steps.append(f"the evaluation under way ({_about(eval_left)})")
        if self.args.checkpoint_every:
            if self._looped:  # inside an episode: a checkpoint is exact only at its end
                end = min(self._episode_start + task.episode_env_steps, self.total_env_steps)
                agent_steps = -(-(end - self.env_steps) // task.action_repeat)
                steps.append(
                    f"the end of this episode ({_count(agent_steps, 'agent step')}, {_about(bar.seconds_to(end))})"
                )
            what = "then saving a checkpoint, from which --resume goes on exactly as if never stopped"
        else:
            what = "then writing the records (no checkpoint: --checkpoint-every 0)"
        again = "Ctrl-C again" if signum == signal.SIGINT else "a second signal"
        return (
            f"{signal_name(signum)}: stopping after {' and '.join(steps) or 'this step'}, {what}; {again} stops at "
            f"once, keeping {self._last_checkpoint()}"
        )

    def _hard_stop_text(self, signum: int) -> str:
        """The line of a stop at once: what is kept, how to go on."""
        kept = self._last_checkpoint()
        at = f" at env step {self.env_steps:,}" if hasattr(self, "counters") else ""
        evals = self._run_dir / "evals.jsonl"
        if kept.startswith("the checkpoint"):
            then = f"resume with: {resume_command()}"
        elif evals.is_file() and evals.stat().st_size:
            then = f"its evaluations are in {self._run_dir}, but it cannot be resumed"
        else:
            then = "nothing to resume: the same command starts the run afresh"
        return f"{signal_name(signum)}: stopped at once{at}, keeping {kept}; {then}{self._where_else()}"

    def _stop_here(self) -> None:
        """Stop as asked (the checkpoint taken, or none to take): close the envs and the records, say how to go on,
        exit with 128 + the signal's number."""
        signum = self._stop.requested
        self._stop.graceful = False  # a signal from here on stops at once
        self._loss_check.flush()
        self.env.close()
        self.eval_env.close()
        self.log.close(finished=False, env_steps=self.env_steps)
        self.progress.close(finished=False)
        kept = self._last_checkpoint()
        if kept.startswith("the checkpoint"):
            then = f"{kept} is in {self.run_dir}; resume with: {resume_command()}"
        else:
            then = f"{kept}: the run cannot be resumed; its evaluations are in {self.run_dir}"
        print(
            f"{signal_name(signum)}: stopped at env step {self.env_steps:,} of {self.total_env_steps:,}; {then}"
            f"{self._where_else()}",
            flush=True,
        )
        raise SystemExit(exit_status(signum))

    def _evaluate(self) -> EvalResult:
        """The policy mean on the eval env, recorded; with --capture-video, a GIF of its first episode."""
        args, frames, episodes_started = self.args, [], 0

        def policy(obs: Any) -> np.ndarray:
            nonlocal episodes_started
            if args.capture_video:
                episodes_started += not obs["prev_pixels"].any()  # o_{t-1} is all zeros exactly at an episode start
                if episodes_started == 1:
                    frames.append(obs["pixels"][-3:].transpose(1, 2, 0))  # the newest frame, (H, W, 3)
            return self._policy(obs, deterministic=True)

        result = evaluate(self.progress.evaluating(policy), self.eval_env, args.eval_episodes, seed=args.seed + 10_000)
        self.log.log_eval(self.env_steps, self.agent_steps, result)
        if args.capture_video:
            from PIL import Image  # Pillow comes with matplotlib

            videos = self.run_dir / "videos"
            videos.mkdir(exist_ok=True)
            first, *rest = [Image.fromarray(frame) for frame in frames]
            first.save(videos / f"eval_{self.env_steps}.gif", save_all=True, append_images=rest, duration=40)
        return result


def _count(n: int, word: str) -> str:
    return f"{n:,} {word}{'' if n == 1 else 's'}"


def _about(seconds: float) -> str:
    return "time not measured yet" if math.isnan(seconds) else f"about {format_duration(seconds)}"
