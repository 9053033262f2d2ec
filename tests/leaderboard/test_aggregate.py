"""Score at a budget, budget fallback, mean ± std over seeds, task facts."""

from __future__ import annotations

import numpy as np
import pytest

from resact_bench.leaderboard.aggregate import format_budget, make_cell, resolve_budget, score_at, task_facts
from resact_bench.leaderboard.runs import load_runs


def _runs(tmp_path, write, specs):
    for agent, seed, evals in specs:
        write(tmp_path, agent, "dmc/finger_spin", seed, evals)
    runs, problems = load_runs([tmp_path])
    assert problems == []
    return runs


def test_score_at_budget_is_that_record_or_the_last_before(tmp_path, write):
    (run,) = _runs(tmp_path, write, [("rad", 1, [(0, 0.0), (48_000, 1.0), (96_000, 2.0), (144_000, 3.0)])])
    assert score_at(run, 96_000).return_mean == 2.0
    assert score_at(run, 100_000).env_steps == 96_000  # never the later record at 144K
    assert score_at(run, 47_999).env_steps == 0
    assert score_at(run, 1_000_000).env_steps == 144_000


def test_budget_fallback_is_the_largest_step_all_runs_reached(tmp_path, write):
    runs = _runs(
        tmp_path,
        write,
        [
            ("rad", 1, [(0, 0.0), (100_000, 1.0)]),
            ("rad", 2, [(0, 0.0), (60_000, 1.0)]),
            ("rad", 3, [(0, 0.0), (80_000, 1.0), (120_000, 2.0)]),
        ],
    )
    choice = resolve_budget(runs, 100_000)
    assert (choice.requested, choice.used, choice.fallback) == (100_000, 60_000, True)
    assert [r.seed for r in choice.limiting] == [2]
    reached = resolve_budget([runs[0], runs[2]], 100_000)
    assert (reached.used, reached.fallback, reached.limiting) == (100_000, False, ())
    assert resolve_budget([], 500_000).used == 500_000 and not resolve_budget([], 500_000).fallback
    assert resolve_budget(runs, None).used == 60_000


def test_cell_is_mean_and_sample_std_over_seeds(tmp_path, write):
    """± is the sample std (ddof 1): at 3 seeds the population std (ddof 0) would understate the spread."""
    runs = _runs(
        tmp_path, write, [("rad", s, [(0, 0.0), (100_000, v)]) for s, v in [(1, 100.0), (2, 200.0), (3, 600.0)]]
    )
    cell = make_cell(runs, 100_000)
    assert cell.values == (100.0, 200.0, 600.0) and cell.seeds == (1, 2, 3) and cell.steps == (100_000,) * 3
    assert cell.mean == pytest.approx(300.0) and cell.std == pytest.approx(np.std([100, 200, 600], ddof=1))
    assert cell.std == pytest.approx(264.575, abs=1e-3) and make_cell(runs[:1], 100_000).std == 0.0
    assert make_cell(runs, 50_000).values == (0.0, 0.0, 0.0)


def test_format_budget():
    assert [format_budget(b) for b in (100_000, 500_000, 1_000_000, 2_500_000, 60_000, 12_345, 0)] == [
        "100K",
        "500K",
        "1M",
        "2.5M",
        "60K",
        "12,345",
        "0",
    ]


def test_task_facts_from_registry_then_config(tmp_path, write):
    facts = task_facts("dmc/finger_spin")
    assert (facts.group, facts.budgets, facts.max_score, facts.source) == (
        "common6",
        (100_000, 500_000),
        1000.0,
        "registry",
    )
    spec = {"name": "mine/reach", "group": "mine", "budgets": [20_000], "max_score": 10.0, "paper_tables": []}
    write(tmp_path, "rad", "mine/reach", 1, [(0, 1.0)], task_spec=spec)
    runs, _ = load_runs([tmp_path])
    facts = task_facts("mine/reach", runs)
    assert (facts.group, facts.budgets, facts.max_score) == ("mine", (20_000,), 10.0)
    assert facts.source.startswith("config.json of ")
    assert task_facts("mine/unknown").source == "unknown"
