"""Checkpoints that survive SIGKILL, and a stop on losses that are no longer finite.

- ``rng_state()`` / ``set_rng_state(state)``: every global RNG a run draws from (Python, NumPy, torch CPU and CUDA).
- ``save_checkpoint(run_dir, state)``: ``torch.save`` behind a header holding the format version, the payload's size
  and its sha256, to a temporary file, fsync, then rename over ``checkpoint.pt``: a kill at any instant leaves the
  previous checkpoint or the new one, never half of one. The checkpoint it replaces, if intact, stays as
  ``checkpoint.prev.pt``, so one bad write or a damaged disk block never leaves a run with nothing to resume from.
- ``load_checkpoint(run_dir)``: the last checkpoint, verified (size and checksum), or None; a damaged one raises
  ``CheckpointError`` saying what is wrong and whether ``checkpoint.prev.pt`` is intact to fall back to.
- ``verify_checkpoint(path)``: the header of an intact checkpoint (format, size, sha256, env step), without loading it.
- ``CheckpointSchedule``: when to take one: at the first episode boundary at or after each multiple of
  ``every_env_steps``, and after every ``every_s`` seconds of wall time (``--checkpoint-minutes``). At a boundary
  the next episode starts from a reset with a seed derived from the run's, so a resumed run meets the same
  environment states as one never interrupted, with nothing of the simulator to save.
- ``check_finite(losses, env_steps, run_dir)``: raises ``NonFiniteLossError`` naming the loss, the step and the last
  good checkpoint, which stays usable (it is only ever replaced by a complete newer one).
- ``episode_seed(seed, episode)``: the reset seed of a training episode, from the run's seed and the episode's index.
- ``Counters``, ``training_state(...)`` / ``restore_training_state(...)``: what an agent's checkpoint holds besides
  its algorithm's own networks: the loop's counters, every RNG, the replay buffer's and the run log's state.
- ``resume_checkpoint(run_dir)``: for ``--resume``, the checkpoint to continue from, or None to start afresh; it locks
  the run directory first (``resact_bench.runlock``), so a run that is still alive is never resumed under it.

The replay buffer is not in ``checkpoint.pt``: it lives memory-mapped in the run directory (``ReplayBuffer(...,
storage_dir=...)``), and the checkpoint holds only its counters (``buffer.state_dict()``), so a checkpoint costs
kilobytes and milliseconds whatever the buffer's size (``docs/run_records.md``, "Checkpoint and resume").
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import random
import shutil
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from resact_bench.errors import CheckpointError, ResactBenchError
from resact_bench.runlock import lock_run_dir

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_NAME",
    "PREVIOUS_CHECKPOINT_NAME",
    "CheckpointError",
    "CheckpointSchedule",
    "Counters",
    "NonFiniteLossError",
    "ResumeError",
    "check_finite",
    "episode_seed",
    "load_checkpoint",
    "restore_training_state",
    "resume_checkpoint",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
    "training_state",
    "verify_checkpoint",
]

CHECKPOINT_NAME = "checkpoint.pt"
PREVIOUS_CHECKPOINT_NAME = "checkpoint.prev.pt"
"""The checkpoint before the last, kept when ``save_checkpoint`` replaces an intact ``checkpoint.pt``."""
CHECKPOINT_FORMAT = 2
"""Format 2: a header line (format, payload bytes, sha256, env step), then the ``torch.save`` payload. Format 1
(before checksums) was the bare ``torch.save`` zip; it still loads, unverified."""

_MAGIC = b"resact-bench checkpoint "
_HEADER_BYTES = 256  # the magic, a JSON object padded with spaces, a newline
_ZIP_MAGIC = b"PK\x03\x04"  # format 1: torch.save's zip archive


class NonFiniteLossError(ResactBenchError, FloatingPointError):
    """A training loss became NaN or infinite."""


class ResumeError(ResactBenchError, FileExistsError):
    """``--resume`` found a run directory that cannot be continued (results but no checkpoint, or a finished run)."""


def rng_state() -> dict[str, Any]:
    """The state of every global RNG a training run uses."""
    state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore what ``rng_state()`` returned."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


class _HashingWriter:
    """The file ``torch.save`` writes to: counts and hashes every byte on its way to ``file``."""

    def __init__(self, file: Any):
        self.file, self.sha256, self.bytes = file, hashlib.sha256(), 0

    def write(self, data: bytes) -> int:
        self.sha256.update(data)
        self.bytes += len(data)
        return self.file.write(data)

    def flush(self) -> None:
        self.file.flush()


def _header(meta: Mapping[str, Any]) -> bytes:
    body = json.dumps(dict(meta), separators=(",", ":")).encode()
    return _MAGIC + body.ljust(_HEADER_BYTES - len(_MAGIC) - 1) + b"\n"


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)  # make the renames themselves durable
    finally:
        os.close(fd)


def save_checkpoint(run_dir: str | os.PathLike, state: Mapping[str, Any]) -> Path:
    """Write ``state`` to ``run_dir/checkpoint.pt`` atomically, checksummed; return its path.

    The ``checkpoint.pt`` it replaces becomes ``checkpoint.prev.pt`` if it is intact (an older intact one is kept
    otherwise). That costs the disk of a second checkpoint and one read of the old one.
    """
    run_dir = Path(run_dir)
    path, previous = run_dir / CHECKPOINT_NAME, run_dir / PREVIOUS_CHECKPOINT_NAME
    tmp = path.with_name(f".{CHECKPOINT_NAME}.tmp")
    with open(tmp, "wb") as f:
        f.write(_header({}))  # rewritten below, once the payload's size and hash are known
        writer = _HashingWriter(f)
        torch.save(dict(state), writer)
        f.seek(0)
        f.write(
            _header(
                {
                    "format": CHECKPOINT_FORMAT,
                    "bytes": writer.bytes,
                    "sha256": writer.sha256.hexdigest(),
                    "env_steps": state.get("env_steps"),
                }
            )
        )
        f.flush()
        os.fsync(f.fileno())
    if path.is_file() and _problem(path) is None:
        kept = previous.with_name(f".{PREVIOUS_CHECKPOINT_NAME}.tmp")
        kept.unlink(missing_ok=True)
        try:
            os.link(path, kept)  # a second name for the old checkpoint: checkpoint.pt never goes missing
        except OSError:  # a filesystem without hard links
            shutil.copyfile(path, kept)
        os.replace(kept, previous)
    os.replace(tmp, path)
    _fsync_dir(run_dir)
    return path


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
        int(meta["format"]), int(meta["bytes"]), str(meta["sha256"])
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError):
        raise _damaged(path, "its header is damaged or cut short") from None
    if meta["format"] > CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path} is of checkpoint format {meta['format']}, newer than this resact-bench reads "
            f"({CHECKPOINT_FORMAT}): resume it with the version that wrote it"
        )
    return meta


def _problem(path: Path) -> str | None:
    """What is wrong with the checkpoint at ``path`` (size, checksum), or None if it is intact."""
    try:
        verify_checkpoint(path)
    except CheckpointError as err:
        return str(err)
    return None


def verify_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """The header of the checkpoint at ``path`` once its payload's size and sha256 match it (``{"format": 1}`` for a
    format-1 file, which has none to check).

    Raises:
        CheckpointError: the file is empty, cut short, changed since it was written, or not a checkpoint.
    """
    path = Path(path)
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


def load_checkpoint(run_dir: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any] | None:
    """The state saved by ``save_checkpoint``, verified, or None if the run has none yet.

    Raises:
        CheckpointError: the checkpoint is damaged (empty, cut short, bytes changed, not a checkpoint); the message
            says what is wrong and whether ``checkpoint.prev.pt`` is intact, and how to fall back to it.
    """
    run_dir = Path(run_dir)
    path = run_dir / CHECKPOINT_NAME
    if not path.is_file():
        return None
    try:
        meta = verify_checkpoint(path)
        if meta["format"] == 1:
            payload: Any = path  # unverifiable: only what torch's reader checks
        else:
            with open(path, "rb") as f:
                f.seek(_HEADER_BYTES)
                payload = io.BytesIO(f.read())
        try:
            # Our own files: optimiser states, RNG tuples and numpy arrays need the full unpickler.
            return torch.load(payload, map_location=map_location, weights_only=False)
        except (RuntimeError, EOFError, OSError, ValueError, ImportError, AttributeError) as err:
            # checksum right (or none to check) but unreadable: a format-1 file cut short, or another torch's pickle
            raise _damaged(path, f"torch could not read it ({type(err).__name__}: {err})") from None
    except CheckpointError as err:
        raise CheckpointError(f"{err} {_fallback(run_dir)}") from None


class CheckpointSchedule:
    """Checkpoint at the first episode boundary at or after each multiple of ``every_env_steps`` (0: never), and at
    the first one after ``every_s`` seconds of wall time since the last checkpoint (None or 0: no time-based ones).

    The time-based checkpoints bound what a crash or a ``kill -9`` costs on a slow device (minutes, where 50K env steps
    are days on a CPU); any episode boundary is as good a place as another to resume from, so they change nothing in
    what the run learns. ``clock`` (``time.monotonic``) is for tests.
    """

    def __init__(
        self,
        every_env_steps: int,
        last_env_steps: int = 0,
        every_s: float | None = None,
        clock: Any = time.monotonic,
    ):
        if isinstance(every_env_steps, bool) or not isinstance(every_env_steps, int) or every_env_steps < 0:
            raise ValueError(f"checkpoint interval must be an int >= 0 env steps, got {every_env_steps!r}")
        if every_s is not None and not (isinstance(every_s, (int, float)) and math.isfinite(every_s) and every_s >= 0):
            raise ValueError(f"checkpoint wall-time interval must be a number of seconds >= 0, got {every_s!r}")
        self.every = every_env_steps
        self.every_s = every_s or None
        self.last = last_env_steps
        self._clock = clock
        self.last_time = clock()

    def due(self, env_steps: int, episode_ended: bool) -> bool:
        if not self.every or not episode_ended:
            return False
        if self.every_s is not None and self._clock() - self.last_time >= self.every_s:
            return True
        return env_steps // self.every > self.last // self.every

    def taken(self, env_steps: int) -> None:
        self.last = env_steps
        self.last_time = self._clock()


def check_finite(losses: Mapping[str, Any], env_steps: int, run_dir: str | os.PathLike | None = None) -> None:
    """Raise ``NonFiniteLossError`` if any loss is NaN or infinite, saying where the last good checkpoint is."""
    bad = {}
    for name, value in losses.items():
        number = float(value.detach()) if isinstance(value, torch.Tensor) else float(value)
        if not math.isfinite(number):
            bad[name] = number
    if not bad:
        return
    where = ""
    if run_dir is not None:
        path = Path(run_dir) / CHECKPOINT_NAME
        if path.is_file():
            saved = _checkpoint_env_steps(path)
            where = f" The last good checkpoint is {path} (env step {saved}); it is untouched and --resume continues from it."
        else:
            where = f" No checkpoint was taken yet in {run_dir}."
    names = ", ".join(f"{k}={v}" for k, v in bad.items())
    raise NonFiniteLossError(
        f"training stopped: loss {names} at env step {env_steps}.{where} Lower the learning rates or check the "
        "rewards and observations for NaN."
    )


def _checkpoint_env_steps(path: Path) -> Any:
    """The env step of a checkpoint, from its header (format 1: from its content); "?" if unreadable."""
    try:
        with open(path, "rb") as f:
            meta = _read_header(path, f)
        if meta is None:
            return torch.load(path, map_location="cpu", weights_only=False).get("env_steps", "?")
        return meta.get("env_steps", "?")
    except (CheckpointError, RuntimeError, EOFError, OSError):
        return "?"


def episode_seed(seed: int, episode: int) -> int:
    """The ``env.reset(seed=...)`` of training episode ``episode`` (0, 1, ...) of a run seeded ``seed``.

    Derived from both through NumPy's ``SeedSequence``, never from the env's running RNG, so that a resumed run meets
    the episodes an uninterrupted one meets with nothing of the simulator saved; and unlike ``seed + episode``, runs
    of neighbouring seeds share no episode (the evaluation env's ``seed + 10_000 + i`` are unrelated draws too).

    Example:
        >>> episode_seed(1, 0) == episode_seed(1, 0) != episode_seed(1, 1)
        True
    """
    for name, value in (("seed", seed), ("episode", episode)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name} must be an int >= 0, got {value!r}")
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1)[0])


class Counters(NamedTuple):
    """An agent loop's counters, saved in its checkpoint (also as top-level keys of ``checkpoint.pt``)."""

    env_steps: int
    """Environment steps done (simulator steps, action repeat included)."""
    agent_steps: int
    """Agent steps (policy decisions) done."""
    episodes: int
    """Training episodes finished; the next one is reset with ``episode_seed(seed, episodes)``."""
    updates: int
    """Gradient updates done."""
    next_eval: int
    """Environment steps at which the next evaluation is due."""


def _states(objects: Mapping[str, Any]) -> dict[str, Any]:
    return {
        name: obj.state_dict() if hasattr(obj, "state_dict") else obj.detach().clone() for name, obj in objects.items()
    }


def training_state(
    counters: Counters, learner: Mapping[str, Any], *, replay_buffer: Any, log: Any, action_space: Any
) -> dict[str, Any]:
    """Everything a checkpoint holds, for ``save_checkpoint``; take it between two episodes (``CheckpointSchedule``).

    Args:
        counters: The loop's counters.
        learner: The algorithm's state by name: modules and optimisers (their ``state_dict()``) and bare tensors
            such as ``log_alpha`` (copied).
        replay_buffer: A ``ReplayBuffer``, best with ``storage_dir`` (then only its counters are saved).
        log: The run's ``RunLogger``.
        action_space: The training env's action space, whose RNG draws the random actions before learning starts.

    Besides those: ``rng_state()`` (Python, NumPy, torch CPU and CUDA: the policy's samples, the augmentations).
    """
    return {
        **counters._asdict(),
        "learner": _states(learner),
        "rng": rng_state(),
        "action_space_rng": action_space.np_random.bit_generator.state,
        "replay_buffer": replay_buffer.state_dict(),  # last: it starts the buffer's undo log for this checkpoint
        "log": log.state_dict(),
    }


def restore_training_state(
    checkpoint: Mapping[str, Any], learner: Mapping[str, Any], *, replay_buffer: Any, action_space: Any
) -> Counters:
    """Put ``learner``, the replay buffer and every RNG back as ``training_state`` found them; return the counters.

    Call it after building the networks, optimisers and buffer as a fresh run does (their construction draws from
    the RNGs, which this then resets). The run log is restored by ``RunLogger(..., resume_state=checkpoint["log"])``.
    """
    missing = sorted(set(learner) - set(checkpoint["learner"]))
    if missing:
        raise KeyError(f"the checkpoint holds no state for {', '.join(missing)}: it is of another agent")
    for name, obj in learner.items():
        if hasattr(obj, "load_state_dict"):
            obj.load_state_dict(checkpoint["learner"][name])
        else:
            with torch.no_grad():
                obj.copy_(checkpoint["learner"][name])
    replay_buffer.load_state_dict(checkpoint["replay_buffer"])
    action_space.np_random.bit_generator.state = checkpoint["action_space_rng"]
    set_rng_state(checkpoint["rng"])
    return Counters(*(int(checkpoint[name]) for name in Counters._fields))


def resume_checkpoint(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """For ``--resume``: the checkpoint of ``run_dir``; None if the directory holds no results yet (start afresh).

    Raises:
        RunDirLockedError: the run is still alive (another process holds the directory's lock): pid, host, start.
        ResumeError: the run finished (nothing to resume), or it has evaluations but no checkpoint (it was killed
            before its first one: its results cannot be continued, and starting afresh would overwrite them).
        CheckpointError: the checkpoint is damaged; the message says whether the previous one is intact.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return None  # nothing to resume; RunLogger locks the directory it makes
    lock_run_dir(run_dir)  # held until the process ends: the run being resumed must not be alive
    summary = run_dir / "summary.json"
    if summary.is_file() and json.loads(summary.read_text()).get("finished"):
        raise ResumeError(f"{run_dir} holds a finished run: there is nothing to resume")
    checkpoint = load_checkpoint(run_dir)
    evals = run_dir / "evals.jsonl"
    if checkpoint is None and evals.is_file() and evals.stat().st_size > 0:
        raise ResumeError(
            f"--resume: {run_dir} holds evaluations but no {CHECKPOINT_NAME} (the run stopped before its first "
            "checkpoint, see --checkpoint-every), so it cannot be continued. Move the directory away to run it again."
        )
    return checkpoint
