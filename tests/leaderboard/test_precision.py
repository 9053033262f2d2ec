"""A run's precision is visible on the leaderboard, and fp32 and bf16 runs never share a cell unnoted."""

from __future__ import annotations

import json

from resact_bench.leaderboard.cli import main

from .conftest import PROVENANCE

TASK = "dmc/cartpole_swingup"


def test_bf16_runs_are_labelled_and_a_mixed_cell_is_noted(write, tmp_path):
    write(
        tmp_path / "runs",
        "deeprad",
        TASK,
        1,
        [(0, 1.0), (100_000, 700.0)],
        provenance={**PROVENANCE, "precision": "fp32"},
    )
    write(
        tmp_path / "runs",
        "deeprad",
        TASK,
        2,
        [(0, 1.0), (100_000, 720.0)],
        provenance={**PROVENANCE, "precision": "bf16"},
    )
    older = write(
        tmp_path / "runs",
        "deeprad_resact",
        TASK,
        1,
        [(0, 1.0), (100_000, 800.0)],
        provenance={**PROVENANCE, "bf16_supported": True},
    )  # written before provenance had "precision"
    config = json.loads((older / "config.json").read_text())
    config["args"]["bf16"] = "auto"
    (older / "config.json").write_text(json.dumps(config))
    out = tmp_path / "board" / "README.md"
    assert main([str(tmp_path / "runs"), "--out", str(out), "--reps", "100", "--no-figures", "--full-layout"]) == 0
    text = out.read_text()
    assert "precision: bf16 (2 runs); fp32 (1 run)" in text
    assert (
        "deeprad on dmc/cartpole_swingup: runs of different precision share this cell (bf16, fp32; see the Runs "
        "table)." in text
    )
    runs_table = text.split("## Runs", 1)[1]
    assert "| `deeprad` | `dmc/cartpole_swingup` | paper | 1, 2 |" in runs_table and "| bf16, fp32 |" in runs_table
    assert "| `deeprad_resact` | `dmc/cartpole_swingup` | paper | 1 |" in runs_table and "| bf16 |" in runs_table
