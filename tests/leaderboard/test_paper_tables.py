"""The transcribed paper tables (leaderboard/paper/) reproduce the paper's own Average rows and claims."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import pytest

from resact_bench.leaderboard.paper import average_matches, load_paper

REPO = Path(__file__).resolve().parents[2]
PAPER_DIR = REPO / "leaderboard" / "paper"
PAPER = load_paper(PAPER_DIR)
PAPER_TXT = Path(os.environ.get("RESACT_PAPER_TXT", REPO.parent / "shared" / "resact_paper.txt"))

# Printed averages that disagree with the paper's own per-task column (also listed in leaderboard/paper/README.md).
KNOWN_DISCREPANCIES = {
    ("table2", "PSRL", 500_000): "printed 894.1; its six per-task scores (895, 932, 686, 930, 961, 988) average 898.67"
}


def _column(table: str, method: str, budget: int) -> list[float]:
    return [s.mean for s in PAPER.scores if (s.table, s.method, s.budget_env_steps) == (table, method, budget)]


def test_every_row_is_paper_reported_and_complete():
    assert len(PAPER.scores) == 242 and len(PAPER.averages) == 42 and len(PAPER.driving) == 60
    for avg in PAPER.averages:
        expected = 5 if avg.table == "table3" else 6
        assert len(_column(avg.table, avg.method, avg.budget_env_steps)) == expected, avg
    assert PAPER.budgets("table1") == PAPER.budgets("table2") == [100_000, 500_000]
    assert PAPER.budgets("table3") == [500_000, 1_000_000]
    assert len(PAPER.methods("table4")) == 12


@pytest.mark.parametrize(
    "table,method,budget",
    [(a.table, a.method, a.budget_env_steps) for a in PAPER.averages],
    ids=[f"{a.table}-{a.method}-{a.budget_env_steps}" for a in PAPER.averages],
)
def test_printed_average_is_the_mean_of_its_column(table, method, budget):
    printed = PAPER.average(table, method, budget).average
    values = _column(table, method, budget)
    if (table, method, budget) in KNOWN_DISCREPANCIES:
        # Allow-listed: the paper's own numbers disagree. If this starts matching, the transcription changed.
        assert not average_matches(printed, values), KNOWN_DISCREPANCIES[table, method, budget]
        return
    assert average_matches(printed, values), f"printed {printed}, column mean {sum(values) / len(values):.3f}"


def test_known_discrepancies_are_documented():
    readme = (PAPER_DIR / "README.md").read_text()
    for (table, method, budget), why in KNOWN_DISCREPANCIES.items():
        assert f"{method}, {budget // 1000}K Average" in readme and "894.1" in readme and "898.67" in readme


def test_rounding_rule_accepts_rounding_and_truncation_only():
    assert average_matches(559.7, [559, 560, 560])  # 559.67 rounded
    assert average_matches(559.6, [559, 560, 560])  # 559.67 truncated
    assert not average_matches(559.5, [559, 560, 560])
    assert not average_matches(894.1, [895, 932, 686, 930, 961, 988])


def test_table1_deeprad_resact_is_table2_resact():
    for budget in (100_000, 500_000):
        for task in PAPER.tasks("table1"):
            a = PAPER.score("table1", "DeepRAD +ResAct", task, budget)
            b = PAPER.score("table2", "ResAct", task, budget)
            assert (a.mean, a.std) == (b.mean, b.std), task


def _best_count(table: str, budget: int, method: str) -> int:
    count = 0
    for task in PAPER.tasks(table):
        cells = [s for s in PAPER.scores if (s.table, s.task, s.budget_env_steps) == (table, task, budget)]
        ours = next(s.mean for s in cells if s.method == method)
        count += all(ours >= s.mean for s in cells)
    return count


def test_claims_of_the_text():
    # "our method achieves state-of-the-art performance in both sample efficiency (5 out of 6) and asymptotic
    # performance (4 out of 6)"
    assert _best_count("table2", 100_000, "ResAct") == 5
    assert _best_count("table2", 500_000, "ResAct") == 4
    # Table 3: "ResAct outperforms others on all tasks except for Walker Run, while ResAct significantly reduces the
    # standard deviation (21 vs 63)" -- true at 1M
    assert _best_count("table3", 1_000_000, "ResAct") == 4
    run = {
        s.method: s
        for s in PAPER.scores
        if (s.table, s.task, s.budget_env_steps) == ("table3", "dmc/walker_run", 1_000_000)
    }
    assert max(run.values(), key=lambda s: s.mean).method == "TACO"
    assert (run["ResAct"].std, run["TACO"].std) == (21, 63)
    # Table 1: "ResAct is capable of bringing improvements to all baselines" (on every Average)
    for budget in (100_000, 500_000):
        for base in ("pixel SAC", "DeepMDP", "RAD", "DeepRAD"):
            plain = PAPER.average("table1", base, budget).average
            assert PAPER.average("table1", f"{base} +ResAct", budget).average > plain


def test_agent_mapping():
    assert PAPER.method_of_agent("table1", "rad_resact") == "RAD +ResAct"
    assert PAPER.method_of_agent("table2", "deeprad_resact") == "ResAct"
    assert PAPER.method_of_agent("table3", "deeprad") == "DeepRAD"
    assert PAPER.method_of_agent("table4", "sac_pixel") == "pixel SAC"
    assert PAPER.method_of_agent("table2", "deeprad") is None


def _csv(name: str) -> list[dict[str, str]]:
    with open(PAPER_DIR / name, encoding="utf-8", newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.skipif(not PAPER_TXT.is_file(), reason=f"paper text not found at {PAPER_TXT} (set RESACT_PAPER_TXT)")
def test_csv_matches_the_paper_text():
    """Each number sits on its recorded line of the paper text, in its method's column; no cell is left out."""
    lines = PAPER_TXT.read_text(encoding="utf-8").splitlines()
    scores = _csv("scores.csv")
    for r in scores:
        fields = lines[int(r["paper_line"]) - 1].split("\t")
        methods = PAPER.methods(r["table"])
        column = methods.index(r["method"]) + 1
        if r["table"] == "table3" and int(r["budget_env_steps"]) == 1_000_000:
            column += len(methods)  # Table 3 prints 500K and 1M side by side
        assert fields[0] == r["task_label"] and fields[column] == f"{r['mean']} ± {r['std']}", r
    labels = {r["task_label"] for r in scores}
    task_lines = [i for i, line in enumerate(lines, 1) if line.split("\t")[0] in labels]
    assert len(scores) == sum(len(lines[i - 1].split("\t")) - 1 for i in task_lines)  # every printed cell is a row
    for r in _csv("averages.csv"):
        fields = lines[int(r["paper_line"]) - 1].split("\t")
        methods = PAPER.methods(r["table"])
        column = methods.index(r["method"]) + 1 + (len(methods) if r["budget_env_steps"] == "1000000" else 0)
        assert fields[0] == "Average" and fields[column] == r["average"], r
    metrics = ["episode_reward", "distance_m", "crash_intensity", "average_steer", "average_brake"]
    for r in _csv("driving.csv"):
        fields = lines[int(r["paper_line"]) - 1].split("\t")
        pct = "%" if r["unit"] == "%" else ""
        assert fields[0].split(" (")[0] == r["method"], r
        assert fields[1 + metrics.index(r["metric"])] == f"{r['mean']}{pct} \\pm {r['std']}{pct}", r
