"""The campaign folders' scripts (``leaderboard/results/status.py``, ``pairs.py``) on synthetic records with known
figures, and the committed campaigns' generated README blocks against their records."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from pathlib import Path

import pytest
from scipy import stats

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "leaderboard" / "results"
CAMPAIGNS = sorted(p.parent.name for p in RESULTS.glob("*/protocol.json"))

FINALS = {"deeprad": [700.0, 650.0, 720.0], "deeprad_resact": [800.0, 760.0, 830.0]}


def _script(name: str, *args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(RESULTS / name), *map(str, args)], check=False, capture_output=True, text=True
    )


@pytest.fixture
def campaign(tmp_path, write):
    """A 100K campaign on cartpole with 3 finished runs of deeprad and of deeprad_resact (evaluations every 10K)."""
    folder = tmp_path / "camp"
    for agent, finals in FINALS.items():
        for seed, final in enumerate(finals, start=1):
            evals = [(k * 10_000, final * k / 10) for k in range(11)]
            write(folder, agent, "dmc/cartpole_swingup", seed, evals)
    protocol = {
        "budget": 100_000,
        "settings": {"eval_every": 10_000},
        "figures": {"primary": "final", "secondary": "mean_last_3"},
        "tasks": ["dmc/cartpole_swingup"],
        "plan": {"deeprad": 3, "deeprad_resact": 3},
    }
    (folder / "protocol.json").write_text(json.dumps(protocol))
    (folder / "README.md").write_text(
        "# camp\n\n<!-- status:begin -->\n<!-- status:end -->\n\n<!-- pairs:begin -->\n<!-- pairs:end -->\n"
    )
    return folder


def test_pairs_prints_both_figures_the_tests_and_the_papers_gap(campaign):
    done = _script("pairs.py", campaign)
    assert done.returncode == 0, done.stderr
    out = done.stdout
    # the secondary figure: each run's mean of its 80K, 90K and 100K evaluations (0.8, 0.9 and 1.0 of its final)
    last3 = [f * 0.9 for f in FINALS["deeprad_resact"]]
    assert f"mean of the last 3 evaluations: {statistics.mean(last3):.1f} ± {statistics.stdev(last3):.1f}" in out
    assert "deeprad_resact: 3 runs; at 100,000: 796.7 ± 35.1 (800.0, 760.0, 830.0)" in out
    gap = statistics.mean(FINALS["deeprad_resact"]) - statistics.mean(FINALS["deeprad"])
    assert f"deeprad_resact vs deeprad, at 100,000: gap {gap:+.1f}; Mann-Whitney U = 9, p = 0.05 one-sided" in out
    assert f"gap {gap * 0.9:+.1f}" in out  # the secondary figure's gap
    # Welch's interval by hand: the gap -+ t(0.975, Welch-Satterthwaite df) x its standard error
    v1, v2 = (statistics.variance(FINALS[a]) / 3 for a in ("deeprad_resact", "deeprad"))
    df = (v1 + v2) ** 2 / (v1**2 / 2 + v2**2 / 2)
    half = stats.t.ppf(0.975, df) * (v1 + v2) ** 0.5
    assert f"two-sided, 95% interval of the gap [{gap - half:+.1f}, {gap + half:+.1f}]" in out
    # the paper's Table 1 at 100K: DeepRAD 703 ± 36, +ResAct 819 ± 44
    assert "DeepRAD 703 ± 36, DeepRAD +ResAct 819 ± 44: gap +116" in out
    assert f"here {gap:+.1f} at 100,000: the paper's direction, {gap / 116:.2f} of its size" in out


def test_pairs_marks_a_comparison_before_the_planned_runs_as_interim(campaign):
    assert "interim" not in _script("pairs.py", campaign).stdout  # 3 vs 3 of the planned 3 vs 3: the verdict's look
    summary = campaign / "deeprad" / "dmc__cartpole_swingup" / "seed3" / "summary.json"
    summary.write_text(json.dumps({"schema": 1, "finished": False, "env_steps": 90_000, "wall_time_s": 1.0}))
    done = _script("pairs.py", campaign)
    assert done.returncode == 0, done.stderr
    assert "  interim: 3 vs 2 of the planned 3 vs 3 runs; each finished run is another look" in done.stdout
    assert done.stdout.index("interim") < done.stdout.index("paper (table1")  # under the tests it qualifies


def test_pairs_waits_for_two_runs_of_each_before_comparing(campaign):
    for seed in (2, 3):
        summary = campaign / "deeprad_resact" / "dmc__cartpole_swingup" / f"seed{seed}" / "summary.json"
        summary.write_text(json.dumps({"schema": 1, "finished": False, "env_steps": 100_000, "wall_time_s": 1.0}))
    done = _script("pairs.py", campaign)
    assert done.returncode == 0, done.stderr
    assert "deeprad_resact: 1 run; at 100,000: 800.0 (800.0)" in done.stdout
    assert "not compared yet (each needs at least 2 finished runs)" in done.stdout
    assert "Mann-Whitney" not in done.stdout


@pytest.mark.parametrize("script", ["status.py", "pairs.py"])
def test_a_generated_block_is_written_then_checked_and_a_hand_edit_fails(campaign, script):
    assert _script(script, campaign, "--check").returncode == 1  # the blocks are empty: out of date
    write = ["--write"] if script == "pairs.py" else []  # status.py writes by default, pairs.py prints
    assert _script(script, campaign, *write).returncode == 0
    assert _script(script, campaign, "--check").returncode == 0
    readme = campaign / "README.md"
    text = readme.read_text()
    assert "800.0" in text
    readme.write_text(text.replace("800.0", "880.0", 1))
    done = _script(script, campaign, "--check")
    assert done.returncode == 1 and "out of date" in done.stderr


def test_a_readme_without_the_markers_is_refused_with_what_it_needs(campaign):
    (campaign / "README.md").write_text("# camp\n")
    done = _script("pairs.py", campaign, "--check")
    assert done.returncode == 2 and "needs one <!-- pairs:begin --> line" in done.stderr
    assert (campaign / "README.md").read_text() == "# camp\n"


@pytest.mark.parametrize("name", CAMPAIGNS)
def test_each_committed_campaigns_status_table_is_its_records(name):
    done = _script("status.py", RESULTS / name, "--check")
    assert done.returncode == 0, done.stderr


WITH_PAIRS = [name for name in CAMPAIGNS if "<!-- pairs:begin -->" in (RESULTS / name / "README.md").read_text()]


def test_cpu_100k_has_a_pairs_block():
    assert "cpu-100k" in WITH_PAIRS


@pytest.mark.parametrize("name", WITH_PAIRS)
def test_each_committed_campaigns_pairs_block_is_its_records(name):
    done = _script("pairs.py", RESULTS / name, "--check")
    assert done.returncode == 0, done.stderr


def test_pairs_lists_a_twin_whose_baseline_has_not_finished(campaign):
    for seed in (1, 2, 3):
        summary = campaign / "deeprad" / "dmc__cartpole_swingup" / f"seed{seed}" / "summary.json"
        summary.write_text(json.dumps({"schema": 1, "finished": False, "env_steps": 100_000, "wall_time_s": 1.0}))
    done = _script("pairs.py", campaign)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("deeprad_resact: 3 runs; at 100,000: 796.7 ± 35.1")
    assert "not compared yet" in done.stdout
    assert not any(line.startswith("deeprad:") for line in done.stdout.splitlines())


def test_pairs_keeps_each_task_apart(campaign, write):
    for seed in (1, 2):
        write(campaign, "deeprad", "dmc/finger_spin", seed, [(k * 10_000, 900.0 + seed) for k in range(11)])
    protocol = json.loads((campaign / "protocol.json").read_text())
    protocol["tasks"].append("dmc/finger_spin")
    (campaign / "protocol.json").write_text(json.dumps(protocol))
    done = _script("pairs.py", campaign)
    assert done.returncode == 0, done.stderr
    cartpole, finger = done.stdout.split("dmc/finger_spin:\n")
    assert cartpole.startswith("dmc/cartpole_swingup:\n") and "deeprad: 3 runs; at 100,000: 690.0" in cartpole
    assert finger.startswith("deeprad: 2 runs; at 100,000: 901.5 ± 0.7 (901.0, 902.0)")
    assert "deeprad_resact vs deeprad: not compared yet" in finger  # no +ResAct run on finger: nothing to test
