"""`resact-bench leaderboard` end to end: the markdown, its PNGs and the long CSV are written; bad input is reported."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from resact_bench.leaderboard.cli import main

REPO = Path(__file__).resolve().parents[2]


def _results(root: Path, write) -> Path:
    for seed, values in ((1, (100.0, 300.0)), (2, (200.0, 500.0)), (3, (150.0, 400.0))):
        write(root, "deeprad", "dmc/finger_spin", seed, [(0, 5.0), (50_000, values[0]), (100_000, values[1])])
        write(root, "deeprad_resact", "dmc/finger_spin", seed, [(0, 5.0), (50_000, values[1]), (100_000, 900.0)])
    write(root, "deeprad_resact", "dmc/walker_run", 1, [(0, 5.0), (500_000, 400.0)])
    return root


def test_cli_writes_markdown_figures_and_csv(tmp_path, write, capsys):
    results = _results(tmp_path / "results", write)
    evals = results / "deeprad" / "dmc__finger_spin" / "seed2" / "evals.jsonl"
    with open(evals, "a") as f:
        f.write("{not json}\n")
    (results / "stray").mkdir()
    (results / "stray" / "evals.jsonl").write_text("")
    out = tmp_path / "board" / "README.md"
    (tmp_path / "board" / "figures").mkdir(parents=True)
    (tmp_path / "board" / "figures" / "curves_dmc__gone.png").write_bytes(b"stale")
    assert main([str(results), "--out", str(out), "--reps", "100", "--full-layout"]) == 0
    captured = capsys.readouterr()
    assert f"{evals}:4: " in captured.err and f"{results / 'stray'}: not a run directory" in captured.err
    md = out.read_text()
    assert f"    resact-bench leaderboard {results} --out {out} --reps 100" in md
    assert f"`{evals}:4: " in md
    assert "| Finger, Spin | ours (100K) | — | — | — | — | — | — | 400 ± 100 | 900 ± 0 |" in md
    links = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", md)
    # common6: 100K and 500K share one table (the runs stop at 100K), so one pair of rliable figures; hard5 has one
    # run per task: no figures, a sentence instead
    assert {Path(link).name for link in links} == {
        "curves_dmc__finger_spin.png",
        "curves_dmc__walker_run.png",
        "rliable_intervals_common6_100K.png",
        "rliable_profiles_common6_100K.png",
    }
    assert "No rliable figures here: an agent has 1 run per task" in md
    for link in links:
        assert (out.parent / link).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", link
    assert not (tmp_path / "board" / "figures" / "curves_dmc__gone.png").exists()
    csv_lines = (out.parent / "evals.csv").read_text().splitlines()
    assert len(csv_lines) == 1 + 6 * 3 + 2  # header, 6 finger_spin runs x 3 records, walker_run 2 (bad line out)
    assert "[evals.csv](evals.csv)" in md


def test_an_agent_with_too_few_runs_leaves_the_figures_to_the_others(tmp_path, write, monkeypatch):
    """A pair with 3 runs a side keeps its rliable figures when a third agent has only 1 run so far; the page says
    who is left out of them."""
    from resact_bench.leaderboard import plots

    drawn = []
    for name in ("interval_estimates", "performance_profiles"):
        original = getattr(plots, name)

        def spy(path, *args, _original=original, **kwargs):
            drawn.append((Path(path).name, sorted(next(a for a in args if isinstance(a, dict)))))
            return _original(path, *args, **kwargs)

        monkeypatch.setattr(plots, name, spy)
    results = _results(tmp_path / "results", write)
    write(results, "rad", "dmc/finger_spin", 1, [(0, 5.0), (50_000, 250.0), (100_000, 450.0)])
    out = tmp_path / "board" / "README.md"
    assert main([str(results), "--out", str(out), "--reps", "50", "--strict"]) == 0
    md = out.read_text()
    assert "![rliable interval estimates, common6, 100K](figures/rliable_intervals_common6_100K.png)" in md
    assert "Not in the figures: `rad` (1 run per task); intervals and profiles need at least 3 runs" in md
    pair = sorted(["DeepRAD", "DeepRAD +ResAct"])
    assert drawn == [("rliable_intervals_common6_100K.png", pair), ("rliable_profiles_common6_100K.png", pair)]


def test_cli_output_is_identical_run_to_run(tmp_path, write):
    results = tmp_path / "results"
    for agent in ("deeprad", "deeprad_resact"):
        for seed, value in ((1, 300.0), (2, 500.0)):
            write(results, agent, "dmc/finger_spin", seed, [(0, 5.0), (50_000, value / 2), (100_000, value)])
    out = tmp_path / "board" / "README.md"
    outputs = []
    for global_seed in (1, 2):  # rliable draws from numpy's global state; the command seeds it from --seed
        np.random.seed(global_seed)
        assert main([str(results), "--out", str(out), "--reps", "50", "--seed", "3"]) == 0
        figures = {p.name: p.read_bytes() for p in sorted((out.parent / "figures").glob("*.png"))}
        outputs.append((out.read_text(), (out.parent / "evals.csv").read_text(), figures))
    assert outputs[0] == outputs[1]
    assert "replications, 50 for probability of improvement; seed 3;" in outputs[0][0]


def test_cli_rejects_a_seed_numpy_cannot_take(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([str(tmp_path), "--out", str(tmp_path / "x.md"), "--seed", "-1"])
    assert exit_info.value.code == 2 and "--seed must be in [0, 2**31), got -1" in capsys.readouterr().err


def test_cli_strict_and_missing_paths(tmp_path, write, capsys):
    results = _results(tmp_path / "results", write)
    (results / "stray").mkdir()
    (results / "stray" / "evals.jsonl").write_text("")
    out = tmp_path / "README.md"
    assert main([str(results), "--out", str(out), "--no-figures", "--no-csv", "--strict", "--reps", "0"]) == 1
    assert out.is_file() and "![" not in out.read_text()
    assert main([str(tmp_path / "nope"), "--out", str(tmp_path / "x.md")]) == 1
    assert "nope: does not exist" in capsys.readouterr().err and not (tmp_path / "x.md").exists()


def test_python_dash_m_resact_bench_leaderboard(tmp_path, write):
    results = _results(tmp_path / "results", write)
    out = tmp_path / "README.md"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "resact_bench",
            "leaderboard",
            str(results),
            "--out",
            str(out),
            "--no-figures",
            "--reps",
            "50",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert f"wrote {out} (7 runs, 0 input problems" in proc.stdout
    assert "| Finger, Spin | ours (100K) |" in out.read_text()


def test_committed_results_produce_the_leaderboard_and_its_plots(tmp_path):
    """The repository's own results (leaderboard/results) aggregate with no input problem and give every figure."""
    from pathlib import Path

    from resact_bench.leaderboard.cli import main

    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "README.md"
    assert main([str(root / "leaderboard" / "results"), "--out", str(out), "--reps", "50", "--strict"]) == 0
    text = out.read_text()
    figures = sorted(p.name for p in (tmp_path / "figures").glob("*.png"))
    linked = sorted(Path(link).name for link in re.findall(r"!\[[^\]]*\]\((figures/[^)]+\.png)\)", text))
    assert figures and figures == linked  # every figure written is linked, every link has its figure


def test_a_single_short_run_reads_well(tmp_path, write):
    """One run stopped at 10K: one table per layout (not a copy per budget), curves on our run's scale, no rliable
    figure without a spread to show, and singular nouns where there is one."""
    evals = [(0, 5.0), (5_000, 50.0), (10_000, 120.0)]
    write(tmp_path / "results", "rad", "dmc/cartpole_swingup", 1, evals, finished=False)  # of the task's budget
    out = tmp_path / "board" / "README.md"
    assert main([str(tmp_path / "results"), "--out", str(out), "--reps", "50", "--strict", "--full-layout"]) == 0
    md = out.read_text()
    headings = re.findall(r"^#### (.*)$", md, flags=re.M)
    common6 = [h for h in headings if "ours shown at 10K" in h]
    assert common6 == ["100K and 500K environment steps: ours shown at 10K (not all runs reached 100K or 500K)"] * 2
    assert "Generated from 1 run (1 agent, 1 task) by" in md and "1 runs" not in md and "all 1 runs" not in md
    figures = sorted(p.name for p in (out.parent / "figures").glob("*.png"))
    assert figures == ["curves_dmc__cartpole_swingup.png"]
    assert "No rliable figures here: an agent has 1 run per task" in md
    assert "The paper's points at 100K and 500K lie beyond the steps our runs reached and are not drawn" in md


def test_analysis_figures_are_linked_when_there_are_some(tmp_path, write):
    write(tmp_path / "results", "rad", "dmc/cartpole_swingup", 1, [(0, 5.0), (10_000, 120.0)])
    out = tmp_path / "board" / "README.md"
    assert main([str(tmp_path / "results"), "--out", str(out), "--reps", "50"]) == 0
    assert "## Analyses" not in out.read_text()
    (out.parent / "figures" / "analyses").mkdir()
    (out.parent / "figures" / "analyses" / "residuals.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    assert main([str(tmp_path / "results"), "--out", str(out), "--reps", "50"]) == 0
    md = out.read_text()
    assert "## Analyses" in md and "![residuals](figures/analyses/residuals.png)" in md
    assert (out.parent / "figures" / "analyses" / "residuals.png").is_file()  # not removed as a stale figure


def test_the_leaderboard_never_imports_torch(tmp_path, write):
    """Reading records and writing the document needs no learning stack (a machine without torch can aggregate)."""
    write(tmp_path / "results", "rad", "dmc/cartpole_swingup", 1, [(0, 5.0), (10_000, 120.0)])
    script = (
        "import sys; from resact_bench.leaderboard.cli import main; "
        f"code = main([{str(tmp_path / 'results')!r}, '--out', {str(tmp_path / 'board.md')!r}, '--reps', '20']); "
        "assert code == 0, code; assert 'torch' not in sys.modules, 'torch was imported'"
    )
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_analyses_are_captioned_with_what_they_show_and_their_checkpoints(tmp_path, write):
    from resact_bench.leaderboard.markdown import ANALYSIS_CAPTIONS

    write(tmp_path / "results", "rad", "dmc/cartpole_swingup", 1, [(0, 5.0), (10_000, 120.0)])
    out = tmp_path / "board" / "README.md"
    folder = out.parent / "figures" / "analyses"
    folder.mkdir(parents=True)
    for name in ("residuals", "tsne"):
        (folder / f"{name}.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    runs = [
        {"label": "rad_resact seed1", "checkpoint_env_steps": 25_000},
        {"label": "rad seed1", "checkpoint_env_steps": 40_000},
    ]
    (folder / "residuals.json").write_text(json.dumps({"episodes": 2, "runs": runs}))
    assert main([str(tmp_path / "results"), "--out", str(out), "--reps", "50"]) == 0
    md = out.read_text()
    policies = (
        "Policies: rad_resact seed1 (checkpoint at 25,000 env steps), rad seed1 (checkpoint at 40,000 env steps)."
    )
    assert f"{ANALYSIS_CAPTIONS['residuals']} {policies}" in md
    assert ANALYSIS_CAPTIONS["tsne"] + "\n" in md  # no numbers beside it: the caption alone
    (folder / "mad.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    points = [{"agent": "rad", "seeds": [1], "env_steps": [0]}, {"agent": "rad", "seeds": [1], "env_steps": [10_000]}]
    (folder / "mad.json").write_text(json.dumps({"points": points}))
    assert main([str(tmp_path / "results"), "--out", str(out), "--reps", "50"]) == 0
    assert f"{ANALYSIS_CAPTIONS['mad']} Records: rad seed 1 (evaluations up to 10,000 env steps)." in out.read_text()
