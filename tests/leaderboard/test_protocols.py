"""Stated protocols: runs below a protocol.json get their own section, labelled with its reductions, checked."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from resact_bench.leaderboard.cli import main
from resact_bench.leaderboard.protocols import read_protocol

from .conftest import PROTOCOL_SETTINGS, declare

TASK = "dmc/cartpole_swingup"
SETTINGS = PROTOCOL_SETTINGS


def set_args(run_dir: Path, **args) -> None:
    config = json.loads((run_dir / "config.json").read_text())
    config["args"].update(args)
    (run_dir / "config.json").write_text(json.dumps(config))


def mini_runs(write, root: Path, seeds=(1, 2, 3), **over) -> None:
    for agent, base in (("sac_pixel", 100.0), ("sac_pixel_resact", 300.0)):
        for seed in seeds:
            run = write(root, agent, TASK, seed, [(0, 10.0), (1000, base / 2 + seed), (2000, base + seed)])
            twin = {"ral": True, "odl": True} if agent.endswith("_resact") else {}
            set_args(
                run,
                **{
                    **SETTINGS,
                    "total_timesteps": 2000,
                    "actor_lr": 2e-4,
                    "exp_name": agent,
                    **twin,
                    **over.get(agent, {}),
                },
            )


def build(tmp_path: Path, *inputs: Path, strict: bool = False) -> tuple[int, str]:
    out = tmp_path / "board" / "README.md"
    code = main(
        [*map(str, inputs), "--out", str(out), "--reps", "200", "--full-layout"] + (["--strict"] if strict else [])
    )
    return code, out.read_text()


def test_protocol_runs_get_their_own_labelled_section_and_stay_out_of_the_paper_tables(write, tmp_path):
    results = tmp_path / "results"
    declare(results / "mini")
    mini_runs(write, results / "mini")
    write(results, "rad", TASK, 1, [(0, 5.0), (100_000, 700.0)])  # a paper-protocol run beside them
    code, text = build(tmp_path, results, strict=True)
    assert code == 0
    section = text.split("## Stated protocol `mini`: a small test protocol", 1)[1].split("\n## ", 1)[0]
    assert "**Not the paper's protocol.**" in section and "- 64 px frames (paper: 84)" in section
    assert "#### 2K environment steps" in section and "fallback" not in section
    assert "| Cartpole, Swingup | ours (2K) | 102 ± 1 | 302 ± 1 |" in section
    assert "precision: fp32" in section
    assert "pixel SAC +ResAct > pixel SAC" in section  # probability of improvement of the pair
    assert "| 1 | 3 vs 3 | 1.000 [" in section  # every resact seed beats every baseline seed on the one task
    assert "For scale only, the paper at 100K" in section and "pixel SAC 237 ± 49" in section
    assert (tmp_path / "board" / "figures" / "curves_mini_dmc__cartpole_swingup.png").is_file()
    assert (tmp_path / "board" / "figures" / "curves_dmc__cartpole_swingup.png").is_file()  # rad's, paper protocol
    paper_part = text.split("## DMControl, 6 common tasks", 1)[1].split("## Runs", 1)[0]
    assert "| Cartpole, Swingup | ours (100K) | — | — | — | — | 700 | — | — | — |" in paper_part
    runs_table = text.split("## Runs", 1)[1]
    assert "| `sac_pixel` | `dmc/cartpole_swingup` | mini | 1–3 |" in runs_table
    assert "| `rad` | `dmc/cartpole_swingup` | paper | 1 |" in runs_table


def test_a_run_off_its_protocol_is_left_out_and_reported(write, tmp_path):
    declare(tmp_path / "mini")
    mini_runs(write, tmp_path / "mini", seeds=(1, 2), sac_pixel={"batch_size": 128})
    code, text = build(tmp_path, tmp_path / "mini", strict=True)
    assert code == 1
    assert "does not follow protocol 'mini'" in text and "batch_size=128 (protocol: 64) (run left out)" in text
    assert "| `sac_pixel` |" not in text.split("## Runs", 1)[1]


def test_a_pair_that_differs_in_more_than_resact_is_reported(write, tmp_path):
    declare(tmp_path / "mini")
    mini_runs(write, tmp_path / "mini", seeds=(1,), sac_pixel_resact={"actor_lr": 1e-3})
    code, text = build(tmp_path, tmp_path / "mini", strict=True)
    assert code == 1
    assert (
        "sac_pixel and sac_pixel_resact on dmc/cartpole_swingup seed 1 differ in actor_lr, not only in RAL/ODL" in text
    )


def test_a_pair_across_commits_differs_only_where_it_learns_otherwise(write, tmp_path):
    """One side started by an older commit, without the run flags added since (threads, compile, preset, overwrite),
    the other with them, on another device: a fair pair; an algorithm flag still makes it unfair."""
    declare(tmp_path / "mini")
    later = {"threads": 2, "compile": False, "preset": "ours", "overwrite": False, "device": "cuda"}
    mini_runs(write, tmp_path / "mini", seeds=(1,), sac_pixel_resact=later)
    code, text = build(tmp_path, tmp_path / "mini", strict=True)
    assert code == 0 and "not only in RAL/ODL" not in text
    set_args(tmp_path / "mini" / "sac_pixel_resact" / "dmc__cartpole_swingup" / "seed1", gamma=0.9)
    code, text = build(tmp_path, tmp_path / "mini", strict=True)
    assert code == 1 and "seed 1 differ in gamma, not only in RAL/ODL" in text


def test_same_agent_task_seed_under_two_protocols_are_not_duplicates(write, tmp_path):
    declare(tmp_path / "mini")
    mini_runs(write, tmp_path / "mini", seeds=(1,))
    write(tmp_path, "sac_pixel", TASK, 1, [(0, 5.0), (100_000, 200.0)])
    code, text = build(tmp_path, tmp_path, strict=True)
    assert code == 0 and "duplicate run" not in text


@pytest.mark.parametrize(
    "over, message",
    [
        ({"budget": 0}, "budget must be > 0"),
        ({"reductions": []}, "reductions must say how the protocol departs"),
        ({"title": None}, "missing or mistyped: title"),
    ],
)
def test_bad_declarations_are_refused_with_the_field(tmp_path, over, message):
    with pytest.raises(ValueError, match=message):
        read_protocol(declare(tmp_path, **over))
