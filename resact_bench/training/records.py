"""Run directories as files: where a run's directory is, what state its run is in, and its records read back (the
schema of ``docs/run_records.md``, version 1). Torch-free, so the leaderboard and the sweep can read records without
the learning stack; ``resact_bench.training.runlog`` writes them.

- ``run_dir_for(out_dir, agent, task, seed)``: the path of a run's directory.
- ``run_status(run_dir)``: ``new``, ``resumable``, ``running``, ``finished`` or ``broken`` (with the reason), and
  whether a fresh start would overwrite results: the one answer the sweep, ``--resume``, the flag check and the run
  logger go by.
- ``unsafe_entry_problem(run_dir)``: a file or folder a run opens there that is a symlink, a FIFO or a device, or a
  record over ``MAX_RECORD_BYTES`` (a ``broken`` run: never opened, so a run directory from elsewhere cannot make a
  run write outside it or exhaust memory), or None.
- ``shared_file_problem(run_dir)``: a file an unfinished run writes in place that has another name (a hard link), so
  that writing it would change another copy too (a ``broken`` run), or None.
- ``summary_problem(summary)``, ``is_finished(summary)``: what ``run_status`` (and the leaderboard, reading files of
  a results folder its own way) decides a ``summary.json`` by: a malformed one never says finished.
- ``CHECKPOINT_NAME``, ``PREVIOUS_CHECKPOINT_NAME``: the checkpoints' file names (``resact_bench.training.checkpoint``).
- ``read_evals(run_dir)``: the valid lines of ``evals.jsonl``, and an ``EvalsProblem`` per line skipped.
- ``flag_changes(run_dir, args)``: the flags a resumed run gives differently from its ``config.json``, split into
  those that change only how it runs (``RESUME_MAY_CHANGE``) and those that change what it learns.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import stat
from pathlib import Path
from typing import Any, NamedTuple

from resact_bench.training.runlock import describe_holder, lock_file_problem, run_dir_holder

__all__ = [
    "CHECKPOINT_NAME",
    "COMMAND_FLAGS",
    "MAX_RECORD_BYTES",
    "PREVIOUS_CHECKPOINT_NAME",
    "RESUME_MAY_CHANGE",
    "RUN_STATES",
    "SCHEMA_VERSION",
    "EvalsProblem",
    "FlagChanges",
    "RunStatus",
    "check_record",
    "flag_changes",
    "is_finished",
    "read_evals",
    "run_dir_for",
    "run_status",
    "shared_file_problem",
    "summary_problem",
    "unsafe_entry_problem",
]

SCHEMA_VERSION = 1

CHECKPOINT_NAME = "checkpoint.pt"
"""A run's last checkpoint, what ``--resume`` continues from."""
PREVIOUS_CHECKPOINT_NAME = "checkpoint.prev.pt"
"""The checkpoint before the last, kept when ``save_checkpoint`` replaces an intact ``checkpoint.pt``."""

RESUME_MAY_CHANGE = frozenset(
    {
        "out_dir",
        "device",
        "threads",
        "eval_envs",
        "compile",
        "channels_last",
        "replay_on_device",
        "checkpoint_every",
        "checkpoint_minutes",
        "keep_checkpoints",
        "track",
        "wandb_project_name",
        "wandb_entity",
        "capture_video",
    }
)
"""Flags a resumed run may give otherwise than its start did: where and how fast it runs, not what it learns or what
its records measure (budget, evaluation schedule and every algorithm flag must stay). Each change is recorded in
``provenance.json``'s ``resumes``."""

COMMAND_FLAGS = frozenset({"resume", "resume_with_changes", "overwrite"})
"""Flags about the command that started or resumed a run, not about the run: never compared."""


def _task_name(task: str) -> str:
    """The registry name: ``"my_pkg.tasks:mine/reach"`` -> ``"mine/reach"`` (the module is only an import hint)."""
    return task.rpartition(":")[2]


def run_dir_for(out_dir: str | os.PathLike, agent: str, task: str, seed: int) -> Path:
    """``<out_dir>/<agent>/<task with "/" replaced by "__">/seed<seed>``, e.g. ``runs/rad/dmc__finger_spin/seed1``."""
    return Path(out_dir) / agent / _task_name(task).replace("/", "__") / f"seed{seed}"


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:79] + "…"


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def summary_problem(summary: Any) -> str | None:
    """What is wrong with a parsed ``summary.json``, or None: it must be an object with a bool ``finished`` (as
    ``RunLogger.close`` writes it), and an int ``env_steps`` >= 0 and a number ``wall_time_s`` >= 0 where present."""
    if not isinstance(summary, dict):
        return f"expected a JSON object, got {type(summary).__name__}"
    if "finished" not in summary:
        return "field 'finished' is missing"
    for key, what, ok in (
        ("finished", "a bool", lambda v: isinstance(v, bool)),
        ("env_steps", "an int >= 0", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0),
        ("wall_time_s", "a number >= 0", lambda v: _is_number(v) and v >= 0),
    ):
        if key in summary and not ok(summary[key]):
            return f"{key} must be {what}, got {_show(summary[key])}"
    return None


def is_finished(summary: Any) -> bool:
    """Whether a parsed ``summary.json`` says its run finished: a well-formed one (``summary_problem``) whose
    ``finished`` is true. A malformed one never does: its run is ``broken``, not finished."""
    return summary_problem(summary) is None and summary["finished"]


def _read_summary(run_dir: Path) -> tuple[Any, str | None]:
    """``run_dir/summary.json`` parsed (None if there is none) and None; or None and why it cannot be used."""
    path = run_dir / "summary.json"
    if not os.path.lexists(path):
        return None, None
    if not path.is_file():
        return None, f"{path} is not a regular file"
    try:
        summary = json.loads(path.read_bytes())
    except (OSError, ValueError, RecursionError) as err:  # ValueError: not UTF-8, not JSON
        return None, f"{path} cannot be read ({type(err).__name__}: {err})"
    problem = summary_problem(summary)
    return (summary, None) if problem is None else (None, f"{path} is not a run's summary ({problem})")


RUN_STATES = ("new", "resumable", "running", "finished", "broken")
"""The states of a run directory, as ``run_status`` tells them."""


class RunStatus(NamedTuple):
    """What a run directory holds: ``run_status``'s answer."""

    state: str
    """``new``: no run there yet. ``resumable``: an unfinished run; ``--resume`` continues it from its checkpoint, or
    starts it afresh if it stopped before its first checkpoint and evaluation. ``running``: a live process holds its
    lock. ``finished``: its ``summary.json`` says so. ``broken``: neither resumable nor known to be finished (a
    ``summary.json`` that cannot be read or is malformed, evaluations without a checkpoint, an unsafe ``run.lock``, a
    file or folder of the run that is a symlink, a FIFO or a device: ``unsafe_entry_problem``; in an unfinished run, a
    file it writes in place that has another name: ``shared_file_problem``)."""
    reason: str
    """The state in words, naming the directory: for ``broken`` and ``running``, what is wrong and who holds it."""
    has_results: bool
    """Whether a fresh start there would overwrite results: evaluations, or a summary that says finished or cannot be
    read (a run that stopped before its first evaluation has none)."""


def run_status(run_dir: str | os.PathLike, *, locked: bool = False) -> RunStatus:
    """The state of the run in ``run_dir`` (``RunStatus``; ``RUN_STATES``). Reads only; never raises for what the
    directory holds.

    Args:
        run_dir: A run's directory (``run_dir_for``); it need not exist.
        locked: This process holds the directory's lock (``--resume`` and ``RunLogger`` look under it): the lock then
            says nothing about another run, and only the files are read.
    """
    run_dir = Path(run_dir)
    files = _files_status(run_dir)
    if not locked:
        unsafe = lock_file_problem(run_dir)
        if unsafe is not None:
            return RunStatus("broken", unsafe, files.has_results)
        holder = run_dir_holder(run_dir)
        if holder is not None:
            return RunStatus(
                "running", f"{run_dir} is being written by a live run ({describe_holder(holder)})", files.has_results
            )
    return files


_RUN_FILES = (
    "config.json",
    "provenance.json",
    "summary.json",
    "evals.jsonl",
    CHECKPOINT_NAME,
    PREVIOUS_CHECKPOINT_NAME,
)
_RUN_FOLDERS = ("tb", "replay", "videos")
"""What a run opens in its directory: files it reads, appends to or maps (the replay ring's in ``replay/``), folders it
writes into."""
MAX_RECORD_BYTES = {
    "config.json": 1 << 20,
    "provenance.json": 1 << 20,
    "summary.json": 1 << 16,
    "evals.jsonl": 64 << 20,
}
"""The most bytes each record file may hold: far above what a run writes (a config.json is a few KB, an evals.jsonl
about 1 KB per evaluation), far below what would exhaust memory; a larger one is never read (a resume refuses the
run, the leaderboard leaves it out)."""


def entry_kind_problem(path: str | os.PathLike, mode: int, folder: bool = False) -> str | None:
    """What ``path`` (of ``lstat`` mode ``mode``) is, where a run or sweep opens its own regular file (or folder,
    with ``folder``) there: "a symlink (to ...)", "not a folder", "not a regular file (...)", or None when it is one.
    Writing through anything else would reach outside the run, or wait forever on a FIFO."""
    if stat.S_ISLNK(mode):
        return f"a symlink (to {os.readlink(path)})"
    if folder and not stat.S_ISDIR(mode):
        return "not a folder"
    if not folder and not stat.S_ISREG(mode):
        return "not a regular file (a folder, FIFO, device or socket)"
    return None


def _replay_entries(run_dir: Path) -> list[Path]:
    """What ``run_dir/replay`` holds, in name order: nothing when it is absent, a symlink (``unsafe_entry_problem``
    says so) or unreadable (the resume says so)."""
    replay = run_dir / "replay"
    if not replay.is_dir() or replay.is_symlink():
        return []
    try:
        return sorted(Path(entry.path) for entry in os.scandir(replay))
    except OSError:
        return []


def unsafe_entry_problem(run_dir: str | os.PathLike) -> str | None:
    """Why a file or folder that a run opens in ``run_dir`` (``_RUN_FILES``, ``_RUN_FOLDERS`` and the files in
    ``replay/``) is not its own regular file or folder (a symlink, a FIFO, a device), or a record larger than
    ``MAX_RECORD_BYTES``, or None. Opening one would write through it (an evaluation appended, the replay ring mapped,
    an undo log truncated) to a file outside the run, or read gigabytes into memory."""
    run_dir = Path(run_dir)
    entries = [(run_dir / name, False) for name in _RUN_FILES] + [(run_dir / name, True) for name in _RUN_FOLDERS]
    entries += [(path, False) for path in _replay_entries(run_dir)]
    for path, folder in entries:
        try:
            info = os.lstat(path)
        except OSError:
            continue  # absent
        mode, limit = info.st_mode, MAX_RECORD_BYTES.get(path.name) if path.parent == run_dir else None
        if stat.S_ISREG(mode) and limit is not None and info.st_size > limit:
            return (
                f"{path} holds {info.st_size:,} bytes, more than the {limit:,} a run writes there at most: it is never "
                "read, so that a run directory from elsewhere cannot exhaust memory. Move the run directory away"
            )
        what = entry_kind_problem(path, mode, folder)
        if what is None:
            continue
        kind = "folder" if folder else "file"
        return (
            f"{path} is {what}, where a run keeps a {'folder' if folder else 'regular file'} of its own: it is never "
            f"opened, so that a run directory from elsewhere cannot make a run write outside it. Replace it with the "
            f"{kind} itself, or move the run directory away"
        )
    return None


def shared_file_problem(run_dir: str | os.PathLike) -> str | None:
    """Why a file a run writes in place in ``run_dir`` (``evals.jsonl``, appended; the files in ``replay/``, mapped
    read-write and truncated) has another name (a hard link: a ``cp -al`` copy of the run, say), or None. Writing it
    would change the other copy too. Files a run only reads and replaces whole (the checkpoints, the JSON records)
    may share their contents: a replacement is a new file."""
    run_dir = Path(run_dir)
    for path in [run_dir / "evals.jsonl", *_replay_entries(run_dir)]:
        try:
            info = os.lstat(path)
        except OSError:
            continue  # absent
        if stat.S_ISREG(info.st_mode) and info.st_nlink > 1:
            own, shared = shlex.quote(f"{path}.own"), shlex.quote(str(path))
            return (
                f"{path} has {info.st_nlink} names (a hard link: another path shares its contents, as in a `cp -al` "
                "copy of the run), where a run writes into a file of its own in place: it is never opened, so that "
                f"running here cannot change the other copy. Give it contents of its own (cp {shared} {own} && "
                f"mv {own} {shared}), or move the run directory away"
            )
    return None


def _files_status(run_dir: Path) -> RunStatus:
    unsafe = unsafe_entry_problem(run_dir)
    if unsafe is not None:
        return RunStatus("broken", unsafe, True)
    summary, problem = _read_summary(run_dir)
    evals = run_dir / "evals.jsonl"
    evaluated = evals.is_file() and evals.stat().st_size > 0
    if problem is not None:
        return RunStatus("broken", f"{problem}: whether the run finished is unknown", True)
    if summary is not None and summary["finished"]:
        return RunStatus("finished", f"{run_dir} holds a finished run", True)
    shared = shared_file_problem(run_dir)  # a finished run is never written: only the others
    if shared is not None:
        return RunStatus("broken", shared, True)
    checkpoint = run_dir / CHECKPOINT_NAME
    if checkpoint.exists() or checkpoint.is_symlink():  # a damaged one too: the resume says what is wrong with it
        return RunStatus(
            "resumable",
            f"{run_dir} holds an unfinished run: --resume continues it from its {CHECKPOINT_NAME}",
            evaluated,
        )
    if evaluated:
        return RunStatus(
            "broken",
            f"{run_dir} holds evaluations but no {CHECKPOINT_NAME} (the run stopped before its first checkpoint, see "
            "--checkpoint-every), so it cannot be continued",
            True,
        )
    if summary is not None or evals.exists() or (run_dir / "config.json").exists():
        return RunStatus(
            "resumable",
            f"{run_dir} holds a run that stopped before its first checkpoint and evaluation: --resume starts it afresh",
            False,
        )
    return RunStatus("new", f"{run_dir} holds no run yet", False)


class EvalsProblem(NamedTuple):
    """A line of ``evals.jsonl`` that ``read_evals`` skipped; ``line`` is 1-based, None for the whole file."""

    path: Path
    line: int | None
    message: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.message}" if self.line is not None else f"{self.path}: {self.message}"


_NUMBER = (int, float)
_FIELDS: dict[str, tuple[type, ...]] = {
    "env_steps": (int,),
    "agent_steps": (int,),
    "wall_time_s": _NUMBER,
    "episodes": (int,),
    "return_mean": _NUMBER,
    "return_std": _NUMBER,
    "returns": (list,),
    "mad_mean": (*_NUMBER, type(None)),
    "metrics": (dict,),
    "time": (str,),
}


def check_record(record: Any) -> str | None:
    """What is wrong with one parsed line of ``evals.jsonl``, or None."""
    if not isinstance(record, dict):
        return f"expected a JSON object, got {type(record).__name__}"
    if record.get("schema") != SCHEMA_VERSION:
        return f"schema {record.get('schema')!r}; this reader knows schema {SCHEMA_VERSION}"
    for key, types in _FIELDS.items():
        if key not in record:
            return f"field {key!r} is missing"
        value = record[key]
        if isinstance(value, bool) or not isinstance(value, types):
            expected = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            return f"field {key!r} must be {expected}, got {type(value).__name__} {value!r}"
    if not all(isinstance(r, _NUMBER) and not isinstance(r, bool) for r in record["returns"]):
        return "field 'returns' must be a list of numbers"
    return None


def read_evals(run_dir: str | os.PathLike) -> tuple[list[dict[str, Any]], list[EvalsProblem]]:
    """The valid records of ``<run_dir>/evals.jsonl`` in file order, and one ``EvalsProblem`` per line skipped.

    A bad line (not UTF-8, not JSON, another schema, a field missing or of the wrong type, a last line cut short by a
    crash) is reported with its path and line number, and the other lines are kept. A missing file gives no records
    and one problem with ``line=None``. Print the problems with ``str()``: ``path:line: message``.
    """
    path = Path(run_dir) / "evals.jsonl"
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return [], [EvalsProblem(path, None, "no evals.jsonl: the run has not evaluated yet, or this is not a run dir")]
    records: list[dict[str, Any]] = []
    problems: list[EvalsProblem] = []
    lines = data.split(b"\n")
    complete = data.endswith(b"\n") or not data
    if complete:
        lines = lines[:-1]  # the empty string after the final newline
    for number, raw in enumerate(lines, start=1):
        last_cut = not complete and number == len(lines)
        try:
            record = json.loads(raw.decode("utf-8"))
        except UnicodeDecodeError as err:
            problem = f"not UTF-8: {err.reason} (byte {err.start + 1})"
        except json.JSONDecodeError as err:
            problem = f"not valid JSON: {err.msg} (column {err.colno})" if raw.strip() else "empty line"
        except RecursionError:
            problem = "not valid JSON here: nested too deep"
        else:
            problem = check_record(record)
            if problem is None:
                records.append(record)
                continue
        if last_cut:
            problem = f"last line cut short, no final newline (the run was interrupted while writing): {problem}"
        problems.append(EvalsProblem(path, number, problem))
    return records, problems


class FlagChanges(NamedTuple):
    """What a resume changes against ``config.json``: ``{flag field: [recorded, given]}`` for each kind of flag (a
    field the record lacks, e.g. one added by a later commit, is recorded as ``None``)."""

    runtime: dict[str, list[Any]]
    """Fields in ``RESUME_MAY_CHANGE``: how the run goes on, not what it computes."""
    learning: dict[str, list[Any]]
    """Every other field: the resumed run would no longer be the run its ``config.json`` describes."""
    unrecorded: frozenset[str] = frozenset()
    """The changed fields ``config.json`` lacks (the run was started by a commit without them)."""


def flag_changes(run_dir: str | os.PathLike, args: dict[str, Any]) -> FlagChanges | None:
    """The fields of ``args`` (an agent's flags as a dict) that differ from the ``args`` of ``run_dir``'s
    ``config.json``; None when there is no readable ``config.json`` to compare with.

    Values are compared as ``config.json`` holds them (JSON: a path is its string, a tuple a list).
    """
    try:
        recorded = json.loads((Path(run_dir) / "config.json").read_text())["args"]
    except (OSError, ValueError, KeyError, TypeError, RecursionError):  # RecursionError: JSON nested too deep
        return None
    if not isinstance(recorded, dict):
        return None
    given = json.loads(json.dumps(args, default=str))
    runtime: dict[str, list[Any]] = {}
    learning: dict[str, list[Any]] = {}
    for field in sorted(set(given) - COMMAND_FLAGS - {"preset"}):  # a preset's name: its values are compared
        if given[field] != recorded.get(field):
            kind = runtime if field in RESUME_MAY_CHANGE else learning
            kind[field] = [recorded.get(field), given[field]]
    return FlagChanges(runtime, learning, frozenset(f for f in {*runtime, *learning} if f not in recorded))
