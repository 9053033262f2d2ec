"""A leaderboard of one's own runs: only what holds runs, each run at the budget it was declared for, its protocol
labelled as it ran (before: a 4K-step quick-start run gave ~245 lines of mostly empty paper tables, sat in the 100K
row beside "paper (100K) 237 ± 49" and was labelled "paper" although it ran at 64 px and batch 64)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from resact_bench.agent_files import load_agent
from resact_bench.leaderboard.cli import main
from resact_bench.training.presets import preset_args

TASK = "dmc/cartpole_swingup"
# the README's quick start: python agents/sac_pixel.py --env dmc/cartpole_swingup --total-timesteps 4000
# --learning-starts 1000 --eval-every 400 --eval-episodes 1 --image-size 64 --batch-size 64 --buffer-size 10000
QUICKSTART = {
    "total_timesteps": 4000,
    "learning_starts": 1000,
    "eval_every": 400,
    "eval_episodes": 1,
    "image_size": 64,
    "batch_size": 64,
    "buffer_size": 10000,
    "out_dir": "runs/quickstart",
    "device": "cpu",
    "threads": 2,
}


def full_args(agent: str, **given) -> dict:
    """The ``args`` a run of ``agent`` records: every ``Args`` field, its defaults unless ``given``."""
    args = dataclasses.asdict(preset_args(load_agent(agent).Args, "sources", TASK))
    return {**args, "env": TASK, **given}


def own_run(write, root: Path, agent: str = "sac_pixel", seed: int = 1, steps: int = 4000, **given) -> Path:
    evals = [(s, 20.0 + s / 20) for s in range(0, steps + 1, 400)]
    finished = given.get("total_timesteps", steps) == steps  # a run short of its budget is still running
    run = write(root, agent, TASK, seed, evals, finished=finished)
    config = json.loads((run / "config.json").read_text())
    config["args"] = full_args(agent, seed=seed, **given)
    (run / "config.json").write_text(json.dumps(config))
    return run


def build(tmp_path: Path, *flags: str) -> str:
    out = tmp_path / "board" / "leaderboard.md"
    assert main([str(tmp_path / "runs"), "--out", str(out), "--reps", "50", *flags]) == 0
    return out.read_text()


def test_a_one_run_leaderboard_shows_only_what_holds_the_run(tmp_path, write):
    own_run(write, tmp_path / "runs", **QUICKSTART)
    md = build(tmp_path)
    # no empty paper tables: no other group, no peer tables, no driving table, no 100K/500K tables
    for absent in (
        "group `hard5`",
        "Table 2 layout",
        "Table 3 layout",
        "Driving metrics",
        "paper (100K)",
        "paper (500K)",
        "Reacher, Easy",
        "100K environment steps",
    ):
        assert absent not in md, absent
    # the run sits in the row of its own budget, 4K, with no paper row beside it
    assert "#### 4K environment steps" in md
    assert "| Cartpole, Swingup | ours (4K) | 220 | — |" in md
    assert "declared for 4K environment steps (`--total-timesteps`), not one of its budgets (100K, 500K)" in md
    assert len(md.splitlines()) < 100  # 245 lines before


def test_the_run_is_labelled_with_the_protocol_it_ran(tmp_path, write):
    own_run(write, tmp_path / "runs", **QUICKSTART)
    md = build(tmp_path)
    custom = "custom: 4K steps, 64 px, batch 64, warm-up 1,000, buffer 10,000, eval every 400, 1 eval episode"
    runs_table = md.split("## Runs", 1)[1]
    assert f"| `sac_pixel` | `{TASK}` | {custom} | 1 |" in runs_table
    assert "| paper |" not in runs_table
    assert f"ours, sac_pixel on {TASK} (seed 1): not the paper's settings: {custom}" in md
    # where and how fast it ran (device, threads, out_dir) is not protocol: not named
    assert "threads" not in custom and "cpu" not in runs_table.split(custom, 1)[0]


def test_a_run_at_the_agents_defaults_is_labelled_paper(tmp_path, write):
    own_run(write, tmp_path / "runs", agent="rad", steps=4000, total_timesteps=100_000, device="cpu", threads=1)
    own_run(write, tmp_path / "runs", agent="rad_resact", steps=4000, total_timesteps=None, seed=2)
    md = build(tmp_path)
    runs_table = md.split("## Runs", 1)[1]
    assert f"| `rad` | `{TASK}` | paper | 1 |" in runs_table
    assert f"| `rad_resact` | `{TASK}` | paper | 2 |" in runs_table  # None: the task's largest budget, 500K
    assert "not the paper's settings" not in md


def test_the_full_layout_keeps_the_paper_tables_but_not_the_run_in_their_rows(tmp_path, write):
    own_run(write, tmp_path / "runs", **QUICKSTART)
    md = build(tmp_path, "--full-layout")
    assert "group `hard5`" in md and "Table 2 layout" in md and "Driving metrics" in md
    table = md.split("#### 100K environment steps", 1)[1].split("####", 1)[0]
    assert "| Cartpole, Swingup | ours (100K) | — | — | — | — | — | — | — | — |" in table
    assert "| | paper (100K) | 237 ± 49 |" in table.replace("|  |", "| |")
    assert "| Cartpole, Swingup | ours (4K) | 220 | — |" in md


def test_runs_declared_for_a_larger_budget_fill_the_smaller_tables(tmp_path, write):
    """A 200K run is read at 100K (as the paper reads its 500K runs there), stays out of the 500K table, and is shown
    at its own 200K as well."""
    own_run(write, tmp_path / "runs", agent="rad", steps=200_000, total_timesteps=200_000)
    md = build(tmp_path)
    assert "#### 100K environment steps" in md and "500K environment steps" not in md
    assert "| Cartpole, Swingup | ours (100K) | 5020 | — |" in md
    assert "#### 200K environment steps" in md and "| Cartpole, Swingup | ours (200K) | 10020 | — |" in md
    assert "they are also read at 100K in the table above." in md
    assert "| | paper (100K) |" in md.replace("|  |", "| |")
    assert "custom: 200K steps" in md


def test_a_short_run_of_a_peer_table_agent_is_named_beside_that_table(tmp_path, write):
    own_run(write, tmp_path / "runs", agent="deeprad_resact", **QUICKSTART)
    md = build(tmp_path, "--full-layout")
    table2 = md.split("Table 2 layout", 1)[1].split("### Aggregates", 1)[0]
    assert (
        "Not in this layout: deeprad_resact on dmc/cartpole_swingup (seed 1), declared for fewer environment steps "
        "than its budgets" in table2
    )
    assert "| Cartpole, Swingup | 582 ± 146 |" in table2 and "ResAct<br>ours (100K)" in table2
    assert "Table 2 layout" not in build(tmp_path)  # without --full-layout: no table without the run


def test_a_named_preset_other_than_the_default_is_named(tmp_path, write):
    from resact_bench.training.presets import resolve

    values = {k: v for k, v in resolve("official-readme", TASK).items() if k in full_args("rad")}
    own_run(write, tmp_path / "runs", agent="rad", total_timesteps=100_000, preset="official-readme", **values)
    md = build(tmp_path)
    assert f"| `rad` | `{TASK}` | custom: preset official-readme | 1 |" in md  # its values are the preset's own
    own_run(
        write,
        tmp_path / "runs",
        agent="rad_resact",
        total_timesteps=100_000,
        preset="official-readme",
        **values,
        image_size=64,
    )
    md = build(tmp_path)
    assert f"| `rad_resact` | `{TASK}` | custom: preset official-readme, 64 px | 1 |" in md  # the preset first


def test_a_run_of_an_agent_without_an_agent_file_is_not_compared(tmp_path, write):
    run = own_run(write, tmp_path / "runs", agent="rad", total_timesteps=100_000)
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "agent": "my_agent"}))
    (tmp_path / "runs" / "rad").rename(tmp_path / "runs" / "my_agent")
    md = build(tmp_path)
    assert "| `my_agent` | `dmc/cartpole_swingup` | not compared (no defaults of agent my_agent under preset" in md
