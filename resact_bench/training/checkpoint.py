"""The checkpoint file, which survives SIGKILL, and the resume transaction that continues a run from it.

- ``save_checkpoint(run_dir, state)``: ``torch.save`` behind a header holding the format version, the payload's size
  and its sha256, replacing ``checkpoint.pt`` atomically (``resact_bench.atomic_files``): a kill at any instant leaves
  the previous checkpoint or the new one, never half of one. The checkpoint it replaces, if intact, stays as
  ``checkpoint.prev.pt``, so one bad write or a damaged disk block never leaves a run with nothing to resume from.
- ``load_checkpoint(run_dir)``: the last checkpoint, verified (size and checksum), read with torch's safe loader
  (``weights_only=True``: tensors and plain data, never code), and checked to belong to ``run_dir`` (the agent, task,
  seed and learning flags it records against ``config.json``), or None; every problem raises ``CheckpointError``
  saying what is wrong and what to do (for a damaged one: whether ``checkpoint.prev.pt`` is intact to fall back to).
- ``run_identity(config)``: what a checkpoint records of its run (agent, task, seed, ``flags_digest`` of the learning
  flags), from a ``config.json``.
- ``disk_full_message(run_dir)``: the line a run whose disk filled up ends with (``DiskFullError``): which folder and
  the ``--resume`` step; ``is_disk_full(err)``: whether an error is, or was raised over, a full disk.
- ``verify_checkpoint(path)``: the header of an intact checkpoint (format, size, sha256, env step), without loading it;
  ``saved_env_steps(path)``: the env step its header names.
- ``resume_checkpoint(run_dir, ...)``: for ``--resume``, the checkpoint to continue from, or None to start afresh; it
  locks the run directory first (``resact_bench.training.runlock``), so a run that is still alive is never resumed
  under it, and checks everything it can (the checkpoint, its run, the evaluations it counts) before anything is
  written.

What a checkpoint holds is ``training_state``'s (counters, learner, RNGs, the replay buffer's and the log's state).
The replay buffer is not in ``checkpoint.pt``: it lives memory-mapped in the run directory (``ReplayBuffer(...,
storage_dir=...)``), and the checkpoint holds only its counters (``buffer.state_dict()``), so a checkpoint costs
kilobytes and milliseconds whatever the buffer's size (``docs/run_records.md``, "checkpoint.pt and replay/").
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import pickle
import shlex
import shutil
import sys
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from resact_bench.atomic_files import atomic_replace
from resact_bench.errors import CheckpointError, DiskFullError, ResumeError
from resact_bench.training.records import (
    CHECKPOINT_NAME,
    COMMAND_FLAGS,
    PREVIOUS_CHECKPOINT_NAME,
    RESUME_MAY_CHANGE,
    _task_name,
    run_status,
)
from resact_bench.training.runlock import lock_run_dir
from resact_bench.training.training_state import training_state_problem

__all__ = [
    "CHECKPOINT_FORMAT",
    "disk_full_message",
    "flags_digest",
    "is_disk_full",
    "load_checkpoint",
    "resume_checkpoint",
    "run_identity",
    "save_checkpoint",
    "saved_env_steps",
    "verify_checkpoint",
]

CHECKPOINT_FORMAT = 3
"""Format 3: a header line (format, payload bytes, sha256, env step), then the ``torch.save`` payload, which holds only
what torch's safe loader reads (tensors, dicts, lists, tuples, str, numbers, None) and the run it belongs to
(``"run"``: ``run_identity``). Formats 1 (the bare ``torch.save`` zip, before checksums) and 2 (the header, but NumPy
arrays inside and no run) needed the full unpickler, which runs whatever code a file names: they are refused."""

_MAGIC = b"resact-bench checkpoint "
_HEADER_BYTES = 256  # the magic, a JSON object padded with spaces, a newline
_ZIP_MAGIC = b"PK\x03\x04"  # format 1: torch.save's zip archive


class _HashingWriter:
    """The file ``torch.save`` writes to: counts and hashes every byte on its way to ``file``; keeps the OSError a
    write raised (torch reports it as its own RuntimeError)."""

    def __init__(self, file: Any):
        self.file, self.sha256, self.bytes = file, hashlib.sha256(), 0
        self.error: OSError | None = None

    def write(self, data: bytes) -> int:
        self.sha256.update(data)
        self.bytes += len(data)
        try:
            return self.file.write(data)
        except OSError as err:
            self.error = err
            raise

    def flush(self) -> None:
        self.file.flush()


def _header(meta: Mapping[str, Any]) -> bytes:
    body = json.dumps(dict(meta), separators=(",", ":")).encode()
    return _MAGIC + body.ljust(_HEADER_BYTES - len(_MAGIC) - 1) + b"\n"


def flags_digest(args: Mapping[str, Any]) -> str:
    """The sha256 of an agent's learning flags (every field but ``RESUME_MAY_CHANGE``'s and ``COMMAND_FLAGS``'), as
    ``config.json`` holds them: what a resume compares (``records.flag_changes``), in one value."""
    from resact_bench.training.runlog import jsonable  # the form config.json writes

    learning = {k: v for k, v in jsonable(dict(args)).items() if k not in RESUME_MAY_CHANGE | COMMAND_FLAGS}
    return hashlib.sha256(json.dumps(learning, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def run_identity(config: Any) -> dict[str, Any] | None:
    """What a checkpoint records of its run, from the run's ``config.json`` content: agent, task (the registry name),
    seed and ``flags_digest`` of its args; None if ``config`` is not a run's config."""
    if not isinstance(config, Mapping) or not isinstance(config.get("args"), Mapping):
        return None
    agent, task, seed = config.get("agent"), config.get("task"), config.get("seed")
    if not (isinstance(agent, str) and isinstance(task, str)) or isinstance(seed, bool) or not isinstance(seed, int):
        return None
    return {"agent": agent, "task": _task_name(task), "seed": seed, "flags": flags_digest(config["args"])}


def _read_identity(run_dir: Path) -> tuple[dict[str, Any] | None, str | None]:
    """``run_identity`` of ``run_dir/config.json``, and None; or None and why there is none."""
    path = run_dir / "config.json"
    try:
        identity = run_identity(json.loads(path.read_text()))
    except FileNotFoundError:
        return None, f"{run_dir} has no config.json"
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as err:
        return None, f"{path} cannot be read ({type(err).__name__}: {err})"
    if identity is None:
        return None, f"{path} is not a run's config (agent, task, seed and args)"
    return identity, None


_PLAIN = (str, int, float, bool, type(None), torch.Tensor, torch.dtype, torch.device)


def _plain(obj: Any, where: str) -> Any:
    """``obj`` in the types torch's safe loader reads: NumPy arrays become tensors, NumPy scalars numbers; anything
    else raises a TypeError naming where it is (at the save, not at a resume days later)."""
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise TypeError(
                f"checkpoint state {where} is a NumPy array of Python objects, which the safe loader refuses"
            )
        return torch.from_numpy(np.array(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, _PLAIN):
        return obj
    if isinstance(obj, dict):
        items = {key: _plain(value, f"{where}[{key!r}]") for key, value in obj.items()}
        if all(items[key] is value for key, value in obj.items()):
            return obj  # unchanged: a module's state_dict keeps its type and _metadata
        plain = type(obj)(items) if type(obj) in (dict, OrderedDict) else items
        if hasattr(obj, "_metadata"):
            plain._metadata = obj._metadata
        return plain
    if isinstance(obj, (list, tuple)):
        items = [_plain(value, f"{where}[{i}]") for i, value in enumerate(obj)]
        if all(a is b for a, b in zip(items, obj)):
            return obj
        return items if isinstance(obj, list) else tuple(items)
    raise TypeError(
        f"checkpoint state {where} is a {type(obj).__module__}.{type(obj).__qualname__}, which torch's safe loader "
        "(weights_only) refuses: keep it as tensors, dicts, lists, tuples, str, numbers or None"
    )


def is_disk_full(err: BaseException | None) -> bool:
    """Whether ``err`` is, or was raised while handling, an OSError for a full disk or quota."""
    seen = 0
    while err is not None and seen < 10:
        if isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        err, seen = err.__cause__ or err.__context__, seen + 1
    return False


def _resume_command() -> str:
    """The command this process was started with, ``--resume`` added: what continues it."""
    argv = [a for a in sys.argv if a != "--resume"]
    return shlex.join([Path(sys.executable).name, *argv, "--resume"])


def disk_full_message(run_dir: str | os.PathLike, what: str = "a file") -> str:
    """``no space left on the device of RUN_DIR ...``: the one line a run ends with when its disk is full."""
    run_dir = Path(run_dir)
    path = run_dir / CHECKPOINT_NAME
    steps = saved_env_steps(path) if path.is_file() else None
    if steps is None:
        then = "the run has no checkpoint yet, so it cannot be continued: free some space and start it again"
    else:
        then = f"free some space, then `{_resume_command()}` continues from env step {steps} ({path})"
    return f"no space left on the device of {run_dir} while writing {what}: {then}."


def _write_payload(tmp: Path, payload: Any, env_steps: Any) -> None:
    """``payload`` (``_plain`` already) to ``tmp`` behind its header (``atomic_replace`` syncs it). An OSError torch
    reported as its own RuntimeError (a full disk) is raised as itself, with torch's error as its cause."""
    with open(tmp, "wb") as f:
        f.write(_header({}))  # rewritten below, once the payload's size and hash are known
        writer = _HashingWriter(f)
        try:
            torch.save(payload, writer)
        except BaseException as err:
            if writer.error is not None and not isinstance(err, OSError):
                raise writer.error from err
            raise
        f.seek(0)
        meta = {"format": CHECKPOINT_FORMAT, "bytes": writer.bytes, "sha256": writer.sha256.hexdigest()}
        f.write(_header({**meta, "env_steps": env_steps}))


def save_checkpoint(run_dir: str | os.PathLike, state: Mapping[str, Any]) -> Path:
    """Write ``state`` to ``run_dir/checkpoint.pt`` atomically, checksummed; return its path.

    The payload records the run the checkpoint belongs to (``run_identity`` of ``run_dir/config.json``; None without
    one) unless ``state`` has a ``"run"``, and holds only what torch's safe loader reads (``_plain``). The
    ``checkpoint.pt`` it replaces becomes ``checkpoint.prev.pt`` if it is intact (an older intact one is kept
    otherwise). That costs the disk of a second checkpoint and one read of the old one.

    Raises:
        DiskFullError: the disk filled up: no temporary file is left, the last checkpoint is untouched, and the
            message says which folder and the ``--resume`` command.
        TypeError: ``state`` holds something the safe loader would refuse (named by its place).
    """
    run_dir = Path(run_dir)
    path, previous = run_dir / CHECKPOINT_NAME, run_dir / PREVIOUS_CHECKPOINT_NAME
    payload = _plain({"run": _read_identity(run_dir)[0], **state}, "")
    try:
        with atomic_replace(path) as tmp:
            _write_payload(tmp, payload, state.get("env_steps"))
            if path.is_file() and _problem(path) is None:
                with atomic_replace(previous) as kept:
                    _second_name(path, kept)  # checkpoint.pt never goes missing meanwhile
    except BaseException as err:
        if is_disk_full(err):
            raise DiskFullError(
                disk_full_message(run_dir, f"the checkpoint at env step {state.get('env_steps')}")
            ) from None
        raise
    return path


def _second_name(path: Path, name: Path) -> None:
    """Give the file at ``path`` a second name (a hard link; a copy on a filesystem without them)."""
    try:
        os.link(path, name)
    except OSError:
        shutil.copyfile(path, name)


def _read_header(path: Path, file: Any) -> dict[str, Any] | None:
    """The header's fields; None for a format-1 file. Raises ``CheckpointError`` for anything else."""
    start = file.read(_HEADER_BYTES)
    if not start:
        raise _damaged(path, "it is empty (0 bytes): the disk filled up or the file was truncated")
    if start.startswith(_ZIP_MAGIC):
        return None
    if not start.startswith(_MAGIC):
        raise _damaged(path, f"it is not a resact-bench checkpoint (it starts with {start[:16]!r})")
    try:
        meta = json.loads(start[len(_MAGIC) :].decode())
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        raise _damaged(path, "its header is damaged or cut short") from None
    fields = {"format": int, "bytes": int, "sha256": str}
    if not isinstance(meta, dict) or any(
        isinstance(meta.get(k), bool) or not isinstance(meta.get(k), t) for k, t in fields.items()
    ):
        raise _damaged(
            path, f"its header is damaged: it must hold an int format, an int bytes and a str sha256, got {meta!r}"
        )
    if meta["format"] > CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path} is of checkpoint format {meta['format']}, newer than this resact-bench reads "
            f"({CHECKPOINT_FORMAT}): resume it with the version that wrote it"
        )
    if meta["format"] < 1:
        raise _damaged(path, f"its header names format {meta['format']}, which never existed")
    return meta


def _problem(path: Path) -> str | None:
    """What is wrong with the checkpoint at ``path`` (size, checksum), or None if it is intact."""
    try:
        verify_checkpoint(path)
    except CheckpointError as err:
        return str(err)
    except OSError as err:
        return f"checkpoint {path} cannot be read ({err.strerror or err})"
    return None


def verify_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """The header of the checkpoint at ``path`` once its payload's size and sha256 match it (``{"format": 1}`` for a
    format-1 file, which has none to check).

    Raises:
        CheckpointError: the file is empty, cut short, changed since it was written, or not a checkpoint.
    """
    path = Path(path)
    if path.is_symlink() or (path.exists() and not path.is_file()):
        raise _damaged(path, "it is not a regular file (a symlink, a FIFO or a device)")
    with open(path, "rb") as f:
        meta = _read_header(path, f)
        if meta is None:
            return {"format": 1}
        digest, size = hashlib.sha256(), 0
        while chunk := f.read(1 << 24):
            digest.update(chunk)
            size += len(chunk)
    if size != meta["bytes"]:
        raise _damaged(path, f"it is cut short or padded: {size} payload bytes where {meta['bytes']} were written")
    if digest.hexdigest() != meta["sha256"]:
        raise _damaged(path, "its bytes changed since it was written (the sha256 of its payload does not match)")
    return meta


def _fallback(run_dir: Path) -> str:
    """Whether ``checkpoint.prev.pt`` can stand in for a damaged ``checkpoint.pt``, and how."""
    previous = run_dir / PREVIOUS_CHECKPOINT_NAME
    if not previous.is_file():
        return (
            f"There is no previous checkpoint ({PREVIOUS_CHECKPOINT_NAME}) to fall back to: move {run_dir} away "
            "and start the run again."
        )
    problem = _problem(previous)
    if problem is not None:
        return f"The previous checkpoint is damaged too ({problem}): move {run_dir} away and start the run again."
    steps = verify_checkpoint(previous).get("env_steps")
    at = f" (env step {steps})" if steps is not None else ""
    return (
        f"The previous checkpoint {previous}{at} is intact: to resume from it, move {CHECKPOINT_NAME} away, rename "
        f"{PREVIOUS_CHECKPOINT_NAME} to {CHECKPOINT_NAME} and run with --resume again; the run repeats the steps "
        "since then (a replay ring on disk, replay/, is put back to that checkpoint too)."
    )


def _damaged(path: Path, what: str) -> CheckpointError:
    return CheckpointError(f"checkpoint {path} cannot be used: {what}.")


def _old_format(path: Path, version: int) -> CheckpointError:
    what = "has no header (format 1, before checksums)" if version == 1 else f"is of checkpoint format {version}"
    return CheckpointError(
        f"checkpoint {path} cannot be used: it {what}, written by a resact-bench before format "
        f"{CHECKPOINT_FORMAT}; reading it needs Python's full unpickler, which runs whatever code a file names, and it "
        "records no run to check it against, so it is not loaded. Resume the run with the commit that wrote it "
        f"(provenance.json's git_commit); or, if you know it is this run's, convert it: `resact-bench "
        f"upgrade-checkpoint {path.parent}` (reads it without running code, keeps the original)."
    )


def _check_identity(path: Path, run_dir: Path, recorded: Any) -> None:
    """Raise ``CheckpointError`` unless the checkpoint's ``"run"`` is ``run_dir``'s (its ``config.json``)."""
    expected, why = _read_identity(run_dir)
    if expected is None:
        raise CheckpointError(
            f"checkpoint {path} cannot be matched to its run: {why}, which names the agent, task, seed and flags the "
            "checkpoint must be of; put the run's config.json back"
        )
    if not isinstance(recorded, Mapping) or set(recorded) != set(expected):
        raise CheckpointError(
            f"checkpoint {path} records no run (agent, task, seed, flags) to match {run_dir} against; it was not "
            "written by resact-bench's training loop for this directory: move it away"
        )
    differ = [k for k in ("agent", "task", "seed", "flags") if recorded[k] != expected[k]]
    if differ:

        def show(identity: Mapping[str, Any]) -> str:
            return (
                f"agent {identity['agent']}, task {identity['task']}, seed {identity['seed']}, "
                f"flags {str(identity['flags'])[:12]}"
            )

        raise CheckpointError(
            f"checkpoint {path} is not this run's: it is of {show(recorded)}, but {run_dir}/config.json is of "
            f"{show(expected)} (differs in {', '.join(differ)}). It was copied from another run: put this run's own "
            "checkpoint back, or move the directory away and start the run again."
        )


def load_checkpoint(run_dir: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any] | None:
    """The state saved by ``save_checkpoint``, verified, read safely and checked to be ``run_dir``'s, or None if the
    run has none yet.

    The payload is read with ``torch.load(..., weights_only=True)``: tensors and plain data only, so a crafted file
    cannot run code. It must record the run of ``run_dir/config.json`` (agent, task, seed, flags digest); a bare
    directory without ``config.json`` (a test's) takes only a checkpoint that records no run either.

    Raises:
        CheckpointError: the checkpoint is damaged (empty, cut short, bytes changed, not a checkpoint; the message
            says whether ``checkpoint.prev.pt`` is intact, and how to fall back to it), of an old format, holds more
            than tensors and plain data, or is another run's (the message names both).
    """
    run_dir = Path(run_dir)
    path = run_dir / CHECKPOINT_NAME
    if not path.exists() and not path.is_symlink():
        return None
    try:
        meta = verify_checkpoint(path)
    except CheckpointError as err:
        raise CheckpointError(f"{err} {_fallback(run_dir)}") from None
    except OSError as err:
        raise CheckpointError(f"checkpoint {path} cannot be read: {err.strerror or err}.") from None
    if meta["format"] < CHECKPOINT_FORMAT:
        raise _old_format(path, meta["format"])
    with open(path, "rb") as f:
        f.seek(_HEADER_BYTES)
        payload = io.BytesIO(f.read())
    try:
        state = torch.load(payload, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        first = str(err).strip().splitlines()[-1][:300] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"checkpoint {path} cannot be used: it holds more than tensors and plain data, which resact-bench never "
            f"writes, so it is not loaded (torch's safe loader: {first}). Move it away."
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError, ImportError, AttributeError, KeyError) as err:
        # checksum right but unreadable: another torch's file, or one made to look like ours
        damaged = _damaged(path, f"torch could not read it ({type(err).__name__}: {err})")
        raise CheckpointError(f"{damaged} {_fallback(run_dir)}") from None
    steps = state.get("env_steps") if isinstance(state, dict) else None
    if isinstance(steps, bool) or not isinstance(steps, int):
        what = "a dict without an int env_steps" if isinstance(state, dict) else f"a {type(state).__name__}"
        raise CheckpointError(
            f"checkpoint {path} cannot be used: its payload is {what}, not a training checkpoint: it was not "
            "written by resact-bench's training loop. Move it away."
        )
    if (run_dir / "config.json").exists() or state.get("run") is not None:
        _check_identity(path, run_dir, state.get("run"))
    return state


def saved_env_steps(path: str | os.PathLike) -> Any:
    """The env step of the checkpoint at ``path``, from its header (never from its payload, so without verifying or
    loading it); "?" if unreadable or of format 1."""
    try:
        with open(path, "rb") as f:
            meta = _read_header(path, f)
        return "?" if meta is None else meta.get("env_steps", "?")
    except (CheckpointError, OSError):
        return "?"


def resume_checkpoint(
    run_dir: str | os.PathLike, *, agent: str | None = None, task: str | None = None, seed: int | None = None
) -> dict[str, Any] | None:
    """For ``--resume``: the checkpoint of ``run_dir``; None if the directory holds no results yet (start afresh).

    Everything is checked before anything is written (the lock file gets this process' details only once the run
    goes on, ``RunLogger``): the lock, the checkpoint (intact, safe, ``run_dir``'s own by its ``config.json``, and of
    ``agent``, ``task``, ``seed`` where given: the run directory's own), and that ``evals.jsonl`` holds the
    evaluations it counts. A refused resume leaves the directory as it was, byte for byte.

    Raises:
        RunDirLockedError: the run is still alive (another process holds the directory's lock): pid, host, start.
        ResumeError: the run finished (nothing to resume), or it is broken (``records.run_status``: its
            ``summary.json`` cannot be read, or it has evaluations but no checkpoint, being killed before its first
            one: its results cannot be continued, and starting afresh would overwrite them).
        CheckpointError: the checkpoint is damaged (the message says whether the previous one is intact), unsafe,
            of an old format, or another run's, or ``evals.jsonl`` lacks evaluations it counts.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return None  # nothing to resume; RunLogger locks the directory it makes
    lock = lock_run_dir(run_dir, record=False)  # held until the process ends: the run being resumed must not be alive
    try:
        checkpoint = _checked_resume(run_dir, agent, task, seed)
    except BaseException:
        lock.release()  # nothing was written: the directory stays as it was
        raise
    return checkpoint


def _checked_resume(run_dir: Path, agent: str | None, task: str | None, seed: int | None) -> dict[str, Any] | None:
    from resact_bench.training.runlog import kept_evals

    status = run_status(run_dir, locked=True)  # the lock is this process': only the files tell
    if status.state == "finished":
        raise ResumeError(f"{run_dir} holds a finished run: there is nothing to resume")
    if status.state == "broken":
        raise ResumeError(f"--resume: {status.reason}. Move the directory away to run it again.")
    checkpoint = load_checkpoint(run_dir)
    if checkpoint is None:
        return None  # a run that stopped before its first checkpoint and evaluation: it starts afresh
    evals = run_dir / "evals.jsonl"
    path = run_dir / CHECKPOINT_NAME
    recorded = checkpoint.get("run") or {}
    given = {"agent": agent, "task": None if task is None else _task_name(task), "seed": seed}
    differ = [k for k, v in given.items() if v is not None and recorded.get(k) != v]
    if differ:
        raise CheckpointError(
            f"checkpoint {path} is not this run's: it is of "
            + ", ".join(f"{k} {recorded.get(k)}" for k in given)
            + ", but --resume was given "
            + ", ".join(f"{k} {v}" for k, v in given.items())
            + f" (differs in {', '.join(differ)}), whose run directory is {run_dir}. It was copied from another run: "
            "put this run's own checkpoint (and config.json) back, or move the directory away and start again."
        )
    problem = training_state_problem(checkpoint)
    if problem is not None:
        raise CheckpointError(
            f"checkpoint {path} cannot be resumed: {problem}; it was not written by resact-bench's training loop. "
            "Move it away."
        )
    try:
        kept_evals(evals, checkpoint["log"]["evals"])
    except ValueError as err:
        raise CheckpointError(
            f"checkpoint {path} does not go with {evals}: {err}. Put the run's own evals.jsonl back, or move the "
            "directory away and start again."
        ) from None
    return checkpoint
