"""``resact-bench upgrade-checkpoint RUN_DIR...``: the checkpoints of formats 1 and 2 rewritten in format 3, on request.

Formats 1 and 2 (``training.checkpoint``) hold NumPy arrays (the RNG key, the replay buffer's last frame stack)
and record no run, so ``--resume`` and ``analyze`` refuse them rather than use Python's full unpickler, which runs
whatever code a file names. For a run directory of one's own (a run started before format 3) this converts them:

- it reads each with torch's safe loader, allowing NumPy's array, dtype and scalar constructors and nothing else, so
  no code can run (a file naming any other object is refused and left as it is);
- it turns the arrays into what format 3 holds (``checkpoint._plain``; NumPy's RNG key a list of ints), and records
  the run of the directory's ``config.json``: running the command is the user's word that the checkpoint is that
  run's, which format 1 and 2 cannot show;
- it writes the format-3 file in its place (atomically) and keeps the original beside it as ``<name>.format<N>``, to
  delete once the run has resumed.

``checkpoint.pt`` and ``checkpoint.prev.pt`` are converted where present; files already in format 3 are left alone.
The directory is locked meanwhile (``training.runlock``): a live run's is refused. Exit status: 0 when every
directory was converted (or had nothing to convert), 1 otherwise, one line per problem.
"""

from __future__ import annotations

import argparse
import io
import os
import pickle
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from resact_bench.atomic_files import atomic_replace
from resact_bench.errors import CheckpointError, ResactBenchError
from resact_bench.training.checkpoint import (
    _HEADER_BYTES,
    CHECKPOINT_FORMAT,
    _plain,
    _read_identity,
    _second_name,
    _write_payload,
    verify_checkpoint,
)
from resact_bench.training.records import CHECKPOINT_NAME, PREVIOUS_CHECKPOINT_NAME
from resact_bench.training.runlock import lock_run_dir

__all__ = ["NUMPY_GLOBALS", "main", "upgrade_run_dir"]

_multiarray = np._core.multiarray if hasattr(np, "_core") else np.core.multiarray
_NOT_NUMBERS = ("ObjectDType", "StringDType", "StrDType", "BytesDType", "VoidDType")
NUMPY_GLOBALS = [
    np.ndarray,
    np.dtype,
    *(getattr(np.dtypes, name) for name in dir(np.dtypes) if name.endswith("DType") and name not in _NOT_NUMBERS),
    *((_multiarray._reconstruct, f"{module}.multiarray._reconstruct") for module in ("numpy._core", "numpy.core")),
    *((_multiarray.scalar, f"{module}.multiarray.scalar") for module in ("numpy._core", "numpy.core")),
]
"""What a format-1 or format-2 payload may name besides torch's own: NumPy arrays, numeric dtypes and scalars (under
NumPy 2's module names and NumPy 1's), which build data and run nothing."""


def _read_old(path: Path, version: int) -> dict:
    data = path.read_bytes()
    payload = io.BytesIO(data if version == 1 else data[_HEADER_BYTES:])
    try:
        with torch.serialization.safe_globals(NUMPY_GLOBALS):
            state = torch.load(payload, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        first = str(err).strip().splitlines()[-1][:300] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"{path}: holds more than tensors, plain data and NumPy arrays ({first}): not resact-bench's, not "
            "converted, left as it is"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError, KeyError, AttributeError) as err:
        raise CheckpointError(f"{path}: torch could not read it ({type(err).__name__}: {err}): not converted") from None
    steps = state.get("env_steps") if isinstance(state, dict) else None
    if isinstance(steps, bool) or not isinstance(steps, int):
        raise CheckpointError(f"{path}: its payload is not a training checkpoint (no int env_steps): not converted")
    return state


def _numpy_rng_as_lists(state: dict) -> None:
    """NumPy's global RNG state as ``rng_state.rng_state()`` keeps it now: its key a list of ints."""
    rng = state.get("rng")
    if isinstance(rng, dict) and isinstance(rng.get("numpy"), tuple) and len(rng["numpy"]) == 5:
        kind, key, pos, has_gauss, cached = rng["numpy"]
        rng["numpy"] = (kind, np.asarray(key).tolist(), int(pos), int(has_gauss), float(cached))


def upgrade_run_dir(run_dir: str | os.PathLike) -> list[str]:
    """Convert ``run_dir``'s checkpoints of formats 1 and 2 to format 3 (see the module's docstring); what was done,
    one line per file.

    Raises:
        CheckpointError: no readable ``config.json``, a damaged checkpoint, or one holding anything but tensors, plain
            data and NumPy arrays (nothing of that file is changed).
        RunDirLockedError: a live run holds the directory.
    """
    run_dir = Path(run_dir)
    identity, why = _read_identity(run_dir)
    if identity is None:
        raise CheckpointError(f"{why}: the checkpoints cannot be given their run, nothing converted")
    done = []
    lock = lock_run_dir(run_dir)
    try:
        for name in (CHECKPOINT_NAME, PREVIOUS_CHECKPOINT_NAME):
            path = run_dir / name
            if not path.is_file():
                continue
            version = verify_checkpoint(path)["format"]
            if version >= CHECKPOINT_FORMAT:
                done.append(f"{path}: already of format {version}, left alone")
                continue
            state = _read_old(path, version)
            _numpy_rng_as_lists(state)
            payload = _plain({**state, "run": identity}, "")
            kept = path.with_name(f"{name}.format{version}")
            if os.path.lexists(kept) and (kept.is_symlink() or not kept.is_file()):
                raise CheckpointError(
                    f"{kept}, where the original of {path} would be kept, is not a regular file (a folder, a symlink "
                    "or a device): move it away and run this again; nothing of that file is changed"
                )
            with atomic_replace(path) as tmp:
                _write_payload(tmp, payload, state["env_steps"])
                kept.unlink(missing_ok=True)
                _second_name(path, kept)  # the original keeps a name until the new file has replaced it
            done.append(
                f"{path}: format {version} -> {CHECKPOINT_FORMAT} (env step {state['env_steps']}, run of "
                f"{run_dir / 'config.json'}); the original is kept as {kept}"
            )
    finally:
        lock.release()
    return done or [f"{run_dir}: no checkpoint to convert"]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``resact-bench upgrade-checkpoint``; ``argv`` excludes the program and subcommand names."""
    parser = argparse.ArgumentParser(
        prog="resact-bench upgrade-checkpoint",
        description="Rewrite the checkpoints (formats 1 and 2) of your own run directories in format 3, read without "
        "running code; each records the run of its directory's config.json, and the original is kept as "
        "<name>.format<N>.",
    )
    parser.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR", help="run directories of your own runs")
    args = parser.parse_args(sys.argv[1:] if argv is None else list(argv))
    failed = 0
    for run_dir in args.run_dirs:
        try:
            for line in upgrade_run_dir(run_dir):
                print(line)
        except ResactBenchError as err:
            print(f"resact-bench upgrade-checkpoint: {err}", file=sys.stderr)
            failed += 1
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
