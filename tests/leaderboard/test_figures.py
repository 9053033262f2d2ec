"""Pre-registered statistics: a stated protocol's primary and secondary figures, validated and both shown;
the sample std; the note where an interval at <= 4 runs per task only restates the ordering of the seeds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from resact_bench.leaderboard import stats
from resact_bench.leaderboard.cli import main
from resact_bench.leaderboard.protocols import read_protocol

from .conftest import PROTOCOL_SETTINGS, declare

TASK = "dmc/cartpole_swingup"
SETTINGS = PROTOCOL_SETTINGS


def mini_runs(write, root: Path, seeds=(1, 2, 3)) -> None:
    """Evaluations at 0, 500, ..., 2000: the last three of seed s are (base/2 + s, base/2 + 2s, base + s)."""
    for agent, base in (("sac_pixel", 100.0), ("sac_pixel_resact", 300.0)):
        for seed in seeds:
            evals = [(0, 10.0), (500, 20.0), (1000, base / 2 + seed), (1500, base / 2 + 2 * seed), (2000, base + seed)]
            run = write(root, agent, TASK, seed, evals)
            config = json.loads((run / "config.json").read_text())
            config["args"].update({**SETTINGS, "total_timesteps": 2000, "exp_name": agent})
            config["args"].update({"ral": True, "odl": True} if agent.endswith("_resact") else {})
            (run / "config.json").write_text(json.dumps(config))


def build(tmp_path: Path, root: Path) -> str:
    out = tmp_path / "board" / "README.md"
    assert main([str(root), "--out", str(out), "--reps", "200", "--strict"]) == 0
    return out.read_text()


def test_figures_schema_is_read(tmp_path):
    proto = read_protocol(declare(tmp_path, figures={"primary": "final", "secondary": "mean_last_3"}))
    assert proto.figures == ("final", "mean_last_3") and proto.figures_declared
    plain = read_protocol(declare(tmp_path / "plain"))
    assert plain.figures == ("final",) and not plain.figures_declared
    assert read_protocol(declare(tmp_path / "one", figures={"primary": "mean_last_5"})).figures == ("mean_last_5",)


@pytest.mark.parametrize(
    "figures, message",
    [
        (
            {"primary": "final", "secondary": "mean_last_three"},
            'figures.secondary: unknown figure "mean_last_three"; the figures are final: ',
        ),
        ({"primary": "median"}, 'figures.primary: unknown figure "median"'),
        ({"primary": "mean_last_1"}, 'figures.primary: unknown figure "mean_last_1"'),
        ({"primary": 3}, "figures.primary: unknown figure 3"),
        ({"secondary": "mean_last_3"}, "figures must be an object with a primary figure"),
        ({"primary": "final", "tertiary": "final"}, "figures must be an object with a primary figure"),
        (["final", "mean_last_3"], "figures must be an object with a primary figure"),
        ({"primary": "final", "secondary": "final"}, "the secondary figure must differ from the primary (final)"),
    ],
)
def test_an_invalid_figures_declaration_is_a_clear_problem(tmp_path, figures, message):
    path = declare(tmp_path, figures=figures)
    with pytest.raises(ValueError, match=None) as err:
        read_protocol(path)
    assert str(err.value).startswith(f"{path}: ") and message in str(err.value), str(err.value)


def test_an_unknown_figure_leaves_the_protocols_runs_out_with_the_problem(tmp_path, write):
    root = tmp_path / "results"
    declare(root, figures={"primary": "final", "secondary": "iqm_of_everything"})
    mini_runs(write, root)
    out = tmp_path / "board" / "README.md"
    assert main([str(root), "--out", str(out), "--reps", "50", "--strict"]) == 1
    md = out.read_text()
    assert 'figures.secondary: unknown figure "iqm_of_everything"' in md and "(its runs are left out)" in md


def test_the_section_shows_the_primary_and_the_secondary_figure(tmp_path, write):
    root = tmp_path / "results"
    declare(root, figures={"primary": "final", "secondary": "mean_last_3"})
    mini_runs(write, root)
    md = build(tmp_path, root)
    assert (
        "**Pre-registered figures** (`figures` in protocol.json, fixed before the runs): primary: the score at 2K "
        "(`final`); secondary: the mean of each run's last 3 evaluations up to 2K (`mean_last_3`)."
    ) in md
    primary = md.split("primary figure: the score at 2K)", 1)[1].split("\n### ", 1)[0]
    secondary = md.split("secondary figure: the mean of each run's last 3 evaluations up to 2K)", 1)[1]
    secondary = secondary.split("\n### ", 1)[0]
    # final: 101, 102, 103 (sample std 1) and 301, 302, 303
    assert "| Cartpole, Swingup | ours (2K) | 102 ± 1 | 302 ± 1 |" in primary
    # last three of seed s: (50 + s, 50 + 2s, 100 + s) -> 200/3 + 4s/3: 68.0, 69.3, 70.7 (mean 69.3, std 1.33)
    # and (150 + s, 150 + 2s, 300 + s) -> 200 + 4s/3
    assert "| Cartpole, Swingup | ours (2K) | 69 ± 1 | 203 ± 1 |" in secondary
    # rliable aggregates of both figures; the figures (PNGs) of the primary only
    assert md.count("### Aggregates over tasks (rliable; primary figure") == 1
    assert md.count("### Aggregates over tasks (rliable; secondary figure") == 1
    assert "| pixel SAC (`sac_pixel`) | 3 × 1 | 0.069 [" in md.split("rliable; secondary figure", 1)[1]
    assert len([f for f in (tmp_path / "board" / "figures").glob("rliable_intervals_*.png")]) == 1


def test_a_protocol_without_figures_renders_as_before(tmp_path, write):
    root = tmp_path / "results"
    declare(root)
    mini_runs(write, root)
    md = build(tmp_path, root)
    assert "Pre-registered" not in md and "secondary figure" not in md
    assert "### Each baseline beside its +ResAct (Table 1 layout, protocol `mini`)" in md
    assert "### Aggregates over tasks (rliable)" in md
    assert "| Cartpole, Swingup | ours (2K) | 102 ± 1 | 302 ± 1 |" in md  # the sample std: ddof 0 gives ± 1 too
    assert "(sample std over seeds, ddof=1;" in md


def test_the_std_in_the_header_and_the_cells_is_the_sample_std(tmp_path, write):
    for seed, value in ((1, 100.0), (2, 200.0), (3, 600.0)):
        write(tmp_path / "runs", "rad", TASK, seed, [(0, 1.0), (100_000, value)])
    md = build(tmp_path, tmp_path / "runs")
    assert "| Cartpole, Swingup | ours (100K) | 300 ± 265 | — |" in md  # ddof 0 would print 300 ± 216
    assert "mean ± std (sample std over seeds, ddof=1;" in md


@pytest.mark.parametrize("n", [2, 3, 4])
def test_the_iqm_interval_at_four_runs_or_fewer_is_the_range_of_the_seeds(n):
    """What the ordering note claims, checked on rliable itself: at n <= 4 runs on one task the 95% bootstrap
    interval of the IQM is exactly [min, max] of them; at 5 it is not."""
    scores = np.array([[0.21], [0.23], [0.19], [0.26], [0.22]])
    est = stats.aggregate(scores[:n], 2000, seed=0)["IQM"]
    assert (est.low, est.high) == pytest.approx((scores[:n].min(), scores[:n].max()))
    wide = stats.aggregate(scores, 2000, seed=0)["IQM"]
    assert wide.low > scores.min() + 1e-3 and wide.high < scores.max() - 1e-3


def _pair(write, root: Path, n: int) -> None:
    for agent, base in (("rad", 200.0), ("rad_resact", 250.0)):
        for seed in range(1, n + 1):
            write(root, agent, TASK, seed, [(0, 1.0), (100_000, base + 7.0 * seed)])


@pytest.mark.parametrize("n", [3, 4])
def test_the_ordering_note_appears_at_four_runs_or_fewer(tmp_path, write, n):
    _pair(write, tmp_path / "runs", n)
    md = build(tmp_path, tmp_path / "runs")
    assert (
        f"**The intervals only restate the ordering of the seeds** for `rad` ({n} runs, interval = [min, max]), "
        f"`rad_resact` ({n} runs, interval = [min, max]): at 4 or fewer runs per task"
    ) in md
    assert (
        f"- **P(X > Y) at 4 or fewer runs a side restates the ordering of the seeds** (RAD +ResAct > RAD: {n} vs {n})"
        in md
    )
    assert "complete separation gives 1.000 [1.000, 1.000], which is not certainty" in md


def test_the_ordering_note_is_absent_at_five_runs(tmp_path, write):
    _pair(write, tmp_path / "runs", 5)
    md = build(tmp_path, tmp_path / "runs")
    assert "restate the ordering" not in md and "restates the ordering" not in md


def test_runs_with_fewer_evaluations_than_a_mean_last_figure_needs_are_named(tmp_path, write):
    root = tmp_path / "results"
    declare(root, figures={"primary": "final", "secondary": "mean_last_6"})
    mini_runs(write, root)  # 5 evaluations each
    md = build(tmp_path, root)
    secondary = md.split("secondary figure: the mean of each run's last 6 evaluations up to 2K)", 1)[1]
    assert "| Cartpole, Swingup | ours (2K) | — | — |" in secondary
    assert "fewer than 6 evaluations at or before the budget (cartpole_swingup)" in secondary
