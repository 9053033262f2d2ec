"""Finding run directories and reading their records (the contract's run directory schema, version 1).

- ``Problem``: one thing wrong with the input, printed as ``path:line: message`` (``path: message`` without a line).
- ``EvalRecord``: one line of ``evals.jsonl``.
- ``Run``: one run directory: ``config.json`` (agent, task, seed), ``provenance.json`` (hardware, commit),
  ``summary.json`` (finished or not) and its evaluation records sorted by environment steps.
- ``protocol_file(run_dir)``: the ``protocol.json`` declaring the stated protocol a run was made under, if any.
- ``find_run_dirs(paths)``: the run directories (those holding ``config.json``) at or below each path.
- ``read_evals(run_dir)``: the records of ``evals.jsonl`` and one ``Problem`` per bad line; the good lines still count.
- ``load_runs(paths)``: every run under ``paths`` and every problem met on the way.
- ``write_evals_csv(runs, path)``: every evaluation record as one long CSV table (agent, task, seed, env steps,
  return, wall time, hardware, commit, metrics).

Nothing here raises on bad input: a malformed file or line becomes a ``Problem`` and the rest is still read.
The tree may be hostile (a results pull request, a downloaded folder): a file is read only if it is a regular file
inside the input folder it was found under (``read_input``: no symlink out of it, no FIFO or device), within a size
cap (``MAX_BYTES``), and parsed only to a bounded depth (``MAX_JSON_DEPTH``); a record's identifiers must be slugs
(``SLUG``, ``TASK``) and its fields of the documented types, else the run is left out with a ``Problem``.
"""

from __future__ import annotations

import json
import math
import os
import re
import stat
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from resact_bench.errors import InputError
from resact_bench.leaderboard.escape import csv_text
from resact_bench.training import records

__all__ = [
    "Problem",
    "EvalRecord",
    "Run",
    "protocol_file",
    "find_run_dirs",
    "read_evals",
    "load_run",
    "load_runs",
    "write_evals_csv",
    "SCHEMA",
    "PROTOCOL_FILE",
    "read_input",
    "parse_json",
    "MAX_BYTES",
    "MAX_JSON_DEPTH",
    "SLUG",
    "TASK",
    "MAX_SEED",
    "MAX_STEPS",
    "show",
]

SCHEMA = 1
"""The run directory schema version this reader understands."""
PROTOCOL_FILE = "protocol.json"
"""A results folder's declaration of the stated protocol of the runs below it (``protocols``)."""

MAX_BYTES = {**records.MAX_RECORD_BYTES, PROTOCOL_FILE: 1 << 20}
"""The most bytes each file may hold (a run's records: ``records.MAX_RECORD_BYTES``, what a resume refuses too); a
larger file is refused unread."""
MAX_JSON_DEPTH = 32
"""The deepest nesting of objects and lists a file may have (the repository's records reach 5, a resumed run's
provenance.json; an analysis' numbers 7, attention maps)."""
SLUG = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}")
"""An identifier from a record that names a path or reaches the document (an agent, a group, a protocol): letters,
digits, ``_``, ``.``, ``-``, not starting with ``.`` or ``-``."""
TASK = re.compile(rf"{SLUG.pattern}(/{SLUG.pattern}){{0,3}}")
"""A registry task name: slugs joined by ``/`` (``dmc/finger_spin``)."""
MAX_SEED = 2**32
"""Seeds are in [0, 2**32), the range numpy's seeding takes."""
MAX_STEPS = 10**12
"""No budget or step count of a record is larger (a run of 10**12 environment steps would take centuries)."""


def _inside(path: str, root: str) -> bool:
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def read_input(path: str | Path, root: str | Path, limit: int | None = None) -> bytes:
    """The bytes of ``path``, a regular file inside the folder ``root`` (symlinks resolved), of at most ``limit``
    bytes (default: ``MAX_BYTES`` of its name, else 1 MiB).

    ``FileNotFoundError`` when nothing is there; ``InputError`` saying why for a symlink that leads out of ``root``,
    a FIFO, a device, a directory or a file too large. Nothing but a regular file is ever opened, and it is opened
    with ``O_NONBLOCK | O_NOFOLLOW`` (a FIFO swapped in meanwhile neither blocks nor is read), and read to the limit.
    """
    path = Path(path)
    limit = MAX_BYTES.get(path.name, 1 << 20) if limit is None else limit
    os.lstat(path)  # FileNotFoundError when absent
    real = os.path.realpath(path)
    top = os.path.realpath(root)
    if not _inside(real, top):
        raise InputError(f"a symlink to {real}, outside the input folder {root}: not read")
    try:
        info = os.stat(real)
    except OSError as err:
        raise InputError(f"a symlink to {real}, which cannot be read ({err.strerror}): not read") from None
    if not stat.S_ISREG(info.st_mode):
        raise InputError(f"{_kind(info.st_mode)}, not a regular file: not read")
    if info.st_size > limit:
        raise InputError(f"{info.st_size:,} bytes, more than the {limit:,} allowed for {path.name}: not read")
    try:
        fd = os.open(real, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0))
    except OSError as err:
        raise InputError(f"cannot be opened ({err.strerror}): not read") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise InputError("not a regular file when opened: not read")
        chunks, size = [], 0
        while size <= limit and (chunk := os.read(fd, min(1 << 20, limit + 1 - size))):
            chunks.append(chunk)
            size += len(chunk)
    except OSError as err:
        raise InputError(f"cannot be read ({err.strerror}): not read") from None
    finally:
        os.close(fd)
    if size > limit:
        raise InputError(f"more than the {limit:,} bytes allowed for {path.name}: not read")
    return b"".join(chunks)


def _depth(value: Any) -> int:
    """The nesting depth of a parsed JSON value (a scalar: 0), without recursion."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        item, level = stack.pop()
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else None
        if children is None:
            continue
        deepest = max(deepest, level)
        if level > MAX_JSON_DEPTH:
            break
        stack.extend((child, level + 1) for child in children)
    return deepest


def parse_json(data: bytes) -> Any:
    """One JSON value from ``data``; ``InputError`` (with ``lineno`` where known) for text that is not UTF-8 or not
    JSON, or that nests deeper than ``MAX_JSON_DEPTH`` (where Python's reader would raise ``RecursionError``)."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise InputError(f"not UTF-8: {err.reason} (byte {err.start + 1})") from None
    try:
        value = json.loads(text)
    except RecursionError:
        raise InputError(f"nested deeper than {MAX_JSON_DEPTH} levels: not read") from None
    except json.JSONDecodeError as err:
        error = InputError(f"malformed JSON: {err}")
        error.lineno = err.lineno
        raise error from None
    except ValueError as err:  # e.g. an integer of more digits than Python converts
        raise InputError(f"malformed JSON: {_short(str(err))}") from None
    if _depth(value) > MAX_JSON_DEPTH:
        raise InputError(f"nested deeper than {MAX_JSON_DEPTH} levels: not read")
    return value


def _short(text: str, limit: int = 120) -> str:
    """``text`` cut to ``limit`` characters, for a value quoted in a message."""
    return text if len(text) <= limit else text[: limit - 1] + "…"


def show(value: Any) -> str:
    """``repr(value)``, cut short: how a value from a record is quoted in a problem."""
    return _short(repr(value))


@dataclass(frozen=True)
class Problem:
    path: Path
    line: int | None
    message: str

    def __str__(self) -> str:
        where = f"{self.path}:{self.line}" if self.line is not None else f"{self.path}"
        return f"{where}: {self.message}"


@dataclass(frozen=True)
class EvalRecord:
    env_steps: int
    """Environment steps (simulator steps, action repeat included) of training before this evaluation."""
    return_mean: float
    """Mean episode return over the evaluation episodes."""
    return_std: float | None = None
    """Std of the episode returns (over episodes, not seeds)."""
    agent_steps: int | None = None
    wall_time_s: float | None = None
    episodes: int | None = None
    mad_mean: float | None = None
    metrics: dict[str, float] = field(default_factory=dict)
    returns: tuple[float, ...] = field(default=(), compare=False)
    """Each evaluation episode's return (``integrity`` checks them against ``episodes`` and ``return_mean``)."""
    line: int | None = field(default=None, compare=False)
    """The line of ``evals.jsonl`` it was read from (1-based), for problems."""


@dataclass
class Run:
    path: Path
    agent: str
    task: str
    seed: int
    config: dict[str, Any]
    provenance: dict[str, Any] | None
    summary: dict[str, Any] | None
    evals: list[EvalRecord]
    protocol: str | None = None
    """The stated protocol the run was made under (``protocols.assign_protocols``); None: the paper's."""
    root: Path | None = None
    """The input folder the run was found under: ``protocol.json`` files are honoured up to it, not above it."""

    @property
    def max_env_steps(self) -> int:
        """The environment steps of the last evaluation (-1 without any)."""
        return self.evals[-1].env_steps if self.evals else -1

    @property
    def finished(self) -> bool:
        """Whether its ``summary.json`` says it finished (``records.is_finished``: the rule the sweep and ``--resume``
        go by)."""
        return records.is_finished(self.summary)

    def at_budget(self, budget: int) -> EvalRecord | None:
        """The evaluation at ``budget`` environment steps, or the last one before it; None if all come later."""
        best = None
        for record in self.evals:
            if record.env_steps <= budget:
                best = record
        return best

    @property
    def segments(self) -> list[dict[str, Any]]:
        """``provenance.json`` and then each of its ``resumes``: the processes the run went through, in order."""
        prov = self.provenance or {}
        resumes = prov.get("resumes")
        return [prov, *(r for r in resumes if isinstance(r, dict))] if isinstance(resumes, list) else [prov]

    @property
    def hardware(self) -> str:
        """The GPU or CPU the run used; a run resumed elsewhere names each in turn (``A, then B``)."""
        if self.provenance is None:
            return "unknown (no provenance.json)"
        return _in_turn(_hardware(segment) for segment in self.segments)

    @property
    def precision(self) -> str:
        """``fp32`` or ``bf16``: the update's precision, as provenance.json records it (``precision``); for records
        older than that field, from ``--bf16`` (``auto``: what ``bf16_supported`` says the device chose); an agent
        without the flag trains in fp32."""
        recorded = [segment.get("precision") for segment in self.segments]
        if all(isinstance(r, str) and r for r in recorded):
            return _in_turn(recorded)
        choice = self.config.get("args", {}).get("bf16")
        if choice == "auto":
            supported = (self.provenance or {}).get("bf16_supported")
            return "bf16" if supported else "fp32" if supported is False else "unknown (bf16 auto)"
        return "bf16" if choice in ("on", True) else "fp32"

    @property
    def commit(self) -> str:
        """The short commit of the agent's checkout (``-dirty`` with local changes); of each process in turn."""
        return _in_turn(_commit(segment) for segment in self.segments)


def _in_turn(values: Iterable[str]) -> str:
    """``"A"``, or ``"A, then B"`` where a resumed run changed it (each distinct value once, in order)."""
    return ", then ".join(dict.fromkeys(values))


def _hardware(prov: Mapping[str, Any]) -> str:
    if prov.get("gpu"):
        return str(prov["gpu"])
    if prov.get("cpu"):
        return f"CPU: {prov['cpu']}"
    return "unknown"


def _commit(prov: Mapping[str, Any]) -> str:
    commit = prov.get("git_commit")
    if not commit:
        return "unknown"
    return str(commit)[:7] + ("-dirty" if prov.get("git_dirty") else "")


def protocol_file(run_dir: str | Path, root: str | Path | None = None) -> Path | None:
    """The nearest ``protocol.json`` in a folder above ``run_dir`` and inside ``root`` (the input folder, where
    given: one above it is not honoured, see ``protocol_above``); None when the run follows the paper's protocol."""
    top = os.path.realpath(root) if root is not None else None
    for folder in Path(run_dir).resolve().parents:
        if top is not None and not _inside(str(folder), top):
            break
        if os.path.lexists(folder / PROTOCOL_FILE):
            return folder / PROTOCOL_FILE
    return None


def protocol_above(root: str | Path) -> Path | None:
    """The nearest ``protocol.json`` in a folder above the input folder ``root`` (not honoured: the input is what
    was given, not where it lies), or None."""
    real = Path(os.path.realpath(root))
    for folder in real.parents:
        if os.path.lexists(folder / PROTOCOL_FILE):
            return folder / PROTOCOL_FILE
    return None


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def find_run_dirs(paths: list[str | Path]) -> tuple[list[Path], list[Problem]]:
    """Run directories at or below each of ``paths``, in sorted order, and problems with the paths themselves.

    A path that is a run directory counts as itself; a folder above run directories is walked (a run directory's own
    subfolders, such as ``tb/``, are not; nor are symlinked folders). A folder holding ``evals.jsonl`` but no
    ``config.json`` is reported.
    """
    found, problems = _find_run_dirs(paths)
    return [run_dir for run_dir, _ in found], problems


def _find_run_dirs(paths: list[str | Path]) -> tuple[list[tuple[Path, Path]], list[Problem]]:
    """``find_run_dirs``, each run directory with the input folder it was found under."""
    found: list[tuple[Path, Path]] = []
    problems: list[Problem] = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            problems.append(Problem(path, None, "does not exist"))
            continue
        if not path.is_dir():
            problems.append(
                Problem(
                    path,
                    None,
                    "not a run directory: a file, expected a directory holding "
                    "config.json (or a folder above such directories)",
                )
            )
            continue
        below: list[Path] = []
        reported = len(problems)
        for dirpath, dirnames, filenames in os.walk(path):
            dirnames.sort()
            if "config.json" in filenames:
                below.append(Path(dirpath))
                dirnames.clear()  # a run directory's subfolders (tb/) hold no runs
            elif "evals.jsonl" in filenames:
                problems.append(
                    Problem(
                        Path(dirpath), None, "not a run directory: has evals.jsonl but no config.json (run ignored)"
                    )
                )
        if not below and len(problems) == reported:
            problems.append(
                Problem(path, None, "not a run directory, and no run directory (a folder holding config.json) below it")
            )
        found.extend((run_dir, path) for run_dir in below)
    unique: list[tuple[Path, Path]] = []
    seen: set[Path] = set()
    for run_dir, root in found:
        real = run_dir.resolve()
        if real not in seen:  # the same directory reached through two of the paths
            seen.add(real)
            unique.append((run_dir, root))
    return unique, problems


def _read_json(path: Path, problems: list[Problem], required: bool, root: Path | None = None) -> dict[str, Any] | None:
    """The JSON object in ``path`` (read with ``read_input`` inside ``root``, default its folder); None, with a
    ``Problem``, when it is missing (if ``required``), unreadable, malformed, too deep or not an object."""
    try:
        data = parse_json(read_input(path, root if root is not None else path.parent))
    except FileNotFoundError:
        if required:
            problems.append(Problem(path, None, "missing"))
        return None
    except InputError as err:
        problems.append(Problem(path, getattr(err, "lineno", None), str(err)))
        return None
    except OSError as err:
        problems.append(Problem(path, None, f"cannot be read ({err.strerror})"))
        return None
    if not isinstance(data, dict):
        problems.append(Problem(path, None, f"expected a JSON object, got {type(data).__name__}"))
        return None
    if data.get("schema") != SCHEMA:
        problems.append(
            Problem(
                path, None, f"schema {show(data.get('schema'))}, this reader knows schema {SCHEMA}; read as schema 1"
            )
        )
    return data


def _read_lines(path: Path, root: Path) -> tuple[list[tuple[int, dict[str, Any]]], list[Problem]]:
    """The lines of ``evals.jsonl`` that pass ``records.check_record``, with their line numbers, and a ``Problem`` per
    other line (``records.read_evals``'s rules, on bytes read by ``read_input`` and parsed by ``parse_json``)."""
    try:
        data = read_input(path, root)
    except FileNotFoundError:
        return [], [Problem(path, None, "no evals.jsonl: the run has not evaluated yet, or this is not a run dir")]
    except (InputError, OSError) as err:
        return [], [Problem(path, None, str(err) if isinstance(err, InputError) else f"cannot be read ({err})")]
    lines = data.split(b"\n")
    complete = data.endswith(b"\n") or not data
    if complete:
        lines = lines[:-1]  # the empty string after the final newline
    good: list[tuple[int, dict[str, Any]]] = []
    problems: list[Problem] = []
    for number, raw in enumerate(lines, start=1):
        try:
            record = parse_json(raw)
        except InputError as err:
            problem = str(err).replace("malformed JSON", "not valid JSON") if raw.strip() else "empty line"
        else:
            problem = records.check_record(record)
            if problem is None:
                good.append((number, record))
                continue
            problem = _short(problem, 300)
        if not complete and number == len(lines):
            problem = f"last line cut short, no final newline (the run was interrupted while writing): {problem}"
        problems.append(Problem(path, number, problem))
    return good, problems


def read_evals(run_dir: str | Path, root: str | Path | None = None) -> tuple[list[EvalRecord], list[Problem]]:
    """The records of ``run_dir/evals.jsonl`` sorted by ``env_steps``, and a ``Problem`` (path, line) per bad line.

    Lines are checked by ``training.records.check_record``, the rules of the module that writes them: a line that
    is not JSON (a truncated last line included), not schema 1, or has a field missing or of the wrong type is skipped
    and reported, and the other lines are kept. The file is read with ``read_input`` inside ``root`` (default:
    ``run_dir``) and each line parsed with ``parse_json``. On top of it: a metric that is not a finite number is
    dropped and reported, and when two lines share ``env_steps`` (a resumed run) the later one is used and that is
    reported. Whether the records are possible (finite, consistent, within the budget) is ``integrity``'s to check.
    """
    path = Path(run_dir) / "evals.jsonl"
    raw, problems = _read_lines(path, Path(root) if root is not None else Path(run_dir))
    by_step: dict[int, EvalRecord] = {}
    for line, data in raw:
        metrics = {}
        for key, value in data["metrics"].items():
            if _is_number(value):
                metrics[str(key)] = float(value)
            else:
                problems.append(
                    Problem(
                        path,
                        line,
                        f"env_steps {data['env_steps']}: metric {show(key)} is not a finite "
                        f"number ({show(value)}); metric left out",
                    )
                )
        record = EvalRecord(
            env_steps=data["env_steps"],
            return_mean=float(data["return_mean"]),
            return_std=float(data["return_std"]),
            agent_steps=data["agent_steps"],
            wall_time_s=float(data["wall_time_s"]),
            episodes=data["episodes"],
            mad_mean=float(data["mad_mean"]) if _is_number(data["mad_mean"]) else None,
            metrics=metrics,
            returns=tuple(float(r) for r in data["returns"]),
            line=line,
        )
        if record.env_steps in by_step:
            problems.append(
                Problem(
                    path,
                    line,
                    f"env_steps {record.env_steps} appears on more than one line (also line "
                    f"{by_step[record.env_steps].line}); the later line is used",
                )
            )
        by_step[record.env_steps] = record
    return [by_step[k] for k in sorted(by_step)], problems


def _spec_problem(spec: Any) -> str | None:
    """What is wrong with the types of a recorded ``task_spec`` (the fields the leaderboard reads), or None."""
    if spec is None:
        return None
    if not isinstance(spec, dict):
        return f"task_spec must be an object or null, got {type(spec).__name__}"
    checks = (
        ("name", lambda v: isinstance(v, str) and TASK.fullmatch(v), "a task name"),
        ("group", lambda v: v is None or (isinstance(v, str) and SLUG.fullmatch(v)), "null or a slug"),
        (
            "budgets",
            lambda v: isinstance(v, list) and all(_is_int(b) and 0 < b <= MAX_STEPS for b in v),
            "a list of ints in [1, 10**12]",
        ),
        ("max_score", lambda v: v is None or (_is_number(v) and v > 0), "null or a number > 0"),
        ("paper_tables", lambda v: isinstance(v, list) and all(isinstance(t, str) for t in v), "a list of str"),
        ("action_repeat", lambda v: _is_int(v) and 0 < v <= 1000, "an int in [1, 1000]"),
    )
    for key, ok, what in checks:
        if key in spec and not ok(spec[key]):
            return f"task_spec.{key} must be {what}, got {show(spec[key])}"
    return None


def _config_problem(config: dict[str, Any]) -> str | None:
    """What is wrong with ``config.json``'s agent, task, seed, args or task_spec, or None."""
    agent, task, seed = config.get("agent"), config.get("task"), config.get("seed")
    bad = [
        f"{k}={show(v)}"
        for k, v, ok in (
            ("agent", agent, isinstance(agent, str) and agent),
            ("task", task, isinstance(task, str) and task),
            ("seed", seed, _is_int(seed)),
        )
        if not ok
    ]
    if bad:
        return f"needs a str agent, a str task and an int seed; got {', '.join(bad)}"
    if not SLUG.fullmatch(agent):
        return (
            f"agent {show(agent)} is not an agent name (letters, digits, '_', '.', '-', at most 100, not starting "
            "with '.' or '-')"
        )
    if not TASK.fullmatch(task):
        return f"task {show(task)} is not a registry task name (such names joined by '/', e.g. 'dmc/finger_spin')"
    if not 0 <= seed < MAX_SEED:
        return f"seed {show(seed)} is outside [0, 2**32), the seeds a run can have"
    args = config.get("args", {})
    if not isinstance(args, dict):
        return f"args must be an object of the agent's flags, got {type(args).__name__}"
    budget = args.get("total_timesteps")
    if budget is not None and not (_is_int(budget) and 0 < budget <= MAX_STEPS):
        return f"args.total_timesteps must be null or an int in [1, 10**12], got {show(budget)}"
    return _spec_problem(config.get("task_spec"))


_PROVENANCE_TYPES = {
    "git_commit": (
        "null or a hex commit",
        lambda v: v is None or (isinstance(v, str) and re.fullmatch(r"[0-9a-f]{4,64}", v)),
    ),
    "git_dirty": ("null or a bool", lambda v: v is None or isinstance(v, bool)),
    "gpu": ("null or a str", lambda v: v is None or isinstance(v, str)),
    "cpu": ("null or a str", lambda v: v is None or isinstance(v, str)),
    "device": ("null or a str", lambda v: v is None or isinstance(v, str)),
    "precision": ("'fp32' or 'bf16'", lambda v: v in ("fp32", "bf16")),
    "bf16_supported": ("null or a bool", lambda v: v is None or isinstance(v, bool)),
    "env_steps": ("null or an int", lambda v: v is None or _is_int(v)),
    "changed_flags": ("an object", lambda v: isinstance(v, dict)),
}


def _provenance_problem(provenance: dict[str, Any]) -> str | None:
    """What is wrong with the types of the fields of ``provenance.json`` the leaderboard shows, or None."""
    resumes = provenance.get("resumes", [])
    if not isinstance(resumes, list) or not all(isinstance(r, dict) for r in resumes):
        return f"resumes must be a list of objects, got {show(resumes)}"
    for where, segment in (("", provenance), *((f"resumes[{i}].", r) for i, r in enumerate(resumes))):
        for key, (what, ok) in _PROVENANCE_TYPES.items():
            if key in segment and not ok(segment[key]):
                return f"{where}{key} must be {what}, got {show(segment[key])}"
    return None


def load_run(run_dir: str | Path, root: str | Path | None = None) -> tuple[Run | None, list[Problem]]:
    """One run directory, its files read inside ``root`` (the input folder it was found under; default: itself);
    None (with the reason among the problems) when its config.json is unusable or a file is of the wrong types."""
    run_dir = Path(run_dir)
    root = Path(root) if root is not None else run_dir
    problems: list[Problem] = []
    config = _read_json(run_dir / "config.json", problems, required=True, root=root)
    if config is None:
        return None, problems
    if (wrong := _config_problem(config)) is not None:
        problems.append(Problem(run_dir / "config.json", None, f"{wrong} (run ignored)"))
        return None, problems
    agent, task, seed = config["agent"], config["task"], config["seed"]
    provenance = _read_json(run_dir / "provenance.json", problems, required=False, root=root)
    if provenance is None and not os.path.lexists(run_dir / "provenance.json"):
        problems.append(Problem(run_dir / "provenance.json", None, "missing: hardware and commit of this run unknown"))
    path = run_dir / "summary.json"
    found: list[Problem] = []
    summary = _read_json(path, found, required=False, root=root)
    if summary is None and os.path.lexists(path):  # a broken run (records.run_status): never scored
        why = found.pop().message if found else "cannot be read"
        problems += [*found, Problem(path, None, f"{why}: whether the run finished is unknown (run ignored)")]
        return None, problems
    problems.extend(found)
    for name, data, check in (
        ("provenance.json", provenance, _provenance_problem),
        ("summary.json", summary, records.summary_problem),
    ):
        if data is not None and (wrong := check(data)) is not None:
            problems.append(Problem(run_dir / name, None, f"{wrong} (run ignored)"))
            return None, problems
    evals, eval_problems = read_evals(run_dir, root)
    problems.extend(eval_problems)
    return Run(run_dir, agent, task, seed, config, provenance, summary, evals, root=root), problems


def load_runs(paths: list[str | Path]) -> tuple[list[Run], list[Problem]]:
    """Every run at or below ``paths`` that has at least one evaluation, and all problems met.

    Runs are sorted by (agent, task, seed). A second run directory with the same (agent, task, seed) under the same
    protocol (``protocol_file``) is reported and ignored, as is a run without any valid evaluation record. A
    ``protocol.json`` above an input folder is not honoured: it is reported, and the runs below that folder are left
    out (whether they follow it is unknown; give the folder holding it instead).
    """
    run_dirs, problems = _find_run_dirs(paths)
    runs: dict[tuple, Run] = {}
    above: dict[Path, Path | None] = {}
    for run_dir, root in run_dirs:
        if root not in above:
            above[root] = protocol_above(root)
            if above[root] is not None:
                problems.append(
                    Problem(
                        above[root],
                        None,
                        f"a protocol.json above the input folder {root}, not read: only those inside the folders "
                        f"given are honoured; give {above[root].parent} to read its runs under it (the runs below "
                        f"{root} are left out)",
                    )
                )
        if above[root] is not None:
            continue
        run, run_problems = load_run(run_dir, root)
        problems.extend(run_problems)
        if run is None:
            continue
        key = (run.agent, run.task, run.seed, str(protocol_file(run_dir, root)))
        if key in runs:
            problems.append(
                Problem(
                    run_dir,
                    None,
                    f"duplicate run: agent {run.agent}, task {run.task}, seed "
                    f"{run.seed} already read from {runs[key].path} (ignored)",
                )
            )
            continue
        if not run.evals:
            problems.append(Problem(run_dir, None, "no valid evaluation record yet (run ignored)"))
            continue
        runs[key] = run
    return [runs[k] for k in sorted(runs, key=lambda k: (k[3] != "None", *k))], problems


EVALS_CSV_COLUMNS = (
    "agent",
    "task",
    "seed",
    "env_steps",
    "agent_steps",
    "return_mean",
    "return_std",
    "episodes",
    "mad_mean",
    "wall_time_s",
    "hardware",
    "device",
    "git_commit",
    "git_dirty",
    "run_dir",
)


def write_evals_csv(runs: list[Run], path: str | Path, relative_to: str | Path | None = None) -> Path:
    """Every evaluation record of ``runs`` as one long CSV table (one row per run and evaluation step); its strings
    (a folder's name, a provenance's hardware) inert (``escape.csv_text``).

    Columns: ``EVALS_CSV_COLUMNS``, then one ``metric:<name>`` column per evaluation metric any run reports.
    """
    import csv

    path = Path(path)
    metric_names = sorted({k for run in runs for record in run.evals for k in record.metrics})
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow([*EVALS_CSV_COLUMNS, *(csv_text(f"metric:{m}") for m in metric_names)])
        for run in runs:
            prov = run.provenance or {}
            run_dir = os.path.relpath(run.path, relative_to) if relative_to is not None else str(run.path)
            for r in run.evals:
                row = [
                    run.agent,
                    run.task,
                    run.seed,
                    r.env_steps,
                    r.agent_steps,
                    r.return_mean,
                    r.return_std,
                    r.episodes,
                    r.mad_mean,
                    r.wall_time_s,
                    run.hardware,
                    prov.get("device"),
                    prov.get("git_commit"),
                    prov.get("git_dirty"),
                    Path(run_dir).as_posix(),
                    *(r.metrics.get(m, "") for m in metric_names),
                ]
                writer.writerow([csv_text(cell) if isinstance(cell, str) else cell for cell in row])
    return path
