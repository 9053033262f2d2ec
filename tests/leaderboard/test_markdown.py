"""The markdown on synthetic runs with known scores: the numbers equal the hand-computed ones, labels are honest."""

from __future__ import annotations

import re

import numpy as np
import pytest

from resact_bench.leaderboard.markdown import Options, render
from resact_bench.leaderboard.paper import load_paper
from resact_bench.leaderboard.runs import load_runs

COMMON6 = [
    "dmc/cartpole_swingup",
    "dmc/reacher_easy",
    "dmc/cheetah_run",
    "dmc/walker_walk",
    "dmc/finger_spin",
    "dmc/ball_in_cup_catch",
]
PAPER = load_paper()


def _render(paths, reps=20):
    runs, problems = load_runs(paths)
    return render(runs, problems, PAPER, paths[0] / "README.md", Options(reps=reps, command="CMD", inputs=("x",)))


def _section(md: str, heading: str) -> str:
    """From the line ``heading`` to the next heading of the same or a higher level."""
    level = heading.split(" ")[0]
    start = md.index(heading + "\n")
    rest = md[start + len(heading) + 1 :]
    ends = [m.start() for m in re.finditer(rf"^#{{1,{len(level)}}} ", rest, flags=re.M)]
    return md[start : start + len(heading) + 1 + (ends[0] if ends else len(rest))]


@pytest.fixture
def known(tmp_path, write):
    """deeprad_resact: 2 seeds on every common6 task (task i: 100 i and 100 i + 50); deeprad: cartpole only (100, 300).

    Every run evaluates at 0, 50K and 100K environment steps, so the 500K tables fall back to 100K.
    """
    for i, task in enumerate(COMMON6, start=1):
        for seed, value in ((1, 100.0 * i), (2, 100.0 * i + 50)):
            evals = [(0, 1.0), (50_000, 2.0), (100_000, value)]
            write(tmp_path, "deeprad_resact", task, seed, evals, finished=False)  # of the tasks' 500K
    for seed, value in ((1, 100.0), (2, 300.0)):
        evals = [(0, 1.0), (50_000, 2.0), (100_000, value)]
        write(tmp_path, "deeprad", "dmc/cartpole_swingup", seed, evals, finished=False)
    return tmp_path


def test_table1_layout_numbers_equal_hand_computed(known):
    md = _render([known])
    table = _section(md, "#### 100K and 500K environment steps: ours shown at 100K (not all runs reached 500K)")
    # deeprad cartpole: mean(100, 300) = 200, sample std (ddof 1) 141; deeprad_resact: mean(100, 150) = 125, std 35
    assert "| Cartpole, Swingup | ours (100K) | — | — | — | — | — | — | 200 ± 141 | 125 ± 35 |" in table
    assert (
        "|  | paper (100K) | 237 ± 49 | 446 ± 39 | 389 ± 44 | 482 ± 46 | 694 ± 28 | 785 ± 72 | 703 ± 36 | 819 ± 44 |"
    ) in table
    assert "| Ball in cup, Catch | ours (100K) | — | — | — | — | — | — | — | 625 ± 35 |" in table
    # Average of deeprad_resact: mean of 125, 225, ..., 625 = 375.0; deeprad lacks five tasks: no average
    assert "| **Average** | ours (100K) | — | — | — | — | — | — | — | 375.0 |" in table
    assert "|  | paper (100K) | 167.3 | 380.3 | 460.5 | 563.6 | 663.6 | 767.8 | 695.1 | 822.1 |" in table
    assert (
        "Ours: 14 runs, seeds 1, 2 (2 per cell) · hardware: Test GPU 80GB · precision: fp32 · commit: 0123456." in table
    )
    assert "no runs (reacher_easy, cheetah_run, walker_walk, finger_spin, ball_in_cup_catch)" in table
    assert "ours pixel SAC (`sac_pixel`)" in table and "no runs (all 6 tasks)" in table


def test_table2_layout_puts_our_resact_beside_the_peers(known):
    md = _render([known])
    table = _section(md, "### ResAct beside the paper-reported peers (Table 2 layout)")
    assert (
        "| Task | CURL<br>paper (100K) | SVEA<br>paper (100K) | PlayVirtual<br>paper (100K) | "
        "MLR<br>paper (100K) | PSRL<br>paper (100K) | TACO<br>paper (100K) | MaDi<br>paper (100K) | "
        "ResAct<br>paper (100K) | ResAct<br>ours (100K) |"
    ) in table
    assert (
        "| Walker, Walk | 403 ± 24 | 747 ± 65 | 460 ± 173 | 643 ± 114 | 595 ± 104 | 601 ± 103 | 574 ± 94 | "
        "772 ± 65 | 425 ± 35 |" in table
    )
    assert "| **Average** | 559.7 | 739.0 | 729.8 | 772.8 | 711.1 | 730.7 | 695.0 | 822.1 | 375.0 |" in table


def test_budget_fallback_labels_what_was_measured(known):
    md = _render([known])
    common6 = _section(md, "## DMControl, 6 common tasks (group `common6`)")
    assert "ours (500K)" not in common6  # never a score labelled with a budget it was not measured at
    # the runs stop at 100K, so the 100K and 500K tables would hold the same numbers: they are one table
    assert (
        common6.count("#### 100K and 500K environment steps: ours shown at 100K (not all runs reached 500K)") == 2
    )  # the Table 1 layout and the aggregates
    assert "#### 500K environment steps: ours shown" not in common6
    table = _section(md, "#### 100K and 500K environment steps: ours shown at 100K (not all runs reached 500K)")
    assert "| Cartpole, Swingup | ours (100K) | — | — | — | — | — | — | 200 ± 141 | 125 ± 35 |" in table
    assert "|  | paper (100K) | 237 ± 49 |" in table and "|  | paper (500K) | 330 ± 73 |" in table
    assert table.count("| Cartpole, Swingup | ours (100K)") == 1
    assert "**Budget fallback:** not every run has reached 500K environment steps, so our rows show 100K" in table
    assert "Our runs give the same numbers at 100K and 500K (all are read at 100K), so the budgets share" in table
    # the Table 2 layout: the 500K table shows the paper's columns alone, ours are in the 100K one
    peers = _section(md, "### ResAct beside the paper-reported peers (Table 2 layout)")
    assert "ResAct<br>ours (100K)" in peers and peers.count("ours (100K)") == 1
    assert "Our columns would repeat the 100K table's (our runs are read at 100K for both)" in peers
    # hard5 has no runs: its tables keep their budgets and show the paper's numbers with — for ours
    assert "| Quadruped, Walk | ours (1M) | — | — |" in md


def test_fallback_to_the_earliest_stopping_run(tmp_path, write):
    for seed in (1, 2):
        evals = [(0, 1.0), (30_000, 5.0), (60_000, 10.0 * seed), (100_000, 99.0)]
        write(tmp_path, "rad", "dmc/finger_spin", seed, evals, finished=False)  # of the task's 500K
    write(tmp_path, "rad_resact", "dmc/finger_spin", 1, [(0, 1.0), (60_000, 40.0)], finished=False)  # stopped at 60K
    md = _render([tmp_path])
    table = _section(md, "#### 100K and 500K environment steps: ours shown at 60K (not all runs reached 100K or 500K)")
    assert "the earliest to stop: rad_resact on dmc/finger_spin (seed 1)" in table
    assert "| Finger, Spin | ours (60K) | — | — | — | — | 15 ± 7 | 40 (n=1) | — | — |" in table


def test_records_before_the_budget_are_marked(tmp_path, write):
    write(tmp_path, "rad", "dmc/finger_spin", 1, [(0, 0.0), (48_000, 10.0), (96_000, 333.0), (144_000, 999.0)])
    md = _render([tmp_path])
    table = _section(md, "#### 100K environment steps")
    assert "| Finger, Spin | ours (100K) | — | — | — | — | 333† | — | — | — |" in table
    assert "rad on dmc/finger_spin: seed 1 at 96,000" in table


def test_aggregates_equal_hand_computed(known):
    md = _render([known], reps=50)
    section = _section(md, "### Aggregates over tasks (rliable)")
    # deeprad_resact normalised: 0.1 i and 0.1 i + 0.05 for i = 1..6: mean 0.375, IQM 0.375, optimality gap 0.625
    row = next(line for line in section.splitlines() if line.startswith("| DeepRAD +ResAct (`deeprad_resact`)"))
    assert re.fullmatch(
        r"\| DeepRAD \+ResAct \(`deeprad_resact`\) \| 2 × 6 \| cartpole_swingup, reacher_easy, "
        r"cheetah_run, walker_walk, finger_spin, ball_in_cup_catch \| 0\.375 \[[\d.]+, [\d.]+\] \| "
        r"0\.375 \[[\d.]+, [\d.]+\] \| 0\.625 \[[\d.]+, [\d.]+\] \|",
        row,
    ), row
    # P(resact > deeprad) on cartpole: (0.1, 0.15) vs (0.1, 0.3) = 1.5 / 4
    assert re.search(r"\| DeepRAD \+ResAct > DeepRAD \| 1 \| 2 vs 2 \| 0\.375 \[[\d.]+, [\d.]+\] \|", section)
    assert "Agents cover different tasks" in section
    assert (
        "**The intervals only restate the ordering of the seeds** for `deeprad` (2 runs, interval = [min, max]), "
        "`deeprad_resact` (2 runs)" in section
    )
    assert "Few tasks for `deeprad` (1 task)" in section


def test_aggregate_header_counts_runs_per_cell_not_distinct_seeds(tmp_path, write):
    """3 baseline seeds beside 2 +ResAct seeds: the header says 2–3 per cell, not the 3 distinct seeds."""
    for seed in (1, 2, 3):
        write(tmp_path, "rad", "dmc/finger_spin", seed, [(0, 0.0), (100_000, 100.0 * seed)])
    for seed in (1, 2):
        write(tmp_path, "rad_resact", "dmc/finger_spin", seed, [(0, 0.0), (100_000, 100.0 * seed)])
    section = _section(_render([tmp_path]), "### Aggregates over tasks (rliable)")
    assert "Ours: 5 runs, seeds 1–3 (2–3 per cell) · " in section


def test_one_run_per_task_gives_no_interval(tmp_path, write):
    write(tmp_path, "rad", "dmc/finger_spin", 1, [(0, 0.0), (100_000, 500.0)])
    section = _section(_render([tmp_path]), "### Aggregates over tasks (rliable)")
    assert "| RAD (`rad`) | 1 × 1 | 0.500 (no CI: 1 run per task) |" in section
    assert "One run per task for `rad`: nothing to resample" in section


def test_probability_of_improvement_with_one_run_on_one_side_gives_no_interval(tmp_path, write):
    """1 +ResAct run below both of 2 baseline runs: resampling the baseline alone would say [0.000, 0.000]."""
    write(tmp_path, "rad_resact", "dmc/finger_spin", 1, [(0, 0.0), (100_000, 100.0)])
    for seed, score in ((1, 500.0), (2, 600.0)):
        write(tmp_path, "rad", "dmc/finger_spin", seed, [(0, 0.0), (100_000, score)])
    section = _section(_render([tmp_path]), "### Aggregates over tasks (rliable)")
    assert "| RAD +ResAct > RAD | 1 | 1 vs 2 | 0.000 (no CI: 1 run per task on one side) |" in section


def test_malformed_line_is_reported_and_the_rest_aggregates(known):
    evals = known / "deeprad" / "dmc__cartpole_swingup" / "seed1" / "evals.jsonl"
    with open(evals, "a") as f:
        f.write('{"schema": 1, "env_steps": 150000, "return_mean": 12')  # cut short by a crash
    md = _render([known])
    assert f"- `{evals}:4: " in md and "## Input problems (1)" in md
    assert "| Cartpole, Swingup | ours (100K) | — | — | — | — | — | — | 200 ± 141 | 125 ± 35 |" in md


def test_driving_metrics_table4_layout(tmp_path, write):
    for seed, (ret, dist, steer) in ((1, (10.0, 100.0, 0.1)), (2, (30.0, 200.0, 0.3))):
        metrics = {
            "episode_reward": ret,
            "distance_m": dist,
            "crash_intensity": 0.0,
            "average_steer": steer,
            "average_brake": 0.05,
            "crashed": float(seed == 2),
        }
        write(
            tmp_path,
            "deeprad_resact",
            "highway/carla_highway",
            seed,
            [(0, 0.0, metrics), (100_000, ret, metrics)],
            task_spec={},
        )
    md = _render([tmp_path])
    section = _section(md, "## Driving metrics (Table 4 layout)")
    assert (
        "| Method | Source | Episode reward ↑ | Distance (m) ↑ | Crash intensity ↓ | Average steer ↓ | "
        "Average brake ↓ | `crashed` |"
    ) in section
    assert (
        "| ResAct | paper (CARLA, 100k) | 283 ± 25.3 | 299 ± 24.6 | 2744 ± 122.6 | 7.07% ± 0.010% | "
        "0.30% ± 0.029% | — |"
    ) in section
    # steer 0.1, 0.3 -> 20% ± 14.1% (sample std); brake 0.05 -> 5% ± 0%; crashed 0, 1 -> a rate of 0.5 ± 0.707
    assert (
        "| DeepRAD +ResAct (`deeprad_resact`) | ours (`highway/carla_highway`, 100K) | 20 ± 14.1 | 150 ± 70.7 | "
        "0 ± 0 | 20% ± 14.1% | 5% ± 0% | 0.5 ± 0.707 |"
    ) in section
    assert "- `highway/carla_highway` at 100K: 2 runs, seeds 1, 2 (2 per cell)" in section
    assert "`crashed`: not in the paper's Table 4" in section


def test_no_runs_still_shows_the_paper_and_says_so(tmp_path):
    (tmp_path / "results").mkdir()
    md = _render([tmp_path / "results"])
    assert "**No runs found** under `x`" in md
    assert "|  | paper (100K) | 237 ± 49 |" in md and "## Runs\n\nNo runs yet." in md
    assert "— ours: no runs on a driving task" in md


def test_the_document_is_deterministic(known):
    np.random.seed(1)  # rliable draws from numpy's global state: the document must not depend on the caller's
    first = _render([known], reps=50)
    np.random.seed(2)
    assert _render([known], reps=50) == first
