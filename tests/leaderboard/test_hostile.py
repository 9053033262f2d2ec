"""A results tree sent by someone else: the leaderboard reads it safely, shows no impossible record, escapes what it
prints, writes only under --out's folder, and names every problem.

The payloads are written here. The leaderboard runs in a subprocess with a timeout and a memory limit, so a FIFO
that blocks or a symlink to /dev/zero fails the test instead of hanging or exhausting the machine.
"""

from __future__ import annotations

import json
import os
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

import pytest

from resact_bench.leaderboard.escape import md_code, md_prose, md_text

REPO = Path(__file__).resolve().parents[2]
TASK = "dmc/cartpole_swingup"  # action repeat 8


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))


def leaderboard(*args: str | Path, timeout: float = 120) -> tuple[subprocess.CompletedProcess, float]:
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    start = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "resact_bench", "leaderboard", *map(str, args)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=_limit_memory,
    )
    return proc, time.monotonic() - start


def record(env_steps: int, agent_steps: int, returns=(90.0, 110.0), **over) -> dict:
    import numpy as np

    return {
        "schema": 1,
        "env_steps": env_steps,
        "agent_steps": agent_steps,
        "wall_time_s": env_steps / 100,
        "episodes": len(returns),
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "returns": list(returns),
        "mad_mean": 0.1,
        "metrics": {},
        "time": "2026-01-01T00:00:00Z",
        **over,
    }


def write_run(
    root: Path,
    agent: str,
    seed: int,
    lines: list,
    *,
    budget: int = 1600,
    finished=True,
    summary_steps=None,
    config_over=None,
    provenance_over=None,
    folder=None,
) -> Path:
    """A run of ``agent`` on cartpole under ``root``, budget ``budget``; ``lines`` are records (dicts) or raw str."""
    import resact_bench as rb

    run_dir = root / (folder or f"{agent}/dmc__cartpole_swingup/seed{seed}")
    run_dir.mkdir(parents=True)
    config = {
        "schema": 1,
        "agent": agent,
        "task": TASK,
        "seed": seed,
        "args": {"seed": seed, "total_timesteps": budget},
        "task_spec": rb.spec(TASK).to_dict(),
        **(config_over or {}),
    }
    (run_dir / "config.json").write_text(json.dumps(config))
    provenance = {
        "schema": 1,
        "git_commit": "0123456789abcdef",
        "git_dirty": False,
        "cpu": "Test CPU",
        "gpu": None,
        "precision": "fp32",
        **(provenance_over or {}),
    }
    (run_dir / "provenance.json").write_text(json.dumps(provenance))
    (run_dir / "evals.jsonl").write_text("".join((l if isinstance(l, str) else json.dumps(l)) + "\n" for l in lines))
    steps = summary_steps if summary_steps is not None else budget
    (run_dir / "summary.json").write_text(
        json.dumps({"schema": 1, "finished": finished, "env_steps": steps, "wall_time_s": 1.0})
    )
    return run_dir


def good(root: Path, agent: str, seed: int, final: float) -> Path:
    return write_run(root, agent, seed, [record(0, 0), record(800, 100), record(1600, 200, (final - 5, final + 5))])


def hostile_tree(root: Path, outside: Path) -> dict[str, tuple[Path, str]]:
    """Every hostile run of the issue under ``root``; returns {case: (the file named, what the problem says)}."""
    ok = [record(0, 0), record(800, 100)]
    cases: dict[str, tuple[Path, str]] = {}

    def case(name: str, path: Path, says: str) -> None:
        cases[name] = (path, says)

    run = write_run(root, "over_budget", 1, [*ok, record(100_000, 12_500)], summary_steps=100_000)
    case("beyond the budget", run / "evals.jsonl", "env_steps 100,000 beyond the run's budget of 1,600")
    run = write_run(
        root,
        "too_many_env_steps",
        1,
        [record(0, 0), record(1_000_000, 3)],
        budget=2_000_000,
        summary_steps=1_000_000,
        finished=False,
    )
    case("env_steps vs agent_steps", run / "evals.jsonl", "env_steps 1,000,000 with agent_steps 3")
    run = write_run(root, "negative", 1, [record(-800, -100), *ok], finished=False)
    case("negative env_steps", run / "evals.jsonl", "negative steps (env_steps -800")
    run = write_run(root, "episodes", 1, [*ok, record(1600, 200, episodes=7)])
    case("episodes vs returns", run / "evals.jsonl", "episodes 7 with 2 returns")
    run = write_run(root, "mean", 1, [*ok, record(1600, 200, return_mean=902.0)])
    case("return_mean", run / "evals.jsonl", "return_mean 902.0 is not the mean of its returns")
    run = write_run(root, "half", 1, ok, summary_steps=800)
    case("finished at half the budget", run / "summary.json", "finished: true at 800 environment steps, short of")
    run = write_run(
        root,
        "nan_std",
        1,
        [
            *ok,
            '{"schema": 1, "env_steps": 1600, "agent_steps": 200, '
            '"wall_time_s": 1.0, "episodes": 2, "return_mean": 100.0, "return_std": NaN, '
            '"returns": [90.0, 110.0], "mad_mean": 0.1, "metrics": {}, "time": "t"}',
        ],
    )
    case("NaN return_std", run / "evals.jsonl", "a value that is not finite")
    run = write_run(
        root, "inf_return", 1, [*ok, json.dumps(record(1600, 200)).replace("[90.0, 110.0]", "[90.0, Infinity]")]
    )
    case("inf in returns", run / "evals.jsonl", "a value that is not finite")
    run = write_run(root, "deep", 1, ok)
    (run / "config.json").write_text('{"schema": 1, "agent": "deep", "args": ' + "[" * 200_000 + "]" * 200_000 + "}")
    case("200,000-deep config.json", run / "config.json", "nested deeper than 32 levels")
    run = write_run(root, "deep_line", 1, ["[" * 200_000 + "]" * 200_000])
    case("200,000-deep evals line", run / "evals.jsonl", "nested deeper than 32 levels")
    run = write_run(root, "args_list", 1, ok, config_over={"args": [1, 2]})
    case("config.args a list", run / "config.json", "args must be an object of the agent's flags, got list")
    run = write_run(root, "paper_tables_int", 1, ok)
    config = json.loads((run / "config.json").read_text())
    config["task_spec"]["paper_tables"] = 3
    (run / "config.json").write_text(json.dumps(config))
    case("task_spec.paper_tables an int", run / "config.json", "task_spec.paper_tables must be a list of str, got 3")
    run = write_run(root, "big_seed", 10**20, ok, folder="big_seed/dmc__cartpole_swingup/seed100000000000000000000")
    case("seed 10**20", run / "config.json", "seed 100000000000000000000 is outside [0, 2**32)")
    run = write_run(root, "fifo", 1, ok)
    (run / "evals.jsonl").unlink()
    os.mkfifo(run / "evals.jsonl")
    case("evals.jsonl a FIFO", run / "evals.jsonl", "a FIFO, not a regular file: not read")
    run = write_run(root, "dev_zero", 1, ok)
    (run / "evals.jsonl").unlink()
    (run / "evals.jsonl").symlink_to("/dev/zero")
    case("evals.jsonl a symlink to /dev/zero", run / "evals.jsonl", "a symlink to /dev/zero, outside the input folder")
    run = write_run(root, "linked_out", 1, ok)
    (outside / "config.json").write_text((run / "config.json").read_text())
    (run / "config.json").unlink()
    (run / "config.json").symlink_to(outside / "config.json")
    case("config.json a symlink out of the tree", run / "config.json", "outside the input folder")
    run = write_run(root, "huge", 1, ok)
    with open(run / "evals.jsonl", "r+b") as f:
        f.truncate(65 << 20)  # sparse: 65 MiB on paper, nothing on disk
    case("evals.jsonl too large", run / "evals.jsonl", "more than the 67,108,864 allowed for evals.jsonl: not read")
    for i, name in enumerate(("a|b", "<img src=x onerror=alert(1)>", "x](javascript:alert(1))", "`tick`\n# head")):
        run = write_run(
            root, "markup", i, ok, folder=f"markup/dmc__cartpole_swingup/seed{i}", config_over={"agent": name}
        )
        case(f"agent name {name!r}", run / "config.json", "is not an agent name")
    run = write_run(root, "hardware", 1, ok, provenance_over={"git_commit": "| <b>x</b>"})
    case("git_commit not a commit", run / "provenance.json", "git_commit must be null or a hex commit")
    return cases


def _outside_code(md: str) -> str:
    """The document without its inline code spans (whose content is literal)."""
    return re.sub(r"(`+)(?!`).*?(?<!`)\1(?!`)", "", md)


def test_a_hostile_tree_is_read_safely_and_every_problem_named(tmp_path):
    results, outside = tmp_path / "results", tmp_path / "outside"
    outside.mkdir()
    good(results, "rad", 1, 400.0)
    good(results, "rad", 2, 600.0)
    cases = hostile_tree(results, outside)
    out = tmp_path / "board" / "README.md"
    proc, seconds = leaderboard(results, "--out", out, "--reps", "50")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert seconds < 60, f"took {seconds:.0f} s"
    md = out.read_text()
    assert "Generated from 2 runs (1 agent, 1 task)" in md
    assert "| Cartpole, Swingup |" in md and "500 ± 141" in md  # the two good runs: (400 + 600) / 2, sample std
    for name, (path, says) in cases.items():
        lines = [line for line in md.splitlines() if line.startswith("- ") and str(path) in line]
        assert any(says in line for line in lines), f"{name}: no problem naming {path} with {says!r}: {lines}"
        assert str(path) in proc.stderr, name
    csv = (out.parent / "evals.csv").read_text()
    assert "-800" not in csv and "over_budget" not in csv and csv.count("\n") == 1 + 6
    prose = _outside_code(md)
    assert "<img" not in prose and "](javascript" not in prose and "<b>" not in prose
    assert not re.search(r"^#+ head", md, re.M)
    runs_table = [line for line in md.split("## Runs")[1].splitlines() if line.startswith("|")]
    assert len(runs_table) == 3 and len({line.count(" | ") for line in runs_table}) == 1, runs_table
    strict, _ = leaderboard(results, "--out", out, "--reps", "50", "--strict")
    assert strict.returncode == 1


def test_mixed_precisions_in_one_cell_are_an_input_problem(tmp_path):
    results = tmp_path / "results"
    good(results, "rad", 1, 400.0)
    bf16 = good(results, "rad", 2, 600.0)
    provenance = json.loads((bf16 / "provenance.json").read_text())
    (bf16 / "provenance.json").write_text(json.dumps({**provenance, "precision": "bf16"}))
    out = tmp_path / "board" / "README.md"
    proc, _ = leaderboard(results, "--out", out, "--reps", "50", "--no-figures", "--strict")
    assert proc.returncode == 1
    md = out.read_text()
    assert (
        f"- `{bf16 / 'provenance.json'}: runs of rad on {TASK} trained in different precisions, bf16 (seed 2); "
        "fp32 (seed 1)" in md
    )
    assert "500 ± 141" in md  # kept, and the cell says so
    assert "runs of different precision share this cell" in md


def declare(folder: Path, **over) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    data = {
        "schema": 1,
        "name": "mini",
        "title": "a small protocol",
        "budget": 1600,
        "description": "Tiny.",
        "reductions": ["1,600 environment steps (paper: 100K)"],
        "settings": {},
        **over,
    }
    (folder / "protocol.json").write_text(json.dumps(data))
    return folder / "protocol.json"


def test_a_traversal_protocol_name_writes_nothing_outside_the_out_folder(tmp_path):
    results = tmp_path / "inputs" / "results"
    protocol = declare(results, name="../../../../x")
    good(results, "rad", 1, 400.0)
    good(results, "rad", 2, 600.0)
    good(results, "rad_resact", 1, 500.0)
    good(results, "rad_resact", 2, 700.0)
    board = tmp_path / "deep" / "er" / "board"
    before = {p for p in tmp_path.rglob("*")}
    proc, _ = leaderboard(results, "--out", board / "README.md", "--reps", "50", "--strict")
    assert proc.returncode == 1
    written = {p for p in tmp_path.rglob("*")} - before
    assert written and all(p == board or board in p.parents or p in board.parents for p in written), written
    assert not list(tmp_path.parent.glob("x*")) and not (tmp_path / "x").exists()
    md = (board / "README.md").read_text()
    assert f"- `{protocol}: name '../../../../x' is not a slug" in md
    assert "Generated from 0 runs" in md  # its runs are left out, not shown as the paper's


def test_a_protocol_json_above_the_input_folder_is_not_honoured(tmp_path):
    planted = declare(tmp_path / "shared", name="planted")
    results = tmp_path / "shared" / "sent"
    good(results, "rad", 1, 400.0)
    out = tmp_path / "board" / "README.md"
    proc, _ = leaderboard(results, "--out", out, "--reps", "50", "--no-figures", "--strict")
    assert proc.returncode == 1
    md = out.read_text()
    assert f"- `{planted}: a protocol.json above the input folder {results}, not read" in md
    assert "planted" not in md.split("## Input problems")[0] and "Stated protocol" not in md
    inside, _ = leaderboard(tmp_path / "shared", "--out", out, "--reps", "50", "--no-figures", "--strict")
    assert inside.returncode == 0, inside.stderr
    assert "## Stated protocol `planted`" in out.read_text()


def test_protocol_texts_are_escaped_and_their_code_spans_kept(tmp_path):
    results = tmp_path / "results"
    declare(
        results,
        title="<script>x</script> | t",
        description="On `dmc/cartpole_swingup`: [click](javascript:alert(1))\n# not a heading",
        reductions=["![img](http://x/y.png) `a|b`"],
    )
    good(results, "rad", 1, 400.0)
    out = tmp_path / "board" / "README.md"
    proc, _ = leaderboard(results, "--out", out, "--reps", "50", "--no-figures")
    assert proc.returncode == 0, proc.stderr
    md = out.read_text()
    assert "## Stated protocol `mini`: \\<script\\>x\\</script\\> \\| t" in md
    assert "On `dmc/cartpole_swingup`: \\[click\\](javascript:alert(1)) # not a heading" in md
    assert "- !\\[img\\](http://x/y.png) `a|b`" in md


@pytest.mark.parametrize(
    "text, escaped",
    [
        ("a|b", "a\\|b"),
        ("<img src=x>", "\\<img src=x\\>"),
        ("[x](javascript:y)", "\\[x\\](javascript:y)"),
        ("`c`\nd", "\\`c\\` d"),
        ("# h", "\\# h"),
        ("AMD EPYC 7B13 64-Core Processor", "AMD EPYC 7B13 64-Core Processor"),
    ],
)
def test_md_text_makes_record_strings_inert(text, escaped):
    assert md_text(text) == escaped


def test_md_prose_and_md_code():
    assert md_prose("on `a|b` | x") == "on `a|b` \\| x"
    assert md_prose("odd ` tick <b>") == "odd \\` tick \\<b\\>"
    assert md_code("p:1: bad") == "`p:1: bad`"
    assert md_code("p: agent '`x``'\n") == "``` p: agent '`x``'  ```"


CASES = [
    "beyond the budget",
    "env_steps vs agent_steps",
    "negative env_steps",
    "episodes vs returns",
    "return_mean",
    "finished at half the budget",
    "NaN return_std",
    "inf in returns",
    "200,000-deep config.json",
    "200,000-deep evals line",
    "config.args a list",
    "task_spec.paper_tables an int",
    "seed 10**20",
    "evals.jsonl a FIFO",
    "evals.jsonl a symlink to /dev/zero",
    "config.json a symlink out of the tree",
    "evals.jsonl too large",
    "agent name 'a|b'",
    "agent name '<img src=x onerror=alert(1)>'",
    "agent name 'x](javascript:alert(1))'",
    "agent name '`tick`\\n# head'",
    "git_commit not a commit",
]
BLOCKING = {"evals.jsonl a FIFO", "evals.jsonl a symlink to /dev/zero"}  # on the old code: hung, or ate the memory


@pytest.mark.parametrize("name", CASES)
def test_each_hostile_run_alone_is_named_and_the_good_runs_tabulated(tmp_path, name):
    from resact_bench.leaderboard.cli import main

    scratch, results, outside = tmp_path / "scratch", tmp_path / "results", tmp_path / "outside"
    outside.mkdir()
    cases = hostile_tree(scratch, outside)
    assert set(cases) == set(CASES)
    path, says = cases[name]
    agent_dir = scratch / path.relative_to(scratch).parts[0]
    (results / agent_dir.name).parent.mkdir(parents=True)
    agent_dir.rename(results / agent_dir.name)
    path = results / path.relative_to(scratch)
    good(results, "rad", 1, 400.0)
    good(results, "rad", 2, 600.0)
    out = tmp_path / "board" / "README.md"
    args = [str(results), "--out", str(out), "--reps", "50", "--no-figures", "--strict"]
    if name in BLOCKING:
        code = leaderboard(*args, timeout=60)[0].returncode
    else:
        code = main(args)
    assert code == 1
    md = out.read_text()
    assert "Generated from 2 runs (1 agent, 1 task)" in md and "500 ± 141" in md
    assert any(says in line and str(path) in line for line in md.splitlines() if line.startswith("- ")), name


def test_a_hostile_analysis_json_beside_its_figure_neither_crashes_nor_injects(tmp_path):
    from resact_bench.leaderboard.cli import main

    results = tmp_path / "results"
    good(results, "rad", 1, 400.0)
    analyses = tmp_path / "board" / "figures" / "analyses"
    analyses.mkdir(parents=True)
    for name, numbers in (
        ("mad", "[" * 200_000 + "]" * 200_000),
        ("residuals", json.dumps({"runs": [{"label": "<img src=x> | y", "checkpoint_env_steps": 1600}]})),
        ("tsne", json.dumps({"points": [{"agent": "a", "env_steps": ["x"], "seeds": 3}, 7]})),
    ):
        (analyses / f"{name}.png").write_bytes(b"\x89PNG\r\n\x1a\n")
        (analyses / f"{name}.json").write_text(numbers)
    out = tmp_path / "board" / "README.md"
    assert main([str(results), "--out", str(out), "--reps", "50", "--no-csv"]) == 0
    md = out.read_text()
    assert "Policies: \\<img src=x\\> \\| y (checkpoint at 1,600 env steps)." in md
    assert "![mad](figures/analyses/mad.png)" in md and "![tsne](figures/analyses/tsne.png)" in md
