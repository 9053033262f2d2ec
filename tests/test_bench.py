"""Smoke test of benchmarks/bench.py: --quick runs the replay, augment and env sections, prints their tables and
writes JSON with the documented fields. No timing is asserted (the machine may be shared)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "benchmarks" / "bench.py"


def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(BENCH), *args], capture_output=True, text=True, timeout=timeout)


def test_quick_run_writes_every_field(tmp_path):
    out = tmp_path / "bench.json"
    # one torch thread: a smoke run must stay fast even when another job holds a core (see benchmarks/README.md)
    proc = run("--quick", "--threads", "1", "--sections", "replay,augment,env", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    for title in ("## replay", "## augment", "## env"):
        assert title in proc.stdout
    result = json.loads(out.read_text())
    assert result["schema"] == 1 and result["quick"] is True and set(result["sections"]) == {"replay", "augment", "env"}
    machine = result["machine"]
    for key in (
        "cpu",
        "logical_cores",
        "available_cores",
        "torch_version",
        "torch_threads",
        "torch_interop_threads",
        "bf16",
        "bf16_reason",
        "gpu",
        "mujoco_gl",
        "thread_env",
        "git_commit",
        "loadavg_at_start",
    ):
        assert key in machine, key
    assert machine["torch_threads"] == 1

    replay = result["sections"]["replay"]
    assert [row["image_size"] for row in replay["rows"]] == [84, 108]
    for row in replay["rows"]:
        assert row["ratio"] == pytest.approx(row["official_bytes_per_transition"] / row["ours_bytes_per_transition"])
        assert row["ours_bytes_per_transition"] >= row["frame_bytes"] == 3 * row["image_size"] ** 2
        assert row["official_bytes_100k"] == 100_000 * row["official_bytes_per_transition"]
        assert row["ours_bytes_1M"] > 1_000_000 * row["ours_bytes_per_transition"]  # plus the reset slots
    assert replay["rows"][1]["official_bytes_100k"] == pytest.approx(
        42e9, rel=0.01
    )  # the official layout: "about 42 GB" per 100k at 108 px

    augment = result["sections"]["augment"]["rows"]
    assert {(row["op"], row["batch"]) for row in augment} == {
        (op, batch) for op in ("crop 100->84", "translate 100->108") for batch in (128, 512)
    }
    for row in augment:
        assert row["ours_images_per_s"] > 0 and row["reference_images_per_s"] > 0
        assert row["ratio"] == pytest.approx(row["ours_images_per_s"] / row["reference_images_per_s"])

    env = result["sections"]["env"]
    assert env["loadavg_before"] is not None and env["wall_s"] > 0
    assert [row["task"] for row in env["rows"]] == [
        "dmc/cheetah_run",
        "highway/carla_highway",
        "metaworld/reach",
        "pybullet/half_cheetah_run",
    ]
    measured = [row for row in env["rows"] if "skipped" not in row]
    assert measured and measured[0]["task"] == "dmc/cheetah_run"  # dm_control is a core dependency
    for row in measured:
        assert row["ms_per_agent_step"] > 0 and row["physics_ms"] > 0 and row["render_ms"] > 0
        assert row["image_size"] == 84 and row["action_repeat"] >= 1
    assert measured[0]["rendering"] == f"MuJoCo {machine['mujoco_gl']}"


def test_unknown_section_is_refused():
    proc = run("--sections", "replay,gpu", "--out", "-", timeout=60)
    assert proc.returncode == 2 and "--sections: unknown ['gpu']" in proc.stderr


def test_quick_learner_section_times_the_agents_update(tmp_path):
    out = tmp_path / "bench.json"
    proc = run(
        "--quick",
        "--threads",
        "1",
        "--sections",
        "learner",
        "--learner-agents",
        "sac_pixel",
        "--out",
        str(out),
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "## learner" in proc.stdout
    (row,) = json.loads(out.read_text())["sections"]["learner"]["rows"]
    assert row["agent"] == "sac_pixel" and row["batch"] == 16 and row["torch_threads"] == 1
    assert (
        row["fp32_ms"] > 0 and row["fast_ms"] > 0 and row["speedup"] == pytest.approx(row["fp32_ms"] / row["fast_ms"])
    )
    # the conv encoder's forward and backward dominate: batch 16 at 84 px is several GFLOP per update
    assert 1 < row["gflop_per_update"] < 100
    assert row["fast_gflop_per_s"] == pytest.approx(row["gflop_per_update"] / row["fast_ms"] * 1e3)
    assert row["check_passed"] is True and row["check"]["outputs"]


def test_quick_learner_section_rejects_an_unknown_agent(tmp_path):
    proc = run("--quick", "--sections", "learner", "--learner-agents", "sac_pixl", "--out", "-")
    assert proc.returncode != 0 and "no agent file" in proc.stderr and "sac_pixel" in proc.stderr


@pytest.mark.slow
def test_quick_end_to_end_section_runs_the_agent(tmp_path):
    out = tmp_path / "bench.json"
    proc = run("--quick", "--threads", "1", "--sections", "end_to_end", "--out", str(out), timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = json.loads(out.read_text())["sections"]["end_to_end"]["rows"]
    assert [row["mode"] for row in rows] == ["overlap", "no-overlap"]
    for row in rows:
        assert row["agent"] == "deeprad_resact" and row["task"] == "dmc/cheetah_run"
        assert row["max_ms"] == pytest.approx(max(row["env_ms"], row["learner_ms"]))
        assert row["over_max"] == pytest.approx(row["ms_per_agent_step"] / row["max_ms"])
        assert row["env_steps_per_s"] == pytest.approx(row["action_repeat"] * 1e3 / row["ms_per_agent_step"])


# benchmarks/shared_cores.py: training runs side by side, host work beside a busy process (benchmarks/README.md,
# "Shared cores"). Smoke runs: no timing is asserted.

SHARED = BENCH.parent / "shared_cores.py"


def run_shared(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SHARED), *args], capture_output=True, text=True, timeout=timeout)


def test_shared_cores_quick_loaded_section(tmp_path):
    out = tmp_path / "shared.json"
    proc = run_shared("--quick", "--sections", "loaded", "--loaded-policies", "policy,1-thread", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "## loaded" in proc.stdout
    section = json.loads(out.read_text())["sections"]["loaded"]
    assert "still busy at the end: True" in section["notes"]  # the busy helper kept running throughout
    rows = {(row["op"], row["policy"]): row for row in section["rows"]}
    for policy in ("policy", "1-thread"):
        for op in ("sample", "augment", "sample+augment", "batch-1 forward"):
            row = rows[(op, policy)]
            assert row["ms"] > 0 and row["over_1_thread"] == pytest.approx(row["ms"] / rows[(op, "1-thread")]["ms"])
    assert rows[("batch-1 forward", "policy")]["batch"] == 1 and rows[("augment", "policy")]["batch"] == 16
    assert rows[("numpy translate loop (REFERENCE)", "policy")]["over_numpy_loop"] == 1
    assert rows[("augment", "1-thread")]["torch_threads"] == 1


@pytest.mark.slow
def test_shared_cores_quick_pair_and_lone_sections(tmp_path):
    out = tmp_path / "shared.json"
    proc = run_shared(
        "--quick", "--sections", "pair,lone", "--policies", "policy,1-thread", "--out", str(out), timeout=900
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    sections = json.loads(out.read_text())["sections"]
    for row in sections["pair"]["rows"]:
        assert len(row["together_s"]) == 2 and row["alone_s"] > 0
        assert row["worst_ratio"] == pytest.approx(max(row["together_s"]) / row["alone_s"])
    assert [row["policy"] for row in sections["lone"]["rows"]] == ["policy", "1-thread"]
    assert min(row["over_fastest"] for row in sections["lone"]["rows"]) == 1


def test_shared_cores_refuses_unknown_sections_and_policies():
    proc = run_shared("--sections", "pair,gpu", "--out", "-", timeout=60)
    assert proc.returncode == 2 and "--sections: unknown ['gpu']" in proc.stderr
    proc = run_shared("--policies", "spin,lazy", "--out", "-", timeout=60)
    assert proc.returncode == 2 and "unknown thread policy 'lazy'" in proc.stderr


# benchmarks/update_speed.py: each agent file against a reference commit's, numerics first, then timed (benchmarks/
# README.md, "Update speed"). A smoke run against the checkout's own HEAD: no timing is asserted.

UPDATE_SPEED = BENCH.parent / "update_speed.py"


def test_update_speed_quick_checks_numerics_then_times_both_allocator_rounds(tmp_path):
    out = tmp_path / "speed.json"
    proc = subprocess.run(
        [
            sys.executable,
            str(UPDATE_SPEED),
            "--reference",
            "HEAD",
            "--quick",
            "--agents",
            "sac_pixel",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if "no agents/sac_pixel.py there" in proc.stderr:
        pytest.skip("not a git checkout with history: no reference commit to read")
    edited = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "agents/sac_pixel.py"], cwd=BENCH.parent.parent)
    assert proc.returncode == (1 if edited.returncode else 0), proc.stderr[-3000:]
    record = json.loads(out.read_text())
    (row,), (in_run,) = record["rows"], record["in_run"]
    for r in (row, in_run):  # the agent file as committed (CI's clean clone): the same numbers, exactly
        assert r["agent"] == "sac_pixel" and r["batch_size"] == 16
        assert edited.returncode or (r["losses_equal"] and r["parameters_equal"])
        assert len(r["times"]["reference"]) == len(r["times"]["current"]) == 2
        assert set(r["page_faults_per_update"]) == {"reference", "current"}
    assert in_run["allocator"].startswith("allocator: ")  # the run's policy, applied before the second round
    assert "| sac_pixel | 16 | 84 |" in proc.stdout and "speed-up in a run" in proc.stdout
