"""Run records: one directory per (agent, task, seed), in the schema of ``docs/run_records.md`` (version 1).

- ``RunLogger``: creates the run directory and locks it for this process (``resact_bench.training.runlock``); writes
  ``config.json``, ``provenance.json`` (``resact_bench.training.provenance``), ``evals.jsonl`` (one line per evaluation,
  appended atomically), ``summary.json`` at the end, and TensorBoard scalars under ``tb/``.
- ``read_evals``: reads ``evals.jsonl`` back, keeping every valid line and reporting every bad one.
- ``EvalsProblem``: one bad line (path, line number, what is wrong).
- ``jsonable(obj)``: ``obj`` in the types JSON holds (NumPy values as numbers and lists, NaN as null).
- ``run_dir_for``: the directory of a run, ``<out_dir>/<agent>/<task with "/" as "__">/seed<seed>``.
- ``SCHEMA_VERSION``: the ``"schema"`` value of every file written.

Why: the leaderboard is built from these files alone, so they carry everything a result needs (task, agent, seed,
env steps, wall time, hardware, commit), and a crash or a rerun can never leave a half-written line or overwrite
results. See ``docs/run_records.md`` for every field.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import json
import math
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from resact_bench.atomic_files import atomic_write_bytes, atomic_write_text
from resact_bench.envs.registry import spec as _registry_spec
from resact_bench.errors import UnknownTaskError
from resact_bench.perf.torch_utils import resolve_device
from resact_bench.training.provenance import run_provenance, utc_now
from resact_bench.training.records import (  # re-exported: the records' paths and reader live in the torch-free module
    SCHEMA_VERSION,
    EvalsProblem,
    _task_name,
    check_record,
    flag_changes,
    read_evals,
    run_dir_for,
    run_status,
)
from resact_bench.training.runlock import lock_run_dir

__all__ = ["SCHEMA_VERSION", "EvalsProblem", "RunLogger", "jsonable", "read_evals", "run_dir_for"]


def jsonable(obj: Any) -> Any:
    """A copy of ``obj`` that ``json.dumps(..., allow_nan=False)`` accepts; NaN and infinities become None: the form
    every record (and ``checkpoint.flags_digest``) holds values in."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, enum.Enum):
        return jsonable(obj.value)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    return str(obj)  # Path, torch.device, ...


def _write_json_atomic(path: Path, obj: Any) -> None:
    """``obj`` as indented JSON, replacing ``path`` atomically: a reader sees the old file or the new, never half."""
    atomic_write_text(path, json.dumps(jsonable(obj), indent=2, allow_nan=False) + "\n")


def _as_dict(name: str, obj: Any) -> dict[str, Any]:
    if hasattr(obj, "to_dict"):
        return dict(obj.to_dict())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, argparse.Namespace):
        return vars(obj).copy()
    if isinstance(obj, Mapping):
        return dict(obj)
    raise TypeError(f"{name} must be a dataclass instance (or a dict), got {type(obj).__name__}")


def kept_evals(path: Path, keep: int) -> tuple[bytes, bytes]:
    """The first ``keep`` records of the ``evals.jsonl`` at ``path`` (the lines ``read_evals`` accepts, byte for
    byte), and the file's bytes: what a resume from a checkpoint taken after ``keep`` evaluations keeps. Reads only.

    Raises:
        ValueError: the file holds fewer than ``keep`` valid whole lines (it is not the one of the checkpoint's run).
    """
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        data = b""
    lines = data.split(b"\n")[:-1]  # whole lines only: a last line without its newline was cut short
    kept: list[bytes] = []
    for line in lines:
        if len(kept) == keep:
            break
        try:
            if check_record(json.loads(line.decode("utf-8"))) is None:
                kept.append(line + b"\n")
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
            pass  # a line read_evals skips too
    if len(kept) < keep:
        raise ValueError(
            f"{path} holds {len(kept)} valid evaluations, but the checkpoint was taken after "
            f"{keep}: this evals.jsonl is not the one of the checkpoint's run"
        )
    return b"".join(kept), data


class RunLogger:
    """Writes one run's records; see ``docs/run_records.md`` for the files and their fields.

    Args:
        out_dir: Root of all runs (the agents' ``--out-dir``, default ``runs/``).
        agent: Agent name, e.g. ``"rad_resact"`` (the agent file's stem).
        task: Task id as given to ``--env``.
        seed: The run's seed.
        args: The resolved ``Args`` dataclass; every field goes to ``config.json``.
        task_spec: The ``TaskSpec`` the run used; by default ``rb.spec(task)`` (None for an unregistered task).
        device: The torch device the run uses; by default ``resolve_device(args.device)`` (or ``"auto"``).
        resume: Append to an existing run instead of refusing (config and provenance files that exist are kept,
            evaluations are appended, ``wall_time_s`` restarts from 0).
        resume_state: Continue from a checkpoint: the ``state_dict()`` this logger's predecessor returned when the
            checkpoint was taken (implies ``resume``). ``evals.jsonl`` is cut back to the evaluations written by then
            (atomically rewritten without the later ones, which the resumed run computes again), ``wall_time_s``
            continues from the checkpoint's, and TensorBoard hides the events logged after it.
        source: A file in the git checkout whose commit is recorded; by default the ``__main__`` script
            (the agent file), else the working directory.

    The run directory is locked (``run.lock``, ``training.runlock``) before anything is read or written, and stays
    locked until ``close()`` or the death of the process.

    Raises:
        RunDirLockedError: another live process writes the run directory (a ``FileExistsError``); its pid, host and
            start time are in the message. Nothing is written then.
        FileExistsError: the run directory holds results (``records.run_status``: a non-empty ``evals.jsonl``, or a
            ``summary.json`` that says finished or cannot be read) and ``resume`` is False. Nothing but the lock file
            is written then.
        ValueError: ``resume_state`` counts more evaluations than ``evals.jsonl`` holds (the file is not this run's).

    Example:
        >>> import dataclasses, tempfile
        >>> from resact_bench.training.evaluate import EvalResult
        >>> @dataclasses.dataclass
        ... class Args:
        ...     seed: int = 1
        ...     device: str = "cpu"
        >>> out = tempfile.mkdtemp()
        >>> with RunLogger(out, "rad", "dmc/cartpole_swingup", 1, Args()) as log:
        ...     log.scalar("losses/critic", 0.5, env_steps=800)
        ...     record = log.log_eval(1000, 125, EvalResult([1.0, 3.0], 2.0, 1.0, 0.1, [1000, 1000], {}, 4.2))
        >>> records, problems = read_evals(log.run_dir)
        >>> log.run_dir.relative_to(out).as_posix(), records[0]["return_mean"], problems
        ('rad/dmc__cartpole_swingup/seed1', 2.0, [])
    """

    def __init__(
        self,
        out_dir: str | os.PathLike,
        agent: str,
        task: str,
        seed: int,
        args: Any,
        *,
        task_spec: Any = None,
        device: str | torch.device | None = None,
        resume: bool = False,
        resume_state: Mapping[str, Any] | None = None,
        source: str | os.PathLike | None = None,
    ) -> None:
        if not isinstance(agent, str) or not agent or "/" in agent or agent in (".", ".."):
            raise ValueError(f"agent must be a non-empty name without '/', got {agent!r}")
        if not isinstance(task, str) or not task:
            raise ValueError(f"task must be a task id like 'dmc/finger_spin', got {task!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise TypeError(f"seed must be an int, got {type(seed).__name__} {seed!r}")
        args_dict = _as_dict("args", args)
        if task_spec is None:
            try:
                task_spec = _registry_spec(task)
            except UnknownTaskError:
                task_spec = None  # a task made outside the registry: recorded as null
        device = resolve_device(device if device is not None else args_dict.get("device", "auto"))
        if source is None:
            main_file = getattr(sys.modules.get("__main__"), "__file__", None)
            source = Path(main_file).resolve() if main_file else Path.cwd()

        self.run_dir = run_dir_for(out_dir, agent, task, int(seed))
        self._evals_path = self.run_dir / "evals.jsonl"
        resume = resume or resume_state is not None
        self._lock = lock_run_dir(self.run_dir)
        try:
            self._open(agent, task, seed, args_dict, task_spec, device, source, resume, resume_state)
        except BaseException:
            self._lock.release()  # this process does not run there after all
            raise

    def _open(
        self,
        agent: str,
        task: str,
        seed: int,
        args_dict: dict[str, Any],
        task_spec: Any,
        device: torch.device,
        source: str | os.PathLike,
        resume: bool,
        resume_state: Mapping[str, Any] | None,
    ) -> None:
        if not resume:
            self._refuse_existing_results()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if resume_state is not None:
            self._evals_logged = self._cut_evals_back(int(resume_state["evals"]))
        else:
            self._evals_logged = len(read_evals(self.run_dir)[0]) if resume else 0

        config = {
            "schema": SCHEMA_VERSION,
            "agent": agent,
            "task": _task_name(task),
            "seed": int(seed),
            "args": args_dict,
            "task_spec": None if task_spec is None else _as_dict("task_spec", task_spec),
        }
        provenance = run_provenance(device, Path(source), args_dict.get("bf16"))
        if resume and (self.run_dir / "provenance.json").exists():
            self._record_resume(provenance, args_dict, resume_state)
        for name, content in (("config.json", config), ("provenance.json", provenance)):
            if not (resume and (self.run_dir / name).exists()):
                _write_json_atomic(self.run_dir / name, content)
        if not resume:
            (self.run_dir / "summary.json").unlink(missing_ok=True)  # an unfinished summary of a run with no evals
            flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND
        else:
            flags = os.O_WRONLY | os.O_CREAT | os.O_APPEND
        self._evals_fd = os.open(self._evals_path, flags, 0o644)

        from torch.utils.tensorboard import SummaryWriter  # slow import: only when a run starts

        # A resumed run: TensorBoard hides the events of earlier files at steps past the checkpoint's (purge_step).
        purge_step = None if resume_state is None else int(resume_state["env_steps"]) + 1
        self._writer = SummaryWriter(log_dir=str(self.run_dir / "tb"), purge_step=purge_step)
        rows = "\n".join(f"|{k}|{v}|" for k, v in jsonable(args_dict).items())
        self._writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n{rows}")  # CleanRL's table
        self._t0 = time.monotonic() - (0.0 if resume_state is None else float(resume_state["wall_time_s"]))
        self._env_steps = 0 if resume_state is None else int(resume_state["env_steps"])
        self._closed = False

    def _record_resume(
        self, provenance: dict[str, Any], args_dict: dict[str, Any], resume_state: Mapping[str, Any] | None
    ) -> None:
        """Append this process to ``provenance.json``'s ``resumes``: where, with which code and threads, from which
        env step, and which flags it gave otherwise than ``config.json`` (``records.flag_changes``)."""
        path = self.run_dir / "provenance.json"
        try:
            recorded = json.loads(path.read_text())
        except (OSError, ValueError, RecursionError):  # RecursionError: JSON nested too deep
            return  # unreadable: left as it is, as before (the leaderboard reports it)
        if not isinstance(recorded, dict):
            return
        changes = flag_changes(self.run_dir, args_dict)
        segment = {k: v for k, v in provenance.items() if k != "schema"}
        segment["env_steps"] = None if resume_state is None else int(resume_state["env_steps"])
        segment["changed_flags"] = {} if changes is None else {**changes.runtime, **changes.learning}
        earlier = recorded.get("resumes")
        recorded["resumes"] = [*(earlier if isinstance(earlier, list) else []), segment]
        _write_json_atomic(path, recorded)

    def _refuse_existing_results(self) -> None:
        status = run_status(self.run_dir, locked=True)  # the lock is this process': only the files tell
        if not status.has_results:
            return
        if status.state == "finished":
            what = "a finished run"
        else:
            what = f"an unfinished run ({status.reason})"
        ways = "another --out-dir or --seed, or an agent's --overwrite (moves the old run aside)"
        if status.state == "resumable":
            ways += ", or resume the run (an agent's --resume continues it from its checkpoint.pt)"
        raise FileExistsError(
            f"{self.run_dir} already holds the results of {what}; refusing to overwrite them. Use {ways}."
        )

    def _cut_evals_back(self, keep: int) -> int:
        """Keep the first ``keep`` records of ``evals.jsonl`` (``kept_evals``) and drop every later line, rewriting
        the file atomically; return ``keep``."""
        kept, data = kept_evals(self._evals_path, keep)
        if kept != data:
            atomic_write_bytes(self._evals_path, kept)  # durable before anything is appended
        return keep

    @property
    def wall_time_s(self) -> float:
        """Seconds since this logger started; a resumed run adds its checkpoint's ``wall_time_s``."""
        return time.monotonic() - self._t0

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint needs to resume this log (``RunLogger(..., resume_state=...)``): the evaluations written
        so far, ``wall_time_s`` and the largest ``env_steps`` logged."""
        return {"evals": self._evals_logged, "wall_time_s": self.wall_time_s, "env_steps": self._env_steps}

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"RunLogger for {self.run_dir} is closed")

    def scalar(self, tag: str, value: float, env_steps: int) -> None:
        """One TensorBoard scalar at x = ``env_steps`` (e.g. ``"losses/critic"``); tensors and numpy scalars work."""
        self._check_open()
        self._writer.add_scalar(tag, float(value), int(env_steps))
        self._env_steps = max(self._env_steps, int(env_steps))

    def scalars(self, values: Mapping[str, float], env_steps: int) -> None:
        """Several scalars at the same ``env_steps``, ``{tag: value}``."""
        for tag, value in values.items():
            self.scalar(tag, value, env_steps)

    def log_eval(self, env_steps: int, agent_steps: int, result: Any) -> dict[str, Any]:
        """Append one evaluation (an ``EvalResult``) to ``evals.jsonl`` and TensorBoard; returns the record written.

        The line goes out in one ``os.write`` on a file opened with ``O_APPEND``, then ``fsync``: after a crash the file
        ends with a whole line or without this one, never with part of it.
        """
        self._check_open()
        record = {
            "schema": SCHEMA_VERSION,
            "env_steps": int(env_steps),
            "agent_steps": int(agent_steps),
            "wall_time_s": round(self.wall_time_s, 3),
            "episodes": len(result.returns),
            "return_mean": float(result.return_mean),
            "return_std": float(result.return_std),
            "returns": [float(r) for r in result.returns],
            "mad_mean": float(result.mad_mean),
            "metrics": {str(k): float(v) for k, v in result.metrics.items()},
            "time": utc_now(),
        }
        record = jsonable(record)  # NaN (e.g. MAD of one-step episodes) -> null
        data = (json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n").encode()
        written = os.write(self._evals_fd, data)
        while written < len(data):  # a regular file takes it all at once; finish the line if the kernel did not
            written += os.write(self._evals_fd, data[written:])
        os.fsync(self._evals_fd)
        self._evals_logged += 1

        self.scalars(
            {
                "eval/return_mean": result.return_mean,
                "eval/return_std": result.return_std,
                "eval/mad_mean": result.mad_mean,
                **{f"eval/{k}": v for k, v in result.metrics.items()},
            },
            env_steps,
        )
        self._writer.flush()
        return record

    def close(self, finished: bool = True, *, env_steps: int | None = None) -> None:
        """Write ``summary.json`` and close the files; later calls do nothing.

        ``env_steps`` defaults to the largest ``env_steps`` logged; ``finished=False`` marks an interrupted run.
        """
        if self._closed:
            return
        self._closed = True
        if env_steps is not None:
            self._env_steps = int(env_steps)
        _write_json_atomic(
            self.run_dir / "summary.json",
            {
                "schema": SCHEMA_VERSION,
                "finished": bool(finished),
                "env_steps": self._env_steps,
                "wall_time_s": round(self.wall_time_s, 3),
            },
        )
        self._writer.close()
        os.close(self._evals_fd)
        self._lock.release()

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *rest: object) -> None:
        self.close(finished=exc_type is None)
