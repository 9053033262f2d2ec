"""An agent's flags, checked before any env is built or any directory written.

- ``check_args(args)``: every flag of an agent's ``Args`` that can be checked without a simulator; each mistake is one
  line on stderr naming the flag, what was given and what is allowed, then exit 2 (as argparse and tyro do). With
  ``--overwrite``, and only when every check passed, the earlier run in the run directory is moved aside.
- ``arg_problems(args)``: the same checks, returned as those lines instead (for tests and other front ends).
- ``overwritten_dir(out_dir, run_dir)``: where ``--overwrite`` moves an earlier run.
- ``Bounds``: a numeric flag's range, declared with its field (``Annotated[float, Bounds(gt=0, what="a learning
  rate")]``, in ``RunArgs`` and the agents' ``Args``); ``declared_bounds(args)`` finds them, and ``arg_problems``
  checks each one.

Why: a mistake found after the first evaluation costs minutes, leaves a run directory that blocks the rerun, and
ends in a traceback (and, with OpenGL envs open, in teardown errors) instead of a sentence. A flag's range is
declared where the flag is, so an agent's own fields (RAD's crop and canvas sizes, the DeepMDP learning rates) are
checked as the run's are, from their declarations; the checks that need the task (budgets against its action repeat,
sizes against its frames) are written here. Nothing here draws a random number or touches torch's state, so a run
that passes trains exactly as before.
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib.util
import math
import os
import shutil
import sys
import tempfile
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

from resact_bench.envs.registry import TaskSpec, spec
from resact_bench.errors import UnknownTaskError
from resact_bench.perf.torch_utils import resolve_device
from resact_bench.training.evaluate import eval_envs_problems
from resact_bench.training.records import flag_changes, run_dir_for, run_status
from resact_bench.training.runlock import lock_file_problem

__all__ = ["MIN_NETWORK_INPUT", "Bounds", "arg_problems", "check_args", "declared_bounds", "overwritten_dir"]

_MUJOCO_FRAMEBUFFER = 480  # the smaller side of MuJoCo's default offscreen framebuffer (640x480)

MIN_NETWORK_INPUT = 15
"""Smallest frame side the RAD/CURL encoder takes: 3x3 convs, stride 2 then three of stride 1, leave 1 px at 15."""


@dataclasses.dataclass(frozen=True)
class Bounds:
    """The values a numeric flag takes, declared with its field and checked by ``arg_problems``, so that a flag's
    range sits beside its default and its help: ``gamma: Annotated[float, Bounds(ge=0, le=1, what="a discount")]``.

    ``what`` names the value in the message ("a discount between 0 and 1"; default "an int", or "a number" for a
    float field); ``note`` follows in parentheses. None (a field's "the task table's") is always allowed.

    Example:
        >>> Bounds(gt=0, le=1, what="a smoothing coefficient").text("a number"), Bounds(ge=1).allows(0)
        ('a smoothing coefficient in (0, 1]', False)
    """

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    what: str | None = None
    note: str | None = None

    def allows(self, value: float) -> bool:
        return (
            math.isfinite(value)
            and (self.ge is None or value >= self.ge)
            and (self.gt is None or value > self.gt)
            and (self.le is None or value <= self.le)
            and (self.lt is None or value < self.lt)
        )

    def text(self, kind: str) -> str:
        """What is allowed, in words: "an int >= 1", "a discount between 0 and 1", "an Adam beta in [0, 1)"."""
        low = (">=", "[", self.ge) if self.ge is not None else (">", "(", self.gt) if self.gt is not None else None
        high = ("<=", "]", self.le) if self.le is not None else ("<", ")", self.lt) if self.lt is not None else None
        if low and high:
            closed = low[1] == "[" and high[1] == "]"
            where = f"between {low[2]:g} and {high[2]:g}" if closed else f"in {low[1]}{low[2]:g}, {high[2]:g}{high[1]}"
        else:
            sign, _, bound = low or high
            where = f"{sign} {bound:g}"
        return f"{self.what or kind} {where}" + (f" ({self.note})" if self.note else "")


def declared_bounds(args: Any) -> dict[str, tuple[Bounds, str]]:
    """``field -> (its Bounds, "an int" or "a number")`` for the fields of ``args``'s dataclass declared with one.

    A field declared with two is refused (TypeError): which of them would hold is not what its reader would guess."""
    if not dataclasses.is_dataclass(args):
        return {}
    hints = typing.get_type_hints(type(args), include_extras=True)
    declared = {}
    for field in dataclasses.fields(args):
        hint = hints.get(field.name)
        if typing.get_origin(hint) is not typing.Annotated:
            continue
        base, *metadata = typing.get_args(hint)
        kind = "an int" if int in (base, *typing.get_args(base)) else "a number"
        bounds = [meta for meta in metadata if isinstance(meta, Bounds)]
        if len(bounds) > 1:
            raise TypeError(
                f"{type(args).__name__}.{field.name} is declared with {len(bounds)} Bounds ({bounds}); declare one, "
                "with every limit the flag has: Bounds(ge=..., le=...)"
            )
        if bounds:
            declared[field.name] = (bounds[0], kind)
    return declared


def _flag(field: str) -> str:
    return "--" + field.replace("_", "-")


def arg_problems(args: Any) -> list[str]:
    """What is wrong with ``args`` (an agent's parsed ``Args``), one line per mistake, each starting with the flag.

    Checked: the task exists; every count and size is in range; budgets and ``--eval-every`` are multiples of the
    task's action repeat and ``--learning-starts`` lies below the budget; evaluation settings fit together; the frames
    are large enough for the encoder (and RAD's crop and canvas); ``--device`` is valid and available; ``--out-dir``
    is writable; the run directory holds no results (unless ``--resume`` or ``--overwrite``) and no live run; a
    ``--resume`` gives the flags the run started with (``records.flag_changes``), unless ``--resume-with-changes``.
    What the run directory holds is ``records.run_status``'s answer.
    """
    fields = vars(args)
    problems: list[str] = []

    def bad(field: str, allowed: str) -> None:
        problems.append(f"{_flag(field)} {fields[field]}: {allowed}")

    for field, (bounds, kind) in declared_bounds(args).items():
        if fields[field] is not None and not bounds.allows(fields[field]):
            bad(field, f"must be {bounds.text(kind)}")

    try:
        task: TaskSpec | None = spec(args.env)
    except UnknownTaskError as err:
        problems.append(f"--env {args.env}: {err}")
        task = None
    if task is not None:
        _check_budget(fields, task, bad)
        _check_sizes(fields, task, bad)
    _check_eval(fields, bad)
    try:
        resolve_device(fields.get("device", "auto"))
    except (ValueError, RuntimeError) as err:
        problems.append(f"--device {fields.get('device')}: {err}")
    if fields.get("track") and importlib.util.find_spec("wandb") is None:
        problems.append('--track: needs wandb, which is not installed: pip install "resact-bench[track]"')
    if not any(p.startswith(("--env ", "--seed ")) for p in problems):
        problems += _run_dir_problems(fields)
    return problems


def _check_budget(fields: dict[str, Any], task: TaskSpec, bad: Callable[[str, str], None]) -> None:
    repeat = task.action_repeat
    total = fields.get("total_timesteps")
    budget = max(task.budgets) if total is None else total
    for field in ("total_timesteps", "eval_every"):
        value = fields.get(field)
        if value is not None and value >= 1 and value % repeat:
            # an agent step is `repeat` simulator steps: a budget between two of them has no step to stop at
            near = " or ".join(str(n) for n in sorted({value // repeat * repeat, (value // repeat + 1) * repeat}) if n)
            bad(field, f"must be a multiple of {task.name}'s action repeat ({repeat}) environment steps, e.g. {near}")
    buffer = fields.get("buffer_size")
    if buffer is not None and buffer < task.frame_stack + 2:  # one window o_{t-1} .. o_{t+1} of frame stacks
        bad("buffer_size", f"must be >= {task.frame_stack + 2} (the frame stack, {task.frame_stack}, plus 2)")
    starts = fields.get("learning_starts")
    if starts is not None and starts >= 0 and budget >= 1 and starts >= budget:
        given = f"--total-timesteps {total}" if total is not None else f"{task.name}'s largest budget, {budget}"
        bad("learning_starts", f"must be below the budget ({given}), or the run never updates")


def _image_size_bound(task: TaskSpec) -> tuple[int, str] | None:
    """The backend's largest ``image_size`` for ``task`` and why, where it can be told without building an env."""
    try:
        if task.backend == "dmc":
            from resact_bench.envs.backends.dmc import (
                image_size_bound,  # imports dm_control: says which GL it renders with
            )

            return image_size_bound(task)
        module = importlib.import_module(f"resact_bench.envs.backends.{task.backend}")
    except Exception:  # a simulator not installed, a user's backend: make() checks when it builds the env
        return None
    limit = getattr(module, "MAX_IMAGE_SIZE", None)
    return None if limit is None else (limit, f"the {task.backend} backend's bound")


def _check_sizes(fields: dict[str, Any], task: TaskSpec, bad: Callable[[str, str], None]) -> None:
    image = task.image_size if fields.get("image_size") is None else fields["image_size"]
    # the table's own size always renders; a DMC model's offscreen framebuffer is MuJoCo's default 640x480 unless it
    # sets a larger one, so only a larger frame needs the model loaded
    floor = _MUJOCO_FRAMEBUFFER if task.backend == "dmc" else task.image_size
    if fields.get("image_size") is not None and image > max(task.image_size, floor):
        bound = _image_size_bound(task)
        if bound is not None and image > bound[0]:
            bad("image_size", f"must be at most {bound[0]} px for {task.name} ({bound[1]})")
    crop, canvas = fields.get("crop_size"), fields.get("translate_size")
    if crop is None:  # the networks see the frames as rendered
        if image < MIN_NETWORK_INPUT and fields.get("image_size") is not None:
            bad("image_size", f"must be >= {MIN_NETWORK_INPUT} px, the smallest frame the conv encoder takes")
        return
    if image >= 1 and crop > image:  # RAD's translate: the central crop of the rendered frame, placed in a canvas
        bad("crop_size", f"must be at most the rendered frames' side (--image-size {image})")
    if fields.get("augmentation") == "crop":  # RAD's crop: the window is the networks' input, no canvas
        if 1 <= crop < MIN_NETWORK_INPUT:
            bad("crop_size", f"must be >= {MIN_NETWORK_INPUT} px with --augmentation crop (the networks' input)")
        return
    if canvas is not None and crop >= 1 and canvas < crop:
        bad("translate_size", f"must be at least --crop-size ({crop}): the canvas the crop is placed in")
    if canvas is not None and 1 <= canvas < MIN_NETWORK_INPUT:
        bad("translate_size", f"must be >= {MIN_NETWORK_INPUT} px, the smallest input the conv encoder takes")


def _check_eval(fields: dict[str, Any], bad: Callable[[str, str], None]) -> None:
    n = fields.get("eval_envs")
    if n is not None:  # its range too: make_eval_env refuses the same values in the same words
        for problem in eval_envs_problems(n, fields.get("eval_episodes"), bool(fields.get("capture_video"))):
            bad("eval_envs", problem)


def _writable_problem(path: Path) -> str | None:
    """Why no directory can be made at ``path``, or None: its nearest existing ancestor must be a writable folder."""
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if (probe != path and not probe.is_dir()) or (path.exists() and not path.is_dir()):
        return f"{probe if probe != path else path} is a file, not a directory"
    try:  # os.access says yes to root everywhere: a real (and removed) directory tells the truth
        os.rmdir(tempfile.mkdtemp(prefix=".resact-bench-probe-", dir=probe))
    except OSError as err:
        return f"cannot create directories in {probe} ({err.strerror or err})"
    return None


def _run_dir_problems(fields: dict[str, Any]) -> list[str]:
    out_dir = fields.get("out_dir", "runs")
    run_dir = run_dir_for(out_dir, fields["exp_name"], fields["env"], fields["seed"])
    why = _writable_problem(run_dir)
    if why is not None:
        return [f"--out-dir {out_dir}: not writable: {why}"]
    resume, overwrite = fields.get("resume", False), fields.get("overwrite", False)
    if resume and overwrite:
        return ["--overwrite: not with --resume: --resume continues the run, --overwrite moves it aside to start anew"]
    unsafe = lock_file_problem(run_dir)  # even with --overwrite: the directory is not moved under it
    if unsafe is not None:
        return [f"--seed {fields['seed']}: {unsafe}"]
    status = run_status(run_dir)
    if status.state == "running":
        return [f"--seed {fields['seed']}: {status.reason}; wait for it, stop it, or use another --seed or --out-dir"]
    again = f"use another --seed or --out-dir, or --overwrite (moves it to {overwritten_dir(out_dir, run_dir)})"
    if resume and status.state == "finished":
        return [f"--resume: {run_dir} holds a finished run, there is nothing to resume; to run it again, {again}"]
    if resume and status.state == "broken":
        return [f"--resume: {status.reason}; to run it again, {again}"]
    if resume and status.has_results and not fields.get("resume_with_changes"):
        problems = _changed_flag_problems(run_dir, fields)
        if problems:
            return problems
    if status.has_results and not resume and not overwrite:
        if status.state == "finished":
            what = f"{run_dir} already holds a finished run"
        elif status.state == "resumable":
            what = (
                f"{run_dir} already holds the evaluations of an unfinished run (it crashed or was killed; --resume "
                "continues it from its checkpoint)"
            )
        else:
            what = status.reason
        return [f"--seed {fields['seed']}: {what}; to run it again, {again}"]
    return []


def _given(field: str, value: Any) -> str:
    """A flag as one types it: ``--batch-size 64``, ``--no-odl``."""
    if isinstance(value, bool):
        return _flag(field) if value else "--no-" + field.replace("_", "-")
    return f"{_flag(field)} {value}"


def _changed_flag_problems(run_dir: Path, fields: dict[str, Any]) -> list[str]:
    """One line per flag that would change what a resumed run learns (``records.flag_changes``)."""
    changes = flag_changes(run_dir, fields)
    if changes is None:
        return []  # no config.json to compare with: RunLogger writes one
    problems = []
    for field, (recorded, given) in changes.learning.items():
        started = (
            "its config.json does not record this flag (the run was started by an older commit, provenance.json's "
            "git_commit): resume it with that commit"
            if field in changes.unrecorded
            else f"it was started with {_given(field, recorded)} (its config.json): give that"
        )
        problems.append(
            f"{_given(field, given)}: a resumed run goes on with the flags it started with, so that its records "
            f"describe one run; {started}, or add --resume-with-changes to go on with {_given(field, given)} "
            f"anyway (e.g. a lower learning rate after a NaN; provenance.json's resumes then records the change)"
        )
    return problems


def overwritten_dir(out_dir: str | os.PathLike, run_dir: Path, now: datetime.datetime | None = None) -> Path:
    """Where ``--overwrite`` moves ``run_dir``: ``<out_dir>.overwritten/<UTC time>/<agent>/<task>/seed<N>``.

    Beside ``out_dir``, not inside it, so that the leaderboard of ``out_dir`` never counts the old run twice; it keeps
    the run-directory layout, so ``resact-bench leaderboard`` still reads it there.
    """
    out = Path(out_dir)
    stamp = (now or datetime.datetime.now(datetime.timezone.utc)).strftime("%Y%m%dT%H%M%SZ")
    base = out.parent / f"{out.resolve().name or 'root'}.overwritten"
    return base / stamp / run_dir.relative_to(out)


def check_args(args: Any) -> Path | None:
    """Exit 2 with one line per mistake (``arg_problems``) before anything is built; then apply ``--overwrite``.

    Call it right after parsing. With ``--overwrite`` and an earlier run in the run directory, that run is moved (not
    deleted) to ``overwritten_dir(...)``, and this says so on stderr: the one thing written here. Returns where it
    went (None: nothing moved), so that the run's last line can say it again.
    """
    problems = arg_problems(args)
    if problems:
        prog = os.path.basename(sys.argv[0]) or "agent"
        for problem in problems:
            print(f"{prog}: error: {problem}", file=sys.stderr)
        raise SystemExit(2)
    if getattr(args, "overwrite", False):
        run_dir = run_dir_for(args.out_dir, args.exp_name, args.env, args.seed)
        if run_status(run_dir).has_results:
            target = overwritten_dir(args.out_dir, run_dir)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(run_dir), str(target))
            print(f"--overwrite: moved the earlier run {run_dir} to {target}", file=sys.stderr, flush=True)
            return target
    return None
