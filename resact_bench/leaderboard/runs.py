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
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from resact_bench import records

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
]

SCHEMA = 1
"""The run directory schema version this reader understands."""
PROTOCOL_FILE = "protocol.json"
"""A results folder's declaration of the stated protocol of the runs below it (``protocols``)."""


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

    @property
    def max_env_steps(self) -> int:
        """The environment steps of the last evaluation (-1 without any)."""
        return self.evals[-1].env_steps if self.evals else -1

    @property
    def finished(self) -> bool:
        return bool(self.summary and self.summary.get("finished"))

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


def protocol_file(run_dir: str | Path) -> Path | None:
    """The nearest ``protocol.json`` in a folder above ``run_dir``; None when the run follows the paper's protocol."""
    for folder in Path(run_dir).resolve().parents:
        if (folder / PROTOCOL_FILE).is_file():
            return folder / PROTOCOL_FILE
    return None


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def find_run_dirs(paths: list[str | Path]) -> tuple[list[Path], list[Problem]]:
    """Run directories at or below each of ``paths``, in sorted order, and problems with the paths themselves.

    A path that is a run directory counts as itself; a folder above run directories is walked (a run directory's own
    subfolders, such as ``tb/``, are not). A folder holding ``evals.jsonl`` but no ``config.json`` is reported.
    """
    found: list[Path] = []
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
        found.extend(below)
    unique: list[Path] = []
    seen: set[Path] = set()
    for run_dir in found:
        real = run_dir.resolve()
        if real not in seen:  # the same directory reached through two of the paths
            seen.add(real)
            unique.append(run_dir)
    return unique, problems


def _read_json(path: Path, problems: list[Problem], required: bool) -> dict[str, Any] | None:
    if not path.is_file():
        if required:
            problems.append(Problem(path, None, "missing"))
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        problems.append(Problem(path, getattr(err, "lineno", None), f"malformed JSON: {err}"))
        return None
    if not isinstance(data, dict):
        problems.append(Problem(path, None, f"expected a JSON object, got {type(data).__name__}"))
        return None
    if data.get("schema") != SCHEMA:
        problems.append(
            Problem(path, None, f"schema {data.get('schema')!r}, this reader knows schema {SCHEMA}; read as schema 1")
        )
    return data


def read_evals(run_dir: str | Path) -> tuple[list[EvalRecord], list[Problem]]:
    """The records of ``run_dir/evals.jsonl`` sorted by ``env_steps``, and a ``Problem`` (path, line) per bad line.

    Lines are checked by ``resact_bench.records.read_evals``, the reader of the module that writes them: a line that is
    not JSON (a truncated last line included), not schema 1, or has a field missing or of the wrong type is skipped
    and reported, and the other lines are kept. On top of it: a metric that is not a finite number is dropped and
    reported, and when two lines share ``env_steps`` (a resumed run) the later one is used and that is reported.
    """
    raw, found = records.read_evals(run_dir)
    problems = [Problem(Path(p.path), p.line, p.message) for p in found]
    path = Path(run_dir) / "evals.jsonl"
    by_step: dict[int, EvalRecord] = {}
    for data in raw:
        if not _is_number(data["return_mean"]):
            problems.append(
                Problem(
                    path,
                    None,
                    f"env_steps {data['env_steps']}: return_mean is "
                    f"{data['return_mean']!r}, not a finite number; record left out",
                )
            )
            continue
        metrics = {}
        for key, value in data["metrics"].items():
            if _is_number(value):
                metrics[str(key)] = float(value)
            else:
                problems.append(
                    Problem(
                        path,
                        None,
                        f"env_steps {data['env_steps']}: metric {key!r} is not a finite "
                        f"number ({value!r}); metric left out",
                    )
                )
        record = EvalRecord(
            env_steps=data["env_steps"],
            return_mean=float(data["return_mean"]),
            return_std=float(data["return_std"]),
            agent_steps=data["agent_steps"],
            wall_time_s=float(data["wall_time_s"]),
            episodes=data["episodes"],
            mad_mean=float(data["mad_mean"]) if data["mad_mean"] is not None else None,
            metrics=metrics,
        )
        if record.env_steps in by_step:
            problems.append(
                Problem(
                    path, None, f"env_steps {record.env_steps} appears on more than one line; the later line is used"
                )
            )
        by_step[record.env_steps] = record
    return [by_step[k] for k in sorted(by_step)], problems


def load_run(run_dir: str | Path) -> tuple[Run | None, list[Problem]]:
    """One run directory; None (with the reason among the problems) when its config.json is unusable."""
    run_dir = Path(run_dir)
    problems: list[Problem] = []
    config = _read_json(run_dir / "config.json", problems, required=True)
    if config is None:
        return None, problems
    agent, task, seed = config.get("agent"), config.get("task"), config.get("seed")
    bad = [
        f"{k}={v!r}"
        for k, v, ok in (
            ("agent", agent, isinstance(agent, str) and agent),
            ("task", task, isinstance(task, str) and task),
            ("seed", seed, _is_int(seed)),
        )
        if not ok
    ]
    if bad:
        problems.append(
            Problem(
                run_dir / "config.json",
                None,
                f"needs a str agent, a str task and an int seed; got {', '.join(bad)} (run ignored)",
            )
        )
        return None, problems
    provenance = _read_json(run_dir / "provenance.json", problems, required=False)
    if provenance is None and not (run_dir / "provenance.json").exists():
        problems.append(Problem(run_dir / "provenance.json", None, "missing: hardware and commit of this run unknown"))
    summary = _read_json(run_dir / "summary.json", problems, required=False)
    evals, eval_problems = read_evals(run_dir)
    problems.extend(eval_problems)
    return Run(run_dir, agent, task, seed, config, provenance, summary, evals), problems


def load_runs(paths: list[str | Path]) -> tuple[list[Run], list[Problem]]:
    """Every run at or below ``paths`` that has at least one evaluation, and all problems met.

    Runs are sorted by (agent, task, seed). A second run directory with the same (agent, task, seed) under the same
    protocol (``protocol_file``) is reported and ignored, as is a run without any valid evaluation record.
    """
    run_dirs, problems = find_run_dirs(paths)
    runs: dict[tuple, Run] = {}
    for run_dir in run_dirs:
        run, run_problems = load_run(run_dir)
        problems.extend(run_problems)
        if run is None:
            continue
        key = (run.agent, run.task, run.seed, str(protocol_file(run_dir)))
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
    """Every evaluation record of ``runs`` as one long CSV table (one row per run and evaluation step).

    Columns: ``EVALS_CSV_COLUMNS``, then one ``metric:<name>`` column per evaluation metric any run reports.
    """
    import csv

    path = Path(path)
    metric_names = sorted({k for run in runs for record in run.evals for k in record.metrics})
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow([*EVALS_CSV_COLUMNS, *(f"metric:{m}" for m in metric_names)])
        for run in runs:
            prov = run.provenance or {}
            run_dir = os.path.relpath(run.path, relative_to) if relative_to is not None else str(run.path)
            for r in run.evals:
                writer.writerow(
                    [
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
                )
    return path
