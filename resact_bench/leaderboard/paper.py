"""The ResAct paper's own numbers (Tables 1-4), read from the CSV files of ``leaderboard/paper/``.

- ``PaperScore``: one paper-reported cell of Tables 1-3 (method, task, budget, mean, std).
- ``PaperAverage``: one printed Average row cell of Tables 1-3.
- ``PaperDriving``: one paper-reported cell of Table 4 (method, driving metric, mean, std, unit).
- ``PaperTables``: all of them, with look-ups by table, task and budget; ``load_paper(paper_dir)`` reads them.
- ``find_paper_dir()``: ``leaderboard/paper`` of the source checkout (or of the working directory).
- ``average_matches(printed, values)``: the paper's rounding rule for its Average rows.

Every number here is paper-reported (``source == "paper"``); ``leaderboard/paper/README.md`` says where each comes from.
"""

from __future__ import annotations

import csv
import importlib.resources
import math
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "PaperScore",
    "PaperAverage",
    "PaperDriving",
    "PaperTables",
    "load_paper",
    "find_paper_dir",
    "average_matches",
    "SCORE_TABLES",
    "DRIVING_TABLE",
]

SCORE_TABLES = ("table1", "table2", "table3")
"""Paper tables of episode returns on DMControl tasks."""
DRIVING_TABLE = "table4"
"""Paper table of driving metrics (CARLA)."""


@dataclass(frozen=True)
class PaperScore:
    table: str
    method: str
    """The paper's column name (``"DeepRAD +ResAct"`` in Table 1, ``"ResAct"`` in Tables 2-3)."""
    agent: str
    """Our agent file implementing the method (``deeprad_resact``), or ``""`` for a peer we do not implement."""
    reference: str
    """Venue as printed in Table 2's Reference row (``"ICML'20"``), else ``""``."""
    task: str
    task_label: str
    """The task as printed (``"Cartpole, Swingup"``)."""
    budget_env_steps: int
    mean: float
    std: float
    mean_text: str
    """The mean exactly as printed (for rendering the paper's cell verbatim)."""
    std_text: str

    @property
    def cell(self) -> str:
        return f"{self.mean_text} ± {self.std_text}"


@dataclass(frozen=True)
class PaperAverage:
    table: str
    method: str
    agent: str
    budget_env_steps: int
    average: float
    average_text: str


@dataclass(frozen=True)
class PaperDriving:
    table: str
    method: str
    agent: str
    reference: str
    task: str
    """``carla/town04_highway``: the paper's CARLA task; it is not one of our registered tasks."""
    budget_steps: int
    budget_unit: str
    """As the caption says: ``"training steps"`` (the paper does not say env or agent steps for Table 4)."""
    metric: str
    metric_label: str
    mean: float
    std: float
    mean_text: str
    std_text: str
    unit: str
    better: str
    """``"higher"`` or ``"lower"``: the caption's arrow."""

    @property
    def cell(self) -> str:
        percent = "%" if self.unit == "%" else ""  # printed as "17.52% ± 0.021%"
        return f"{self.mean_text}{percent} ± {self.std_text}{percent}"


@dataclass(frozen=True)
class PaperTables:
    scores: tuple[PaperScore, ...]
    averages: tuple[PaperAverage, ...]
    driving: tuple[PaperDriving, ...]
    directory: Path | None

    def methods(self, table: str) -> list[str]:
        """The table's columns, in the paper's order."""
        out: list[str] = []
        for row in (*self.scores, *self.driving):
            if row.table == table and row.method not in out:
                out.append(row.method)
        return out

    def tasks(self, table: str) -> list[str]:
        out: list[str] = []
        for row in self.scores:
            if row.table == table and row.task not in out:
                out.append(row.task)
        return out

    def budgets(self, table: str) -> list[int]:
        return sorted({row.budget_env_steps for row in self.scores if row.table == table})

    def score(self, table: str, method: str, task: str, budget: int) -> PaperScore | None:
        for row in self.scores:
            if (row.table, row.method, row.task, row.budget_env_steps) == (table, method, task, budget):
                return row
        return None

    def average(self, table: str, method: str, budget: int) -> PaperAverage | None:
        for row in self.averages:
            if (row.table, row.method, row.budget_env_steps) == (table, method, budget):
                return row
        return None

    def method_of_agent(self, table: str, agent: str) -> str | None:
        for row in (*self.scores, *self.driving):
            if row.table == table and row.agent == agent:
                return row.method
        return None

    def task_label(self, task: str) -> str | None:
        for row in self.scores:
            if row.task == task:
                return row.task_label
        return None

    def tables_of_task(self, task: str) -> list[str]:
        return sorted({row.table for row in self.scores if row.task == task})


def find_paper_dir() -> Path | None:
    """``leaderboard/paper`` of the source tree this package runs from, else of the working directory, else the
    copy an installed wheel ships as ``resact_bench.paper_tables`` (if packaged so); None if none has scores.csv."""
    for root in (Path(__file__).resolve().parents[2], Path.cwd()):
        candidate = root / "leaderboard" / "paper"
        if (candidate / "scores.csv").is_file():
            return candidate
    try:
        packaged = Path(str(importlib.resources.files("resact_bench.paper_tables")))
    except ModuleNotFoundError:
        return None
    return packaged if (packaged / "scores.csv").is_file() else None


def _read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    for i, row in enumerate(rows, start=2):  # line 1 is the header
        if row.get("source") != "paper":
            raise ValueError(f"{path}:{i}: source must be 'paper' in a paper-reported table, got {row.get('source')!r}")
    return rows


def load_paper(paper_dir: str | Path | None = None) -> PaperTables:
    """Reads ``scores.csv``, ``averages.csv`` and ``driving.csv`` of ``paper_dir`` (default: ``find_paper_dir()``).

    Raises FileNotFoundError naming the directory when a file is missing.
    """
    directory = Path(paper_dir) if paper_dir is not None else find_paper_dir()
    if directory is None:
        raise FileNotFoundError(
            "leaderboard/paper/scores.csv not found beside the package or under the working directory; "
            "pass --paper-dir DIR (the folder holding scores.csv, averages.csv, driving.csv)"
        )
    for name in ("scores.csv", "averages.csv", "driving.csv"):
        if not (directory / name).is_file():
            raise FileNotFoundError(f"{directory / name} not found (the paper tables live in leaderboard/paper/)")
    scores = tuple(
        PaperScore(
            table=r["table"],
            method=r["method"],
            agent=r["agent"],
            reference=r["reference"],
            task=r["task"],
            task_label=r["task_label"],
            budget_env_steps=int(r["budget_env_steps"]),
            mean=float(r["mean"]),
            std=float(r["std"]),
            mean_text=r["mean"],
            std_text=r["std"],
        )
        for r in _read_csv(directory / "scores.csv")
    )
    averages = tuple(
        PaperAverage(
            table=r["table"],
            method=r["method"],
            agent=r["agent"],
            budget_env_steps=int(r["budget_env_steps"]),
            average=float(r["average"]),
            average_text=r["average"],
        )
        for r in _read_csv(directory / "averages.csv")
    )
    driving = tuple(
        PaperDriving(
            table=r["table"],
            method=r["method"],
            agent=r["agent"],
            reference=r["reference"],
            task=r["task"],
            budget_steps=int(r["budget_steps"]),
            budget_unit=r["budget_unit"],
            metric=r["metric"],
            metric_label=r["metric_label"],
            mean=float(r["mean"]),
            std=float(r["std"]),
            mean_text=r["mean"],
            std_text=r["std"],
            unit=r["unit"],
            better=r["better"],
        )
        for r in _read_csv(directory / "driving.csv")
    )
    return PaperTables(scores=scores, averages=averages, driving=driving, directory=directory)


def average_matches(printed: float, values: list[float]) -> bool:
    """Whether a printed one-decimal Average agrees with the mean of the printed per-task ``values``.

    The paper prints its averages to one decimal, sometimes rounded (Table 2, CURL at 100K: 559.67 -> 559.7) and
    sometimes truncated (Table 1, DeepRAD +ResAct at 100K: 822.17 -> 822.1), so both are accepted; nothing else is.
    """
    exact = sum(values) / len(values)
    rounded = round(exact, 1)
    truncated = math.floor(exact * 10 + 1e-9) / 10
    return any(math.isclose(printed, x, abs_tol=1e-9) for x in (rounded, truncated))
