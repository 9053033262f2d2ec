"""What a training run tells its user: the budget at start, a wall-time estimate, a progress bar, where results went.

- ``TrainingProgress``: a tqdm bar in environment steps with the last evaluation return, an "evaluating" phase that
  counts episodes, and an ETA that counts the evaluations still due; it prints the budget in environment and agent
  steps, then the run's estimated wall time on this device (saying so plainly when that is days, and on a CPU which
  flags make a run fit): first from a probe's timings (``prime_updates``: ``TrainingRun`` times a few updates on a
  copy of the learner before the step-0 evaluation) and that evaluation's first env steps, within the first minute;
  revised once the first updates are measured. The bar's ETA is the same estimate, kept current. At the end it says
  where the results are and the leaderboard command that aggregates them. ``TrainingProgress.for_run`` builds it from
  an agent's ``Args``. Which steps are warm-up and which update is the run's rule, ``budget.LearningStart``.
- ``format_duration``: seconds in words (``"7 min"``, ``"3.1 days"``).

Why here: every agent loop wants the same messages, and the same behaviour in a CI log (a line every 30 s instead of
ten carriage returns a second). A CPU update is 40-270 times an env step, so an ETA from the bar's step rate alone
is wrong twice: it runs fast during the warm-up of random actions and stops during evaluations. Here each phase is
timed on its own: warm-up steps, steps with an update, and whole evaluations.

Nothing here draws a random number or touches torch: a run trains the same with or without the bar.
"""

from __future__ import annotations

import contextlib
import math
import numbers
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from tqdm import tqdm

from resact_bench.training.budget import LearningStart

__all__ = ["ESTIMATE_AFTER_UPDATES", "TrainingProgress", "format_duration"]

_TTY_REFRESH_S = 0.5
_LOG_REFRESH_S = 30.0  # stderr is a file or a CI log: refresh rarely
ESTIMATE_AFTER_UPDATES = 10
"""The wall-time estimate is printed (or, after a probe's, revised) after this many agent steps with an update; their
median time then stands for an agent step with an update."""
_SMOOTHING = 0.05  # weight of the newest step in the ETA's running step times
_DAY_S = 86_400.0
_PROBE_STEPS, _PROBE_S = 20, 5.0  # the first estimate: after this many env steps timed, or this many seconds
_FITS_S = 2 * 3600.0  # the wall time of "a run that fits", for the budget suggested on a CPU


def format_duration(seconds: float) -> str:
    """``seconds`` in the largest unit that reads well.

    Example:
        >>> format_duration(42), format_duration(420), format_duration(4.2 * 3600), format_duration(3 * 86400)
        ('42 s', '7 min', '4.2 h', '3.0 days')
        >>> format_duration(21 * 86400)
        '3.0 weeks'
    """
    if not math.isfinite(seconds):
        return "?"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * _DAY_S:
        return f"{seconds / 3600:.1f} h"
    if seconds < 14 * _DAY_S:
        return f"{seconds / _DAY_S:.1f} days"
    return f"{seconds / (7 * _DAY_S):.1f} weeks"


def _plural(n: int, word: str) -> str:
    return f"{n:,} {word}{'' if n == 1 else 's'}"


class TrainingProgress:
    """``bar.update(env_steps)`` moves the bar TO ``env_steps`` (the total so far, not an increment).

    Call ``update(env_steps)`` after every agent step and ``update(env_steps, eval_return=...)`` after every
    evaluation; wrap the evaluation's policy with ``evaluating(policy)`` so the bar shows the episodes as they run.

    Args:
        total_env_steps: The budget, in environment steps (simulator steps, action repeat included).
        desc: Shown before the bar, e.g. ``"rad dmc/cartpole_swingup seed 1"``.
        action_repeat: Environment steps per agent step (the task's).
        learning_starts: The agents' ``--learning-starts``, applied as the run applies it (``LearningStart``): which
            steps act at random, and which update.
        eval_every: Environment steps between evaluations (None: only the ones ``update`` reports; no ETA for them).
        eval_episodes: Episodes per evaluation; ``eval_envs`` of them run at once.
        env_steps: Where the run starts (a resumed run: its checkpoint's environment steps).
        device: Named in the wall-time estimate.
        disable: Hide the bar (e.g. inside a sweep worker); the printed lines stay.
        mininterval: Seconds between refreshes; defaults to 0.5 s on a terminal, 30 s when stderr is not a TTY.

    Example:
        >>> bar = TrainingProgress(1000, "demo", disable=True)
        >>> bar.update(8); bar.update(16, eval_return=12.5); bar.close(); bar.close()
        >>> bar.env_steps
        16
    """

    def __init__(
        self,
        total_env_steps: int,
        desc: str = "",
        *,
        action_repeat: int = 1,
        learning_starts: int = 0,
        eval_every: int | None = None,
        eval_episodes: int = 1,
        eval_envs: int = 1,
        env_steps: int = 0,
        device: Any = None,
        disable: bool = False,
        mininterval: float | None = None,
        step_label: str = "agent step with its update",
        episode_agent_steps: int | None = None,
        default_budget: bool = False,
        sizes: tuple[int, int | None] | None = None,
    ) -> None:
        if (
            isinstance(total_env_steps, bool)
            or not isinstance(total_env_steps, numbers.Integral)
            or total_env_steps < 1
        ):
            raise ValueError(f"total_env_steps must be an int >= 1, got {total_env_steps!r}")
        if mininterval is None:
            mininterval = _TTY_REFRESH_S if sys.stderr.isatty() else _LOG_REFRESH_S
        self.total_env_steps = int(total_env_steps)
        self.step_label = step_label  # what one timed step is, in the estimate line (a rollout has no update)
        self.action_repeat, self.learning_starts = int(action_repeat), int(learning_starts)
        self._rule = LearningStart(self.learning_starts, self.action_repeat)
        self.eval_every, self.eval_episodes, self.eval_envs = eval_every, int(eval_episodes), int(eval_envs)
        self.device = device
        # the budget is the task's largest (no --total-timesteps) and the frame side and batch size: what the CPU
        # advice names
        self._default_budget, self._sizes = default_budget, sizes
        self.episode_agent_steps = episode_agent_steps  # for an evaluation's length from its first steps
        self._probe: tuple[float, float, str] | None = None  # prime_updates(): update and action seconds, how timed
        self._eval_calls: list[float] = []  # when the first policy calls of the evaluation under way came
        self._mininterval = mininterval
        self._bar = tqdm(
            total=self.total_env_steps,
            initial=int(env_steps),
            desc=desc,
            unit=" env steps",
            unit_scale=True,
            dynamic_ncols=True,
            mininterval=mininterval,
            maxinterval=max(10.0, mininterval),
            smoothing=0.05,  # steps/s over the recent past, not since start (seed steps run faster than updates)
            disable=disable,
            file=sys.stderr,
            bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}, {rate_fmt}{postfix}]",  # the ETA: postfix
        )
        self._disabled = disable
        self.env_steps = int(env_steps)
        self.updates = 0  # agent steps with an update reported to this bar (this process)
        self._closed = False
        self._start = self._last = time.perf_counter()
        self._last_shown = 0.0
        self._learn_times: list[float] = []  # the first ESTIMATE_AFTER_UPDATES, for the estimate
        self._step_s = {"warmup": math.nan, "learn": math.nan}  # running (smoothed) seconds per agent step
        self._eval_s = math.nan  # seconds of the last evaluation
        self._eval_return: float | None = None
        self._evaluating: int | None = None  # episodes started in the evaluation under way; None: none under way
        # where the last evaluation was; a resumed run evaluates next at its step if that is a multiple of eval_every
        self._last_eval_at = int(env_steps) - 1
        self._estimated = False
        self._primed: str | None = None  # what the probe measured, until the first updates replace it
        self._steps_timed = 0  # agent steps seen while a probe's timings wait for an env step's
        self._results: tuple[Path, Path] | None = None

    @classmethod
    def for_run(
        cls,
        args: Any,
        task: Any,
        total_env_steps: int,
        run_dir: str | Path,
        device: Any,
        *,
        env_steps: int = 0,
    ) -> TrainingProgress:
        """The bar of an agent's run, from its ``Args`` and ``TaskSpec``; prints the budget (from ``env_steps``, a
        resumed run's). At ``close()`` it names ``run_dir`` and the leaderboard command for ``args.out_dir``."""
        bar = cls(
            total_env_steps,
            f"{args.exp_name} {args.env} seed {args.seed}",
            action_repeat=task.action_repeat,
            learning_starts=args.learning_starts,
            eval_every=args.eval_every,
            eval_episodes=args.eval_episodes,
            eval_envs=getattr(args, "eval_envs", 1),
            env_steps=env_steps,
            device=device,
            episode_agent_steps=-(-task.episode_env_steps // task.action_repeat)
            if getattr(task, "episode_env_steps", None)
            else None,
            default_budget=getattr(args, "total_timesteps", None) is None,
            sizes=(getattr(task, "image_size", None), getattr(args, "batch_size", None)),
        )
        bar._results = (Path(run_dir), Path(args.out_dir))
        bar.write(bar.budget_text(batch_size=getattr(args, "batch_size", None), probed=True))
        return bar

    # ---- counts --------------------------------------------------------------------------------------------------

    def _agent_steps(self, start: int, stop: int) -> tuple[int, int]:
        """(steps without an update, steps with one) between environment steps ``start`` and ``stop``."""
        return self._rule.agent_steps(start, stop)

    def _evals_left(self) -> int:
        """Evaluations still due: each multiple of ``eval_every`` after the last one done, and one at the end."""
        last = self._last_eval_at
        if self.eval_every is None or self.eval_every < 1 or last >= self.total_env_steps:
            return 0
        return max(0, (self.total_env_steps - 1) // self.eval_every - last // self.eval_every) + 1

    def budget_text(self, batch_size: int | None = None, probed: bool = False) -> str:
        """The run's budget in environment and agent steps, its updates and its evaluations, in one paragraph;
        ``probed``: the run times a few updates next (``prime_updates``)."""
        warmup, learning = self._agent_steps(self.env_steps, self.total_env_steps)
        random = self._rule.random_steps(self.env_steps, self.total_env_steps)
        start = f" from env step {self.env_steps:,} (resumed)" if self.env_steps else ""
        batch = f" at batch {batch_size}" if batch_size else ""
        every = f" (every {self.eval_every:,} env steps)" if self.eval_every else ""
        return (
            f"budget: {self.total_env_steps:,} env steps = {_plural(warmup + learning, 'agent step')}{start} "
            f"(action repeat {self.action_repeat}): {random:,} of random actions (--learning-starts "
            f"{self.learning_starts:,}) and {_plural(learning, 'update')}{batch}; "
            f"{_plural(self._evals_left(), 'evaluation')} of {_plural(self.eval_episodes, 'episode')}{every}. "
            + (
                "A wall-time estimate follows in seconds (a few updates timed on a copy of the learner, then the first "
                f"env steps), revised after the first {ESTIMATE_AFTER_UPDATES} updates."
                if probed
                else f"A wall-time estimate follows the first {ESTIMATE_AFTER_UPDATES} updates."
            )
        )

    def seconds_to(self, env_steps: int) -> float:
        """Seconds from here to ``env_steps`` at the measured step times (no evaluations); NaN if not measured."""
        warmup, learning = self._agent_steps(self.env_steps, env_steps)
        return (warmup * self._step_s["warmup"] if warmup else 0.0) + (
            learning * self._step_s["learn"] if learning else 0.0
        )

    def evaluation_left_s(self) -> float | None:
        """Seconds left of the evaluation under way (NaN if not measured yet), or None when none is."""
        if self._evaluating is None:
            return None
        return self._eval_s * (1 - self._eval_episodes_done() / max(1, self.eval_episodes))

    def prime_updates(self, update_s: float, act_s: float, measured: str) -> None:
        """A probe's seconds per update and per action (NaN: not measured), ``measured`` saying how it timed them.

        With them the estimate needs only the env's step time, which the first steps of the step-0 evaluation (or of
        the warm-up) give within seconds: it is printed then, in the first minute, instead of after the evaluation,
        the warm-up and ``ESTIMATE_AFTER_UPDATES`` real updates, which then revise it.
        """
        self._probe = (update_s, act_s, measured)

    def _prime(self, step_s: float, warmup_s: float, eval_s: float) -> None:
        """Print the first estimate: an agent step with its update = an env step with an action (``step_s``) plus the
        probe's update; warm-up steps at ``warmup_s``; evaluations at ``eval_s`` (NaN: not measured)."""
        update_s, _, measured = self._probe
        self._probe = None
        if math.isnan(self._step_s["learn"]):
            self._step_s["learn"] = step_s + update_s
        if math.isnan(self._step_s["warmup"]):
            self._step_s["warmup"] = warmup_s
        if math.isnan(self._eval_s):
            self._eval_s = eval_s
        self._primed = f"{measured + ' and ' if measured else ''}the first env steps timed; revised after the first "
        self._primed += f"{ESTIMATE_AFTER_UPDATES} updates"
        self._estimated = False
        self.write(self.estimate_text())
        self._show(force=True)

    def _remaining_s(self, learn_s: float) -> float:
        """Seconds left: warm-up steps, steps with an update and evaluations, each at its measured time."""
        warmup, learning = self._agent_steps(self.env_steps, self.total_env_steps)
        warmup_s = self._step_s["warmup"] if warmup else 0.0
        evals = float(self._evals_left())
        if self._evaluating is not None:  # the one under way counts less the episodes it has done
            evals -= self._eval_episodes_done() / max(1, self.eval_episodes)
        eval_s = 0.0 if not evals or math.isnan(self._eval_s) else self._eval_s
        return warmup * warmup_s + (learning * learn_s if learning else 0.0) + evals * eval_s

    # ---- the bar -------------------------------------------------------------------------------------------------

    def _eval_episodes_done(self) -> int:
        running = min(self.eval_envs, self.eval_episodes)
        return max(0, (self._evaluating or 0) - running)

    def _postfix(self) -> str:
        parts = []
        if self._evaluating is not None:
            parts.append(f"evaluating {self._eval_episodes_done()}/{self.eval_episodes} episodes")
        elif self._eval_return is not None:
            parts.append(f"eval return {self._eval_return:.1f}")
        _, learning = self._agent_steps(self.env_steps, self.total_env_steps)
        if learning and math.isnan(self._step_s["learn"]):
            parts.append("ETA after the first updates")
        else:
            parts.append(f"ETA {format_duration(self._remaining_s(self._step_s['learn']))}")
        return ", ".join(parts)

    def _show(self, force: bool = False) -> None:
        if self._disabled:
            return
        self._bar.set_postfix_str(self._postfix(), refresh=False)
        now = time.perf_counter()
        if force or now - self._last_shown >= self._mininterval:
            self._last_shown = now
            self._bar.refresh()

    def write(self, text: str) -> None:
        """Print ``text`` on stdout above the bar (the bar redraws below it)."""
        tqdm.write(text, file=sys.stdout)
        sys.stdout.flush()

    @contextlib.contextmanager
    def printing(self) -> Iterator[None]:
        """A block that prints on stdout or stderr by itself (a library's own message): the bar is cleared first and
        drawn again after it, below what was printed."""
        with tqdm.external_write_mode():
            yield

    def evaluating(self, policy: Callable[[Any], Any]) -> Callable[[Any], Any]:
        """``policy``, unchanged in what it returns, counting the evaluation's episodes for the bar.

        An episode starts where the observation's ``prev_pixels`` are all zeros (``rb.make(..., previous_step=True)``
        envs); with other observations the bar says "evaluating" without a count. The evaluation ends with the next
        ``update(env_steps, eval_return=...)``.
        """
        self._evaluating = 0
        self._eval_calls = []
        self._show(force=True)

        def counting_policy(obs: Any) -> Any:
            if isinstance(obs, dict) and "prev_pixels" in obs and not obs["prev_pixels"].any():
                self._evaluating = (self._evaluating or 0) + 1
                self._show()
            if self._probe is not None:
                self._time_evaluation_steps()
            return policy(obs)

        return counting_policy

    def _time_evaluation_steps(self) -> None:
        """The first estimate from the evaluation's first steps: each is an env step and an action."""
        now = time.perf_counter()
        self._eval_calls.append(now)
        calls = len(self._eval_calls)
        if calls < 3 or (calls < _PROBE_STEPS and now - self._eval_calls[0] < _PROBE_S):
            return
        step_s = (now - self._eval_calls[1]) / (calls - 2)  # the first call came after the reset
        act_s = self._probe[1]
        env_s = max(0.0, step_s - (0.0 if math.isnan(act_s) else act_s))
        steps = self.episode_agent_steps
        eval_s = step_s * steps * self.eval_episodes if steps else math.nan
        self._prime(step_s, env_s, eval_s)

    def update(self, env_steps: int, eval_return: float | None = None) -> None:
        """Move to ``env_steps`` done; with ``eval_return``, an evaluation just ended: show its return."""
        if env_steps < self.env_steps:
            raise ValueError(
                f"env_steps must not decrease (it is the total so far, not an increment): got {env_steps} "
                f"after {self.env_steps}"
            )
        now = time.perf_counter()
        elapsed, self._last = now - self._last, now
        if eval_return is not None:  # the time since the last call was the evaluation
            self._eval_return, self._evaluating, self._eval_s = float(eval_return), None, elapsed
            self._last_eval_at = int(env_steps)
        elif env_steps > self.env_steps:  # one agent step
            phase = "learn" if self._rule.updates(self.env_steps) else "warmup"
            old = self._step_s[phase]
            self._step_s[phase] = elapsed if math.isnan(old) else (1 - _SMOOTHING) * old + _SMOOTHING * elapsed
            if phase == "learn":
                self.updates += 1
                if len(self._learn_times) < ESTIMATE_AFTER_UPDATES:
                    self._learn_times.append(elapsed)
        self._bar.update(int(env_steps) - self.env_steps)
        self.env_steps = int(env_steps)
        if self._probe is not None and eval_return is None:  # no evaluation came first (a resumed run): the steps
            self._steps_timed += 1
            if self._steps_timed >= _PROBE_STEPS or not math.isnan(self._step_s["learn"]):
                warmup_s, act_s = self._step_s["warmup"], self._probe[1]
                self._prime(warmup_s + (0.0 if math.isnan(act_s) else act_s), warmup_s, math.nan)
        _, learning_left = self._agent_steps(self.env_steps, self.total_env_steps)
        if (
            not self._estimated
            and self._learn_times
            and (len(self._learn_times) == ESTIMATE_AFTER_UPDATES or not learning_left)
        ):
            self._estimated = True
            self._step_s["learn"] = statistics.median(self._learn_times)  # the bar's ETA goes on from the estimate's
            revised, self._primed = self._primed is not None, None  # the probe's estimate, replaced
            self.write(("revised " if revised else "") + self.estimate_text())
        self._show(force=eval_return is not None)

    def estimate_text(self) -> str:
        """The run's wall time from here, from the steps and evaluations measured so far, on this device: the same
        figure as the bar's ETA."""
        learn_s = self._step_s["learn"]
        if math.isnan(learn_s) and self._learn_times:
            learn_s = statistics.median(self._learn_times)
        total_s = now_s = time.perf_counter() - self._start
        total_s += self._remaining_s(learn_s)
        on = f" on {self.device}" if self.device is not None else ""
        parts = [f"{learn_s:.3g} s per {self.step_label}" if not math.isnan(learn_s) else "updates not measured"]
        if not math.isnan(self._step_s["warmup"]):
            parts.append(f"{self._step_s['warmup']:.3g} s per warm-up step")
        if self.eval_every:  # a rollout (resact_bench.analyze) has no evaluations to speak of
            parts.append(
                "evaluations not measured yet"
                if math.isnan(self._eval_s)
                else f"{format_duration(self._eval_s)} per evaluation"
            )
        if self._primed:
            parts.append(self._primed)
        text = (
            f"estimate: this run takes about {format_duration(total_s)}{on} ({format_duration(now_s)} so far; "
            f"{', '.join(parts)})"
        )
        if total_s >= _DAY_S and self._default_budget and str(self.device).startswith("cpu"):
            text += ". " + self._cpu_advice(learn_s)
        elif total_s >= _DAY_S:
            text += (
                ". That is days on this device: use a GPU (--device cuda) or a smaller --total-timesteps "
                "for a first try"
            )
        return text

    def _seconds_for(self, total_env_steps: int, learn_s: float) -> float:
        """Wall time of a whole run of ``total_env_steps`` at the measured rates (warm-up, updates, evaluations)."""
        warmup, learning = self._agent_steps(0, total_env_steps)
        evals = total_env_steps // self.eval_every + 1 if self.eval_every else 0
        eval_s = 0.0 if math.isnan(self._eval_s) else self._eval_s
        warmup_s = 0.0 if math.isnan(self._step_s["warmup"]) else self._step_s["warmup"]
        return warmup * warmup_s + learning * learn_s + evals * eval_s

    def _cpu_advice(self, learn_s: float) -> str:
        """What makes a run with the GPU-sized defaults fit on a CPU: the flags, a budget that fits, the dry run."""
        image, batch = self._sizes or (None, None)
        sizes = ", ".join(
            part
            for part in (
                f"{image} px frames" if image else "",
                f"batch {batch}" if batch else "",
            )
            if part
        )
        fits = ""
        if learn_s > 0 and not math.isnan(learn_s):
            low, high = 0, self.total_env_steps // self.action_repeat  # in agent steps
            while low < high:  # the largest budget whose run fits in _FITS_S
                mid = (low + high + 1) // 2
                low, high = (
                    (mid, high) if self._seconds_for(mid * self.action_repeat, learn_s) <= _FITS_S else (low, mid - 1)
                )
            steps = low * self.action_repeat
            if steps:
                nice = max(self.action_repeat, int(float(f"{steps:.2g}")) // self.action_repeat * self.action_repeat)
                warm = ", with a lower --learning-starts" if nice <= self.learning_starts else ""
                fits = f" (about {nice:,} env steps fit in {format_duration(_FITS_S)} at these rates{warm})"
        return (
            f"That is days on this CPU: the defaults (the task's {self.total_env_steps:,} env steps"
            f"{', ' + sizes if sizes else ''}) are sized for a GPU. For a run that fits, lower --total-timesteps"
            f"{fits}, --image-size and --batch-size (e.g. 64 and 64), or price a whole paper table here first with "
            "`resact-bench reproduce table1 --dry-run`"
        )

    # ---- the end -------------------------------------------------------------------------------------------------

    def close(self, finished: bool = True) -> None:
        """Close the bar; for ``for_run``'s bar of a ``finished`` run, print where the results are and how to aggregate
        them. Once."""
        if self._closed:
            return
        self._closed = True
        self._bar.close()
        if self._results is not None and finished:
            run_dir, out_dir = self._results
            took = format_duration(time.perf_counter() - self._start)
            self.write(
                f"done in {took}: results in {run_dir} (evals.jsonl, summary.json; TensorBoard: "
                f"tensorboard --logdir {run_dir / 'tb'})\n"
                f"aggregate them: resact-bench leaderboard {out_dir} --out {out_dir / 'leaderboard.md'}"
            )

    def __enter__(self) -> TrainingProgress:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
