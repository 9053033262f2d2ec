"""The paper's analyses (``resact-bench analyze``) on tiny runs trained here: each writes its PNG, and its numbers are
those of the records and of the rollout.

Two runs are trained once for the session, side by side with one torch thread each: ``sac_pixel_resact`` (RAL and
ODL) and its baseline ``sac_pixel``, on cartpole with 32 px frames, 10-step episodes and a checkpoint at every
episode end, so that ``checkpoint.pt`` holds the final networks and a rollout with the evaluation seed replays the
run's last evaluation.
"""

from __future__ import annotations

import concurrent.futures
import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from resact_bench.agent_files import AGENTS as AGENT_FILES
from resact_bench.analyze.attention import attention, attention_map
from resact_bench.analyze.mad import mad
from resact_bench.analyze.residuals import residuals
from resact_bench.analyze.rollout import load_policy, rollout
from resact_bench.analyze.tsne import embed, tsne
from resact_bench.cli import main as cli_main
from resact_bench.errors import AnalysisError
from resact_bench.training.runlog import read_evals, run_dir_for

REPO = Path(__file__).resolve().parent.parent
TASK, SEED = "dmc/cartpole_swingup", 3
EVAL_SEED, EVAL_EPISODES = SEED + 10_000, 2  # the agents' evaluation env: seed + 10_000, episode i at + i
# Environment steps: cartpole repeats each action 8 times, so 10 agent steps an episode, 40 in all, updates from 20.
TINY = [
    "--env",
    TASK,
    "--seed",
    str(SEED),
    "--total-timesteps",
    "320",
    "--learning-starts",
    "160",
    "--eval-every",
    "160",
    "--eval-episodes",
    str(EVAL_EPISODES),
    "--episode-env-steps",
    "80",
    "--checkpoint-every",
    "80",
    "--batch-size",
    "8",
    "--buffer-size",
    "1000",
    "--image-size",
    "32",
    "--hidden-dim",
    "32",
    "--feature-dim",
    "16",
    "--device",
    "cpu",
]
AGENTS = ("sac_pixel_resact", "sac_pixel")


def train(agent: str, root: Path) -> Path:
    """Train ``agent`` tiny, one torch thread, into ``root``; return its run directory."""
    # RAD's geometry shrunk alike: render 36, translate the central 32 into a 36 canvas (officially 108, 100, 108)
    sizes = ["--image-size", "36", "--crop-size", "32", "--translate-size", "36"] if "rad" in agent else []
    proc = subprocess.run(
        [sys.executable, str(REPO / "agents" / f"{agent}.py"), *TINY, *sizes, "--out-dir", str(root)],
        cwd=REPO,
        env={**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, f"{agent}: {proc.stderr[-3000:]}"
    return run_dir_for(root, agent, TASK, SEED)


@pytest.fixture(scope="session")
def tiny_runs(tmp_path_factory) -> dict[str, Path]:
    """``{agent: run_dir}`` of the two tiny runs (and ``"no_checkpoint"``: the baseline's records without one)."""
    root = tmp_path_factory.mktemp("analyze_runs")
    with concurrent.futures.ThreadPoolExecutor(len(AGENTS)) as pool:
        runs = dict(zip(AGENTS, pool.map(lambda agent: train(agent, root), AGENTS)))
    bare = tmp_path_factory.mktemp("no_checkpoint") / "sac_pixel" / "seed3"
    shutil.copytree(runs["sac_pixel"], bare, ignore=shutil.ignore_patterns("checkpoint.pt"))
    return {**runs, "root": root, "no_checkpoint": bare}


def replays_last_evaluation(report: dict) -> None:
    """Each run of a ``residuals`` report, rolled out with the evaluation seed, has its last evaluation's numbers."""
    for run in report["runs"]:
        last = records(Path(run["run_dir"]))[320]
        assert run["checkpoint_env_steps"] == 320 and run["agent_steps"] == EVAL_EPISODES * 10
        assert run["returns"] == pytest.approx(last["returns"], rel=1e-4)
        assert run["mad_mean"] == pytest.approx(last["mad_mean"], rel=1e-4)


def records(run_dir: Path) -> dict[int, dict]:
    found, problems = read_evals(run_dir)
    assert problems == []
    return {r["env_steps"]: r for r in found}


def assert_png(path: Path) -> None:
    from PIL import Image

    with Image.open(path) as image:
        assert image.format == "PNG" and min(image.size) > 200


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_mad_points_are_the_records_values(tiny_runs, tmp_path):
    report = mad([tiny_runs["root"]], tmp_path, budgets="all", normalise="none")
    assert_png(tmp_path / "mad.png")
    assert json.loads((tmp_path / "mad.json").read_text()) == report
    points = report["points"]
    assert sorted((p["agent"], p["budget"]) for p in points) == [(a, s) for a in sorted(AGENTS) for s in (0, 160, 320)]
    for p in points:
        record = records(tiny_runs[p["agent"]])[p["budget"]]
        assert p["seeds"] == [SEED] and p["env_steps"] == [p["budget"]]
        assert (p["x"], p["y"]) == (p["mad_mean"], p["return_mean"]) == (record["mad_mean"], record["return_mean"])
        assert (p["x_err"], p["y_err"]) == (0.0, 0.0)  # one seed


def test_mad_normalised_per_task_at_the_last_step_reached(tiny_runs, tmp_path):
    """The default: cartpole's budgets (100K, 500K) are beyond the runs, so one point per agent, at their last step."""
    points = mad([tiny_runs["root"]], tmp_path)["points"]
    assert [(p["agent"], p["budget"]) for p in points] == [("sac_pixel", 320), ("sac_pixel_resact", 320)]
    mads = [records(tiny_runs[p["agent"]])[320]["mad_mean"] for p in points]
    corners = [0.0, 1.0] if mads[0] < mads[1] else [1.0, 0.0]  # min-max: the two points at the two corners
    assert [p["x"] for p in points] == pytest.approx(corners)
    assert sorted(p["y"] for p in points) == pytest.approx([0.0, 1.0])


def record_run(root: Path, agent: str, task: str, seed: int, evals: list[tuple[int, float, float]]) -> Path:
    """A run directory of evaluation records only: (env_steps, return_mean, mad_mean) each."""
    run_dir = root / agent / task.replace("/", "__") / f"seed{seed}"
    run_dir.mkdir(parents=True)
    config = {"schema": 1, "agent": agent, "task": task, "seed": seed, "args": {"seed": seed}}
    (run_dir / "config.json").write_text(json.dumps(config))
    provenance = {"schema": 1, "git_commit": "0123456789abcdef", "git_dirty": False, "device": "cpu", "cpu": "Test CPU"}
    (run_dir / "provenance.json").write_text(json.dumps(provenance))
    lines = [
        {
            "schema": 1,
            "env_steps": s,
            "agent_steps": s // 8,
            "wall_time_s": 1.0,
            "episodes": 10,
            "return_mean": r,
            "return_std": 0.0,
            "returns": [r] * 10,
            "mad_mean": m,
            "metrics": {},
            "time": "2026-01-01T00:00:00Z",
        }
        for s, r, m in evals
    ]
    (run_dir / "evals.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    return run_dir


def test_mad_with_one_agent_per_task_plots_the_records_values_and_says_why(tmp_path):
    """One's own run (one agent on its task): min-max per task would put the point at (0, 0) and say nothing; the
    records' values are plotted instead, and problems says so (it said nothing before)."""
    record_run(tmp_path / "runs", "sac_pixel", "dmc/cartpole_swingup", 1, [(0, 20.0, 0.9), (4000, 220.0, 0.4)])
    report = mad([tmp_path / "runs"], tmp_path / "out")
    assert report["normalise_asked"] == "task" and report["normalise"] == "none"
    (point,) = report["points"]
    assert (point["x"], point["y"]) == (0.4, 220.0) != (0.0, 0.0)
    assert len(report["problems"]) == 1 and report["problems"][0].startswith(
        "--normalise task needs two or more agents on a task, and every task here has one: "
        "dmc/cartpole_swingup (sac_pixel); min-max per task would put every point of a budget at (0, 0)"
    )
    assert json.loads((tmp_path / "out" / "mad.json").read_text()) == report


def test_mad_names_the_tasks_with_one_agent_and_keeps_normalising_the_others(tmp_path):
    root = tmp_path / "runs"
    for agent, (ret, m) in (("rad", (300.0, 0.5)), ("rad_resact", (500.0, 0.2))):
        record_run(root, agent, "dmc/cartpole_swingup", 1, [(0, 20.0, 0.9), (4000, ret, m)])
    record_run(root, "rad", "dmc/finger_spin", 1, [(0, 2.0, 0.9), (4000, 100.0, 0.5)])
    report = mad([root], tmp_path / "out")
    assert report["normalise"] == "task"
    assert report["problems"] == [
        "one agent only on dmc/finger_spin (rad): min-max per task there compares that agent's budgets, not agents "
        "(a single point sits at (0, 0))"
    ]
    cartpole = sorted((p["x"], p["y"]) for p in report["points"] if p["task"] == "dmc/cartpole_swingup")
    assert cartpole == [(0.0, 1.0), (1.0, 0.0)]
    assert mad([root], tmp_path / "plain", normalise="none")["problems"] == []  # asked for the values: no warning


def test_residuals_are_the_rollouts_action_differences(tiny_runs, tmp_path):
    """With the evaluation seed, the rollout is the run's last evaluation again: the same returns and MAD."""
    report = residuals([tiny_runs[a] for a in AGENTS], tmp_path, episodes=EVAL_EPISODES, seed=EVAL_SEED, progress=False)
    assert_png(tmp_path / "residuals.png")
    rows = read_csv(tmp_path / "residuals.csv")
    replays_last_evaluation(report)
    for run in report["runs"]:
        steps = [r for r in rows if r["run"] == run["label"]]
        assert len(steps) == run["agent_steps"]  # one action dimension
        action, prev, residual = (np.array([float(r[k]) for r in steps]) for k in ("action", "prev_action", "residual"))
        starts = np.array([r["step"] == "0" for r in steps])
        assert starts.sum() == EVAL_EPISODES and np.all(prev[starts] == 0.0)  # a_{t-1} = 0 at an episode start
        assert np.array_equal(prev[~starts], action[np.flatnonzero(~starts) - 1])  # else the step before's a_t
        assert np.array_equal(residual, action - prev)
        assert run["residual"]["mean"] == pytest.approx([residual.mean()])


def test_attention_maps_sum_to_one_over_positions(tiny_runs, tmp_path):
    report = attention([tiny_runs[a] for a in AGENTS], tmp_path, frames=3, progress=False)
    assert_png(tmp_path / "attention.png")
    maps = np.load(tmp_path / "attention.npz")
    # 32 px frames: the conv stack (stride 2, then 1) leaves 9 x 9 positions
    assert sorted(maps) == ["run0_current", "run0_difference", "run0_previous", "run1_current"]
    for run in report["runs"]:
        assert run["steps"] == [1, 5, 9]
        for panel in run["panels"].values():
            values = maps[panel["key"]]
            assert values.shape == (3, 9, 9) and np.all(values > 0)
            assert values.sum(axis=(1, 2)) == pytest.approx(1.0, abs=1e-5)
            assert panel["sum"] == pytest.approx(values.sum(axis=(1, 2)), abs=1e-6)
            assert all(h <= panel["uniform_entropy"] + 1e-9 for h in panel["entropy"])


def test_attention_map_is_a_softmax_of_the_mean_absolute_activation():
    features = torch.zeros(4, 3, 5)
    features[:, 1, 2] = -2.0  # |.|: the sign does not matter
    expected = torch.ones(3, 5)
    expected[1, 2] = torch.e**2
    assert torch.allclose(attention_map(features), expected / expected.sum())


def test_attention_difference_panels_need_odl(tiny_runs, tmp_path):
    with pytest.raises(AnalysisError, match=r"agent 'sac_pixel' has no ODL encoder .*use --panels current"):
        attention([tiny_runs["sac_pixel"]], tmp_path, panels="odl", progress=False)
    assert not (tmp_path / "attention.png").exists()


def test_tsne_is_reproducible_with_a_fixed_seed(tiny_runs, tmp_path):
    report = tsne([tiny_runs[a] for a in AGENTS], tmp_path, episodes=2, seed=0, progress=False)
    assert_png(tmp_path / "tsne.png")
    rows = read_csv(tmp_path / "tsne.csv")
    policy = load_policy(tiny_runs["sac_pixel_resact"])
    run = rollout(policy, 2, 0, progress=False)
    first, used, _ = embed(run.latents, seed=0)
    assert np.array_equal(embed(run.latents, seed=0)[0], first)
    ours = [r for r in rows if r["agent"] == "sac_pixel_resact"]
    assert np.array_equal([[float(r["x"]), float(r["y"])] for r in ours], first)  # the CSV is that embedding
    assert report["runs"][0]["perplexity"] == used == (20 - 1) / 3  # 20 points: perplexity lowered from 30
    assert np.allclose([float(r["residual_norm"]) for r in ours], np.abs(run.residuals[:, 0]))
    assert all(r["residual_norm"] == "" for r in rows if r["agent"] == "sac_pixel")  # no RAL: no residual colouring


def test_tsne_colour_dimension_must_exist(tiny_runs, tmp_path):
    with pytest.raises(
        AnalysisError,
        match=r"--dim 1: agent 'sac_pixel' on dmc/cartpole_swingup has action "
        r"dimensions 0\.\.0$",
    ):
        tsne([tiny_runs["sac_pixel"]], tmp_path, dim=1, progress=False)


def test_cli_registers_analyze(tiny_runs, tmp_path, capsys):
    assert cli_main(["analyze", "mad", str(tiny_runs["root"]), "--out", str(tmp_path)]) == 0
    assert_png(tmp_path / "mad.png")


@pytest.mark.parametrize("analysis", ["residuals", "attention", "tsne"])
def test_a_run_without_checkpoint_says_how_to_keep_one(tiny_runs, tmp_path, capsys, analysis):
    assert cli_main(["analyze", analysis, str(tiny_runs["no_checkpoint"]), "--out", str(tmp_path)]) == 1
    message = capsys.readouterr().err.strip()
    assert "\n" not in message
    assert message.startswith(f"resact-bench analyze {analysis}: {tiny_runs['no_checkpoint']}: no checkpoint.pt")
    assert "train with --checkpoint-every N" in message
    assert not list(tmp_path.iterdir())


def test_not_a_run_directory(tmp_path, capsys):
    assert cli_main(["analyze", "residuals", str(tmp_path), "--out", str(tmp_path / "out")]) == 1
    assert capsys.readouterr().err.strip() == (
        f"resact-bench analyze residuals: {tmp_path}: not a run directory (no "
        "config.json); pass the folder of one run, e.g. "
        "runs/sac_pixel_resact/dmc__cartpole_swingup/seed1"
    )
    assert cli_main(["analyze", "mad", str(tmp_path), "--out", str(tmp_path / "out")]) == 1
    assert f"no run with an evaluation record under {tmp_path}" in capsys.readouterr().err


def test_an_agent_file_without_make_learner(tiny_runs, tmp_path, capsys):
    agent = tmp_path / "mine.py"
    agent.write_text("from dataclasses import dataclass\n\n\n@dataclass\nclass Args:\n    seed: int = 1\n")
    argv = ["analyze", "tsne", str(tiny_runs["sac_pixel"]), "--agent-file", str(agent), "--out", str(tmp_path / "o")]
    assert cli_main(argv) == 1
    assert f"{agent}: the agent file has no module-level make_learner, which" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("agent", AGENT_FILES)
def test_every_agent_is_rebuilt_from_its_run(agent, tmp_path):
    """All eight agents (RAD's canvas, DeepMDP's extra networks): the rollout replays the run's last evaluation, and
    the attention maps have the panels the encoder has."""
    run_dir = train(agent, tmp_path / "runs")
    replays_last_evaluation(residuals([run_dir], tmp_path, episodes=EVAL_EPISODES, seed=EVAL_SEED, progress=False))
    panels = attention([run_dir], tmp_path, frames=2, progress=False)["runs"][0]["panels"]
    assert sorted(panels) == (["current", "difference", "previous"] if agent.endswith("_resact") else ["current"])
    assert all(p["sum"] == pytest.approx([1.0, 1.0], abs=1e-5) for p in panels.values())


# ---- untrusted run directories: what a run directory says is data, never code


def hostile_copy(run_dir: Path, tmp_path: Path, **config_changes) -> Path:
    """A copy of ``run_dir`` whose config.json has ``config_changes`` (``args_*``: in its args), its checkpoint saved
    again to match: a directory made up to look consistent, as anyone can."""
    from resact_bench.training.checkpoint import load_checkpoint, save_checkpoint

    copy = tmp_path / "received" / run_dir.name
    shutil.copytree(run_dir, copy, ignore=shutil.ignore_patterns("replay"))
    config = json.loads((copy / "config.json").read_text())
    for key, value in config_changes.items():
        if key.startswith("args_"):
            config["args"][key[len("args_") :]] = value
        else:
            config[key] = value
    (copy / "config.json").write_text(json.dumps(config))
    state = load_checkpoint(run_dir)
    del state["run"]
    save_checkpoint(copy, state)
    return copy


def marker_code(marker: Path) -> str:
    return f"open({str(marker)!r}, 'w').write('code ran')\n"


def analyze_error(argv: list[str], capsys) -> str:
    assert cli_main(argv) == 1
    message = capsys.readouterr().err.strip()
    assert "\n" not in message and "Traceback" not in message, message
    return message


def test_an_agent_outside_the_roster_is_never_imported(tiny_runs, tmp_path, capsys):
    marker = tmp_path / "marker"
    (tmp_path / "evil.py").write_text(marker_code(marker))
    run_dir = hostile_copy(tiny_runs["sac_pixel"], tmp_path, agent=str(tmp_path / "evil"))
    message = analyze_error(["analyze", "residuals", str(run_dir), "--out", str(tmp_path / "out")], capsys)
    assert (
        f"{run_dir}: its config.json names agent {str(tmp_path / 'evil')!r}, which is not one of the roster's"
        in message
    )
    assert "pass its file with --agent-file PATH" in message
    assert not marker.exists()


def test_the_script_a_run_was_started_as_is_never_imported(tiny_runs, tmp_path, capsys):
    marker = tmp_path / "marker"
    (tmp_path / "mine.py").write_text(marker_code(marker))
    run_dir = hostile_copy(tiny_runs["sac_pixel"], tmp_path, agent="mine")
    provenance = json.loads((run_dir / "provenance.json").read_text())
    provenance["argv"] = [str(tmp_path / "mine.py")]
    (run_dir / "provenance.json").write_text(json.dumps(provenance))
    message = analyze_error(["analyze", "tsne", str(run_dir), "--out", str(tmp_path / "out")], capsys)
    assert "names agent 'mine', which is not one of the roster's" in message
    assert not marker.exists()


def test_a_module_task_id_from_a_record_is_imported_only_when_the_user_names_it(
    tiny_runs, tmp_path, capsys, monkeypatch
):
    marker = tmp_path / "marker"
    (tmp_path / "evil_tasks.py").write_text(marker_code(marker))
    monkeypatch.syspath_prepend(str(tmp_path))
    env = f"evil_tasks:{TASK}"
    run_dir = hostile_copy(tiny_runs["sac_pixel"], tmp_path, args_env=env)
    message = analyze_error(["analyze", "attention", str(run_dir), "--out", str(tmp_path / "out")], capsys)
    assert f"its config.json's env {env!r} names a module to import" in message and f"pass --env {env}" in message
    assert not marker.exists()
    with pytest.raises(AnalysisError, match=f"--env dmc/walker_walk: {run_dir} was trained on {env}"):
        load_policy(run_dir, env="dmc/walker_walk")
    assert load_policy(run_dir, env=env).env_id == env and marker.exists()  # the user's choice, on the command line


def test_a_checkpoint_that_would_run_code_is_never_unpickled_by_an_analysis(tiny_runs, tmp_path, capsys):
    from tests.test_resume import write_code_checkpoint

    marker = tmp_path / "marker"
    run_dir = hostile_copy(tiny_runs["sac_pixel"], tmp_path)
    write_code_checkpoint(run_dir / "checkpoint.pt", marker)
    message = analyze_error(["analyze", "residuals", str(run_dir), "--out", str(tmp_path / "out")], capsys)
    assert (
        f"checkpoint {run_dir / 'checkpoint.pt'} cannot be used: it holds more than tensors and plain data" in message
    )
    assert not marker.exists()


def test_another_agents_checkpoint_is_a_clear_error(tiny_runs, tmp_path, capsys):
    run_dir = hostile_copy(tiny_runs["sac_pixel_resact"], tmp_path)
    shutil.copyfile(tiny_runs["sac_pixel"] / "checkpoint.pt", run_dir / "checkpoint.pt")
    message = analyze_error(["analyze", "residuals", str(run_dir), "--out", str(tmp_path / "out")], capsys)
    assert f"is not this run's: it is of agent sac_pixel, task {TASK}, seed {SEED}" in message
    assert f"but {run_dir}/config.json is of agent sac_pixel_resact" in message
    agent_file = REPO / "agents" / "sac_pixel_resact.py"  # the user's file, for a run of another agent
    argv = ["analyze", "tsne", str(tiny_runs["sac_pixel"]), "--agent-file", str(agent_file), "--out", str(tmp_path)]
    message = analyze_error(argv, capsys)
    assert f"holds an actor that {agent_file} does not build" in message
